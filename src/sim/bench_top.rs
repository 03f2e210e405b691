//! The simulated pack a bench-top `socpilot run` reads with
//! `sensor.source = "sim"`: the profile's pack (as the simulator's truth
//! differs from a profile) under a hover-like load after 10 s of rest,
//! through a simulated AD7997 with the benchmark's sensor errors, so the
//! service has something to estimate without hardware. The CLI and the
//! latency benchmark hand it to the daemon as its sample source.

use crate::daemon::service::{StartSampling, sample_bus};
use crate::hw::clock::Clock;
use crate::sim::ad7997::{SimAd7997, SimPack, sensor_chain};
use crate::sim::load::LoadProfile;
use crate::sim::sensors::SensorModel;

/// Rest before the load starts, s.
const REST_S: f64 = 10.0;

/// The hover load's phases (fixed, so every bench-top run is the same).
const PHASES: [f64; 3] = [0.3, 1.7, 4.1];

/// The bench-top pack as the service's sample source.
pub fn sampling() -> StartSampling {
    Box::new(|settings, clock| {
        let load = Box::new(move |t: f64| {
            if t < REST_S {
                0.0
            } else {
                LoadProfile::Hover.current_a(t - REST_S, &PHASES)
            }
        });
        let pack = SimPack::new(
            &settings.profile,
            crate::battery::model::Mismatch::DEFAULT_TRUTH,
            1.0,
            clock.now(),
            load,
        );
        let c = &settings.config;
        let chain = sensor_chain(&c.adc, &SensorModel::benchmark());
        let (chip, _control) = SimAd7997::new(&c.adc, chain, pack, clock, 1);
        sample_bus(chip)(settings, clock)
    })
}
