//! The fuzz targets (tests/fuzz/targets.rs) on a short budget, so CI catches a regression;
//! the long run is `cargo bench --bench fuzz`. Crashing inputs land in target/fuzz-crashes/.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

#[path = "fuzz/targets.rs"]
mod targets;

#[test]
fn every_fuzz_target_survives_a_short_run() {
    let out = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-crashes");
    for t in targets::targets() {
        let iterations = if matches!(t.name, "image" | "drive-file") {
            1500
        } else {
            4000
        };
        let r = targets::run(&t, iterations, 0x5eed, &out);
        assert!(
            r.crashes.is_empty(),
            "{}: {} of {} inputs crashed, first {:?}",
            t.name,
            r.crashes.len(),
            r.inputs,
            r.crashes.first()
        );
        eprintln!("{}: {} inputs in {:.1} s", t.name, r.inputs, r.seconds);
    }
}

/// Every crash fuzzing found, kept in tests/fixtures/fuzz/ as `<target>-<what>.bin`, replayed
/// through its target.
#[test]
fn crashes_found_by_fuzzing_stay_fixed() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz");
    let targets = targets::targets();
    let mut replayed = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let target = targets
            .iter()
            .find(|t| name.starts_with(&format!("{}-", t.name)))
            .unwrap_or_else(|| panic!("{name}: no fuzz target of that name"));
        (target.check)(&std::fs::read(&path).unwrap());
        replayed += 1;
    }
    assert!(replayed >= 3, "{replayed} regression inputs");
}
