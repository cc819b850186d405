//! The `fisheyedet` command line: parse the arguments ([`cli`]), set up logging, run the
//! command ([`commands`]), print one `error: …` line on failure.

mod bench;
mod cli;
mod commands;
mod drives;

use std::process::ExitCode;

use clap::Parser;

use cli::{Cli, Command, EvalCommand};

/// Logs to stderr; `RUST_LOG` overrides `default_filter`. The pretty format is coloured only
/// on a terminal, and never when `NO_COLOR` is set to anything but the empty string.
pub(crate) fn init_logs(default_filter: &str, json: bool) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let b = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(colour(
            std::io::IsTerminal::is_terminal(&std::io::stderr()),
            std::env::var_os("NO_COLOR"),
        ))
        .with_env_filter(filter);
    if json {
        b.json().init();
    } else {
        b.init();
    }
}

/// Whether logs are coloured: on a terminal, unless `NO_COLOR` is set and not empty
/// (the convention of no-color.org).
fn colour(terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    terminal && no_color.is_none_or(|v| v.is_empty())
}

/// The one-shot commands log only warnings unless `RUST_LOG` says otherwise.
fn init_quiet_logs() {
    init_logs("warn,ort=warn", false);
}

/// A one-shot command whose reader goes away (`fisheyedet inspect m.onnx | head`) ends as other
/// Unix tools do, killed by SIGPIPE, instead of `println!` panicking on the closed pipe (Rust
/// starts every program with SIGPIPE ignored). Not for `serve` and `process`: a long-running
/// process reports a closed socket or pipe as an error and goes on. (The `sigpipe` crate, as
/// this crate forbids unsafe code and resetting a signal disposition is an unsafe libc call.)
fn die_on_closed_pipe() {
    sigpipe::reset();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Serve(_) | Command::Process(_)) {
        die_on_closed_pipe();
    }
    let result = match cli.command {
        Command::Inspect { model } => {
            init_quiet_logs();
            commands::inspect(&model)
        }
        Command::Detect(args) => {
            init_quiet_logs();
            commands::detect(&args)
        }
        Command::DetectFrames(args) => {
            init_quiet_logs();
            commands::detect_frames(&args)
        }
        Command::Serve(args) => commands::serve(*args),
        Command::Process(args) => drives::process(&args),
        Command::Bench(args) => {
            init_quiet_logs();
            bench::run(&args)
        }
        Command::Synth(args) => {
            init_quiet_logs();
            commands::synth(&args)
        }
        Command::Eval {
            which: EvalCommand::UpperBound { data, json },
        } => {
            init_quiet_logs();
            commands::upper_bound(&data, json)
        }
        Command::ExportWoodscape { data, out } => {
            init_quiet_logs();
            commands::export_woodscape(&data, &out)
        }
        Command::ImportWoodscape { root, out } => {
            init_quiet_logs();
            commands::import_woodscape(&root, &out)
        }
        Command::Eval {
            which: EvalCommand::Tracks(args),
        } => {
            init_quiet_logs();
            commands::eval_tracks(&args)
        }
        Command::Eval {
            which: EvalCommand::Ground(args),
        } => {
            init_quiet_logs();
            commands::eval_ground(&args)
        }
        Command::Eval {
            which: EvalCommand::Detections(args),
        } => {
            init_quiet_logs();
            commands::eval_detections(&args)
        }
        Command::Eval {
            which:
                EvalCommand::Fits {
                    data,
                    input,
                    rays,
                    out,
                },
        } => {
            init_quiet_logs();
            commands::write_fits(&data, input, &rays, &out)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // 2, as for a wrong option: inputs that no retry will fix (a Job's pod failure
            // policy fails at once on it, docker/k8s/drives/process-job.yaml).
            let usage = matches!(
                e.downcast_ref::<fisheyedet::drive::DriveError>(),
                Some(fisheyedet::drive::DriveError::Input(_))
            );
            if usage {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
