//! Property tests for what socpilot reads from outside: MAVLink bytes
//! (through the daemon's own frame reader and handlers, `fuzz/harness.rs`),
//! the configuration, pack profiles and calibration logs. The fuzz targets in
//! fuzz/ drive the same entry points with libFuzzer; these keep CI exercising
//! them with structured random input at a modest case count.
//!
//! `cargo test --test it untrusted_input::write_fuzz_seeds -- --ignored` rewrites
//! the seed corpora under fuzz/corpus/ from the same generators.

use std::path::{Path, PathBuf};
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage,
    MavModeFlag, MavParamType, MavResult, MavState, MavType, PARAM_VALUE_DATA, SYS_STATUS_DATA,
    VFR_HUD_DATA,
};
use proptest::prelude::*;
use socpilot::config::SensorSource;
use socpilot::config::{Config, Settings};
use socpilot::control::ThrustMode;
use socpilot::daemon::service::Observation;

#[path = "../../fuzz/harness.rs"]
mod harness;
use harness::Harness;
use socpilot::link::endpoint::Signing;

// ---------------------------------------------------------------------------
// MAVLink
// ---------------------------------------------------------------------------

fn shipped_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/socpilot.toml")
}

fn shipped() -> Settings {
    Config::load(&shipped_config()).unwrap()
}

/// The key the fuzz target (fuzz/fuzz_targets/mavlink.rs) signs with.
const KEY: [u8; 32] = [0x5a; 32];

fn signing(enforce: bool) -> Signing {
    Signing {
        key: KEY,
        link_id: 1,
        enforce,
    }
}

fn settings(mode: ThrustMode, source: SensorSource) -> Settings {
    let mut s = shipped();
    s.config.thrust.mode = mode;
    s.config.sensor.source = source;
    s
}

/// The systems frames come from: the vehicle (1, the shipped system id), the
/// shipped ground station (255), strangers.
fn system() -> impl Strategy<Value = u8> {
    prop_oneof![Just(1u8), Just(255u8), Just(42u8), any::<u8>()]
}

fn component() -> impl Strategy<Value = u8> {
    prop_oneof![Just(1u8), Just(191u8), Just(180u8), any::<u8>()]
}

fn header() -> impl Strategy<Value = MavHeader> {
    (system(), component()).prop_map(|(s, c)| MavHeader {
        system_id: s.into(),
        component_id: c,
        sequence: 0,
    })
}

/// f32 including the values a careless or hostile peer sends.
fn float() -> impl Strategy<Value = f32> {
    prop_oneof![
        -1000.0f32..6000.0,
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(f32::MAX),
        Just(0.0),
        any::<f32>(),
    ]
}

fn heartbeat() -> impl Strategy<Value = MavMessage> {
    (
        any::<bool>(),
        prop_oneof![Just(20u32), Just(4), any::<u32>()],
        any::<bool>(),
        any::<u8>(),
    )
        .prop_map(|(armed, custom_mode, px4, status)| {
            let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if armed {
                base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: if px4 {
                    MavAutopilot::MAV_AUTOPILOT_PX4
                } else {
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
                },
                base_mode,
                system_status: if status % 2 == 0 {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            })
        })
}

fn command() -> impl Strategy<Value = MavMessage> {
    let cmd = prop_oneof![
        Just(MavCmd::MAV_CMD_REQUEST_MESSAGE),
        Just(MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE),
        Just(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM),
        Just(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
    ];
    let param1 = prop_oneof![Just(147.0f32), Just(372.0), float()];
    let param2 = prop_oneof![Just(3.0f32), Just(6.0), float()];
    (cmd, param1, param2, system(), component()).prop_map(|(command, p1, p2, ts, tc)| {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            command,
            target_system: ts,
            target_component: tc,
            ..Default::default()
        })
    })
}

fn param_value() -> impl Strategy<Value = MavMessage> {
    let name = prop_oneof![
        Just("MOT_BAT_VOLT_MAX".to_string()),
        Just("MC_BAT_SCALE_EN".to_string()),
        Just("MOT_HOVER_LEARN".to_string()),
        Just("MOT_THST_HOVER".to_string()),
        Just("MPC_THR_HOVER".to_string()),
        "[A-Z_]{0,16}",
    ];
    (name, float(), any::<u16>()).prop_map(|(name, value, count)| {
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: count,
            param_index: 0,
            param_id: name.as_str().into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    })
}

fn message() -> impl Strategy<Value = MavMessage> {
    prop_oneof![
        heartbeat(),
        command(),
        param_value(),
        (any::<u16>(), any::<i16>()).prop_map(|(mv, ca)| MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: mv,
            current_battery: ca,
            ..Default::default()
        })),
        (any::<u32>(), any::<i32>(), any::<i16>()).prop_map(|(t, alt, vz)| {
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: t,
                relative_alt: alt,
                vz,
                ..Default::default()
            })
        }),
        (float(), any::<u16>()).prop_map(|(climb, throttle)| MavMessage::VFR_HUD(VFR_HUD_DATA {
            climb,
            throttle,
            ..Default::default()
        })),
    ]
}

/// Line noise without a MAVLink start byte (0xFD, 0xFE), so it cannot hide
/// a frame.
fn noise() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(
        any::<u8>().prop_filter("no start byte", |b| *b < 0xFD),
        0..24,
    )
}

fn mode() -> impl Strategy<Value = ThrustMode> {
    prop_oneof![
        Just(ThrustMode::Off),
        Just(ThrustMode::Setpoint),
        Just(ThrustMode::Feedforward),
        Just(ThrustMode::Rc),
    ]
}

fn harness(mode: ThrustMode, signing: Option<Signing>) -> Harness {
    Harness::new(settings(mode, SensorSource::Mavlink), signing).unwrap()
}

/// The COMMAND_LONGs among `msgs` that are addressed to socpilot (its system,
/// the onboard-computer or battery component) and whether each sender may
/// command it.
fn addressed(h: &Harness, msgs: &[(MavHeader, MavMessage)]) -> Vec<(MavCmd, u8, bool)> {
    msgs.iter()
        .filter_map(|(hd, m)| match m {
            MavMessage::COMMAND_LONG(c)
                if c.target_system == 1 && matches!(c.target_component, 191 | 180) =>
            {
                let from = u8::try_from(hd.system_id).unwrap();
                Some((c.command, from, h.may_command(from)))
            }
            _ => None,
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// Real frames between line noise: every frame accepted, every noise byte
    /// counted as skipped, and commands acted on exactly when their sender
    /// is allowed.
    #[test]
    fn frames_between_noise_are_all_accepted_and_counted(
        mode in mode(),
        frames in prop::collection::vec((header(), message(), noise()), 0..24),
        signed in any::<bool>(),
    ) {
        let mut h = harness(mode, signed.then(|| signing(true)));
        let mut bytes = Vec::new();
        let mut noise_len = 0;
        let mut sent = Vec::new();
        for (hd, m, junk) in &frames {
            bytes.extend_from_slice(junk);
            noise_len += junk.len() as u64;
            bytes.extend(h.encode(hd, m).unwrap());
            sent.push((*hd, m.clone()));
        }
        let fed = h.feed(&bytes);
        prop_assert_eq!(fed.bytes_read, bytes.len() as u64);
        prop_assert_eq!(fed.frames_in, frames.len() as u64);
        prop_assert_eq!(fed.rejected.frames(), 0);
        prop_assert_eq!(fed.rejected.skipped_bytes, noise_len);
        let expected = addressed(&h, &sent);
        prop_assert_eq!(fed.commands.len(), expected.len());
        for (o, (cmd, from, allowed)) in fed.commands.iter().zip(&expected) {
            let Observation::Command { from: f, command, result } = o else {
                unreachable!("only commands are collected")
            };
            prop_assert_eq!(*command, *cmd);
            prop_assert_eq!(u8::try_from(f.system_id).unwrap(), *from);
            prop_assert_eq!(result.is_some(), *allowed, "{:?}", o);
        }
    }

    /// Frames cut, bytes flipped, MAVLink 1 and unsigned frames on an
    /// enforcing link: never a panic, every byte read, the counts add up,
    /// and no command acted on from a system that may not command socpilot.
    #[test]
    fn damaged_streams_are_survived_and_counted(
        mode in mode(),
        frames in prop::collection::vec(
            (header(), message(), 0u8..6, any::<prop::sample::Index>(), any::<u8>()),
            0..24,
        ),
        sign in 0u8..3,
    ) {
        let link = match sign { 0 => None, s => Some(signing(s == 2)) };
        let mut h = harness(mode, link);
        let plain = harness(ThrustMode::Off, None);
        let mut bytes = Vec::new();
        let mut signed_v2 = 0u64;
        let mut v1 = 0u64;
        for (hd, m, damage, at, x) in &frames {
            let mut f = h.encode(hd, m).unwrap();
            match damage {
                // Flip one byte (it may be the start byte, a length, the CRC).
                0 => { let i = at.index(f.len()); f[i] ^= x | 1; }
                // Cut short.
                1 => f.truncate(at.index(f.len())),
                // MAVLink 1, which socpilot refuses.
                2 => { f.clear(); mavlink::write_v1_msg(&mut f, *hd, m).unwrap(); v1 += 1; }
                // Unsigned, from a peer without the key.
                3 => f = plain.encode(hd, m).unwrap(),
                _ => {}
            }
            if !matches!(damage, 2 | 3) {
                signed_v2 += 1;
            }
            bytes.extend(f);
        }
        let fed = h.feed(&bytes);
        prop_assert_eq!(fed.bytes_read, bytes.len() as u64);
        prop_assert!(fed.rejected.skipped_bytes <= fed.bytes_read);
        prop_assert!((fed.frames_in + fed.rejected.frames()) * 8 <= fed.bytes_read);
        // A damaged frame can take its neighbour with it, never more frames
        // than were sent.
        prop_assert!(fed.frames_in + fed.rejected.frames() <= frames.len() as u64);
        prop_assert!(fed.rejected.mavlink1 <= v1);
        if sign == 2 {
            // Enforced: only frames signed with the key get through.
            prop_assert!(fed.frames_in <= signed_v2);
        }
        for o in &fed.commands {
            if let Observation::Command { from, result: Some(_), .. } = o {
                prop_assert!(h.may_command(u8::try_from(from.system_id).unwrap()), "{:?}", o);
            }
        }
    }

    /// Arbitrary bytes, under every configuration the fuzz target picks.
    #[test]
    fn arbitrary_bytes_never_panic(
        mode in mode(),
        sim in any::<bool>(),
        sign in 0u8..3,
        bytes in prop::collection::vec(any::<u8>(), 0..600),
    ) {
        let source = if sim { SensorSource::Sim } else { SensorSource::Mavlink };
        let link = match sign { 0 => None, s => Some(signing(s == 2)) };
        let mut h = Harness::new(settings(mode, source), link).unwrap();
        let fed = h.feed(&bytes);
        prop_assert_eq!(fed.bytes_read, bytes.len() as u64);
        prop_assert!(fed.rejected.skipped_bytes <= fed.bytes_read);
    }
}

/// A command from a system that may not command socpilot is ignored even
/// when everything else about it is right; the same command from the ground
/// station is acknowledged.
#[test]
fn only_configured_systems_command() {
    let mut h = harness(ThrustMode::Setpoint, None);
    let ask = |from: u8| {
        (
            MavHeader {
                system_id: from.into(),
                component_id: 190,
                sequence: 0,
            },
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE,
                param1: 20.0,
                param2: 3.0,
                target_system: 1,
                target_component: 191,
                ..Default::default()
            }),
        )
    };
    assert!(h.may_command(255) && !h.may_command(42));
    let mut bytes = Vec::new();
    for from in [42, 255] {
        let (hd, m) = ask(from);
        bytes.extend(h.encode(&hd, &m).unwrap());
    }
    let fed = h.feed(&bytes);
    let results: Vec<_> = fed
        .commands
        .iter()
        .map(|o| match o {
            Observation::Command { from, result, .. } => (from.system_id, *result),
            _ => unreachable!(),
        })
        .collect();
    assert_eq!(
        results,
        [(42, None), (255, Some(MavResult::MAV_RESULT_ACCEPTED))]
    );
}

/// The harness counts what a real endpoint counts: the same damaged stream
/// sent to a `tcpin` endpoint on loopback and fed to the harness gives the
/// same frames in, the same rejections and the same skipped bytes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn harness_counts_as_a_tcp_endpoint_does() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::{Config as RunnerConfig, RngAlgorithm, TestRng, TestRunner};
    use socpilot::link::endpoint::{EndpointId, EndpointSpec, Link, LinkOptions};
    use tokio::io::AsyncWriteExt;

    let lenient = signing(false);
    let mut runner = TestRunner::new_with_rng(
        RunnerConfig::default(),
        TestRng::from_seed(RngAlgorithm::ChaCha, &[3; 32]),
    );
    let msgs = prop::collection::vec((header(), message(), noise()), 40)
        .new_tree(&mut runner)
        .unwrap()
        .current();
    let stream = tokio::task::spawn_blocking(move || {
        let signer = Harness::new(shipped(), Some(signing(false))).unwrap();
        let stranger = Harness::new(
            shipped(),
            Some(Signing {
                key: [1; 32],
                ..signing(false)
            }),
        )
        .unwrap();
        let plain = Harness::new(shipped(), None).unwrap();
        let mut bytes = Vec::new();
        for (i, (hd, m, junk)) in msgs.iter().enumerate() {
            bytes.extend_from_slice(junk);
            match i % 5 {
                0 => bytes.extend(plain.encode(hd, m).unwrap()),
                1 => bytes.extend(stranger.encode(hd, m).unwrap()),
                2 => {
                    mavlink::write_v1_msg(&mut bytes, *hd, m).unwrap();
                }
                _ => bytes.extend(signer.encode(hd, m).unwrap()),
            }
        }
        // End on a frame, so the endpoint has counted every byte.
        let (hd, m, _) = &msgs[3];
        bytes.extend(signer.encode(hd, m).unwrap());
        bytes
    })
    .await
    .unwrap();

    let bytes = stream.clone();
    let fed = tokio::task::spawn_blocking(move || {
        Harness::new(shipped(), Some(signing(false)))
            .unwrap()
            .feed(&bytes)
    })
    .await
    .unwrap();
    assert!(fed.frames_in > 0 && fed.rejected.mavlink1 > 0 && fed.rejected.bad_signature > 0);

    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let (mut link, task) = Link::spawn(
        vec![EndpointSpec::parse("tcpin:127.0.0.1:0").unwrap()],
        LinkOptions {
            signing: Some(lenient),
            ..LinkOptions::default()
        },
        async {
            let _ = stopped.await;
        },
    );
    let addr = link.local_addr(EndpointId(0)).unwrap();
    let mut peer = tokio::net::TcpStream::connect(addr).await.unwrap();
    peer.write_all(&stream).await.unwrap();
    let sender = link.sender();
    let drain = async { while link.recv().await.is_some() {} };
    let frames = fed.frames_in + fed.rejected.frames();
    let status = tokio::select! {
        s = tokio::time::timeout(
            Duration::from_secs(10),
            sender.wait_status(EndpointId(0), |s| {
                s.frames_in + s.rejected.frames() >= frames
            }),
        ) => s.expect("the endpoint read the stream").unwrap(),
        () = drain => unreachable!("the link stopped"),
    };
    assert_eq!(status.frames_in, fed.frames_in);
    assert_eq!(status.rejected, fed.rejected);
    assert_eq!(fed.bytes_read, stream.len() as u64);
    let _ = stop.send(());
    drop(peer);
    let _ = tokio::time::timeout(Duration::from_secs(2), task).await;
}

// ---------------------------------------------------------------------------
// Configuration and profiles
// ---------------------------------------------------------------------------

/// Every leaf of a TOML document with its dotted path.
fn leaves(v: &toml::Value, path: &str, out: &mut Vec<String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                leaves(v, &p, out);
            }
        }
        _ => out.push(path.to_string()),
    }
}

fn set(doc: &mut toml::Value, path: &str, value: Option<toml::Value>) {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts.pop().unwrap();
    let mut t = doc.as_table_mut().unwrap();
    for p in parts {
        t = t.get_mut(p).unwrap().as_table_mut().unwrap();
    }
    match value {
        Some(v) => {
            t.insert(last.to_string(), v);
        }
        None => {
            t.remove(last);
        }
    }
}

/// A value of any TOML type, including numbers out of every range.
fn toml_value() -> impl Strategy<Value = toml::Value> {
    prop_oneof![
        any::<i64>().prop_map(toml::Value::Integer),
        (-1e4f64..1e4).prop_map(toml::Value::Float),
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(-0.0),
            Just(1e300),
            any::<f64>()
        ]
        .prop_map(toml::Value::Float),
        "[a-z0-9_/.:-]{0,12}".prop_map(toml::Value::String),
        any::<bool>().prop_map(toml::Value::Boolean),
        prop::collection::vec((-10.0f64..200.0).prop_map(toml::Value::Float), 0..4)
            .prop_map(toml::Value::Array),
    ]
}

/// One change to a document: a leaf set to a random value or removed, or an
/// unknown key added next to it.
#[derive(Debug, Clone)]
enum Edit {
    Set(prop::sample::Index, toml::Value),
    Remove(prop::sample::Index),
    Unknown(prop::sample::Index),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        4 => (any::<prop::sample::Index>(), toml_value()).prop_map(|(i, v)| Edit::Set(i, v)),
        1 => any::<prop::sample::Index>().prop_map(Edit::Remove),
        1 => any::<prop::sample::Index>().prop_map(Edit::Unknown),
    ]
}

/// Applies `edits` to `doc`; returns the paths touched.
fn apply(doc: &mut toml::Value, edits: &[Edit]) -> Vec<String> {
    let mut touched = Vec::new();
    for e in edits {
        let mut paths = Vec::new();
        leaves(doc, "", &mut paths);
        if paths.is_empty() {
            break;
        }
        match e {
            Edit::Set(i, v) => {
                let p = i.get(&paths).clone();
                set(doc, &p, Some(v.clone()));
                touched.push(p);
            }
            Edit::Remove(i) => {
                let p = i.get(&paths).clone();
                set(doc, &p, None);
                touched.push(p);
            }
            Edit::Unknown(i) => {
                let p = i.get(&paths).clone();
                let unknown = match p.rsplit_once('.') {
                    Some((table, _)) => format!("{table}.no_such_key"),
                    None => "no_such_key".to_string(),
                };
                set(doc, &unknown, Some(toml::Value::Integer(1)));
                touched.push(unknown);
            }
        }
    }
    touched
}

fn shipped_doc(path: &Path) -> toml::Value {
    toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A refused document's key must lead to something that was touched: the
/// touched key itself, a table containing it, or (cross-field checks) a key
/// of the same section.
fn key_names_an_edit(key: &str, touched: &[String]) -> bool {
    touched.iter().any(|t| {
        let section = |s: &str| s.split('.').next().unwrap_or("").to_string();
        t == key
            || t.starts_with(&format!("{key}."))
            || key.starts_with(&format!("{t}."))
            || (!key.is_empty() && section(key) == section(t))
            || key == section(t)
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// The shipped configuration with random edits: accepted, or refused
    /// with the key of an edit; never a panic. Accepted ones build the
    /// daemon's pipeline and come back unchanged through `config show`.
    #[test]
    fn edited_configs_are_accepted_or_name_a_key(
        edits in prop::collection::vec(edit(), 1..4),
    ) {
        let path = shipped_config();
        let mut doc = shipped_doc(&path);
        let touched = apply(&mut doc, &edits);
        let text = toml::to_string(&doc).unwrap();
        match Config::from_toml(&text, &path) {
            Ok(settings) => {
                let _ = socpilot::pipeline::Pipeline::new(&settings);
                let shown = toml::to_string_pretty(&settings.config).unwrap();
                let again = Config::from_toml(&shown, &path).unwrap();
                prop_assert_eq!(again.config, settings.config);
            }
            Err(e) => {
                let key = e.key().map(str::to_string);
                prop_assert!(
                    key.as_deref().is_some_and(|k| key_names_an_edit(k, &touched)),
                    "{} (key {:?}, edits {:?})", e, key, touched
                );
            }
        }
    }

    /// Text that is barely TOML: never a panic, and a refusal says where.
    #[test]
    fn arbitrary_config_text_never_panics(text in "[a-z_.=\\[\\]\"0-9 \n#-]{0,200}") {
        if let Err(e) = Config::from_toml(&text, &shipped_config()) {
            let shown = e.to_string();
            prop_assert!(shown.contains("socpilot.toml"), "{}", shown);
        }
    }

    /// The shipped profiles with random edits, through the loader
    /// `socpilot profiles --file` uses: accepted with a finite kb over the
    /// whole SOC range, or refused naming the file and the key.
    #[test]
    fn edited_profiles_are_accepted_or_name_a_key(
        which in any::<bool>(),
        edits in prop::collection::vec(edit(), 1..4),
    ) {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/batteries");
        let name = if which { "zippy-5000-4s.toml" } else { "maxamps-11000-4s.toml" };
        let mut doc = shipped_doc(&dir.join(name));
        let touched = apply(&mut doc, &edits);
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("pack.toml");
        std::fs::write(&file, toml::to_string(&doc).unwrap()).unwrap();
        match socpilot::config::load_profile_file(&file) {
            Ok(p) => {
                let line = socpilot::cli::profile_line(&p);
                for soc in 0..=100 {
                    let kb = p.kb_at(f64::from(soc));
                    prop_assert!(kb.is_finite() && kb > 0.0, "kb({}) = {} for {}", soc, kb, line);
                }
            }
            Err(e) => {
                let shown = e.to_string();
                prop_assert!(shown.contains("pack.toml"), "{}", shown);
                let key = e.key().map(str::to_string);
                prop_assert!(
                    key.as_deref().is_some_and(|k| key_names_an_edit(k, &touched)),
                    "{} (key {:?}, edits {:?})", e, key, touched
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------
// Calibration logs (CSV)
// ---------------------------------------------------------------------------

use socpilot::calibrate::log::{LogError, Samples};

/// A calibration log: columns in any order (with one the reader ignores),
/// time strictly increasing, blank and comment lines between rows. Returns
/// the text, the rows as (time, current, voltage, thrust) and each row's
/// file line.
fn calibration_log() -> impl Strategy<Value = (String, Vec<[f64; 4]>, Vec<u64>)> {
    let row = (
        0.001f64..10.0,
        -5.0f64..80.0,
        9.0f64..17.0,
        0.0f64..2000.0,
        0u8..8,
    );
    (
        Just(vec!["time_s", "current_a", "voltage_v", "thrust_g", "kb"]).prop_shuffle(),
        prop::collection::vec(row, 2..40),
    )
        .prop_map(|(header, rows)| {
            let mut text = header.join(",") + "\n";
            let mut line = 1u64;
            let mut t = 0.0;
            let mut values = Vec::new();
            let mut lines = Vec::new();
            for (dt, a, v, g, filler) in rows {
                match filler {
                    0 => {
                        text.push('\n');
                        line += 1;
                    }
                    1 => {
                        text.push_str("# a note\n");
                        line += 1;
                    }
                    _ => {}
                }
                t += dt;
                let cell = |name: &str| match name {
                    "time_s" => t.to_string(),
                    "current_a" => a.to_string(),
                    "voltage_v" => v.to_string(),
                    "thrust_g" => g.to_string(),
                    _ => "1.25".to_string(),
                };
                text += &(header.iter().map(|h| cell(h)).collect::<Vec<_>>().join(",") + "\n");
                line += 1;
                values.push([t, a, v, g]);
                lines.push(line);
            }
            (text, values, lines)
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// A well-formed log reads back exactly, with every row's file line.
    #[test]
    fn calibration_logs_read_back_exactly((text, rows, lines) in calibration_log()) {
        let s = Samples::read(text.as_bytes(), "log.csv", true).unwrap();
        prop_assert_eq!(&s.lines, &lines);
        for (i, r) in rows.iter().enumerate() {
            prop_assert_eq!(
                [s.time_s[i], s.current_a[i], s.voltage_v[i], s.thrust_g.as_ref().unwrap()[i]],
                *r
            );
        }
    }

    /// One cell spoiled (text, empty, NaN, infinite) or one row cut short:
    /// refused, naming the row's line (and the column for a bad cell).
    #[test]
    fn a_spoiled_calibration_log_names_the_line(
        (text, _rows, lines) in calibration_log(),
        row in any::<prop::sample::Index>(),
        column in 0usize..4,
        junk in prop_oneof![
            Just(""), Just("NaN"), Just("inf"), Just("-inf"), Just("1.2.3"), Just("ten"),
        ],
        cut in any::<bool>(),
    ) {
        let mut file: Vec<String> = text.lines().map(str::to_string).collect();
        let i = row.index(lines.len());
        let line = lines[i];
        let target = &mut file[(line - 1) as usize];
        let mut cells: Vec<String> = target.split(',').map(str::to_string).collect();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let name = ["time_s", "current_a", "voltage_v", "thrust_g"][column];
        let at = header.iter().position(|h| *h == name).unwrap();
        if cut {
            cells.pop();
        } else {
            cells[at] = junk.to_string();
        }
        *target = cells.join(",");
        let spoiled = file.join("\n") + "\n";
        match Samples::read(spoiled.as_bytes(), "log.csv", true) {
            Err(LogError::NotANumber { line: l, column_no, .. }) => {
                prop_assert!(!cut);
                prop_assert_eq!((l, column_no), (line, at + 1));
            }
            Err(LogError::Malformed { line: l, .. }) => {
                prop_assert!(cut);
                prop_assert_eq!(l, line);
            }
            // A lost time cell, or a spoiled time: time no longer increases.
            Err(LogError::NonMonotoneTime { line: l, .. }) => prop_assert_eq!(l, line),
            other => prop_assert!(false, "{:?}", other),
        }
    }

    /// Anything at all: read or refused with the file named, never a panic.
    #[test]
    fn arbitrary_csv_never_panics(
        text in "[a-z_,0-9.#\n\"e+-]{0,300}",
        thrust in any::<bool>(),
    ) {
        if let Err(e) = Samples::read(text.as_bytes(), "log.csv", thrust) {
            prop_assert!(e.to_string().starts_with("log.csv"), "{}", e);
        }
    }
}

// ---------------------------------------------------------------------------
// Seed corpora for the fuzz targets
// ---------------------------------------------------------------------------

/// Writes fuzz/corpus/<target>/ from socpilot's own encoder and shipped
/// files. Not part of the suite (`--ignored`): the corpora are committed.
#[test]
#[ignore = "rewrites the committed fuzz seed corpora"]
fn write_fuzz_seeds() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::{Config as RunnerConfig, RngAlgorithm, TestRng, TestRunner};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    let write = |target: &str, name: &str, bytes: &[u8]| {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), bytes).unwrap();
    };
    // MAVLink: a selector byte (fuzz_targets/mavlink.rs), then frames.
    let mut runner = TestRunner::new_with_rng(
        RunnerConfig::default(),
        TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]),
    );
    let frames = prop::collection::vec((header(), message()), 1..12);
    for (i, select) in [0u8, 1, 2, 3, 4, 8, 17, 25].into_iter().enumerate() {
        let sign = match (select >> 3) & 0b11 {
            0 => None,
            s => Some(signing(s != 1)),
        };
        let h = Harness::new(shipped(), sign.clone()).unwrap();
        for j in 0..4 {
            let msgs = frames.new_tree(&mut runner).unwrap().current();
            let mut bytes = vec![select];
            for (hd, m) in &msgs {
                bytes.extend(h.encode(hd, m).unwrap());
            }
            // Seeds the daemon accepts whole (while their signatures are fresh).
            let fed = Harness::new(shipped(), sign.clone())
                .unwrap()
                .feed(&bytes[1..]);
            assert_eq!(fed.frames_in, msgs.len() as u64);
            write("mavlink", &format!("stream-{i}-{j}"), &bytes);
        }
    }
    // A flight's worth of the autopilot's side, armed in GUIDED_NOGPS, with
    // the ground station's commands.
    let h = Harness::new(shipped(), None).unwrap();
    let ap = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let gcs = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let mut flight = vec![1u8];
    let mut hb = HEARTBEAT_DATA {
        custom_mode: 20,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    };
    for t in 0..20u32 {
        flight.extend(h.encode(&ap, &MavMessage::HEARTBEAT(hb.clone())).unwrap());
        for m in [
            MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                voltage_battery: 16_000 - (t as u16) * 10,
                current_battery: 2_000,
                ..Default::default()
            }),
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 1000 * t,
                relative_alt: 10_000,
                ..Default::default()
            }),
            MavMessage::VFR_HUD(VFR_HUD_DATA {
                throttle: 50,
                ..Default::default()
            }),
        ] {
            flight.extend(h.encode(&ap, &m).unwrap());
        }
        if t == 5 {
            let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE,
                param1: 15.0,
                param2: 3.0,
                target_system: 1,
                target_component: 191,
                ..Default::default()
            });
            flight.extend(h.encode(&gcs, &cmd).unwrap());
        }
    }
    hb.base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    flight.extend(h.encode(&ap, &MavMessage::HEARTBEAT(hb)).unwrap());
    let fed = Harness::new(shipped(), None).unwrap().feed(&flight[1..]);
    assert_eq!((fed.frames_in, fed.rejected.skipped_bytes), (82, 0));
    write("mavlink", "flight-setpoint", &flight);
    let mut v1 = vec![0u8];
    mavlink::write_v1_msg(
        &mut v1,
        ap,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    )
    .unwrap();
    write("mavlink", "mavlink1", &v1);
    // Configuration and profiles: the shipped files.
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    write(
        "config",
        "socpilot.toml",
        &std::fs::read(cfg.join("socpilot.toml")).unwrap(),
    );
    write(
        "config",
        "defaults.toml",
        toml::to_string_pretty(&Config::defaults().config)
            .unwrap()
            .as_bytes(),
    );
    write(
        "config",
        "profile-file.toml",
        b"[battery]\nprofile_file = \"batteries/maxamps-11000-4s.toml\"\npacks_parallel = 2\n",
    );
    for name in ["zippy-5000-4s.toml", "maxamps-11000-4s.toml"] {
        write(
            "profile",
            name,
            &std::fs::read(cfg.join("batteries").join(name)).unwrap(),
        );
    }
}

// ---------------------------------------------------------------------------
// Regressions found by the fuzz targets and the properties above
// ---------------------------------------------------------------------------

/// A profile without a required top-level field was refused with the field
/// only in the message and no key (serde reports the table's path, here the
/// root); the key is now the field itself.
#[test]
fn missing_profile_field_is_named_as_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("pack.toml");
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/batteries/zippy-5000-4s.toml");
    let mut doc = shipped_doc(&shipped);
    let capacity = doc.as_table_mut().unwrap().remove("capacity_mah").unwrap();
    std::fs::write(&file, toml::to_string(&doc).unwrap()).unwrap();
    let e = socpilot::config::load_profile_file(&file).unwrap_err();
    assert_eq!(e.key(), Some("capacity_mah"), "{e}");
    doc.as_table_mut()
        .unwrap()
        .insert("capacity_mah".into(), capacity);
    doc["thresholds"].as_table_mut().unwrap().remove("low_pct");
    std::fs::write(&file, toml::to_string(&doc).unwrap()).unwrap();
    let e = socpilot::config::load_profile_file(&file).unwrap_err();
    assert_eq!(e.key(), Some("thresholds.low_pct"), "{e}");
}
