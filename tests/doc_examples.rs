//! Issue 28, items 5 and 6: the pages a user reads cannot rot.
//!
//! - Every relative link and picture on README.md, docs/*.md and models/README.md names a file
//!   of the repository.
//! - Every ```sh block on them runs, unless its first line says why not
//!   (`# not run by tests/doc_examples.rs: REASON`). The blocks run in bash (`-e`), in a
//!   folder that holds `tests/` and `proto/` of the repository and `models/` of the server they
//!   call. `fisheyedet` is this build's binary, `python3`, `grpcurl` and the Python clients
//!   come from the test venv. The server is a real one on the bundled graphs, and the
//!   examples' `localhost:8080`, `:50051` and `:9090` are pointed at its ports. A block that
//!   uses `--cacert` calls a second server with TLS, API keys (`$KEY`), the admin port and
//!   `--watch-models`, as the fleet example starts it. A block passes when it exits 0 and
//!   prints no `{"error":` answer.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::process::Server;
use common::root;

const SKIP: &str = "# not run by tests/doc_examples.rs:";

fn pages() -> Vec<PathBuf> {
    let mut pages = vec![root().join("README.md"), root().join("models/README.md")];
    let mut docs: Vec<_> = std::fs::read_dir(root().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages
}

/// The targets of the page's `[text](target)` and `![alt](target)` links.
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        if let Some(end) = rest.find(')') {
            out.push(rest[..end].trim().to_string());
            rest = &rest[end..];
        }
    }
    out
}

#[test]
fn every_relative_link_names_a_file_of_the_repository() {
    let mut checked = 0;
    let mut broken = Vec::new();
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        for target in links(&text) {
            assert!(
                !target.contains("://"),
                "{}: {target}: pages link only inside the repository",
                page.display()
            );
            let path = target.split('#').next().unwrap();
            if path.is_empty() {
                continue; // an anchor on the same page
            }
            checked += 1;
            if !page.parent().unwrap().join(path).exists() {
                broken.push(format!("{}: {target}", page.display()));
            }
        }
    }
    assert!(broken.is_empty(), "links to nothing: {broken:#?}");
    assert!(checked >= 20, "only {checked} links checked");
}

/// The ```sh blocks of a page, with the line each starts on.
fn sh_blocks(text: &str) -> Vec<(usize, String)> {
    let mut blocks = Vec::new();
    let mut current: Option<(usize, Vec<&str>)> = None;
    for (n, line) in text.lines().enumerate() {
        match (&mut current, line.trim_end()) {
            (None, "```sh") => current = Some((n + 1, Vec::new())),
            (Some(_), "```") => {
                let (start, lines) = current.take().unwrap();
                blocks.push((start, lines.join("\n")));
            }
            (Some((_, lines)), _) => lines.push(line),
            (None, _) => {}
        }
    }
    assert!(current.is_none(), "a ```sh block is never closed");
    blocks
}

/// A folder to run blocks in: the repository's `tests/` and `proto/`, and `models/` = the
/// server's own models folder.
fn workdir(models: &Path) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["tests", "proto"] {
        std::os::unix::fs::symlink(root().join(name), dir.path().join(name)).unwrap();
    }
    std::os::unix::fs::symlink(models, dir.path().join("models")).unwrap();
    dir
}

fn port(addr: &str) -> &str {
    addr.rsplit(':').next().unwrap()
}

/// Runs `block` in `dir` against `srv`; the error message when it fails.
fn run_block(block: &str, dir: &Path, srv: &Server, env: &[(&str, &str)]) -> Result<(), String> {
    let script = block
        .replace("localhost:8080", &format!("localhost:{}", port(&srv.http)))
        .replace("localhost:50051", &format!("localhost:{}", port(&srv.grpc)))
        .replace("localhost:9090", &format!("localhost:{}", port(&srv.admin)));
    let bin = Path::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .parent()
        .unwrap();
    let venv = common::python().parent().unwrap().to_path_buf();
    let path = format!(
        "{}:{}:{}",
        bin.display(),
        venv.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let out = Command::new("timeout")
        .args(["180", "bash", "-e", "-c", &script])
        .current_dir(dir)
        .env("PATH", path)
        .envs(env.iter().copied())
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        return Err(format!(
            "exit {:?}:\n{script}\n---\n{text}",
            out.status.code()
        ));
    }
    if text.contains("{\"error\":") {
        return Err(format!("an error answer:\n{script}\n---\n{text}"));
    }
    Ok(())
}

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "openssl {args:?}: {out:?}");
}

/// ca.crt and the server.crt (for localhost) it signed, as the fleet example uses them.
fn certificates(dir: &Path) {
    openssl(
        dir,
        &[
            "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
        ]
        .into_iter()
        .chain([
            "-subj",
            "/CN=doc test CA",
            "-keyout",
            "ca.key",
            "-out",
            "ca.crt",
        ])
        .collect::<Vec<_>>(),
    );
    openssl(
        dir,
        &[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-subj",
            "/CN=localhost",
        ]
        .into_iter()
        .chain(["-keyout", "server.key", "-out", "server.csr"])
        .collect::<Vec<_>>(),
    );
    std::fs::write(
        dir.join("san.ext"),
        "subjectAltName=DNS:localhost,IP:127.0.0.1,IP:::1\n",
    )
    .unwrap();
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            "server.csr",
            "-CA",
            "ca.crt",
            "-CAkey",
            "ca.key",
        ]
        .into_iter()
        .chain([
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            "san.ext",
            "-out",
            "server.crt",
        ])
        .collect::<Vec<_>>(),
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_shell_examples_of_readme_and_docs_run_against_a_real_server() {
    let bundled: Vec<PathBuf> = ["box", "oriented_box", "ellipse", "polygon24"]
        .iter()
        .map(|m| root().join("models").join(format!("{m}.onnx")))
        .collect();
    // Tiled as `./scripts/run.sh` serves (the examples' server): its default, read from it.
    let run_sh = std::fs::read_to_string(root().join("scripts/run.sh")).unwrap();
    let tiles = run_sh
        .split_once("${FISHEYEDET_TILES:-")
        .and_then(|(_, rest)| rest.split_once('}'))
        .map(|(t, _)| t.to_string())
        .expect("scripts/run.sh serves --tiles \"${FISHEYEDET_TILES:-GRID}\"");
    let plain = Server::start_from(&bundled, &["--max-batch", "4", "--tiles", &tiles], &[]);

    let fleet_dir = tempfile::tempdir().unwrap();
    certificates(fleet_dir.path());
    let key = "doc-example-key-0123456789abcdef0123456789abcdef";
    std::fs::write(fleet_dir.path().join("keys.txt"), format!("{key}\n")).unwrap();
    let f = |n: &str| fleet_dir.path().join(n).to_str().unwrap().to_string();
    let fleet = Server::start_from(
        &bundled[3..],
        &[
            "--max-batch",
            "4",
            "--api-keys-file",
            &f("keys.txt"),
            "--tls-cert",
            &f("server.crt"),
            "--tls-key",
            &f("server.key"),
            "--admin",
            "127.0.0.1:0",
            "--watch-models",
        ],
        &[],
    );
    plain.wait_ready().await;
    let fleet_work = workdir(fleet.models());
    for n in ["ca.crt", "keys.txt"] {
        std::fs::copy(fleet_dir.path().join(n), fleet_work.path().join(n)).unwrap();
    }
    std::fs::copy(&bundled[3], fleet_work.path().join("new-polygon24.onnx")).unwrap();
    let plain_work = workdir(plain.models());
    // The fleet server is ready when its admin port says so (no key, no TLS there).
    let admin = reqwest::Client::new();
    let t0 = std::time::Instant::now();
    while !admin
        .get(format!("http://{}/admin/models", fleet.admin))
        .send()
        .await
        .is_ok_and(|r| r.status() == 200)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "fleet server never up"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    let (mut ran, mut skipped, mut failed) = (0, 0, Vec::new());
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        let name = page.strip_prefix(root()).unwrap().display().to_string();
        for (line, block) in sh_blocks(&text) {
            if let Some(reason) = block.trim_start().strip_prefix(SKIP) {
                assert!(
                    !reason.trim().is_empty(),
                    "{name}:{line}: say why it is not run"
                );
                skipped += 1;
                continue;
            }
            let result = if block.contains("cacert") {
                run_block(&block, fleet_work.path(), &fleet, &[("KEY", key)])
            } else {
                run_block(&block, plain_work.path(), &plain, &[])
            };
            println!(
                "{name}:{line}: {}",
                if result.is_ok() { "ran" } else { "FAILED" }
            );
            ran += 1;
            if let Err(e) = result {
                failed.push(format!("{name}:{line}: {e}"));
            }
        }
    }
    assert!(failed.is_empty(), "{}", failed.join("\n\n"));
    println!("{ran} blocks ran, {skipped} say why they are not run");
    assert!(ran >= 8, "only {ran} blocks ran");
    assert!(!plain.panicked() && !fleet.panicked());
}
