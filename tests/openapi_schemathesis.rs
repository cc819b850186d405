//! Issue 12, finding 10: schemathesis (an independent OpenAPI fuzzer, in the test venv) drives
//! the real server from its own `/openapi.json`. With every check but positive-data acceptance
//! it must find nothing; positive-data acceptance may only fail on image bytes that are not
//! images (no schema can say "a valid JPEG"). A small, seeded budget keeps it a CI test.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::process::Command;

use common::{python, root, serve_fixtures};

fn schemathesis(url: &str, checks: &[&str], warnings: &str) -> (bool, String) {
    let bin = python().with_file_name("schemathesis");
    let out = Command::new(&bin)
        .arg("--config-file")
        .arg(root().join("tests").join("schemathesis.toml"))
        .args(["--no-color", "run", url])
        .args(checks)
        .args([
            "--max-examples",
            "40",
            "--seed",
            "12",
            "--warnings",
            warnings,
        ])
        .output()
        .unwrap_or_else(|e| panic!("{}: {e} (run ./scripts/setup-python.sh)", bin.display()));
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_nothing_but_random_bytes_that_are_not_images() {
    let (srv, _dir) = serve_fixtures(&["box.onnx", "polygon.onnx"], |_| {}).await;
    let url = format!("http://{}/openapi.json", srv.http);
    let (ok, text) = tokio::task::spawn_blocking({
        let url = url.clone();
        move || {
            schemathesis(
                &url,
                &[
                    "--checks",
                    "all",
                    "--exclude-checks",
                    "positive_data_acceptance",
                ],
                // Issue 28, item 2: a dangling $ref (the `render` parameter's Render schema)
                // was reported so, and that part of the schema skipped.
                "unresolvable_reference",
            )
        }
    })
    .await
    .unwrap();
    assert!(ok, "schemathesis found failures:\n{text}");
    assert!(text.contains("passed"), "{text}");
    assert!(!text.contains("unresolvable reference"), "{text}");

    let (_, text) = tokio::task::spawn_blocking(move || {
        schemathesis(&url, &["--checks", "positive_data_acceptance"], "off")
    })
    .await
    .unwrap();
    // Each failure prints its response as "[status] Reason:" and then the body.
    let lines: Vec<&str> = text.lines().map(str::trim).collect();
    for (i, l) in lines.iter().enumerate() {
        if l.starts_with('[') && l.ends_with(':') && l.as_bytes().get(4) == Some(&b']') {
            let body = lines[i + 1..]
                .iter()
                .find(|b| !b.is_empty())
                .copied()
                .unwrap_or_default();
            // The schema cannot tie frame-set part names to a rig's cameras (world=true).
            let camera_not_in_rig = l.starts_with("[400]") && body.contains("has no camera");
            // Nor tie the raw-frame query (format, width, height) to an octet-stream body.
            let raw_layout = l.starts_with("[400]") && body.contains("raw frame");
            // Nor state the operator's --max-side / --max-pixels (a raw frame's width=76934).
            let over_limit = l.starts_with("[413]") && body.contains("\"image_too_large\"");
            assert!(
                (l.starts_with("[422]") && body.contains("\"invalid_image\""))
                    || camera_not_in_rig
                    || raw_layout
                    || over_limit,
                "a schema-valid request was refused for another reason than its image bytes:\n{l}\n{body}\n\n{text}"
            );
        }
    }
    assert!(
        text.contains("generated"),
        "schemathesis did not run:\n{text}"
    );
    srv.shutdown().await;
}
