//! `--params-file`: the recommended values in the autopilot's own
//! parameter-file format, for the ground station to load (socpilot itself
//! never writes a parameter). Only parameters with a finding that one
//! value fixes, and only those the autopilot has (a missing one cannot be
//! set), each after a comment saying why.
//!
//! - ArduPilot: Mission Planner's `.param`, `NAME,VALUE` a line, `#`
//!   comments.
//! - PX4: QGroundControl's `.params`, tab-separated `vehicle-id
//!   component-id name value type` under its `# Onboard parameters for
//!   Vehicle N` header, the type a MAV_PARAM_TYPE code (6 INT32, 9 REAL32).

use std::collections::BTreeMap;

use mavlink::dialects::common::MavParamType;

use super::rules::{Facts, Finding, ParamValue, Severity, number};
use crate::link::messages::ParamId;
use crate::link::tracker::Flavour;

/// The findings a parameter file sets: not OK, one value fixes them, and
/// the autopilot has the parameter.
fn settable<'a>(
    findings: &'a [Finding],
    params: &'a BTreeMap<ParamId, ParamValue>,
) -> impl Iterator<Item = (&'a Finding, f64, &'a ParamValue)> {
    findings.iter().filter_map(move |f| {
        let rec = f.recommended.filter(|_| f.severity != Severity::Ok)?;
        let p = ParamId::new(&f.parameter)
            .ok()
            .and_then(|id| params.get(&id))?;
        Some((f, rec, p))
    })
}

/// One comment line: the finding's why, on one line.
fn comment(f: &Finding) -> String {
    let why: String = f.why.split_whitespace().collect::<Vec<_>>().join(" ");
    format!("# {} (was {}): {why}", f.parameter, f.value)
}

/// The parameter file for `facts`' autopilot, in its own format; `None`
/// for an autopilot that is neither ArduPilot nor PX4.
pub fn render(findings: &[Finding], facts: &Facts) -> Option<String> {
    match facts.flavour {
        Flavour::ArduPilot => Some(ardupilot(findings, facts)),
        Flavour::Px4 => Some(px4(findings, facts)),
        Flavour::Other(_) => None,
    }
}

/// Mission Planner's `.param`.
pub fn ardupilot(findings: &[Finding], facts: &Facts) -> String {
    let mut out = format!(
        "# socpilot preflight: recommended values for ArduPilot, system {}\n\
         # Only the parameters with findings; load in Mission Planner (Config > Full \
         Parameter List > Load from file), write, and reboot.\n",
        facts.autopilot.system.get()
    );
    for (f, rec, _) in settable(findings, &facts.params) {
        out.push_str(&comment(f));
        out.push('\n');
        out.push_str(&format!("{},{}\n", f.parameter, number(rec)));
    }
    out
}

/// QGroundControl's `.params`.
pub fn px4(findings: &[Finding], facts: &Facts) -> String {
    let sys = facts.autopilot.system.get();
    let comp = facts.autopilot.component.get();
    let mut out = format!(
        "# Onboard parameters for Vehicle {sys}\n\
         #\n\
         # Stack: PX4 Pro\n\
         # Vehicle: Multi-Rotor\n\
         # Written by socpilot preflight: only the parameters with findings, at the \
         recommended values\n\
         #\n\
         # Vehicle-Id Component-Id Name Value Type\n"
    );
    for (f, rec, p) in settable(findings, &facts.params) {
        let (value, code) = match p.param_type {
            MavParamType::MAV_PARAM_TYPE_REAL32 | MavParamType::MAV_PARAM_TYPE_REAL64 => {
                (format!("{rec:.6}"), p.param_type as u8)
            }
            t => (format!("{}", rec.round() as i64), t as u8),
        };
        out.push_str(&comment(f));
        out.push('\n');
        out.push_str(&format!(
            "{sys}\t{comp}\t{}\t{value}\t{code}\n",
            f.parameter
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::rules::{LinkFacts, Observed};
    use super::*;
    use crate::link::ids::{ComponentId, Identity, SystemId};

    fn finding(name: &str, severity: Severity, recommended: Option<f64>) -> Finding {
        Finding {
            parameter: name.into(),
            value: Observed::Number(3.0),
            wanted: "0".into(),
            recommended,
            why: "because\n   it is".into(),
            severity,
        }
    }

    fn facts(flavour: Flavour) -> Facts {
        let p = |t| ParamValue {
            value: 3.0,
            param_type: t,
        };
        Facts {
            flavour,
            autopilot: Identity::new(SystemId(2), ComponentId::AUTOPILOT),
            params: [
                (
                    ParamId::new("COM_FLTT_LOW_ACT").unwrap(),
                    p(MavParamType::MAV_PARAM_TYPE_INT32),
                ),
                (
                    ParamId::new("COM_OF_LOSS_T").unwrap(),
                    p(MavParamType::MAV_PARAM_TYPE_REAL32),
                ),
                (
                    ParamId::new("BAT1_SOURCE").unwrap(),
                    p(MavParamType::MAV_PARAM_TYPE_INT32),
                ),
            ]
            .into_iter()
            .collect(),
            param_count: Some(3),
            link: LinkFacts::default(),
        }
    }

    fn findings() -> Vec<Finding> {
        vec![
            finding("COM_FLTT_LOW_ACT", Severity::Error, Some(0.0)),
            finding("COM_OF_LOSS_T", Severity::Error, Some(0.5)),
            // OK, nothing to fix; no single value; not on the autopilot.
            finding("BAT1_SOURCE", Severity::Ok, Some(1.0)),
            finding("BAT1_N_CELLS", Severity::Warning, None),
            finding("SOCP_ENABLE", Severity::Error, Some(1.0)),
        ]
    }

    #[test]
    fn qgroundcontrols_format() {
        let text = render(&findings(), &facts(Flavour::Px4)).unwrap();
        assert!(
            text.starts_with("# Onboard parameters for Vehicle 2\n"),
            "{text}"
        );
        let rows: Vec<Vec<&str>> = text
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| l.split('\t').collect())
            .collect();
        assert_eq!(
            rows,
            [
                vec!["2", "1", "COM_FLTT_LOW_ACT", "0", "6"],
                vec!["2", "1", "COM_OF_LOSS_T", "0.500000", "9"],
            ]
        );
        assert!(
            text.contains("# COM_OF_LOSS_T (was 3): because it is\n"),
            "{text}"
        );
    }

    #[test]
    fn mission_planners_format() {
        let text = render(&findings(), &facts(Flavour::ArduPilot)).unwrap();
        let rows: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(rows, ["COM_FLTT_LOW_ACT,0", "COM_OF_LOSS_T,0.5"]);
        let other = Flavour::Other(mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_GENERIC);
        assert_eq!(render(&findings(), &facts(other)), None);
    }
}
