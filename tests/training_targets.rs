//! The training pipeline's flip augmentation (models/training/data.py) mirrors angles and rays
//! correctly: models/training/test_targets.py, run with the test Python (numpy only; PyTorch
//! stays out of CI).

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

#[test]
fn flipped_targets_decode_to_mirrored_shapes() {
    let out = std::process::Command::new(common::python())
        .arg(
            common::root()
                .join("models")
                .join("training")
                .join("test_targets.py"),
        )
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("1000 flipped targets decode to their mirrored shapes"),
        "{stdout}"
    );
}
