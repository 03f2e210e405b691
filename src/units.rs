//! Unit newtypes for the values that cross module boundaries, so a pack
//! voltage cannot be passed where a current is expected.

use serde::{Deserialize, Serialize};

macro_rules! unit {
    ($(#[$doc:meta])* $name:ident, $suffix:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
        #[serde(transparent)]
        pub struct $name(pub f64);

        impl $name {
            /// The bare number, for arithmetic inside a module.
            pub const fn get(self) -> f64 {
                self.0
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                match f.precision() {
                    Some(p) => write!(f, "{:.*} {}", p, self.0, $suffix),
                    None => write!(f, "{} {}", self.0, $suffix),
                }
            }
        }
    };
}

unit!(
    /// Electric potential in volts.
    Volts,
    "V"
);
unit!(
    /// Current in amperes; positive while the pack discharges.
    Amps,
    "A"
);
unit!(
    /// Temperature in degrees Celsius (the pack's, where measured).
    Celsius,
    "°C"
);
unit!(
    /// A point on a monotonic clock, in seconds since an arbitrary origin.
    /// Never wall-clock time: NTP steps must not reach the estimator.
    Seconds,
    "s"
);
unit!(
    /// State of charge in percent, 0 (empty) to 100 (full).
    Percent,
    "%"
);
unit!(
    /// Electrical resistance in ohms (a thermistor's, a divider's).
    Ohms,
    "Ω"
);
