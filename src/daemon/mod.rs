//! The companion service (`socpilot run`): its configuration sections so
//! far; the service loop joins once its link and persistence pieces land.

pub mod config;
