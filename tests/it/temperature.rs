//! The pack's temperature end to end: the real daemon reading a simulated
//! AD7997 with a thermistor on VIN3, over loopback UDP, the simulated
//! pack's temperature arriving in BATTERY_STATUS, and an open thermistor
//! said once while the SOC goes on.

use std::time::Duration;

use mavlink::dialects::common::{MavBatteryChargeState, MavMessage};
use socpilot::control::ThrustMode;
use socpilot::hw::ad7997::Channel;
use socpilot::hw::thermistor::TemperatureChannelConfig;
use socpilot::sim::ad7997::{Fault, SimAd7997, SimPack, sensor_chain};
use socpilot::sim::autopilot::AutopilotConfig;
use socpilot::units::{Celsius, Seconds};

use crate::support::{self, Autopilot, Gcs, says};

/// Waits (5 s at most) for socpilot's BATTERY_STATUS whose temperature
/// (cdegC) `pred` accepts; returns it.
fn battery_status(
    gcs: &Gcs,
    mut pred: impl FnMut(i16) -> bool,
) -> Option<mavlink::dialects::common::BATTERY_STATUS_DATA> {
    match gcs.wait_for(Duration::from_secs(5), |h, m| {
        h.component_id == 180 && matches!(m, MavMessage::BATTERY_STATUS(b) if pred(b.temperature))
    }) {
        Some((_, MavMessage::BATTERY_STATUS(b))) => Some(b),
        _ => None,
    }
}

#[test]
fn the_simulated_packs_temperature_arrives_in_battery_status() {
    let rt = support::runtime();
    let ap = Autopilot::start(&rt, support::udpin(), AutopilotConfig::default());
    let gcs = Gcs::new();
    let mut s = support::settings(ThrustMode::Off, vec![ap.endpoint(), gcs.endpoint()]);
    s.config.adc.temperature = Some(TemperatureChannelConfig::beta_10k(3));
    // A fixed value too, which a working thermistor overrides and a failed
    // one does not stand in for.
    s.config.battery.temperature_c = Some(20.0);
    let pack = SimPack::new(
        &s.profile,
        socpilot::battery::model::Mismatch::NONE,
        1.0,
        Seconds(0.0),
        Box::new(|_| 0.0),
    )
    .at_temperature(Celsius(31.5));
    let chain = sensor_chain(&s.config.adc, &socpilot::sim::sensors::SensorModel::ideal());
    let clock = std::sync::Arc::new(socpilot::hw::clock::ManualClock::new(0.0));
    let (chip, control) = SimAd7997::new(&s.config.adc, chain, pack, clock, 1);
    let daemon = support::start_daemon_in(
        &rt,
        s,
        socpilot::daemon::service::Runtime {
            samples: Some(socpilot::daemon::service::sample_bus(chip)),
            ephemeral: true,
            ..Default::default()
        },
    );
    // 31.5 °C is code 449 of the 10 kΩ divider, whose step reads 31.49 °C.
    let near = |c: f64| move |t: i16| (f64::from(t) - c * 100.0).abs() <= 10.0;
    let b = battery_status(&gcs, near(31.5)).expect("no BATTERY_STATUS carrying 31.5 °C");
    assert_eq!(
        b.charge_state,
        MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
    );
    // The pack cools: BATTERY_STATUS follows.
    control.set_temperature(Celsius(8.0));
    battery_status(&gcs, near(8.0)).expect("no BATTERY_STATUS carrying 8 °C");
    // The thermistor comes off (its input pulled to full scale): said by
    // STATUSTEXT, the temperature unknown (not the fixed 20 °C), the
    // voltage and current still measured.
    control.inject(
        Fault::StuckCode {
            channel: Channel::Vin3,
            code: 1023,
        },
        None,
    );
    assert!(
        gcs.wait_for(Duration::from_secs(5), |_, m| says(
            m,
            "pack thermistor open"
        ))
        .is_some(),
        "no STATUSTEXT for the open thermistor"
    );
    let b =
        battery_status(&gcs, |t| t == i16::MAX).expect("no BATTERY_STATUS without a temperature");
    assert_eq!(
        b.charge_state,
        MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
    );
    assert!(
        (15_500..=17_000).contains(&b.voltages[0]),
        "{:?}",
        b.voltages
    );
    // Reconnected: measured again.
    control.clear_faults();
    battery_status(&gcs, near(8.0)).expect("no BATTERY_STATUS after the thermistor came back");
    daemon.stop(&rt);
}
