//! The pack-profile loader behind `socpilot profiles --file`
//! (`config::load_profile_file`), then the line that command prints.
//!
//! The bytes are written to a file, since the loader reads one.

#![no_main]

use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use socpilot::cli::profile_line;
use socpilot::config::load_profile_file;

static DIR: LazyLock<tempfile::TempDir> =
    LazyLock::new(|| tempfile::tempdir().expect("a temporary directory"));

fuzz_target!(|data: &[u8]| {
    let path = DIR.path().join("profile.toml");
    std::fs::write(&path, data).expect("writing the profile file");
    match load_profile_file(&path) {
        Ok(p) => {
            let line = profile_line(&p);
            assert!(line.contains(p.name()));
            for soc in [0.0, 10.0, 50.0, 100.0] {
                let kb = p.kb_at(soc);
                assert!(kb.is_finite(), "kb({soc} %) = {kb} for {line}");
            }
        }
        Err(e) => {
            let shown = e.to_string();
            assert!(shown.contains("profile.toml"), "error names the file: {shown}");
        }
    }
});
