//! Pure builders: socpilot's values in, `MavMessage`s out.
//!
//! Every builder takes the target as an [`Identity`], fills every field
//! explicitly (the generated `Default`s are traps: a bitflags field defaults
//! to its first flag, and RC_CHANNELS_OVERRIDE's default 0 means "release
//! the channel to the RC receiver"), and refuses values the receiver would
//! misread. Sending is the caller's business.

use std::time::Duration;

use mavlink::dialects::common::{
    AttitudeTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage,
    MavModeFlag, MavParamType, MavState, MavType, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA, PARAM_VALUE_DATA, RC_CHANNELS_OVERRIDE_DATA, SET_ATTITUDE_TARGET_DATA,
};
use mavlink::types::CharArray;

use super::BuildError;
use super::ids::Identity;
use crate::control::Command;
use crate::control::output::{PWM_CEILING_MS, PWM_FLOOR_MS};

/// Longest MAVLink parameter id (PARAM_SET's `param_id` is `char[16]`).
pub const PARAM_ID_MAX_LEN: usize = 16;
/// Highest RC channel RC_CHANNELS_OVERRIDE can carry.
pub const RC_CHANNEL_MAX: u8 = 18;

/// The MAVLink protocol version byte of HEARTBEAT (always 3 for v1/v2).
pub const MAVLINK_VERSION: u8 = 3;

/// ArduPilot's "force" value for COMPONENT_ARM_DISARM's param2: disarm (or
/// arm) even when the checks say no, e.g. disarm while it thinks it flies.
pub const FORCE_ARM_DISARM_MAGIC: f32 = 21196.0;

/// PX4's OFFBOARD mode as a HEARTBEAT / DO_SET_MODE custom mode (main mode
/// 6 in bits 16–23).
pub const PX4_OFFBOARD_CUSTOM_MODE: u32 = 6 << 16;
/// PX4's ALTCTL (altitude control) mode as a HEARTBEAT custom mode.
pub const PX4_ALTCTL_CUSTOM_MODE: u32 = 2 << 16;
/// PX4's MANUAL mode.
pub const PX4_MANUAL_CUSTOM_MODE: u32 = 1 << 16;
/// PX4's POSCTL (position control) mode.
pub const PX4_POSCTL_CUSTOM_MODE: u32 = 3 << 16;
/// PX4's STABILIZED mode.
pub const PX4_STABILIZED_CUSTOM_MODE: u32 = 7 << 16;
/// PX4's AUTO.TAKEOFF (main mode 4, sub mode 2 in bits 24–31).
pub const PX4_AUTO_TAKEOFF_CUSTOM_MODE: u32 = px4_auto_mode(2);
/// PX4's AUTO.LOITER (hold).
pub const PX4_AUTO_LOITER_CUSTOM_MODE: u32 = px4_auto_mode(3);
/// PX4's AUTO.MISSION.
pub const PX4_AUTO_MISSION_CUSTOM_MODE: u32 = px4_auto_mode(4);
/// PX4's AUTO.RTL (return).
pub const PX4_AUTO_RTL_CUSTOM_MODE: u32 = px4_auto_mode(5);
/// PX4's AUTO.LAND.
pub const PX4_AUTO_LAND_CUSTOM_MODE: u32 = px4_auto_mode(6);

/// PX4's modes that need a manual control input (commander's mode
/// requirements: RC or a MAVLink joystick): MANUAL, STABILIZED, ALTCTL,
/// POSCTL. PX4 refuses them without one, and cannot fly them.
pub fn px4_mode_needs_manual_input(custom_mode: u32) -> bool {
    matches!(
        custom_mode,
        PX4_MANUAL_CUSTOM_MODE
            | PX4_STABILIZED_CUSTOM_MODE
            | PX4_ALTCTL_CUSTOM_MODE
            | PX4_POSCTL_CUSTOM_MODE
    )
}

/// PX4's AUTO main mode with sub mode `sub`, as a HEARTBEAT custom mode.
pub const fn px4_auto_mode(sub: u32) -> u32 {
    ((sub & 0xff) << 24) | (4 << 16)
}

/// PX4's name for a HEARTBEAT custom mode: the main mode, and for AUTO
/// the sub mode too (AUTO.LOITER).
pub fn px4_mode_name(custom_mode: u32) -> String {
    let main = (custom_mode >> 16) & 0xff;
    let sub = (custom_mode >> 24) & 0xff;
    match main {
        1 => "MANUAL".into(),
        2 => "ALTCTL".into(),
        3 => "POSCTL".into(),
        4 => match sub {
            1 => "AUTO.READY".into(),
            2 => "AUTO.TAKEOFF".into(),
            3 => "AUTO.LOITER".into(),
            4 => "AUTO.MISSION".into(),
            5 => "AUTO.RTL".into(),
            6 => "AUTO.LAND".into(),
            8 => "AUTO.FOLLOW_TARGET".into(),
            9 => "AUTO.PRECLAND".into(),
            _ => "AUTO".into(),
        },
        5 => "ACRO".into(),
        6 => "OFFBOARD".into(),
        7 => "STABILIZED".into(),
        8 => "RATTITUDE".into(),
        n => format!("main mode {n}"),
    }
}

/// MAV_CMD_DO_SET_MODE for PX4, which takes the main and sub mode of a
/// HEARTBEAT custom mode as param2 and param3 (not the packed number).
pub fn do_set_px4_mode(target: Identity, custom_mode: u32) -> MavMessage {
    command_long(
        target,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
            ((custom_mode >> 16) & 0xff) as f32,
            ((custom_mode >> 24) & 0xff) as f32,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

/// An RC_CHANNELS_OVERRIDE value meaning "leave this channel alone"
/// (every channel).
pub const RC_IGNORE: u16 = u16::MAX;
/// RC_CHANNELS_OVERRIDE's "release to the RC receiver" on channels 1–8.
pub const RC_RELEASE_LOW: u16 = 0;
/// RC_CHANNELS_OVERRIDE's "release to the RC receiver" on channels 9–18
/// (where 0 means "ignore", like `u16::MAX`).
pub const RC_RELEASE_HIGH: u16 = u16::MAX - 1;

/// A MAVLink parameter id: 1 to 16 characters of `A-Z a-z 0-9 _`, as the
/// 16-byte `param_id` field carries it (NUL-terminated only when shorter).
/// A name is checked once here, so a builder can never send one the
/// autopilot would truncate or misread.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParamId {
    bytes: [u8; PARAM_ID_MAX_LEN],
    len: u8,
}

const fn is_param_char(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

impl ParamId {
    /// A parameter id known at compile time, for `const`s such as
    /// [`params::MOT_THST_HOVER`]. Used in a `const` item, an invalid name is
    /// a compile error; runtime names go through [`ParamId::new`].
    pub const fn known(name: &'static str) -> Self {
        match Self::parse(name.as_bytes()) {
            Some(id) => id,
            None => panic!("invalid MAVLink parameter id"),
        }
    }

    /// Checks and wraps a runtime name.
    pub fn new(name: &str) -> Result<Self, BuildError> {
        Self::parse(name.as_bytes()).ok_or_else(|| BuildError::InvalidParamId(name.to_string()))
    }

    /// The id in a received `param_id` field: the bytes up to the first NUL
    /// (or all 16). `None` if they are not a valid id.
    pub fn from_wire(field: &CharArray<PARAM_ID_MAX_LEN>) -> Option<Self> {
        let raw: &[u8; PARAM_ID_MAX_LEN] = field;
        let len = raw.iter().position(|&b| b == 0).unwrap_or(PARAM_ID_MAX_LEN);
        Self::parse(&raw[..len])
    }

    const fn parse(name: &[u8]) -> Option<Self> {
        if name.is_empty() || name.len() > PARAM_ID_MAX_LEN {
            return None;
        }
        let mut bytes = [0u8; PARAM_ID_MAX_LEN];
        let mut i = 0;
        while i < name.len() {
            if !is_param_char(name[i]) {
                return None;
            }
            bytes[i] = name[i];
            i += 1;
        }
        Some(Self {
            bytes,
            len: name.len() as u8,
        })
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        // Only ASCII bytes are ever stored.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }

    /// The `param_id` field to send.
    pub fn to_wire(&self) -> CharArray<PARAM_ID_MAX_LEN> {
        CharArray::new(self.bytes)
    }
}

impl std::fmt::Debug for ParamId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ParamId({})", self.as_str())
    }
}

impl std::fmt::Display for ParamId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for ParamId {
    type Err = BuildError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::new(s)
    }
}

/// Parameter names socpilot reads or writes on the autopilots it knows.
pub mod params {
    use super::ParamId;

    /// ArduPilot's hover throttle (0.2–0.8), the feed-forward of its
    /// altitude controllers; socpilot's feed-forward mode writes it.
    pub const MOT_THST_HOVER: ParamId = ParamId::known("MOT_THST_HOVER");
    /// ArduPilot's hover-throttle learner (0 off, 1 learn, 2 learn and save):
    /// it would fight socpilot's feed-forward writes.
    pub const MOT_HOVER_LEARN: ParamId = ParamId::known("MOT_HOVER_LEARN");
    /// ArduPilot's voltage compensation, upper voltage (0 = off).
    pub const MOT_BAT_VOLT_MAX: ParamId = ParamId::known("MOT_BAT_VOLT_MAX");
    /// ArduPilot's voltage compensation, lower voltage.
    pub const MOT_BAT_VOLT_MIN: ParamId = ParamId::known("MOT_BAT_VOLT_MIN");
    /// PX4's thrust scaling by battery voltage (0 off, 1 on).
    pub const MC_BAT_SCALE_EN: ParamId = ParamId::known("MC_BAT_SCALE_EN");
    /// PX4's hover thrust (0.1–0.8).
    pub const MPC_THR_HOVER: ParamId = ParamId::known("MPC_THR_HOVER");
    /// ArduPilot's guided-mode options; bit 3 (8) makes SET_ATTITUDE_TARGET
    /// thrust a thrust rather than a climb rate.
    pub const GUID_OPTIONS: ParamId = ParamId::known("GUID_OPTIONS");
    /// ArduPilot's guided-mode set-point timeout, seconds.
    pub const GUID_TIMEOUT: ParamId = ParamId::known("GUID_TIMEOUT");
    /// PX4's offboard loss timeout, s: how long OFFBOARD flies the last
    /// set-point before its failsafe.
    pub const COM_OF_LOSS_T: ParamId = ParamId::known("COM_OF_LOSS_T");
    /// PX4's remaining-flight-time failsafe action (0 none, 1 warn, 3
    /// return): PX4 ignores socpilot's time remaining, so anything but 0
    /// acts on a time of zero.
    pub const COM_FLTT_LOW_ACT: ParamId = ParamId::known("COM_FLTT_LOW_ACT");
    /// PX4's battery 1 source (0 power module, 1 external: MAVLink
    /// BATTERY_STATUS, i.e. socpilot).
    pub const BAT1_SOURCE: ParamId = ParamId::known("BAT1_SOURCE");
    /// ArduPilot's RC override timeout, seconds.
    pub const RC_OVERRIDE_TIME: ParamId = ParamId::known("RC_OVERRIDE_TIME");
    /// ArduPilot's throttle channel.
    pub const RCMAP_THROTTLE: ParamId = ParamId::known("RCMAP_THROTTLE");
    /// ArduPilot's ground-station system id: RC overrides are accepted only
    /// from it.
    pub const SYSID_MYGCS: ParamId = ParamId::known("SYSID_MYGCS");
}

/// GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is a thrust, not a
/// climb rate.
pub const GUID_OPTIONS_THRUST_AS_THRUST: u32 = 1 << 3;

/// ArduCopter's flight modes, as HEARTBEAT and DO_SET_MODE carry them in
/// `custom_mode` (only the ones socpilot and the fake autopilot use).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CopterMode {
    /// Manual throttle, self-levelling: where an RC throttle override flies.
    Stabilize,
    /// The autopilot holds altitude with its own loop.
    AltHold,
    /// Guided (needs a position estimate on a real vehicle).
    Guided,
    /// Guided without GPS: SET_ATTITUDE_TARGET attitude and thrust.
    GuidedNoGps,
}

impl CopterMode {
    /// Every mode, for tables and tests.
    pub const ALL: [Self; 4] = [
        Self::Stabilize,
        Self::AltHold,
        Self::Guided,
        Self::GuidedNoGps,
    ];

    /// ArduCopter's number for the mode.
    pub const fn custom_mode(self) -> u32 {
        match self {
            Self::Stabilize => 0,
            Self::AltHold => 2,
            Self::Guided => 4,
            Self::GuidedNoGps => 20,
        }
    }

    /// The mode with ArduCopter number `n`, if it is one of these.
    pub fn from_custom_mode(n: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.custom_mode() == n)
    }

    /// ArduCopter's name for the mode.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Stabilize => "STABILIZE",
            Self::AltHold => "ALT_HOLD",
            Self::Guided => "GUIDED",
            Self::GuidedNoGps => "GUIDED_NOGPS",
        }
    }

    /// Whether SET_ATTITUDE_TARGET is honoured in this mode.
    pub const fn is_guided(self) -> bool {
        matches!(self, Self::Guided | Self::GuidedNoGps)
    }
}

impl std::fmt::Display for CopterMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What SET_ATTITUDE_TARGET asks of the attitude while socpilot commands
/// only thrust.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AttitudeHold {
    /// Hold this attitude quaternion (w, x, y, z); body rates ignored.
    Quaternion([f32; 4]),
    /// Attitude ignored, zero body rates commanded: the vehicle keeps the
    /// attitude and heading it has (ArduPilot 4.1+, PX4).
    ZeroRates,
}

impl AttitudeHold {
    /// Level, heading `yaw_rad` (the vehicle's own, so it does not turn).
    pub fn level(yaw_rad: f32) -> Self {
        let half = if yaw_rad.is_finite() {
            yaw_rad / 2.0
        } else {
            0.0
        };
        Self::Quaternion([half.cos(), 0.0, 0.0, half.sin()])
    }
}

/// SET_ATTITUDE_TARGET carrying `thrust` (0–1) and the attitude `hold`.
/// `time_boot_ms` is the sender's own boot time, as the field asks.
pub fn attitude_thrust(
    target: Identity,
    time_boot_ms: u32,
    thrust: f32,
    hold: AttitudeHold,
) -> Result<MavMessage, BuildError> {
    if !thrust.is_finite() {
        return Err(BuildError::NotFinite {
            what: "thrust",
            value: f64::from(thrust),
        });
    }
    let rates_ignored = AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE;
    let (q, type_mask) = match hold {
        AttitudeHold::Quaternion(q) if q.iter().all(|c| c.is_finite()) => (q, rates_ignored),
        AttitudeHold::Quaternion(_) => {
            return Err(BuildError::NotFinite {
                what: "attitude quaternion component",
                value: f64::NAN,
            });
        }
        AttitudeHold::ZeroRates => (
            [1.0, 0.0, 0.0, 0.0],
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        ),
    };
    Ok(MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q,
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: thrust.clamp(0.0, 1.0),
        target_system: target.system.get(),
        target_component: target.component.get(),
        type_mask,
        thrust_body: [0.0; 3],
    }))
}

/// PARAM_SET of `id` to `value` as MAV_PARAM_TYPE_REAL32. The autopilot
/// answers with a PARAM_VALUE echo (the new value, or the old one if it
/// refused), which is the only confirmation the protocol has.
pub fn param_set(target: Identity, id: &ParamId, value: f32) -> Result<MavMessage, BuildError> {
    if !value.is_finite() {
        return Err(BuildError::NotFinite {
            what: "parameter value",
            value: f64::from(value),
        });
    }
    Ok(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: target.system.get(),
        target_component: target.component.get(),
        param_id: id.to_wire(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }))
}

/// PARAM_REQUEST_READ of `id` by name (index −1).
pub fn param_request_read(target: Identity, id: &ParamId) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: target.system.get(),
        target_component: target.component.get(),
        param_id: id.to_wire(),
    })
}

/// PARAM_REQUEST_LIST: every parameter, one PARAM_VALUE each.
pub fn param_request_list(target: Identity) -> MavMessage {
    MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: target.system.get(),
        target_component: target.component.get(),
    })
}

/// How an autopilot puts an integer parameter in the protocol's float
/// field: ArduPilot converts it (C cast: 3 is sent as 3.0), PX4 copies
/// its bytes (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE: INT32 3 is
/// the float whose bits are 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamEncoding {
    CCast,
    Bytewise,
}

/// The value of a PARAM_VALUE (or PARAM_SET) field, decoded as `encoding`
/// and `param_type` say. REAL32, and every type under the C cast, is the
/// float as it is.
pub fn param_value_decoded(value: f32, param_type: MavParamType, encoding: ParamEncoding) -> f64 {
    use MavParamType as T;
    if encoding == ParamEncoding::CCast {
        return f64::from(value);
    }
    let bits = value.to_bits();
    match param_type {
        T::MAV_PARAM_TYPE_UINT8 => f64::from(bits as u8),
        T::MAV_PARAM_TYPE_INT8 => f64::from(bits as u8 as i8),
        T::MAV_PARAM_TYPE_UINT16 => f64::from(bits as u16),
        T::MAV_PARAM_TYPE_INT16 => f64::from(bits as u16 as i16),
        T::MAV_PARAM_TYPE_UINT32 => f64::from(bits),
        T::MAV_PARAM_TYPE_INT32 => f64::from(bits as i32),
        _ => f64::from(value),
    }
}

/// `value` of type `param_type` in the protocol's float field, encoded as
/// `encoding` (the inverse of [`param_value_decoded`] for whole numbers
/// in the type's range).
pub fn param_value_encoded(value: f64, param_type: MavParamType, encoding: ParamEncoding) -> f32 {
    use MavParamType as T;
    if encoding == ParamEncoding::CCast {
        return value as f32;
    }
    let bits = match param_type {
        T::MAV_PARAM_TYPE_UINT8 => u32::from(value as u8),
        T::MAV_PARAM_TYPE_INT8 => u32::from(value as i8 as u8),
        T::MAV_PARAM_TYPE_UINT16 => u32::from(value as u16),
        T::MAV_PARAM_TYPE_INT16 => u32::from(value as i16 as u16),
        T::MAV_PARAM_TYPE_UINT32 => value as u32,
        T::MAV_PARAM_TYPE_INT32 => value as i32 as u32,
        _ => return value as f32,
    };
    f32::from_bits(bits)
}

/// The parameter a PARAM_VALUE reports, if it is one: id (None if the
/// name is not a valid id) and value.
pub fn param_value(msg: &MavMessage) -> Option<(Option<ParamId>, &PARAM_VALUE_DATA)> {
    match msg {
        MavMessage::PARAM_VALUE(v) => Some((ParamId::from_wire(&v.param_id), v)),
        _ => None,
    }
}

/// Whether RC_CHANNELS_OVERRIDE carries `channel` (1 to [`RC_CHANNEL_MAX`]).
pub fn is_rc_channel(channel: u8) -> bool {
    (1..=RC_CHANNEL_MAX).contains(&channel)
}

fn check_channel(channel: u8) -> Result<(), BuildError> {
    if is_rc_channel(channel) {
        Ok(())
    } else {
        Err(BuildError::InvalidRcChannel(channel))
    }
}

/// RC_CHANNELS_OVERRIDE with `value` on `channel` and [`RC_IGNORE`] on every
/// other channel. No check on `value`: the two public builders below do it.
fn rc_channels(target: Identity, channel: u8, value: u16) -> MavMessage {
    let mut ch = [RC_IGNORE; RC_CHANNEL_MAX as usize];
    ch[usize::from(channel - 1)] = value;
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        chan1_raw: ch[0],
        chan2_raw: ch[1],
        chan3_raw: ch[2],
        chan4_raw: ch[3],
        chan5_raw: ch[4],
        chan6_raw: ch[5],
        chan7_raw: ch[6],
        chan8_raw: ch[7],
        target_system: target.system.get(),
        target_component: target.component.get(),
        chan9_raw: ch[8],
        chan10_raw: ch[9],
        chan11_raw: ch[10],
        chan12_raw: ch[11],
        chan13_raw: ch[12],
        chan14_raw: ch[13],
        chan15_raw: ch[14],
        chan16_raw: ch[15],
        chan17_raw: ch[16],
        chan18_raw: ch[17],
    })
}

/// The 18 channel values of an RC_CHANNELS_OVERRIDE, channel 1 first.
pub fn rc_channel_values(m: &RC_CHANNELS_OVERRIDE_DATA) -> [u16; RC_CHANNEL_MAX as usize] {
    [
        m.chan1_raw,
        m.chan2_raw,
        m.chan3_raw,
        m.chan4_raw,
        m.chan5_raw,
        m.chan6_raw,
        m.chan7_raw,
        m.chan8_raw,
        m.chan9_raw,
        m.chan10_raw,
        m.chan11_raw,
        m.chan12_raw,
        m.chan13_raw,
        m.chan14_raw,
        m.chan15_raw,
        m.chan16_raw,
        m.chan17_raw,
        m.chan18_raw,
    ]
}

/// RC_CHANNELS_OVERRIDE of the throttle `channel` to `pwm_us`, every other
/// channel "ignore" (never 0, which would release the pilot's sticks).
pub fn rc_throttle(target: Identity, channel: u8, pwm_us: u16) -> Result<MavMessage, BuildError> {
    check_channel(channel)?;
    let range = (PWM_FLOOR_MS * 1000.0) as u16..=(PWM_CEILING_MS * 1000.0) as u16;
    if !range.contains(&pwm_us) {
        return Err(BuildError::InvalidPwm(pwm_us));
    }
    Ok(rc_channels(target, channel, pwm_us))
}

/// RC_CHANNELS_OVERRIDE that hands `channel` back to the RC receiver
/// (0 on channels 1–8, `u16::MAX − 1` on 9–18), every other channel
/// "ignore".
pub fn rc_release(target: Identity, channel: u8) -> Result<MavMessage, BuildError> {
    check_channel(channel)?;
    let release = if channel <= 8 {
        RC_RELEASE_LOW
    } else {
        RC_RELEASE_HIGH
    };
    Ok(rc_channels(target, channel, release))
}

/// COMMAND_LONG of `command` with `params` (param1 first), confirmation 0.
pub fn command_long(target: Identity, command: MavCmd, params: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system: target.system.get(),
        target_component: target.component.get(),
        confirmation: 0,
    })
}

/// The interval MAV_CMD_SET_MESSAGE_INTERVAL asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageInterval {
    /// Back to the autopilot's default rate (param2 = 0).
    Default,
    /// Stop the stream (param2 = −1).
    Disabled,
    /// One message per period (param2 in µs, at least 1 µs).
    Every(Duration),
}

impl MessageInterval {
    /// Param2 of the command, µs.
    pub fn as_param(self) -> f32 {
        match self {
            Self::Default => 0.0,
            Self::Disabled => -1.0,
            Self::Every(d) => (d.as_micros().clamp(1, i32::MAX as u128)) as f32,
        }
    }

    /// The interval a param2 asks for: 0 default, negative disabled,
    /// otherwise µs. `None` for a non-finite value.
    pub fn from_param(param: f32) -> Option<Self> {
        if !param.is_finite() {
            None
        } else if param < 0.0 {
            Some(Self::Disabled)
        } else if param < 1.0 {
            Some(Self::Default)
        } else {
            Some(Self::Every(Duration::from_micros(param as u64)))
        }
    }
}

/// MAV_CMD_SET_MESSAGE_INTERVAL: stream `message_id` at `interval`, to the
/// requester (param7 = 0).
pub fn set_message_interval(
    target: Identity,
    message_id: u32,
    interval: MessageInterval,
) -> MavMessage {
    command_long(
        target,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [
            message_id as f32,
            interval.as_param(),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

/// MAV_CMD_REQUEST_MESSAGE: send `message_id` once.
pub fn request_message(target: Identity, message_id: u32) -> MavMessage {
    command_long(
        target,
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [message_id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// What MAV_CMD_COMPONENT_ARM_DISARM asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmAction {
    Arm,
    /// Disarm, which ArduPilot refuses while it thinks it is flying.
    Disarm,
    /// Disarm even in flight (param2 = 21196): the motors stop.
    ForceDisarm,
}

/// MAV_CMD_COMPONENT_ARM_DISARM.
pub fn arm_disarm(target: Identity, action: ArmAction) -> MavMessage {
    let (arm, force) = match action {
        ArmAction::Arm => (1.0, 0.0),
        ArmAction::Disarm => (0.0, 0.0),
        ArmAction::ForceDisarm => (0.0, FORCE_ARM_DISARM_MAGIC),
    };
    command_long(
        target,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [arm, force, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_DO_SET_MODE to `custom_mode` (base mode: custom mode enabled).
pub fn do_set_mode(target: Identity, custom_mode: u32) -> MavMessage {
    command_long(
        target,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
            custom_mode as f32,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
}

/// The HEARTBEAT of a component that is not a flight controller (socpilot's
/// onboard computer and battery): MAV_AUTOPILOT_INVALID, no mode flags,
/// MAV_STATE_ACTIVE.
pub fn component_heartbeat(mavtype: MavType) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: MAVLINK_VERSION,
    })
}

/// NAMED_VALUE_FLOAT name of socpilot's hover feed-forward to its
/// ArduPilot script (0: the vehicle's own value back).
pub const HOVER_BRIDGE_NAME: &str = "SOCP_HOVER";
/// NAMED_VALUE_FLOAT name of the script's report of the hover value flying.
pub const HOVER_BRIDGE_REPORT: &str = "SOCP_HOVA";

/// The hover feed-forward for socpilot's ArduPilot script: `value` the
/// MOT_THST_HOVER to fly with, 0 to give the vehicle its own back.
pub fn hover_bridge(time_boot_ms: u32, value: f32) -> Result<MavMessage, BuildError> {
    if !value.is_finite() || value < 0.0 {
        return Err(BuildError::NotFinite {
            what: "hover feed-forward",
            value: f64::from(value),
        });
    }
    Ok(super::telemetry::named_float(
        time_boot_ms,
        HOVER_BRIDGE_NAME,
        value,
    ))
}

/// A NAMED_VALUE_FLOAT's name, its trailing NULs cut; None unless ASCII.
pub fn named_float_name(m: &mavlink::dialects::common::NAMED_VALUE_FLOAT_DATA) -> Option<String> {
    let bytes: &[u8] = &m.name[..];
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    let name = &bytes[..end];
    name.is_ascii()
        .then(|| String::from_utf8_lossy(name).into_owned())
}

/// What the link needs to turn a pipeline [`Command`] into a message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandContext {
    /// The autopilot.
    pub target: Identity,
    /// The hover-thrust parameter `Command::HoverThrustParam` writes
    /// (per autopilot flavour, or configured).
    pub hover_param: ParamId,
    /// How `Command::HoverThrustParam` reaches the autopilot.
    pub hover_via: crate::control::FeedforwardVia,
    /// The sender's boot time, for SET_ATTITUDE_TARGET.
    pub time_boot_ms: u32,
    /// The attitude SET_ATTITUDE_TARGET asks for alongside the thrust.
    pub attitude: AttitudeHold,
}

/// The message for one pipeline command: SET_ATTITUDE_TARGET thrust,
/// PARAM_SET of the hover parameter, or RC_CHANNELS_OVERRIDE of the
/// throttle channel.
pub fn command_message(cmd: &Command, ctx: &CommandContext) -> Result<MavMessage, BuildError> {
    match *cmd {
        Command::AttitudeThrust { thrust } => {
            attitude_thrust(ctx.target, ctx.time_boot_ms, thrust, ctx.attitude)
        }
        Command::HoverThrustParam { value } => match ctx.hover_via {
            crate::control::FeedforwardVia::Bridge => hover_bridge(ctx.time_boot_ms, value),
            crate::control::FeedforwardVia::ParamSet => {
                param_set(ctx.target, &ctx.hover_param, value)
            }
        },
        Command::RcThrottle { channel, pwm_us } => rc_throttle(ctx.target, channel, pwm_us),
    }
}

/// The pack temperature in an autopilot's BATTERY_STATUS (cdegC; INT16_MAX
/// is unknown).
pub fn battery_status_temperature(
    b: &mavlink::dialects::common::BATTERY_STATUS_DATA,
) -> Option<crate::units::Celsius> {
    (b.temperature != i16::MAX).then(|| crate::units::Celsius(f64::from(b.temperature) / 100.0))
}

/// The pack voltage and current an autopilot's BATTERY_STATUS carries, V
/// and A; None where it says "unknown". The voltage is the sum of
/// `voltages[]` up to the first UINT16_MAX, then of `voltages_ext` up to
/// the first 0 (cells 11–14): a battery monitor without cell voltages puts
/// the total in the first entries, split in parts of at most 65.534 V
/// (ArduPilot's GCS_MAVLINK::send_battery_status), so the sum is the pack
/// either way.
pub fn battery_status_reading(
    b: &mavlink::dialects::common::BATTERY_STATUS_DATA,
) -> (Option<f64>, Option<f64>) {
    let mut mv: u64 = 0;
    let mut any = false;
    let mut ended = false;
    for &c in b.voltages.iter() {
        if c == u16::MAX {
            ended = true;
            break;
        }
        mv += u64::from(c);
        any = true;
    }
    if !ended {
        for &c in b.voltages_ext.iter() {
            if c == 0 || c == u16::MAX {
                break;
            }
            mv += u64::from(c);
        }
    }
    let volts = (any && mv > 0).then_some(mv as f64 / 1000.0);
    let amps = (b.current_battery >= 0).then_some(f64::from(b.current_battery) / 100.0);
    (volts, amps)
}

/// The first battery's voltage and current in SYS_STATUS, V and A; None
/// where it says "unknown" (UINT16_MAX, −1).
pub fn sys_status_reading(
    s: &mavlink::dialects::common::SYS_STATUS_DATA,
) -> (Option<f64>, Option<f64>) {
    let volts = (s.voltage_battery != u16::MAX).then_some(f64::from(s.voltage_battery) / 1000.0);
    let amps = (s.current_battery >= 0).then_some(f64::from(s.current_battery) / 100.0);
    (volts, amps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::ids::{ComponentId, SystemId};
    use mavlink::{MavHeader, MavlinkReader, MavlinkVersion, Message};

    /// Cell voltages, a total split over the first entries (no cell
    /// monitoring, a pack above 65.5 V), extension cells, and "unknown".
    #[test]
    fn integer_parameters_round_trip_in_both_encodings() {
        use MavParamType as T;
        for (t, v) in [
            (T::MAV_PARAM_TYPE_INT32, -1.0),
            (T::MAV_PARAM_TYPE_INT32, 3.0),
            (T::MAV_PARAM_TYPE_INT8, -5.0),
            (T::MAV_PARAM_TYPE_UINT8, 200.0),
            (T::MAV_PARAM_TYPE_INT16, -300.0),
            (T::MAV_PARAM_TYPE_UINT32, 70_000.0),
            (T::MAV_PARAM_TYPE_REAL32, 0.25),
        ] {
            for e in [ParamEncoding::CCast, ParamEncoding::Bytewise] {
                let wire = param_value_encoded(v, t, e);
                assert_eq!(param_value_decoded(wire, t, e), v, "{t:?} {e:?}");
            }
        }
        // PX4's INT32 3 is not the float 3.
        let wire = param_value_encoded(3.0, T::MAV_PARAM_TYPE_INT32, ParamEncoding::Bytewise);
        assert_eq!(wire.to_bits(), 3);
    }

    #[test]
    fn battery_status_readings_sum_the_cells() {
        let mut b = mavlink::dialects::common::BATTERY_STATUS_DATA {
            voltages: [u16::MAX; 10],
            current_battery: 1234,
            ..Default::default()
        };
        b.voltages[..4].copy_from_slice(&[4100, 4110, 4090, 4100]);
        assert_eq!(battery_status_reading(&b), (Some(16.4), Some(12.34)));
        // ArduPilot without cell monitoring: the total, in parts.
        b.voltages = [u16::MAX; 10];
        b.voltages[0] = 65534;
        b.voltages[1] = 10466;
        assert_eq!(battery_status_reading(&b).0, Some(76.0));
        // Fourteen cells: ten, then four in voltages_ext.
        b.voltages = [3700; 10];
        b.voltages_ext = [3700, 3700, 3700, 3700];
        assert!((battery_status_reading(&b).0.unwrap() - 51.8).abs() < 1e-9);
        b.voltages_ext = [3700, 3700, 0, 0];
        assert!((battery_status_reading(&b).0.unwrap() - 44.4).abs() < 1e-9);
        // Unknown voltage and current.
        b.voltages = [u16::MAX; 10];
        b.current_battery = -1;
        assert_eq!(battery_status_reading(&b), (None, None));
        let mut s = mavlink::dialects::common::SYS_STATUS_DATA {
            voltage_battery: 15_200,
            current_battery: 2_550,
            ..Default::default()
        };
        assert_eq!(sys_status_reading(&s), (Some(15.2), Some(25.5)));
        s.voltage_battery = u16::MAX;
        s.current_battery = -1;
        assert_eq!(sys_status_reading(&s), (None, None));
    }

    const AP: Identity = Identity::new(SystemId(1), ComponentId::AUTOPILOT);
    const ME: Identity = Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER);

    /// Encodes `msg` as a MAVLink 2 frame from ME and parses it back, as the
    /// autopilot would see it.
    fn round_trip(msg: &MavMessage) -> (MavHeader, MavMessage) {
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(&mut bytes, ME.header(), msg).unwrap();
        let mut reader = MavlinkReader::new(bytes.as_slice());
        reader
            .read_message::<MavMessage>(MavlinkVersion::V2)
            .unwrap()
    }

    fn ctx() -> CommandContext {
        CommandContext {
            target: AP,
            hover_param: params::MOT_THST_HOVER,
            hover_via: crate::control::FeedforwardVia::ParamSet,
            time_boot_ms: 1234,
            attitude: AttitudeHold::level(0.0),
        }
    }

    #[test]
    fn param_ids_are_checked() {
        assert_eq!(params::MOT_THST_HOVER.as_str(), "MOT_THST_HOVER");
        assert!(ParamId::new("MC_BAT_SCALE_EN").is_ok());
        assert!(ParamId::new("ABCDEFGHIJKLMNOP").is_ok()); // 16: fills the field
        for bad in ["", "ABCDEFGHIJKLMNOPQ", "MOT THST", "MOT-THST", "MÖT"] {
            assert_eq!(
                ParamId::new(bad),
                Err(BuildError::InvalidParamId(bad.to_string())),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn param_id_wire_form_round_trips_at_full_length() {
        let id = ParamId::new("ABCDEFGHIJKLMNOP").unwrap();
        let wire = id.to_wire();
        assert!(wire.iter().all(|&b| b != 0), "no room for a NUL");
        assert_eq!(ParamId::from_wire(&wire), Some(id));
        let short = params::GUID_OPTIONS.to_wire();
        assert_eq!(ParamId::from_wire(&short), Some(params::GUID_OPTIONS));
        let garbage = CharArray::new([0xFFu8; 16]);
        assert_eq!(ParamId::from_wire(&garbage), None);
        assert_eq!(ParamId::from_wire(&CharArray::new([0u8; 16])), None);
    }

    #[test]
    fn attitude_thrust_levels_and_ignores_rates() {
        let msg = command_message(&Command::AttitudeThrust { thrust: 0.42 }, &ctx()).unwrap();
        let (header, back) = round_trip(&msg);
        assert_eq!((header.system_id, header.component_id), (1, 191));
        let MavMessage::SET_ATTITUDE_TARGET(m) = back else {
            panic!("{back:?}")
        };
        assert_eq!(m.thrust, 0.42);
        assert_eq!((m.target_system, m.target_component), (1, 1));
        assert_eq!(m.time_boot_ms, 1234);
        assert_eq!(m.q, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(
            m.type_mask.bits(),
            0b0000_0111,
            "rates ignored, attitude and thrust used"
        );
    }

    #[test]
    fn attitude_hold_variants() {
        let q = match AttitudeHold::level(std::f32::consts::PI) {
            AttitudeHold::Quaternion(q) => q,
            other => panic!("{other:?}"),
        };
        assert!(q[0].abs() < 1e-6 && (q[3] - 1.0).abs() < 1e-6, "{q:?}");
        let MavMessage::SET_ATTITUDE_TARGET(m) =
            attitude_thrust(AP, 0, 0.5, AttitudeHold::ZeroRates).unwrap()
        else {
            panic!()
        };
        assert_eq!(m.type_mask.bits(), 128, "attitude ignored, zero rates used");
        assert_eq!(
            (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate),
            (0.0, 0.0, 0.0)
        );
        // Out of range is clamped, NaN refused.
        let MavMessage::SET_ATTITUDE_TARGET(m) =
            attitude_thrust(AP, 0, 1.5, AttitudeHold::ZeroRates).unwrap()
        else {
            panic!()
        };
        assert_eq!(m.thrust, 1.0);
        assert!(attitude_thrust(AP, 0, f32::NAN, AttitudeHold::ZeroRates).is_err());
        assert!(attitude_thrust(AP, 0, 0.5, AttitudeHold::Quaternion([f32::NAN; 4])).is_err());
    }

    #[test]
    fn hover_param_is_a_real32_param_set_to_the_autopilot() {
        let msg = command_message(&Command::HoverThrustParam { value: 0.55 }, &ctx()).unwrap();
        let MavMessage::PARAM_SET(m) = round_trip(&msg).1 else {
            panic!()
        };
        assert_eq!(
            ParamId::from_wire(&m.param_id),
            Some(params::MOT_THST_HOVER)
        );
        assert_eq!(m.param_value, 0.55);
        assert_eq!(m.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
        assert_eq!((m.target_system, m.target_component), (1, 1));
        assert!(param_set(AP, &params::MOT_THST_HOVER, f32::INFINITY).is_err());
    }

    #[test]
    fn hover_through_the_bridge_is_a_named_float_never_a_param_set() {
        let ctx = CommandContext {
            hover_via: crate::control::FeedforwardVia::Bridge,
            ..ctx()
        };
        let msg = command_message(&Command::HoverThrustParam { value: 0.55 }, &ctx).unwrap();
        let MavMessage::NAMED_VALUE_FLOAT(m) = round_trip(&msg).1 else {
            panic!("{msg:?}")
        };
        assert_eq!(named_float_name(&m).as_deref(), Some(HOVER_BRIDGE_NAME));
        assert_eq!((m.value, m.time_boot_ms), (0.55, 1234));
        assert!(hover_bridge(0, f32::NAN).is_err());
        assert!(hover_bridge(0, -0.1).is_err());
        assert!(hover_bridge(0, 0.0).is_ok());
    }

    #[test]
    fn rc_throttle_ignores_every_other_channel() {
        let msg = command_message(
            &Command::RcThrottle {
                channel: 3,
                pwm_us: 1580,
            },
            &ctx(),
        )
        .unwrap();
        let MavMessage::RC_CHANNELS_OVERRIDE(m) = round_trip(&msg).1 else {
            panic!()
        };
        let values = rc_channel_values(&m);
        for (i, v) in values.iter().enumerate() {
            let expected = if i == 2 { 1580 } else { u16::MAX };
            assert_eq!(*v, expected, "channel {}", i + 1);
        }
        assert_eq!((m.target_system, m.target_component), (1, 1));
        // The extension channels survive the wire too.
        let MavMessage::RC_CHANNELS_OVERRIDE(m) = round_trip(&rc_throttle(AP, 18, 1500).unwrap()).1
        else {
            panic!()
        };
        assert_eq!(m.chan18_raw, 1500);
        assert_eq!(m.chan3_raw, u16::MAX);
    }

    #[test]
    fn rc_builders_refuse_reserved_values() {
        assert_eq!(
            rc_throttle(AP, 0, 1500),
            Err(BuildError::InvalidRcChannel(0))
        );
        assert_eq!(
            rc_throttle(AP, 19, 1500),
            Err(BuildError::InvalidRcChannel(19))
        );
        for pwm in [0, 799, 2201, u16::MAX - 1, u16::MAX] {
            assert_eq!(rc_throttle(AP, 3, pwm), Err(BuildError::InvalidPwm(pwm)));
        }
    }

    #[test]
    fn rc_release_uses_the_channel_bank_convention() {
        let MavMessage::RC_CHANNELS_OVERRIDE(m) = rc_release(AP, 3).unwrap() else {
            panic!()
        };
        assert_eq!(m.chan3_raw, 0);
        assert_eq!(m.chan1_raw, u16::MAX);
        let MavMessage::RC_CHANNELS_OVERRIDE(m) = rc_release(AP, 10).unwrap() else {
            panic!()
        };
        assert_eq!(m.chan10_raw, u16::MAX - 1);
        assert_eq!(m.chan3_raw, u16::MAX);
    }

    #[test]
    fn px4_mode_changes_carry_main_and_sub_mode() {
        let MavMessage::COMMAND_LONG(c) = do_set_px4_mode(AP, PX4_ALTCTL_CUSTOM_MODE) else {
            panic!()
        };
        assert_eq!(c.command, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!((c.param1, c.param2, c.param3), (1.0, 2.0, 0.0));
        // AUTO.LOITER: main mode 4, sub mode 3.
        let MavMessage::COMMAND_LONG(c) = do_set_px4_mode(AP, (4 << 16) | (3 << 24)) else {
            panic!()
        };
        assert_eq!((c.param2, c.param3), (4.0, 3.0));
        assert_eq!(px4_mode_name(PX4_OFFBOARD_CUSTOM_MODE), "OFFBOARD");
        assert_eq!(px4_mode_name(PX4_ALTCTL_CUSTOM_MODE), "ALTCTL");
        assert_eq!(px4_mode_name(42 << 16), "main mode 42");
        assert_eq!(px4_mode_name(PX4_AUTO_LOITER_CUSTOM_MODE), "AUTO.LOITER");
        assert_eq!(px4_mode_name(PX4_AUTO_TAKEOFF_CUSTOM_MODE), "AUTO.TAKEOFF");
        assert_eq!(px4_mode_name(4 << 16), "AUTO");
    }

    #[test]
    fn command_long_builders() {
        let MavMessage::COMMAND_LONG(c) = round_trip(&set_message_interval(
            AP,
            33,
            MessageInterval::Every(Duration::from_millis(50)),
        ))
        .1
        else {
            panic!()
        };
        assert_eq!(c.command, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL);
        assert_eq!((c.param1, c.param2, c.param7), (33.0, 50_000.0, 0.0));
        assert_eq!((c.target_system, c.target_component), (1, 1));
        assert_eq!(MessageInterval::Disabled.as_param(), -1.0);
        assert_eq!(MessageInterval::Default.as_param(), 0.0);
        assert_eq!(
            MessageInterval::from_param(50_000.0),
            Some(MessageInterval::Every(Duration::from_millis(50)))
        );
        assert_eq!(
            MessageInterval::from_param(-1.0),
            Some(MessageInterval::Disabled)
        );
        assert_eq!(
            MessageInterval::from_param(0.0),
            Some(MessageInterval::Default)
        );
        assert_eq!(MessageInterval::from_param(f32::NAN), None);

        let MavMessage::COMMAND_LONG(c) = arm_disarm(AP, ArmAction::Arm) else {
            panic!()
        };
        assert_eq!(
            (c.command, c.param1, c.param2),
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
        );
        let MavMessage::COMMAND_LONG(c) = arm_disarm(AP, ArmAction::ForceDisarm) else {
            panic!()
        };
        assert_eq!((c.param1, c.param2), (0.0, 21196.0));

        let MavMessage::COMMAND_LONG(c) = do_set_mode(AP, CopterMode::GuidedNoGps.custom_mode())
        else {
            panic!()
        };
        assert_eq!(
            (c.command, c.param1, c.param2),
            (MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 20.0)
        );

        let MavMessage::COMMAND_LONG(c) = request_message(AP, 147) else {
            panic!()
        };
        assert_eq!(
            (c.command, c.param1),
            (MavCmd::MAV_CMD_REQUEST_MESSAGE, 147.0)
        );
    }

    #[test]
    fn param_requests() {
        let MavMessage::PARAM_REQUEST_READ(r) =
            round_trip(&param_request_read(AP, &params::MOT_BAT_VOLT_MAX)).1
        else {
            panic!()
        };
        assert_eq!(r.param_index, -1);
        assert_eq!(
            ParamId::from_wire(&r.param_id),
            Some(params::MOT_BAT_VOLT_MAX)
        );
        let list = param_request_list(AP);
        assert_eq!(list.target_system_id(), Some(1));
        assert_eq!(list.target_component_id(), Some(1));
    }

    #[test]
    fn component_heartbeat_is_not_an_autopilot() {
        let MavMessage::HEARTBEAT(h) =
            round_trip(&component_heartbeat(MavType::MAV_TYPE_BATTERY)).1
        else {
            panic!()
        };
        assert_eq!(h.mavtype, MavType::MAV_TYPE_BATTERY);
        assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
        assert_eq!(h.base_mode, MavModeFlag::empty());
        assert_eq!(h.mavlink_version, 3);
    }

    #[test]
    fn copter_modes() {
        for m in CopterMode::ALL {
            assert_eq!(CopterMode::from_custom_mode(m.custom_mode()), Some(m));
        }
        assert_eq!(CopterMode::GuidedNoGps.custom_mode(), 20);
        assert_eq!(CopterMode::from_custom_mode(3), None);
        assert!(CopterMode::Guided.is_guided() && !CopterMode::AltHold.is_guided());
    }
}
