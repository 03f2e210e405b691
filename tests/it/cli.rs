//! The binary as a user runs it: exit codes and messages of `config check`
//! and `profiles`, on real files.

use std::path::Path;

use crate::support::socpilot;

fn shipped_config() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/socpilot.toml")
        .display()
        .to_string()
}

#[test]
fn config_check_accepts_the_shipped_config() {
    let out = socpilot(&["config", "check", &shipped_config()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout.lines().count(), 1, "one-line summary: {stdout}");
    assert!(
        stdout.contains("ok") && stdout.contains("zippy-5000-4s"),
        "{stdout}"
    );
}

#[test]
fn config_check_names_the_bad_key_and_exits_78() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "[compensation]\nkb_min = 1.5\nkb_max = 1.2\n",
            "compensation.kb_min",
        ),
        (
            "[estimator]\nrest_time_s = \"long\"\n",
            "estimator.rest_time_s",
        ),
        ("[battery]\nprofil = \"zippy-5000-4s\"\n", "profil"),
        ("[battery]\nprofile = \"nope-1000-1s\"\n", "battery.profile"),
        (
            "[battery.thresholds]\nlow_pct = 10.0\ncritical_pct = 20.0\nemergency_pct = 5.0\n",
            "battery.thresholds.critical_pct",
        ),
        ("[thrust]\nmode = \"warp\"\n", "thrust.mode"),
        ("this is not toml", "line 1"),
    ];
    for (text, key) in cases {
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, text).unwrap();
        let out = socpilot(&["config", "check", path.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(78), "{text}: {stderr}");
        assert!(stderr.contains(key), "{text}: expected {key} in {stderr}");
        assert!(stderr.contains("bad.toml"), "{stderr}");
    }
}

#[test]
fn config_check_on_a_missing_file_names_it() {
    let out = socpilot(&["config", "check", "/nonexistent/socpilot.toml"]);
    assert_eq!(out.status.code(), Some(78));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/socpilot.toml"), "{stderr}");
}

#[test]
fn profiles_lists_the_builtins_with_kb() {
    let out = socpilot(&["profiles"]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<_> = stdout.lines().collect();
    assert_eq!(lines.len(), 2, "{stdout}");
    assert!(lines[0].starts_with("maxamps-11000-4s") && lines[0].contains("11000 mAh"));
    assert!(lines[0].contains("kb(100%) 1.0000") && lines[0].contains("kb(50%) 1.1873"));
    assert!(lines[1].starts_with("zippy-5000-4s") && lines[1].contains("kb(10%) 1.3633"));
}

#[test]
fn profiles_file_shows_a_user_profile_or_names_its_error() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/batteries/zippy-5000-4s.toml"),
    )
    .unwrap()
    .replace("name = \"zippy-5000-4s\"", "name = \"my-pack\"")
    .replace("packs_parallel = 1", "packs_parallel = 2");
    let path = dir.path().join("my.toml");
    std::fs::write(&path, &good).unwrap();
    let out = socpilot(&["profiles", "--file", path.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.starts_with("my-pack") && stdout.contains(" 2P"),
        "{stdout}"
    );

    std::fs::write(
        &path,
        good.replace("capacity_mah = 5000.0", "capacity_mah = -1.0"),
    )
    .unwrap();
    let out = socpilot(&["profiles", "--file", path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(78));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("capacity_mah") && stderr.contains("my.toml"),
        "{stderr}"
    );
}
