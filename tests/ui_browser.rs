//! Issue 28, item 4: the page at `/ui` in a real headless browser (Debian's Chromium, driven
//! by Selenium through chromedriver; `scripts/install-system-deps.sh` installs both), on the
//! bundled polygon24 graph behind an API key. The checks are in
//! `tests/crosscheck/ui_browser.py`; `FISHEYEDET_UI_SCREENSHOT=PATH` also writes the page's
//! picture (docs/ui.jpg is that PNG as a JPEG).

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::process::Server;

const KEY: &str = "ui-browser-test-key-0123456789";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_draws_detections_and_the_map_in_chromium() {
    let keys = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(keys.path(), format!("{KEY}\n")).unwrap();
    let srv = Server::start_from(
        &[common::root().join("models").join("polygon24.onnx")],
        // Every model tiled 2x1 but polygon24, the one the page runs: its own default wins.
        &[
            "--api-keys-file",
            keys.path().to_str().unwrap(),
            "--tiles",
            "2x1,polygon24=none",
        ],
        &[],
    );
    srv.wait_ready().await;
    let base = format!("http://{}", srv.http);
    let frames: Vec<_> = ["fv", "mvl", "mvr", "rv"]
        .iter()
        .map(|c| common::fixture(&format!("synth_{c}_1280x966.jpg")))
        .collect();
    let mut args: Vec<std::path::PathBuf> = vec![base.into(), KEY.into()];
    args.extend(frames);
    args.push(common::fixture("not_image.txt"));
    if let Some(shot) = std::env::var_os("FISHEYEDET_UI_SCREENSHOT") {
        args.push(shot.into());
    }
    let refs: Vec<&std::path::Path> = args.iter().map(|p| p.as_path()).collect();
    // A blocking call is fine here: the server is its own process.
    let out = common::run_python("ui_browser.py", &refs);
    println!("{out}");
    assert!(out.contains("four cameras, detections per camera"), "{out}");
    assert!(!srv.panicked());
}
