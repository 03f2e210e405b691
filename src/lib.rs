//! socpilot: a battery-aware companion service for multirotors.
//!
//! It measures a LiPo pack, estimates its state of charge (SOC) and scales
//! the thrust command by the battery gain kb(SOC) (Podhradský, Coopmans and
//! Jensen 2014, eq. 15), so an altitude loop tuned on a full pack behaves the
//! same on an empty one.
//!
//! # Layout
//! - [`units`], [`sample`], [`validate`]: small shared types.
//! - [`hw`]: the AD7997 driver (embedded-hal 1.0), the analog front-end
//!   (codes to volts and amps, plausibility), the sampler thread with its
//!   retry / stale / recovery policy, and the Linux I2C bus.
//! - [`battery`]: pure science — tables, pack profiles, the Chen–Rincón-Mora
//!   pack model and the SOC estimator.
//! - [`control`]: pure control — kb compensator, eq. 15 altitude PID, thrust
//!   output modes.
//! - [`link`]: MAVLink ids, message builders and the autopilot tracker
//!   (sans-IO), and the self-reopening endpoints the daemon talks through.
//! - [`pipeline`]: the one sans-IO step Sample → Estimate → kb → Command that
//!   the daemon and the simulator both drive.
//! - [`sim`]: the simulated world — sensor errors and a simulated AD7997 on
//!   a simulated pack, with injectable bus faults.
//! - [`config`]: the TOML configuration and its validation.
//! - [`hw`]: the AD7997 driver, the analog front-end and the sampler.
//! - [`link`]: MAVLink ids, message builders and the autopilot tracker.
//! - [`sim`]: the simulated world, the fake autopilot and the lockstep
//!   scenarios; [`bench`](mod@bench): the accuracy benchmark; [`cli`]: the commands.
//! - [`cli`]: the subcommands, among them `probe` for hardware bring-up.

pub mod battery;
pub mod bench;
pub mod calibrate;
pub mod cli;
pub mod config;
pub mod control;
pub mod controller;
pub mod daemon;
pub mod hw;
pub mod link;
pub mod monitor;
pub mod pipeline;
pub mod plot;
pub mod sample;
pub mod sim;
pub mod units;
pub mod validate;
