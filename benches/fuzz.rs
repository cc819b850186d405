//! The long fuzz run (issue 12): every target of tests/fuzz/targets.rs on `--iterations`
//! mutated inputs (default 1,000,000) in a release build, printing inputs per second and any
//! crash (its input is written to target/fuzz-crashes/ to become a regression test).
//!
//!     cargo bench --bench fuzz                                  # all targets, 10^6 each
//!     cargo bench --bench fuzz -- image --iterations 200000 --seed 7

#![allow(clippy::unwrap_used)] // test helpers: a panic is a failed run

#[path = "../tests/common/mod.rs"]
mod common;

#[path = "../tests/fuzz/targets.rs"]
mod targets;

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let mut iterations = 1_000_000u64;
    let mut seed = 1u64;
    let mut only = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = |what: &str| -> u64 {
            it.next()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{what} needs a number"))
        };
        match a.as_str() {
            "--iterations" => iterations = value("--iterations"),
            "--seed" => seed = value("--seed"),
            name => only.push(name.to_string()),
        }
    }
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/fuzz-crashes");
    let mut failed = false;
    println!(
        "{:<10} {:>10} {:>9} {:>12} crashes",
        "target", "inputs", "seconds", "inputs/s"
    );
    for t in targets::targets() {
        if !only.is_empty() && !only.iter().any(|o| o == t.name) {
            continue;
        }
        let r = targets::run(&t, iterations, seed, &out);
        println!(
            "{:<10} {:>10} {:>9.1} {:>12.0} {}",
            t.name,
            r.inputs,
            r.seconds,
            r.inputs as f64 / r.seconds,
            r.crashes.len()
        );
        for (path, msg) in &r.crashes {
            println!("  crash: {} ({msg})", path.display());
            failed = true;
        }
    }
    if failed {
        std::process::exit(1);
    }
}
