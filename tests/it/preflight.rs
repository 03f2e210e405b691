//! `socpilot preflight` run as a user runs it, against the fake ArduCopter
//! and the fake PX4 over loopback UDP: a good set-up passes (exit 0, no
//! error), a bad one shows every finding with the value wanted (exit 3);
//! the JSON report and the parameter files parsed back; no autopilot is
//! exit 69; signing against `[mavlink.signing]`.

use std::path::{Path, PathBuf};

use serde_json::Value;
use socpilot::link::signing::SigningSetup as Signing;
use socpilot::sim::autopilot::{AutopilotConfig, AutopilotCore, AutopilotParams, Firmware};
use socpilot::sim::endpoint::{Endpoint, EndpointConfig, PointMass};

use crate::support::cli::{arg, text};
use crate::support::{self, Autopilot, socpilot};

/// The exit code of a preflight that found errors (README's CLI reference).
const NOT_READY: i32 = 3;

/// The fake autopilot with `params` set by `f` on `firmware`; with
/// `slow`, its physics and so its telemetry at 4 Hz (a link too slow for
/// set-point mode's altitude loop).
fn autopilot(
    rt: &tokio::runtime::Runtime,
    firmware: Firmware,
    slow: bool,
    signing: Option<Signing>,
    f: impl FnOnce(&mut AutopilotParams),
) -> Autopilot {
    let mut cfg = AutopilotConfig {
        firmware,
        ..AutopilotConfig::default()
    };
    f(&mut cfg.params);
    let endpoint_cfg = EndpointConfig {
        physics_hz: if slow { 4.0 } else { 200.0 },
        ..EndpointConfig::default()
    };
    let mut endpoint = Endpoint::new(
        AutopilotCore::new(cfg),
        PointMass::hexarotor(),
        endpoint_cfg,
    )
    .unwrap();
    if let Some(s) = signing {
        endpoint = endpoint.with_signing(s);
    }
    Autopilot::spawn(rt, support::udpin(), endpoint)
}

/// A configuration file in `dir` with `toml`.
fn config(dir: &Path, name: &str, toml: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, toml).unwrap();
    path
}

fn mode(dir: &Path, mode: &str) -> PathBuf {
    config(
        dir,
        &format!("{mode}.toml"),
        &format!("[thrust]\nmode = \"{mode}\"\n"),
    )
}

/// `socpilot preflight --json` of `ap` with `config`: its exit code and
/// report.
fn preflight_json(ap: &Autopilot, config: &Path, extra: &[&str]) -> (i32, Value) {
    let endpoint = ap.endpoint();
    let mut args = vec!["preflight", &endpoint, "--config", arg(config), "--json"];
    args.extend_from_slice(extra);
    let out = socpilot(&args);
    let code = out.status.code().expect("an exit code");
    let report: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", text(&out)));
    (code, report)
}

/// The finding about `name` in `report`, which must be there.
fn finding<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["findings"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["parameter"] == name)
        .unwrap_or_else(|| panic!("no finding on {name}: {report:#}"))
}

/// Every one of `expected` is a finding of `severity` recommending the
/// value (`None`: none recommended).
fn assert_findings(report: &Value, severity: &str, expected: &[(&str, Option<f64>)]) {
    for (name, recommended) in expected {
        let f = finding(report, name);
        assert_eq!(f["severity"], severity, "{f:#}");
        assert_eq!(f["recommended"].as_f64(), *recommended, "{f:#}");
        assert!(!f["why"].as_str().unwrap().is_empty());
    }
}

/// The good ArduCopter: the Lua bridge feeding BATT_ (the default pack,
/// zippy 5000 mAh, thresholds 30 / 15 %), the failsafes on, thrust as
/// thrust and a short guided timeout.
fn good_ardupilot(p: &mut AutopilotParams) {
    p.batt_monitor = 29;
    p.batt_capacity_mah = 5000.0;
    p.batt_low_mah = 1500.0;
    p.batt_crt_mah = 750.0;
    p.batt_fs_low_act = 2;
    p.batt_fs_crt_act = 1;
    p.guid_options = 8;
    p.guid_timeout_s = 0.5;
    p.sysid_mygcs = 1;
}

#[test]
fn a_good_arducopter_passes_and_says_so() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let ap = autopilot(&rt, Firmware::ArduCopter, false, None, good_ardupilot);
    for m in ["setpoint", "feedforward", "rc", "off"] {
        let (code, report) = preflight_json(&ap, &mode(dir.path(), m), &[]);
        assert_eq!(code, 0, "{m}: {report:#}");
        assert_eq!(report["ready"], true);
        assert_eq!(report["errors"], 0, "{m}: {report:#}");
        assert_eq!(report["autopilot"]["flavour"], "ArduPilot");
        let passed = report["passed"].as_array().unwrap();
        assert!(
            passed.iter().any(|f| f["parameter"] == "BATT_MONITOR"),
            "{report:#}"
        );
        if m == "setpoint" {
            let rate = passed
                .iter()
                .find(|f| f["parameter"] == "link: GLOBAL_POSITION_INT rate")
                .expect("the altitude rate measured");
            assert!(rate["value"].as_str().unwrap().ends_with("Hz"), "{rate}");
        }
    }
    // The text report ends with the verdict.
    let endpoint = ap.endpoint();
    let out = socpilot(&[
        "preflight",
        &endpoint,
        "--config",
        arg(&mode(dir.path(), "setpoint")),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        stdout.contains("ok      GUID_TIMEOUT = 0.5, wanted ≤ 0.5"),
        "{stdout}"
    );
    assert!(stdout.trim_end().ends_with("warning(s)"), "{stdout}");
    assert!(stdout.contains("ready to fly"), "{stdout}");
}

#[test]
fn a_badly_set_up_arducopter_shows_every_finding() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    // The script runs but listens to another component and battery id;
    // the fake's own defaults elsewhere (BATT_MONITOR 4, 22 Ah, no mAh
    // failsafes, GUID_OPTIONS 0, GUID_TIMEOUT 3, SYSID_MYGCS 255), plus
    // ArduPilot's sag compensation and hover learning on; telemetry at 4 Hz.
    let ap = autopilot(&rt, Firmware::ArduCopter, true, None, |p| {
        p.socp.compid = 191;
        p.socp.mav_id = 3;
        p.mot_bat_volt_max = 16.8;
        p.mot_hover_learn = 2;
    });
    let params_file = dir.path().join("fix.param");
    let (code, report) = preflight_json(
        &ap,
        &mode(dir.path(), "setpoint"),
        &["--params-file", arg(&params_file)],
    );
    assert_eq!(code, NOT_READY, "{report:#}");
    assert_eq!(report["ready"], false);
    assert_findings(
        &report,
        "error",
        &[
            ("BATT_MONITOR", Some(29.0)),
            ("BATT_CAPACITY", Some(5000.0)),
            ("SOCP_COMPID", Some(180.0)),
            ("SOCP_MAV_ID", Some(0.0)),
            ("GUID_OPTIONS", Some(8.0)),
            ("GUID_TIMEOUT", Some(0.5)),
            ("MOT_BAT_VOLT_MAX", Some(0.0)),
            ("link: GLOBAL_POSITION_INT rate", None),
        ],
    );
    assert_findings(
        &report,
        "warning",
        &[
            ("BATT_LOW_MAH", Some(1500.0)),
            ("BATT_CRT_MAH", Some(750.0)),
            ("BATT_FS_LOW_ACT", None),
            ("BATT_FS_CRT_ACT", None),
        ],
    );
    assert_eq!(finding(&report, "BATT_MONITOR")["value"], 4.0);
    assert_eq!(finding(&report, "GUID_TIMEOUT")["wanted"], "≤ 0.5");
    assert!(
        report["errors"].as_u64().unwrap() >= 8,
        "{}",
        report["errors"]
    );

    // Mission Planner's file: every recommended value, NAME,VALUE.
    let file = std::fs::read_to_string(&params_file).unwrap();
    let rows: Vec<(String, f64)> = file
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let (name, value) = l.split_once(',').unwrap_or_else(|| panic!("{l:?}"));
            (name.to_string(), value.parse().unwrap())
        })
        .collect();
    for (name, value) in [
        ("BATT_MONITOR", 29.0),
        ("BATT_CAPACITY", 5000.0),
        ("BATT_LOW_MAH", 1500.0),
        ("BATT_CRT_MAH", 750.0),
        ("SOCP_COMPID", 180.0),
        ("SOCP_MAV_ID", 0.0),
        ("GUID_OPTIONS", 8.0),
        ("GUID_TIMEOUT", 0.5),
        ("MOT_BAT_VOLT_MAX", 0.0),
    ] {
        assert!(
            rows.contains(&(name.to_string(), value)),
            "{name},{value} not in:\n{file}"
        );
    }
    assert!(
        rows.iter().all(|(n, _)| n != "BATT_FS_LOW_ACT"),
        "no single value fixes it"
    );
    assert!(file.contains("# BATT_MONITOR (was 4): 29 is the scripting backend"));

    // Feed-forward: the hover learner; RC: socpilot as the ground station.
    let (code, report) = preflight_json(&ap, &mode(dir.path(), "feedforward"), &[]);
    assert_eq!(code, NOT_READY);
    assert_findings(&report, "error", &[("MOT_HOVER_LEARN", Some(0.0))]);
    let (code, report) = preflight_json(&ap, &mode(dir.path(), "rc"), &[]);
    assert_eq!(code, NOT_READY);
    assert_findings(&report, "error", &[("SYSID_MYGCS", Some(1.0))]);
}

#[test]
fn an_arducopter_without_scripting_needs_it_and_the_script() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let ap = autopilot(&rt, Firmware::ArduCopter, false, None, |p| {
        good_ardupilot(p);
        p.scr_enable = 0;
    });
    let (code, report) = preflight_json(&ap, &mode(dir.path(), "off"), &[]);
    assert_eq!(code, NOT_READY, "{report:#}");
    assert_findings(&report, "error", &[("SCR_ENABLE", Some(1.0))]);
    let script = finding(&report, "SOCP_ENABLE");
    assert_eq!(script["value"], Value::Null, "missing: {script:#}");
    assert!(script["why"].as_str().unwrap().contains("APM/scripts"));
}

/// The good PX4: socpilot its battery 1, thresholds as the profile's,
/// no remaining-time failsafe, no voltage scaling, a short offboard loss
/// timeout landing in Hold, forwarding on.
fn good_px4(p: &mut AutopilotParams) {
    p.bat1_source = 1;
    p.batt_capacity_mah = 5000.0;
    p.bat_low_thr = 0.3;
    p.bat_crit_thr = 0.15;
    p.bat_emergen_thr = 0.1;
    p.com_fltt_low_act = 0;
    p.com_of_loss_t_s = 0.5;
    p.com_obl_rc_act = 5;
    p.com_rc_in_mode = 4;
    p.mav_1_forward = 1;
}

#[test]
fn a_good_px4_passes() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let ap = autopilot(&rt, Firmware::Px4, false, None, good_px4);
    let (code, report) = preflight_json(&ap, &mode(dir.path(), "setpoint"), &[]);
    assert_eq!(code, 0, "{report:#}");
    assert_eq!(report["autopilot"]["flavour"], "PX4");
    assert_eq!(
        report["findings"].as_array().unwrap().len(),
        0,
        "{report:#}"
    );
}

#[test]
fn a_badly_set_up_px4_shows_every_finding() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    // PX4's own defaults (power module, 0.15 / 0.07 / 0.05, the
    // remaining-time failsafe returning, COM_OF_LOSS_T 1 s, position mode
    // on a lost stream, MAV_1_FORWARD 0), 6 cells and 22 Ah, voltage
    // scaling on, no RC; telemetry at 4 Hz.
    let ap = autopilot(&rt, Firmware::Px4, true, None, |p| {
        p.bat_n_cells = 6;
        p.mc_bat_scale_en = true;
        p.com_rc_in_mode = 4;
    });
    let params_file = dir.path().join("fix.params");
    let (code, report) = preflight_json(
        &ap,
        &mode(dir.path(), "setpoint"),
        &["--params-file", arg(&params_file)],
    );
    assert_eq!(code, NOT_READY, "{report:#}");
    assert_findings(
        &report,
        "error",
        &[
            ("BAT1_SOURCE", Some(1.0)),
            ("COM_FLTT_LOW_ACT", Some(0.0)),
            ("MC_BAT_SCALE_EN", Some(0.0)),
            ("COM_OF_LOSS_T", Some(0.5)),
            ("COM_OBL_RC_ACT", Some(5.0)),
            ("link: GLOBAL_POSITION_INT rate", None),
        ],
    );
    assert_findings(
        &report,
        "warning",
        &[
            ("BAT1_N_CELLS", Some(4.0)),
            ("BAT1_CAPACITY", Some(5000.0)),
            ("BAT_LOW_THR", Some(0.3)),
            ("BAT_CRIT_THR", Some(0.15)),
            ("BAT_EMERGEN_THR", Some(0.1)),
            ("MAV_1_FORWARD", Some(1.0)),
        ],
    );
    let obl = finding(&report, "COM_OBL_RC_ACT");
    assert!(obl["why"].as_str().unwrap().contains("COM_RC_IN_MODE = 4"));

    // QGroundControl's file: its header, then vehicle, component, name,
    // value, MAV_PARAM_TYPE, tab-separated.
    let file = std::fs::read_to_string(&params_file).unwrap();
    assert!(
        file.starts_with("# Onboard parameters for Vehicle 1\n"),
        "{file}"
    );
    let rows: Vec<Vec<String>> = file
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split('\t').map(str::to_string).collect())
        .collect();
    assert!(rows.iter().all(|r| r.len() == 5), "{file}");
    let row = |name: &str| {
        rows.iter()
            .find(|r| r[2] == name)
            .unwrap_or_else(|| panic!("{name} not in:\n{file}"))
    };
    for (name, value, ty) in [
        ("BAT1_SOURCE", 1.0, "6"),
        ("COM_FLTT_LOW_ACT", 0.0, "6"),
        ("MC_BAT_SCALE_EN", 0.0, "6"),
        ("COM_OF_LOSS_T", 0.5, "9"),
        ("COM_OBL_RC_ACT", 5.0, "6"),
        ("BAT1_N_CELLS", 4.0, "6"),
        ("BAT_LOW_THR", 0.3, "9"),
        ("MAV_1_FORWARD", 1.0, "6"),
    ] {
        let r = row(name);
        assert_eq!((r[0].as_str(), r[1].as_str()), ("1", "1"), "{r:?}");
        assert_eq!(r[3].parse::<f64>().unwrap(), value, "{r:?}");
        assert_eq!(r[4], ty, "{r:?}");
    }

    // Feed-forward through the (ArduPilot-only) bridge: refused on PX4.
    let (code, report) = preflight_json(&ap, &mode(dir.path(), "feedforward"), &[]);
    assert_eq!(code, NOT_READY);
    assert_findings(&report, "error", &[("thrust.feedforward.via", None)]);
}

#[test]
fn no_autopilot_is_exit_69() {
    // A socket that never answers.
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let endpoint = format!("udpout:{}", silent.local_addr().unwrap());
    let out = socpilot(&["preflight", &endpoint, "--wait-s", "0.5"]);
    crate::support::cli::fails(&out, 69, "no autopilot heard");
}

#[test]
fn signing_is_checked_against_the_configuration() {
    use std::os::unix::fs::PermissionsExt;
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let key = [0x5au8; 32];
    let key_path = dir.path().join("signing.key");
    std::fs::write(&key_path, key).unwrap();
    std::fs::set_permissions(&key_path, std::fs::Permissions::from_mode(0o600)).unwrap();
    let signing = Signing {
        key,
        link_id: 2,
        enforce: true,
    };
    let ap = autopilot(&rt, Firmware::Px4, false, Some(signing), good_px4);
    // No key: the autopilot's frames are signed, and it refuses
    // preflight's (so no parameter either).
    let (code, report) = preflight_json(&ap, &mode(dir.path(), "off"), &[]);
    assert_eq!(code, NOT_READY, "{report:#}");
    let s = finding(&report, "link: signing");
    assert_eq!(
        (&s["severity"], &s["value"]),
        (&"error".into(), &"signed".into())
    );
    // Its key: all well.
    let signed = config(
        dir.path(),
        "signed.toml",
        &format!(
            "[mavlink.signing]\nkey_file = {:?}\nlink_id = 1\nenforce = true\n",
            key_path.to_str().unwrap()
        ),
    );
    let (code, report) = preflight_json(&ap, &signed, &[]);
    assert_eq!(code, 0, "{report:#}");
    let s = report["passed"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["parameter"] == "link: signing")
        .expect("signing checked");
    assert_eq!(s["value"], "signed");
}
