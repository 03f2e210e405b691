//! The integration tests, one module a subject, in one test binary so that
//! the crate is linked once and tests that wait on real time run side by
//! side. `cargo test --test it daemon::` runs one module's tests.
//!
//! Tests share this process, two at a time: none may set environment
//! variables, install a global subscriber or signal handler, measure the
//! process itself (its memory, descriptors or threads) or need the CPU to
//! itself to keep real time. The ones that do are in `tests/alone/`.

mod support;

mod ardupilot_battery;
mod autopilot;
mod bench_latency;
mod calflight;
mod calibrate;
mod cli;
mod clock_jumps;
mod commands;
mod config;
mod daemon;
mod daemon_kill;
mod faults_link;
mod faults_process;
mod front_end;
mod handover;
mod layering;
mod link;
mod link_peer;
mod lockstep_daemon;
mod measured_data;
mod monitor;
mod power_module;
mod preflight;
mod probe;
mod profiles_new;
mod px4;
mod real_accuracy;
mod replay;
mod sampler;
mod signing;
mod sim;
mod sim_faults;
mod temperature;
mod unprivileged;
mod untrusted_input;
mod version;
