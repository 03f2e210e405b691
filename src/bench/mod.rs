//! Benchmarks that produce the figures quoted for socpilot: run on
//! deterministic simulations, never timed.

pub mod accuracy;
pub mod baselines;
pub mod latency;
