//! `socpilot probe` as a user runs it: a clean failure naming the device
//! when there is no bus, and readings from the simulated chip.

use crate::support::socpilot;

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn probe_without_the_bus_fails_cleanly_naming_the_device() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("socpilot.toml");
    std::fs::write(&cfg, "[adc]\nbus = \"/nonexistent/i2c-9\"\n").unwrap();
    let out = socpilot(&["probe", "--config", cfg.to_str().unwrap(), "--count", "1"]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{stderr}");
    assert!(
        stderr.contains("cannot open /nonexistent/i2c-9: No such file or directory"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.stdout.is_empty(), "{}", text(&out.stdout));
}

#[test]
fn probe_with_the_default_config_names_dev_i2c_1() {
    if std::path::Path::new("/dev/i2c-1").exists() {
        eprintln!("skipped: this machine has /dev/i2c-1");
        return;
    }
    let out = socpilot(&["probe", "--count", "1"]);
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("cannot open /dev/i2c-1: No such file or directory"),
        "{stderr}"
    );
}

#[test]
fn probe_refuses_a_bad_config_with_78() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[adc]\naddress = 0x48\n").unwrap();
    let out = socpilot(&["probe", "--sim", "--config", cfg.to_str().unwrap()]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{stderr}");
    assert!(
        stderr.contains("adc.address") && stderr.contains("bad.toml"),
        "{stderr}"
    );
}

#[test]
fn probe_sim_prints_codes_volts_and_amps_per_channel() {
    let out = socpilot(&["probe", "--sim", "--count", "2"]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", text(&out.stderr));
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(
        lines.len(),
        4,
        "header, configuration, two readings:\n{stdout}"
    );
    assert!(
        lines[0].contains("AD7997 at 0x21") && lines[0].contains("simulated"),
        "{stdout}"
    );
    assert!(lines[1].contains("0x0038"), "{stdout}");
    for line in &lines[2..] {
        assert!(line.starts_with("t="), "{line}");
        assert!(
            line.contains("VIN1 code") && line.contains("VIN2 code"),
            "{line}"
        );
        assert!(line.ends_with("ok"), "{line}");
        // A 4S pack at 90 %, hovering: about 16 V and 12.5 A (+5 % gain,
        // +0.2 A offset in the simulated sensor).
        let num_before = |unit: &str| -> f64 {
            let end = line.find(unit).unwrap();
            line[..end]
                .split_whitespace()
                .last()
                .unwrap()
                .parse()
                .unwrap()
        };
        let volts = num_before(" V pack");
        let amps = num_before(" A ");
        assert!((15.0..17.0).contains(&volts), "{line}");
        assert!((12.0..14.5).contains(&amps), "{line}");
    }
}

#[test]
fn probe_sim_shows_the_thermistor_code_resistance_and_temperature() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("ntc.toml");
    std::fs::write(
        &cfg,
        "[adc.temperature]\nchannel = 3\nbeta = 3435.0\nr25_ohm = 10000.0\nfixed_ohm = 10000.0\n",
    )
    .unwrap();
    let out = socpilot(&[
        "probe",
        "--sim",
        "--count",
        "1",
        "--config",
        cfg.to_str().unwrap(),
    ]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", text(&out.stderr));
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(lines[0].contains("VIN3 pack thermistor"), "{stdout}");
    // VIN1 + VIN2 + VIN3 + FLTR.
    assert!(lines[1].contains("0x0078"), "{stdout}");
    // The simulated pack at 25 °C: half of REFIN, code 512, about 10 kΩ.
    let line = lines[2];
    assert!(line.contains("VIN3 code  512.0 -> 10020 ohm -> "), "{line}");
    let c: f64 = line
        .split(" ohm -> ")
        .nth(1)
        .and_then(|r| r.split(" C").next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert!((c - 25.0).abs() < 0.2, "{line}");
    assert!(line.ends_with("ok"), "{line}");
}
