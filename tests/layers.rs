//! The crate's layering, checked on its source so that it stays true:
//! - each floor imports only from the floors below it: geometry ← engine ← server, with data
//!   (on geometry), eval (on geometry, engine and data) and drive (on geometry and engine)
//!   beside the server;
//! - only `src/server/` names the transport and OpenAPI crates (axum, tonic, prost, utoipa,
//!   tower; prost also in engine/contract.rs, which reads the ONNX file's protobuf metadata);
//!   clap only in the server's configuration and the command line;
//! - no import circle between the crate's files.
//!
//! Imports are read from the code (comments stripped): every `crate::a::b` path, `super::`
//! paths, and every path that starts with an external crate's name.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const FLOORS: [&str; 6] = ["geometry", "engine", "server", "data", "eval", "drive"];

/// What each floor may import from the crate (itself included).
fn allowed(floor: &str) -> &'static [&'static str] {
    match floor {
        "geometry" => &["geometry"],
        "engine" => &["geometry", "engine"],
        "server" => &["geometry", "engine", "server"],
        "data" => &["geometry", "data"],
        "eval" => &["geometry", "engine", "data", "eval"],
        "drive" => &["geometry", "engine", "drive"],
        _ => &FLOORS, // lib.rs and the binary sit on top
    }
}

const SERVER_ONLY: [&str; 9] = [
    "axum",
    "tonic",
    "tonic_health",
    "tonic_reflection",
    "tonic_prost",
    "prost",
    "utoipa",
    "tower",
    "tower_http",
];

/// A source file and the module path it defines (`server::http::handlers`; "" for lib.rs;
/// `bin::…` for the command line's files).
struct Source {
    path: PathBuf,
    module: Vec<String>,
    code: String,
}

fn sources(dir: &Path, out: &mut Vec<Source>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            let rel = p.strip_prefix(src()).unwrap();
            let mut module: Vec<String> = rel
                .with_extension("")
                .iter()
                .map(|c| c.to_string_lossy().into_owned())
                .collect();
            if module.last().is_some_and(|m| m == "mod" || m == "lib") {
                module.pop();
            }
            if matches!(
                module.first().map(String::as_str),
                Some("main" | "cli" | "commands")
            ) {
                module.insert(0, "bin".into());
            }
            let code = std::fs::read_to_string(&p)
                .unwrap()
                .lines()
                .map(strip_comment)
                .collect::<Vec<_>>()
                .join("\n");
            out.push(Source {
                path: p,
                module,
                code,
            });
        }
    }
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// The line without a `//` comment (a `//` inside a string is taken as a comment too: that
/// can only hide an import, and no import sits after a string on one line here).
fn strip_comment(line: &str) -> &str {
    line.find("//").map_or(line, |i| &line[..i])
}

/// `root::a::b::…` paths in `code`, as their segments after `root::`.
fn paths(code: &str, root: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let bytes = code.as_bytes();
    let pat = format!("{root}::");
    let mut from = 0;
    while let Some(i) = code[from..].find(&pat) {
        let start = from + i;
        from = start + pat.len();
        let before = start.checked_sub(1).map(|b| bytes[b] as char);
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
            continue;
        }
        let mut segs = Vec::new();
        let mut rest = &code[from..];
        loop {
            let n = rest
                .find(|c: char| !(c.is_alphanumeric() || c == '_'))
                .unwrap_or(rest.len());
            if n == 0 {
                break;
            }
            segs.push(rest[..n].to_string());
            match rest[n..].strip_prefix("::") {
                Some(r) => rest = r,
                None => break,
            }
        }
        out.push(segs);
    }
    out
}

fn floor_of(module: &[String]) -> &str {
    module.first().map_or("", String::as_str)
}

#[test]
fn floors_import_only_downward_and_transports_stay_in_the_server() {
    let mut files = Vec::new();
    sources(&src(), &mut files);
    assert!(files.len() > 30, "found the sources");
    let mut problems = Vec::new();
    for f in &files {
        let floor = floor_of(&f.module);
        let root = if floor == "bin" {
            "fisheyedet"
        } else {
            "crate"
        };
        for p in paths(&f.code, root) {
            let target = p.first().map_or("", String::as_str);
            if FLOORS.contains(&target) && !allowed(floor).contains(&target) {
                problems.push(format!(
                    "{}: imports {root}::{}",
                    f.path.display(),
                    p.join("::")
                ));
            }
        }
        for krate in SERVER_ONLY {
            let hit =
                !paths(&f.code, krate).is_empty() || f.code.contains(&format!("use {krate};"));
            // The ONNX file is protobuf: the contract reads its metadata with prost.
            let onnx_file = krate == "prost"
                && (f.module == ["engine", "contract"] || f.module == ["drive", "mcap_in"]);
            if hit && floor != "server" && !onnx_file {
                problems.push(format!(
                    "{}: names {krate}, which only src/server/ may",
                    f.path.display()
                ));
            }
        }
        let clap_ok = f
            .module
            .starts_with(&["server".to_string(), "config".to_string()])
            || floor == "bin";
        if !paths(&f.code, "clap").is_empty() && !clap_ok {
            problems.push(format!(
                "{}: names clap, which only the command line and src/server/config/ may",
                f.path.display()
            ));
        }
    }
    assert!(
        problems.is_empty(),
        "layering broken:\n{}",
        problems.join("\n")
    );
}

#[test]
fn no_import_circles_between_files() {
    let mut files = Vec::new();
    sources(&src(), &mut files);
    let modules: BTreeSet<Vec<String>> = files.iter().map(|f| f.module.clone()).collect();
    // Resolve a path to the longest module prefix that is a file of the crate.
    let resolve = |segs: &[String]| -> Option<Vec<String>> {
        (1..=segs.len())
            .rev()
            .map(|n| segs[..n].to_vec())
            .find(|m| modules.contains(m))
    };
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for f in &files {
        let is_mod_rs = f.path.file_name().is_some_and(|n| n == "mod.rs");
        let parent: Vec<String> = if is_mod_rs {
            f.module.clone()
        } else {
            f.module[..f.module.len().saturating_sub(1)].to_vec()
        };
        let mut targets: Vec<Vec<String>> = paths(&f.code, "crate");
        // `use super::*` is a test module taking its own file's items.
        for p in paths(&f.code, "super")
            .into_iter()
            .filter(|p| !p.is_empty())
        {
            let up = &parent[..parent.len().saturating_sub(if is_mod_rs { 1 } else { 0 })];
            targets.push(up.iter().cloned().chain(p).collect());
        }
        let mine = edges.entry(f.module.clone()).or_default();
        for t in targets {
            if let Some(m) = resolve(&t).filter(|m| *m != f.module) {
                mine.insert(m);
            }
        }
    }
    // Depth-first search for a back edge.
    fn visit(
        m: &Vec<String>,
        edges: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        stack: &mut Vec<Vec<String>>,
        done: &mut BTreeSet<Vec<String>>,
    ) -> Option<Vec<String>> {
        if let Some(i) = stack.iter().position(|s| s == m) {
            let mut cycle: Vec<String> = stack[i..].iter().map(|s| s.join("::")).collect();
            cycle.push(m.join("::"));
            return Some(cycle);
        }
        if !done.insert(m.clone()) {
            return None;
        }
        stack.push(m.clone());
        for n in edges.get(m).into_iter().flatten() {
            if let Some(c) = visit(n, edges, stack, done) {
                return Some(c);
            }
        }
        stack.pop();
        None
    }
    let mut done = BTreeSet::new();
    for m in edges.keys() {
        if let Some(cycle) = visit(m, &edges, &mut Vec::new(), &mut done) {
            panic!("import circle: {}", cycle.join(" → "));
        }
    }
    let n: usize = edges.values().map(BTreeSet::len).sum();
    assert!(n > 50, "read the imports ({n} edges)");
}
