//! The library's layering, checked: each top-level module of `src/` may
//! use (`crate::module`) only the modules before it in [`LAYERS`], so the
//! science and control at the bottom never depend on MAVLink, the daemon,
//! the simulator or the CLI, and production code never on the simulator.

use std::path::{Path, PathBuf};

/// Top-level modules from the bottom up (src/lib.rs's "Layout" says why).
const LAYERS: &[&str] = &[
    "units",
    "sample",
    "validate",
    "battery",
    "control",
    "hw",
    "plot",
    "link",
    "config",
    "pipeline",
    "controller",
    "daemon",
    "sim",
    "bench",
    "replay",
    "calibrate",
    "monitor",
    "preflight",
    "cli",
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The `crate::` modules a source text uses, outside comments.
fn uses(text: &str) -> Vec<String> {
    let mut found = Vec::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            found.push(name);
        }
    }
    found
}

#[test]
fn every_module_uses_only_the_layers_below_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut wrong = Vec::new();
    for (rank, module) in LAYERS.iter().enumerate() {
        let mut files = Vec::new();
        let dir = src.join(module);
        if dir.is_dir() {
            rust_files(&dir, &mut files);
        }
        let file = src.join(format!("{module}.rs"));
        if file.is_file() {
            files.push(file);
        }
        assert!(!files.is_empty(), "no source for module {module}");
        for f in files {
            let text = std::fs::read_to_string(&f).unwrap();
            for used in uses(&text) {
                if used == *module {
                    continue;
                }
                match LAYERS.iter().position(|m| *m == used) {
                    Some(r) if r < rank => {}
                    Some(_) => wrong.push(format!("{} uses crate::{used}", f.display())),
                    None => wrong.push(format!("{}: crate::{used} is in no layer", f.display())),
                }
            }
        }
    }
    assert!(wrong.is_empty(), "layering broken:\n{}", wrong.join("\n"));
}

#[test]
fn every_top_level_module_has_a_layer() {
    let lib =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("src/lib.rs")).unwrap();
    for line in lib.lines() {
        if let Some(name) = line
            .strip_prefix("pub mod ")
            .and_then(|r| r.strip_suffix(';'))
        {
            assert!(LAYERS.contains(&name), "{name} is in no layer");
        }
    }
}

#[test]
fn an_upward_use_is_caught() {
    assert_eq!(
        uses("use crate::sim::ad7997::SimAd7997; // crate::cli\n"),
        ["sim"]
    );
}
