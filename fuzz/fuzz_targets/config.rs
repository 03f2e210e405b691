//! The configuration loader `socpilot config check` uses
//! (`Config::from_toml`: TOML → validated `Settings`), as if the text were
//! config/socpilot.toml (so a relative `battery.profile_file` resolves to
//! the shipped profiles).
//!
//! A refused file must name what is wrong; an accepted one must build the
//! daemon's pipeline and survive `config show` → `config check` unchanged.

#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use socpilot::config::Config;
use socpilot::pipeline::Pipeline;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/socpilot.toml"));
    match Config::from_toml(text, path) {
        Ok(settings) => {
            let _ = Pipeline::new(&settings);
            let shown = toml::to_string_pretty(&settings.config).expect("a valid config prints");
            let again = Config::from_toml(&shown, path)
                .unwrap_or_else(|e| panic!("config show output refused: {e}\n{shown}"));
            assert_eq!(again.config, settings.config, "config show round trip");
        }
        Err(e) => {
            assert!(!e.to_string().is_empty());
        }
    }
});
