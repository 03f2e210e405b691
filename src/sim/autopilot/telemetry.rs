//! The telemetry it sends: streams at default intervals or at those
//! MAV_CMD_SET_MESSAGE_INTERVAL asks for, and the messages themselves
//! built from its state.

use mavlink::dialects::common::{
    ALTITUDE_DATA, ATTITUDE_DATA, BATTERY_STATUS_DATA, EXTENDED_SYS_STATE_DATA,
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MESSAGE_INTERVAL_DATA, MavAutopilot,
    MavBatteryChargeState, MavBatteryFault, MavBatteryFunction, MavBatteryMode, MavBatteryType,
    MavLandedState, MavMessage, MavModeFlag, MavState, MavSysStatusSensor,
    MavSysStatusSensorExtended, MavType, MavVtolState, SYS_STATUS_DATA, VFR_HUD_DATA,
};

use super::px4::Firmware;
use super::{AutopilotCore, AutopilotError};
use crate::link::messages::{self as msgs, MAVLINK_VERSION, MessageInterval};
use crate::units::Seconds;

/// A telemetry stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Stream {
    message_id: u32,
    default: Option<f64>,
    /// Interval in s; None = disabled.
    interval: Option<f64>,
    /// When it is next due; None = at the next telemetry call.
    next_due: Option<f64>,
}

pub(super) const MSG_HEARTBEAT: u32 = 0;
pub(super) const MSG_SYS_STATUS: u32 = 1;
pub(super) const MSG_ATTITUDE: u32 = 30;
pub(super) const MSG_GLOBAL_POSITION_INT: u32 = 33;
pub(super) const MSG_VFR_HUD: u32 = 74;
pub(super) const MSG_ALTITUDE: u32 = 141;
pub(super) const MSG_BATTERY_STATUS: u32 = 147;
pub(super) const MSG_EXTENDED_SYS_STATE: u32 = 245;

/// Streams and their default intervals (s; None = off until asked for).
/// EXTENDED_SYS_STATE is on at 5 Hz on the PX4 flavour (its onboard
/// link's rate).
const STREAMS: [(u32, Option<f64>); 8] = [
    (MSG_HEARTBEAT, Some(1.0)),
    (MSG_SYS_STATUS, Some(1.0)),
    (MSG_BATTERY_STATUS, Some(1.0)),
    (MSG_GLOBAL_POSITION_INT, Some(0.25)),
    (MSG_VFR_HUD, Some(0.25)),
    (MSG_ALTITUDE, None),
    (MSG_ATTITUDE, None),
    (MSG_EXTENDED_SYS_STATE, None),
];

impl Stream {
    /// Every stream at its default interval on `firmware`, due at the
    /// next call.
    pub(super) fn defaults(firmware: Firmware) -> Vec<Self> {
        STREAMS
            .iter()
            .map(|&(message_id, default)| {
                let default = match (message_id, firmware) {
                    (MSG_EXTENDED_SYS_STATE, Firmware::Px4) => Some(0.2),
                    _ => default,
                };
                Stream {
                    message_id,
                    default,
                    interval: default,
                    next_due: None,
                }
            })
            .collect()
    }
}

impl AutopilotCore {
    /// The telemetry due at `now`: HEARTBEAT at 1 Hz; SYS_STATUS and
    /// BATTERY_STATUS at 1 Hz; GLOBAL_POSITION_INT and VFR_HUD at 4 Hz;
    /// ALTITUDE and ATTITUDE off — each until MAV_CMD_SET_MESSAGE_INTERVAL
    /// says otherwise. Scheduled on `now`, so a lockstep run is exact and
    /// a real-time one drifts only with its clock.
    pub fn telemetry(&mut self, now: Seconds) -> Vec<MavMessage> {
        let now = self.clock(now);
        let texts = self.take_statustexts();
        if self.powered_off() {
            return texts;
        }
        let mut due = Vec::new();
        let battery_floor = self
            .power_module
            .model()
            .max_rate_hz
            .filter(|hz| *hz > 0.0)
            .map_or(0.0, |hz| 1.0 / hz);
        for s in &mut self.streams {
            let Some(mut interval) = s.interval else {
                continue;
            };
            if matches!(s.message_id, MSG_SYS_STATUS | MSG_BATTERY_STATUS) {
                interval = interval.max(battery_floor);
            }
            // A µs of slack: `now` accumulated from steps is not exact.
            if s.next_due.is_none_or(|t| t <= now + 1e-6) {
                due.push(s.message_id);
                let next = s.next_due.unwrap_or(now) + interval;
                // Behind by more than an interval: restart from now rather
                // than send a burst.
                s.next_due = Some(if next <= now + 1e-6 {
                    now + interval
                } else {
                    next
                });
            }
        }
        // PX4 sends an external battery's BATTERY_STATUS only when a new
        // reading came.
        if let Some(px4) = self.px4.as_mut()
            && self.params.bat1_source == 1
            && due.contains(&MSG_BATTERY_STATUS)
        {
            if px4.external_unsent {
                px4.external_unsent = false;
            } else {
                due.retain(|&id| id != MSG_BATTERY_STATUS);
            }
        }
        let mut out: Vec<MavMessage> = due
            .into_iter()
            .filter_map(|id| self.build(id, now))
            .collect();
        out.extend(texts);
        out.extend(self.scripting_battery_texts());
        if self.config.hover_bridge && self.px4.is_none() {
            let boot_ms = self.time_boot_ms();
            out.extend(
                self.hover_bridge
                    .tick(&mut self.params, self.armed, now, boot_ms),
            );
        }
        out
    }

    /// The STATUSTEXTs queued since the last telemetry, one chunk each.
    fn take_statustexts(&mut self) -> Vec<MavMessage> {
        let Some(px4) = self.px4.as_mut() else {
            return Vec::new();
        };
        let texts = std::mem::take(&mut px4.texts);
        texts
            .into_iter()
            .flat_map(|(severity, text)| {
                crate::link::telemetry::status_text(&mut px4.text_ids, severity, &text)
            })
            .collect()
    }

    /// Builds message `id` from the current state, if it is one it sends.
    pub(super) fn build(&self, id: u32, now: f64) -> Option<MavMessage> {
        let s = &self.sensors;
        let alt_amsl = self.config.home_amsl_m + s.altitude_m;
        let (pm_v, pm_a) = self
            .power_module
            .reading()
            .unwrap_or((s.battery_v, s.battery_a));
        let external = self.px4.is_some() && self.params.bat1_source == 1;
        // SYS_STATUS's battery: PX4's external battery when it is the one.
        let (sys_mv, sys_ca, sys_remaining) = match (external, self.external_battery()) {
            (true, Some(e)) => (
                (e.voltage_v * 1000.0).clamp(0.0, 65535.0) as u16,
                (e.current_a * 100.0) as i16,
                (e.remaining * 100.0).round() as i8,
            ),
            (true, None) => (u16::MAX, -1, -1),
            (false, _) if self.scripting_battery() => self.scripting_sys_battery(),
            (false, _) => (
                millivolts(pm_v),
                centiamps(pm_a),
                self.soc_pct().round() as i8,
            ),
        };
        // ArduPilot clears the battery's health bit while it is unhealthy
        // or has failsafed (BATT_MONITOR = 29 here).
        let battery_ok = !self.scripting_battery()
            || (self.ap_battery.monitor.healthy
                && self.ap_battery.monitor.failsafe == super::batt_monitor::Failsafe::None);
        Some(match id {
            MSG_HEARTBEAT => MavMessage::HEARTBEAT(self.heartbeat()),
            MSG_SYS_STATUS => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
                    | MavSysStatusSensor::MAV_SYS_STATUS_AHRS;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: if battery_ok {
                        sensors
                    } else {
                        sensors - MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
                    },
                    load: 250,
                    voltage_battery: sys_mv,
                    current_battery: sys_ca,
                    drop_rate_comm: 0,
                    errors_comm: 0,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                    battery_remaining: sys_remaining,
                    onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
                    onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
                    onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
                })
            }
            MSG_BATTERY_STATUS if external => {
                MavMessage::BATTERY_STATUS(self.px4_external_battery_status()?)
            }
            MSG_BATTERY_STATUS if self.scripting_battery() => {
                MavMessage::BATTERY_STATUS(self.scripting_battery_status_msg())
            }
            MSG_BATTERY_STATUS => {
                let mut voltages = [u16::MAX; 10];
                voltages[0] = millivolts(pm_v);
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: self.battery.consumed_mah().round() as i32,
                    energy_consumed: self.battery.energy_hj().round() as i32,
                    temperature: i16::MAX,
                    voltages,
                    current_battery: centiamps(pm_a),
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: self.soc_pct().round() as i8,
                    time_remaining: 0,
                    charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
                    voltages_ext: [0; 4],
                    mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
                    fault_bitmask: MavBatteryFault::empty(),
                })
            }
            MSG_GLOBAL_POSITION_INT => MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: self.time_boot_ms(),
                lat: 0,
                lon: 0,
                alt: (alt_amsl * 1000.0).round() as i32,
                relative_alt: (s.altitude_m * 1000.0).round() as i32,
                vx: 0,
                vy: 0,
                vz: (-s.climb_rate_mps * 100.0).round() as i16,
                hdg: u16::MAX,
            }),
            MSG_VFR_HUD => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: 0.0,
                groundspeed: 0.0,
                alt: alt_amsl as f32,
                climb: s.climb_rate_mps as f32,
                heading: 0,
                // PX4 truncates 100 × the thrust to an integer.
                throttle: if self.px4.is_some() {
                    (self.throttle * 100.0).clamp(0.0, 100.0) as u16
                } else {
                    (self.throttle * 100.0).round() as u16
                },
            }),
            MSG_EXTENDED_SYS_STATE => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
                landed_state: if self.armed && self.flying() {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                } else {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                },
            }),
            MSG_ALTITUDE => MavMessage::ALTITUDE(ALTITUDE_DATA {
                time_usec: ((now - self.boot.unwrap_or(now)).max(0.0) * 1e6).round() as u64,
                altitude_monotonic: alt_amsl as f32,
                altitude_amsl: alt_amsl as f32,
                altitude_local: s.altitude_m as f32,
                altitude_relative: s.altitude_m as f32,
                altitude_terrain: -1000.0,
                bottom_clearance: -1.0,
            }),
            MSG_ATTITUDE => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: self.time_boot_ms(),
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: 0.0,
            }),
            _ => return None,
        })
    }

    /// Its HEARTBEAT as of now (type, autopilot, armed flag and mode).
    pub fn heartbeat(&self) -> HEARTBEAT_DATA {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
        let (custom_mode, autopilot) = match self.px4_mode() {
            Some(m) => (m, MavAutopilot::MAV_AUTOPILOT_PX4),
            None => (
                self.failsafe_mode()
                    .unwrap_or_else(|| self.mode.custom_mode()),
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            ),
        };
        let px4_auto = self
            .px4_mode()
            .is_some_and(|m| m == msgs::PX4_OFFBOARD_CUSTOM_MODE || (m >> 16) & 0xff == 4);
        if self.mode.is_guided() || px4_auto {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_HEXAROTOR,
            autopilot,
            base_mode,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: MAVLINK_VERSION,
        }
    }

    /// Sets stream `id` to `interval`.
    pub(super) fn set_interval(
        &mut self,
        id: u32,
        interval: MessageInterval,
    ) -> Result<(), AutopilotError> {
        let s = self
            .streams
            .iter_mut()
            .find(|s| s.message_id == id)
            .ok_or(AutopilotError::UnknownStream(id))?;
        s.interval = match interval {
            MessageInterval::Default => s.default,
            MessageInterval::Disabled => None,
            MessageInterval::Every(d) => Some(d.as_secs_f64()),
        };
        // Sent at the next telemetry call, then every interval from there.
        s.next_due = None;
        Ok(())
    }

    /// The MESSAGE_INTERVAL reply for stream `id` (-1 µs when disabled);
    /// None if it is not a stream it sends.
    pub(super) fn interval_msg(&self, id: u32) -> Option<MavMessage> {
        let s = self.streams.iter().find(|s| s.message_id == id)?;
        Some(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us: s.interval.map_or(-1, |i| (i * 1e6) as i32),
            message_id: id as u16,
        }))
    }
}

impl AutopilotCore {
    /// SYS_STATUS's battery fields from the scripting backend: mV, cA (−1
    /// without a current), % (−1 not provided).
    fn scripting_sys_battery(&self) -> (u16, i16, i8) {
        let m = &self.ap_battery.monitor;
        let ca = if m.has_current() {
            centiamps(m.current_a)
        } else {
            -1
        };
        let pct = m
            .remaining_pct(&self.params)
            .map_or(-1, |p| p.min(100) as i8);
        (millivolts(m.voltage), ca, pct)
    }

    /// Its BATTERY_STATUS with the scripting backend (GCS_MAVLINK's
    /// send_battery_status): the cells, or the pack voltage split over
    /// slots; current, mAh, Wh only with a current; charge state from
    /// get_mavlink_charge_state.
    fn scripting_battery_status_msg(&self) -> BATTERY_STATUS_DATA {
        use super::batt_monitor::Failsafe;
        let m = &self.ap_battery.monitor;
        let mut voltages = [u16::MAX; 10];
        let mut voltages_ext = [0u16; 4];
        if m.cells_mv.is_empty() {
            let mut rest = (m.voltage * 1000.0).round().max(0.0) as u32;
            for slot in voltages.iter_mut() {
                let part = rest.min(u32::from(u16::MAX - 1));
                *slot = part as u16;
                rest -= part;
                if rest == 0 {
                    break;
                }
            }
        } else {
            for (i, &c) in m.cells_mv.iter().enumerate().take(14) {
                if i < 10 {
                    voltages[i] = c;
                } else {
                    voltages_ext[i - 10] = c;
                }
            }
        }
        let (_, ca, pct) = self.scripting_sys_battery();
        let has_current = m.has_current();
        let charge_state = match m.failsafe {
            Failsafe::None | Failsafe::Unhealthy if !m.healthy => {
                MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNHEALTHY
            }
            Failsafe::None | Failsafe::Unhealthy => {
                MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
            }
            Failsafe::Low => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW,
            Failsafe::Critical => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_CRITICAL,
        };
        BATTERY_STATUS_DATA {
            current_consumed: if has_current && m.consumed_mah.is_finite() {
                m.consumed_mah.round() as i32
            } else {
                -1
            },
            energy_consumed: if has_current {
                (m.consumed_wh * 36.0).round() as i32
            } else {
                -1
            },
            temperature: i16::MAX,
            voltages,
            current_battery: ca,
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: pct,
            time_remaining: 0,
            charge_state,
            voltages_ext,
            mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            fault_bitmask: MavBatteryFault::empty(),
        }
    }
}

pub(super) fn millivolts(v: f64) -> u16 {
    (v * 1000.0).round().clamp(0.0, 65534.0) as u16
}

/// Current in cA; −1 means "unknown" on the wire, so a tiny charging
/// current is reported as 0 rather than as that.
fn centiamps(a: f64) -> i16 {
    match (a * 100.0)
        .round()
        .clamp(-f64::from(i16::MAX), f64::from(i16::MAX)) as i16
    {
        -1 => 0,
        ca => ca,
    }
}

#[cfg(test)]
#[allow(deprecated)] // SET_MODE, GET_MESSAGE_INTERVAL: still sent by GCSs
mod tests {
    use super::*;
    use crate::link::messages as msgs;
    use crate::sim::autopilot::test_rig::*;
    use mavlink::dialects::common::{MavCmd, MavResult};
    use std::time::Duration;

    fn count(msgs: &[MavMessage], id: u32) -> usize {
        msgs.iter()
            .filter(|m| mavlink::Message::message_id(*m) == id)
            .count()
    }

    #[test]
    fn telemetry_at_default_and_requested_intervals() {
        let mut rig = Rig::new();
        let mut sent = rig.core.telemetry(Seconds(0.0));
        sent.extend(rig.run(10.0));
        // t = 0 … 10 s inclusive.
        assert_eq!(count(&sent, MSG_HEARTBEAT), 11);
        assert_eq!(count(&sent, MSG_SYS_STATUS), 11);
        assert_eq!(count(&sent, MSG_BATTERY_STATUS), 11);
        assert_eq!(count(&sent, MSG_GLOBAL_POSITION_INT), 41);
        assert_eq!(count(&sent, MSG_VFR_HUD), 41);
        assert_eq!(count(&sent, MSG_ALTITUDE), 0);

        let every = |ms| MessageInterval::Every(Duration::from_millis(ms));
        let ack = rig.send(
            COMPANION,
            msgs::set_message_interval(AP, MSG_ALTITUDE, every(20)),
        );
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_ACCEPTED);
        rig.send(
            COMPANION,
            msgs::set_message_interval(AP, MSG_GLOBAL_POSITION_INT, MessageInterval::Disabled),
        );
        let sent = rig.run(10.0);
        assert_eq!(count(&sent, MSG_ALTITUDE), 500);
        assert_eq!(count(&sent, MSG_GLOBAL_POSITION_INT), 0);
        assert_eq!(count(&sent, MSG_HEARTBEAT), 10);
        // ALTITUDE's timestamps are 20 ms apart in its boot time.
        let stamps: Vec<u64> = sent
            .iter()
            .filter_map(|m| match m {
                MavMessage::ALTITUDE(a) => Some(a.time_usec),
                _ => None,
            })
            .collect();
        assert!(
            stamps.windows(2).all(|w| w[1] - w[0] == 20_000),
            "{:?}",
            &stamps[..5]
        );
        // Back to the default.
        rig.send(
            COMPANION,
            msgs::set_message_interval(AP, MSG_GLOBAL_POSITION_INT, MessageInterval::Default),
        );
        assert_eq!(count(&rig.run(10.0), MSG_GLOBAL_POSITION_INT), 40);
        // Unknown streams are refused.
        let ack = rig.send(COMPANION, msgs::set_message_interval(AP, 9999, every(100)));
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_FAILED);
        // GET_MESSAGE_INTERVAL and REQUEST_MESSAGE answer with the message.
        let get = msgs::command_long(
            AP,
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
            [141.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        match rig.send(COMPANION, get).as_slice() {
            [MavMessage::COMMAND_ACK(a), MavMessage::MESSAGE_INTERVAL(i)] => {
                assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
                assert_eq!((i.message_id, i.interval_us), (141, 20_000));
            }
            other => panic!("{other:?}"),
        }
        match rig
            .send(COMPANION, msgs::request_message(AP, MSG_BATTERY_STATUS))
            .as_slice()
        {
            [MavMessage::COMMAND_ACK(a), MavMessage::BATTERY_STATUS(_)] => {
                assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED)
            }
            other => panic!("{other:?}"),
        }
    }
}
