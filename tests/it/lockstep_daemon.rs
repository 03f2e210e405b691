//! The lockstep simulator and the daemon decide alike. Every input a
//! lockstep run gave socpilot's controller core (the pack samples, the
//! fake autopilot's messages, the scenario's altitude targets, the control
//! ticks) is replayed through the daemon's own handlers
//! (`socpilot::daemon::replay::Replay`), and the daemon must send the same
//! messages in the same order: set-up requests, thrust commands,
//! STATUSTEXTs and all.

use mavlink::dialects::common::MavMessage;
use socpilot::config::Config;
use socpilot::daemon::replay::Replay;
use socpilot::sim::scenario::{
    ControllerInput, Recording, RunOptions, ScenarioKind, SimMode, run_recorded,
};
use socpilot::units::Seconds;

/// A message as sent: from which system and component, and what (as its
/// debug text, so that NaN fields compare equal).
type Sent = (u8, u8, String);

/// What the daemon sends when given the run's inputs.
fn daemon_sends(rec: &Recording) -> Vec<Sent> {
    let mut daemon = Replay::new(rec.settings.clone(), None, Seconds(0.0)).unwrap();
    for input in &rec.inputs {
        match input {
            ControllerInput::Sample(s) => daemon.sample(s),
            ControllerInput::Message { now, header, msg } => daemon.message(*now, header, msg),
            ControllerInput::AltitudeTarget { altitude_m, at } => daemon
                .controller_mut()
                .set_altitude_target(*altitude_m, *at),
            ControllerInput::BatteryStatus(now) => daemon.battery_status(*now),
            ControllerInput::Tick {
                now,
                allow_engagement,
            } => {
                daemon.controller_mut().allow_engagement(*allow_engagement);
                daemon.control_tick(*now);
            }
        }
    }
    daemon
        .take_sent()
        .into_iter()
        .map(|(h, m)| {
            (
                u8::try_from(h.system_id).unwrap(),
                h.component_id,
                format!("{m:?}"),
            )
        })
        .collect()
}

fn is_thrust_command(m: &MavMessage) -> bool {
    matches!(
        m,
        MavMessage::SET_ATTITUDE_TARGET(_)
            | MavMessage::PARAM_SET(_)
            | MavMessage::RC_CHANNELS_OVERRIDE(_)
    ) || matches!(m, MavMessage::NAMED_VALUE_FLOAT(v) if &v.name[..] == b"SOCP_HOVER")
}

/// Runs `scenario` in `mode` for `seconds` and compares.
fn same_commands(scenario: ScenarioKind, mode: SimMode, seconds: f64, min_commands: usize) {
    let mut opts = RunOptions::new(scenario, mode, Config::defaults(), 1);
    opts.max_duration_s = Some(seconds);
    opts.trace_interval_s = 0.0;
    let (_, rec) = run_recorded(&opts).unwrap();
    let simulated: Vec<Sent> = rec
        .sent
        .iter()
        .map(|(from, m)| (from.system.get(), from.component.get(), format!("{m:?}")))
        .collect();
    let commands = rec
        .sent
        .iter()
        .filter(|(_, m)| is_thrust_command(m))
        .count();
    assert!(
        commands >= min_commands,
        "{mode:?}: only {commands} thrust commands in the lockstep run"
    );
    let daemon = daemon_sends(&rec);
    for (i, (s, d)) in simulated.iter().zip(&daemon).enumerate() {
        assert_eq!(s, d, "{mode:?}: message {i} differs");
    }
    assert_eq!(
        simulated.len(),
        daemon.len(),
        "{mode:?}: the simulator sent {} messages, the daemon {}",
        simulated.len(),
        daemon.len()
    );
}

#[test]
fn setpoint_hover_commands_are_the_daemons() {
    // Take-off, GUIDED_NOGPS at about 20 s, then the cascade at 50 Hz.
    same_commands(ScenarioKind::Hover, SimMode::Setpoint, 45.0, 500);
}

#[test]
fn feedforward_hover_commands_are_the_daemons() {
    same_commands(ScenarioKind::Hover, SimMode::Feedforward, 45.0, 1);
}

#[test]
fn rc_bench_commands_are_the_daemons() {
    same_commands(ScenarioKind::Bench, SimMode::Rc, 30.0, 100);
}
