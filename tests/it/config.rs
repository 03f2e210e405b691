//! The shipped configuration and a set of broken ones, through the library.

use std::path::Path;

use socpilot::config::{Config, ConfigError};

fn shipped() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/socpilot.toml")
}

#[test]
fn shipped_config_is_valid_and_documents_the_defaults() {
    let settings = Config::load(&shipped()).expect("shipped config is valid");
    assert_eq!(
        settings.config,
        Config::default(),
        "config/socpilot.toml must show the built-in defaults"
    );
    assert_eq!(settings.profile.name(), "zippy-5000-4s");
}

#[test]
fn every_section_of_the_defaults_is_in_the_shipped_file() {
    let text = std::fs::read_to_string(shipped()).unwrap();
    let defaults = toml::to_string(&Config::default()).unwrap();
    for line in defaults.lines().filter(|l| l.starts_with('[')) {
        assert!(text.contains(line), "config/socpilot.toml lacks {line}");
    }
}

fn key_of(text: &str) -> String {
    match Config::from_toml(text, Path::new("test.toml")) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => {
            assert!(e.to_string().starts_with("test.toml"), "{e}");
            e.key().unwrap_or("").to_string()
        }
    }
}

#[test]
fn broken_configs_name_their_key() {
    let cases = [
        ("[battery]\nprofile = 5\n", "battery.profile"),
        ("[battery]\ncolour = \"red\"\n", "battery.colour"),
        ("[nonsense]\n", "nonsense"),
        ("[battery]\nprofile = \"no-such-pack\"\n", "battery.profile"),
        ("[battery]\npacks_parallel = 0\n", "battery.packs_parallel"),
        (
            "[battery.thresholds]\nlow_pct = 30.0\ncritical_pct = 10.0\nemergency_pct = 15.0\n",
            "battery.thresholds.emergency_pct",
        ),
        ("[estimator]\nrest_time_s = -1.0\n", "estimator.rest_time_s"),
        (
            "[estimator]\nvoltage_noise_v = 0.0\n",
            "estimator.voltage_noise_v",
        ),
        (
            "[estimator]\nrest_current_a = \"low\"\n",
            "estimator.rest_current_a",
        ),
        (
            "[compensation]\nkb_min = 1.4\nkb_max = 1.2\n",
            "compensation.kb_min",
        ),
        (
            "[compensation]\napply_to = \"everything\"\n",
            "compensation.apply_to",
        ),
        (
            "[compensation]\nslew_per_s = 0.0\n",
            "compensation.slew_per_s",
        ),
        ("[altitude]\nkp = -1.0\n", "altitude.kp"),
        (
            "[altitude]\noutput_min = 0.9\noutput_max = 0.1\n",
            "altitude.output_min",
        ),
        ("[thrust]\nmode = \"turbo\"\n", "thrust.mode"),
        ("[thrust]\nrate_hz = 0.0\n", "thrust.rate_hz"),
        (
            "[thrust]\nenter_offboard = \"yes\"\n",
            "thrust.enter_offboard",
        ),
        ("[thrust]\nenter_ofboard = true\n", "thrust.enter_ofboard"),
        ("[thrust.rc]\nchannel = 0\n", "thrust.rc.channel"),
        (
            "[thrust.pwm]\nmin_ms = 1.9\nmax_ms = 1.1\n",
            "thrust.pwm.min_ms",
        ),
        ("[safety]\nstale_after_ms = 0\n", "safety.stale_after_ms"),
        ("[adc]\naddress = 0x48\n", "adc.address"),
        ("[adc]\nvoltage_channel = 0\n", "adc.voltage_channel"),
        (
            "[adc]\nvoltage_channel = 2\ncurrent_channel = 2\n",
            "adc.current_channel",
        ),
        ("[adc]\nreference_v = 6.0\n", "adc.reference_v"),
        (
            "[adc.current]\nsensitivity = 40.0\n",
            "adc.current.sensitivity",
        ),
        (
            "[adc.current]\nsensitivity_mv_per_a = 0.0\n",
            "adc.current.sensitivity_mv_per_a",
        ),
        (
            "[adc.plausibility]\ncell_v_min = 4.0\ncell_v_max = 3.0\n",
            "adc.plausibility.cell_v_min",
        ),
        ("[sampling]\nrate_hz = 1000.0\n", "sampling.rate_hz"),
        (
            "[sampling]\nrate_hz = 512.0\nretry_backoff_us = 1000\n",
            "sampling.retry_backoff_us",
        ),
    ];
    for (text, key) in cases {
        assert_eq!(key_of(text), key, "for:\n{text}");
    }
}

#[test]
fn syntax_errors_give_line_and_column() {
    let e = Config::from_toml("[battery]\nprofile = \n", Path::new("test.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }));
    assert!(e.to_string().contains("line 2"), "{e}");
}

#[test]
fn profile_file_is_resolved_relative_to_the_config_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let profile = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/batteries/maxamps-11000-4s.toml"),
    )
    .unwrap();
    std::fs::create_dir(dir.path().join("batteries")).unwrap();
    std::fs::write(dir.path().join("batteries/mine.toml"), &profile).unwrap();
    let cfg = dir.path().join("socpilot.toml");
    std::fs::write(
        &cfg,
        "[battery]\nprofile_file = \"batteries/mine.toml\"\npacks_parallel = 2\n",
    )
    .unwrap();
    let s = Config::load(&cfg).unwrap();
    assert_eq!(s.profile.name(), "maxamps-11000-4s");
    assert_eq!(s.profile.charge_capacity_c(), 79_200.0);

    // A broken profile file: the error names both files and the key.
    std::fs::write(
        dir.path().join("batteries/mine.toml"),
        profile.replace("[10, 15.0867]", "[10, 12.0]"),
    )
    .unwrap();
    let e = Config::load(&cfg).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("socpilot.toml") && msg.contains("mine.toml"),
        "{msg}"
    );
    assert_eq!(e.key(), Some("ocv.points"), "{msg}");

    std::fs::remove_file(dir.path().join("batteries/mine.toml")).unwrap();
    let msg = Config::load(&cfg).unwrap_err().to_string();
    assert!(
        msg.contains("mine.toml") && msg.contains("cannot read"),
        "{msg}"
    );
}

/// `thrust.enter_offboard` is off unless set, and read when set.
#[test]
fn enter_offboard_defaults_off_and_is_read() {
    let none = Config::from_toml("[thrust]\nmode = \"setpoint\"\n", Path::new("t.toml")).unwrap();
    assert!(!none.config.thrust.enter_offboard);
    let on = Config::from_toml(
        "[thrust]\nmode = \"setpoint\"\nenter_offboard = true\n",
        Path::new("t.toml"),
    )
    .unwrap();
    assert!(on.config.thrust.enter_offboard);
}

/// `[adc.temperature]` on VIN3: a 10 kΩ β 3435 NTC under a 10 kΩ pull-up.
const THERMISTOR: &str =
    "[adc.temperature]\nchannel = 3\nbeta = 3435.0\nr25_ohm = 10000.0\nfixed_ohm = 10000.0\n";

#[test]
fn the_thermistor_and_the_fixed_temperature_are_read() {
    use socpilot::hw::thermistor::Position;
    let s = Config::from_toml(THERMISTOR, Path::new("test.toml")).unwrap();
    let t = s.config.adc.temperature.expect("[adc.temperature]");
    assert_eq!(
        (t.channel, t.beta, t.r25_ohm),
        (3, Some(3435.0), Some(10_000.0))
    );
    assert_eq!(t.position, Position::Bottom);
    assert_eq!((t.min_c, t.max_c), (-40.0, 85.0));
    let table = "[battery]\ntemperature_c = 15.0\n\
                 [adc.temperature]\nchannel = 4\nfixed_ohm = 10000.0\nposition = \"top\"\n\
                 min_c = 0.0\nmax_c = 60.0\n\
                 table = [[0.0, 32554.0], [25.0, 10000.0], [60.0, 2488.0]]\n";
    let s = Config::from_toml(table, Path::new("test.toml")).unwrap();
    assert_eq!(s.config.battery.temperature_c, Some(15.0));
    let t = s.config.adc.temperature.unwrap();
    assert_eq!(t.position, Position::Top);
    assert_eq!(t.table.map(|p| p.len()), Some(3));
    // Absent: no thermistor, no fixed value.
    let d = Config::default();
    assert_eq!((d.adc.temperature, d.battery.temperature_c), (None, None));
}

#[test]
fn a_broken_thermistor_section_names_its_key() {
    let edit = |from: &str, to: &str| THERMISTOR.replace(from, to);
    let cases = [
        (
            edit("channel = 3", "channel = 9"),
            "adc.temperature.channel",
        ),
        (
            edit("channel = 3", "channel = 1"),
            "adc.temperature.channel",
        ),
        (
            edit("channel = 3", "channel = 2"),
            "adc.temperature.channel",
        ),
        (edit("channel = 3\n", ""), "adc.temperature.channel"),
        (edit("beta = 3435.0", "beta = 50.0"), "adc.temperature.beta"),
        (edit("beta = 3435.0\n", ""), "adc.temperature.beta"),
        (edit("r25_ohm = 10000.0\n", ""), "adc.temperature.r25_ohm"),
        (
            edit("r25_ohm = 10000.0", "r25_ohm = -1.0"),
            "adc.temperature.r25_ohm",
        ),
        (
            edit("fixed_ohm = 10000.0", "fixed_ohm = 0.0"),
            "adc.temperature.fixed_ohm",
        ),
        (
            edit("fixed_ohm = 10000.0", "fixed_ohm = 100.0"),
            "adc.temperature.fixed_ohm",
        ),
        (
            format!("{THERMISTOR}position = \"middle\"\n"),
            "adc.temperature.position",
        ),
        (
            format!("{THERMISTOR}min_c = 50.0\nmax_c = 20.0\n"),
            "adc.temperature.min_c",
        ),
        (
            format!("{THERMISTOR}max_c = 200.0\n"),
            "adc.temperature.max_c",
        ),
        (
            format!("{THERMISTOR}table = [[0.0, 30000.0], [50.0, 3600.0]]\n"),
            "adc.temperature.table",
        ),
        (
            format!("{THERMISTOR}pullup = 10000.0\n"),
            "adc.temperature.pullup",
        ),
        (
            "[battery]\ntemperature_c = 120.0\n".to_string(),
            "battery.temperature_c",
        ),
    ];
    for (text, key) in cases {
        assert_eq!(key_of(&text), key, "for:\n{text}");
    }
}
