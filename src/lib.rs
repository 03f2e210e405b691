//! socpilot: a battery-aware companion service for multirotors.
//!
//! It measures a LiPo pack, estimates its state of charge (SOC) and scales
//! the thrust command by the battery gain kb(SOC) (Podhradský, Coopmans and
//! Jensen 2014, eq. 15), so an altitude loop tuned on a full pack behaves the
//! same on an empty one.
//!
//! # Layout
//! Layers, from the bottom up; each module uses only those in the layers
//! below it (`tests/it/layering.rs` checks it):
//! 1. [`units`], [`sample`], [`validate`]: small shared types, value
//!    checks and the path-aware TOML parser.
//! 2. [`battery`] (pure science: tables, pack profiles, the
//!    Chen–Rincón-Mora pack model, the SOC estimator and its saved state),
//!    [`control`] (pure control: kb compensator, eq. 15 altitude PID,
//!    thrust output modes), [`hw`] (the AD7997 driver on embedded-hal 1.0,
//!    the analog front-end, the sampler thread with its retry / stale /
//!    recovery policy, the Linux I2C bus), [`plot`] (shared drawing).
//! 3. [`link`]: MAVLink ids, message builders, telemetry, the autopilot
//!    tracker (sans-IO), signing, and the self-reopening endpoints.
//! 4. [`config`]: the TOML configuration and its validation.
//! 5. [`pipeline`] (the sans-IO step Sample → Estimate → kb → Command) and
//!    [`controller`] (the controller core around it: tracker, engagement
//!    policy, commands, autopilot set-up; sans-IO, time as an argument).
//! 6. [`daemon`] (`socpilot run`: the event loop, sockets, sampler,
//!    persistence around the controller core), then [`sim`] (the simulated
//!    world, the fake autopilot, the lockstep and real-time scenarios, which
//!    drive the same core and daemon), [`bench`](mod@bench) (accuracy,
//!    latency, transitions under faults), [`calibrate`], [`monitor`] and
//!    [`preflight`] (checking an autopilot's set-up before flight).
//! 7. [`cli`]: the subcommands and the one map from errors to exit codes.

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
pub mod preflight;
pub mod replay;
pub mod sample;
pub mod sim;
pub mod units;
pub mod validate;
