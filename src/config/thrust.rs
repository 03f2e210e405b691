//! The `[thrust]` settings that end up in MAVLink fields, checked against
//! the link's wire format: control knows thrust, not what a message can
//! carry.

use crate::control::ThrustConfig;
use crate::link::ParamId;
use crate::link::messages::{PARAM_ID_MAX_LEN, RC_CHANNEL_MAX, is_rc_channel};
use crate::validate::FieldError;

/// Checks the hover parameter's name and the throttle channel; keys are
/// relative to `[thrust]`.
pub(super) fn check_wire_format(thrust: &ThrustConfig) -> Result<(), FieldError> {
    if let Some(name) = &thrust.feedforward.param_name
        && ParamId::new(name).is_err()
    {
        return Err(FieldError::new(
            "feedforward.param_name",
            format!(
                "{name:?} is not a MAVLink parameter id \
                 (1 to {PARAM_ID_MAX_LEN} characters of A-Z, 0-9, _)"
            ),
        ));
    }
    let channel = thrust.rc.channel;
    if !is_rc_channel(channel) {
        return Err(FieldError::new(
            "rc.channel",
            format!("{channel} is not an RC channel (1 to {RC_CHANNEL_MAX})"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_the_key() {
        let bad = |f: fn(&mut ThrustConfig), key: &str| {
            let mut c = ThrustConfig::default();
            f(&mut c);
            let err = check_wire_format(&c).unwrap_err();
            assert_eq!(err.key, key, "{err}");
        };
        bad(
            |c| c.feedforward.param_name = Some(String::new()),
            "feedforward.param_name",
        );
        bad(
            |c| c.feedforward.param_name = Some("MOT_THST_HOVER_TOO_LONG".into()),
            "feedforward.param_name",
        );
        bad(
            |c| c.feedforward.param_name = Some("MOT THST".into()),
            "feedforward.param_name",
        );
        bad(|c| c.rc.channel = 0, "rc.channel");
        bad(|c| c.rc.channel = 19, "rc.channel");

        let mut c = ThrustConfig::default();
        c.feedforward.param_name = Some("MPC_THR_HOVER".into());
        c.rc.channel = 18;
        check_wire_format(&c).unwrap();
    }
}
