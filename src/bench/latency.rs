//! `socpilot bench latency`: how old the data in a BATTERY_STATUS are when
//! the frame reaches a ground station. The unchanged service samples the
//! simulated AD7997 (sensor.source = "sim") and sends BATTERY_STATUS to a
//! UDP socket on loopback; the benchmark stamps each frame on arrival and
//! pairs it, in order, with the service's own record of the sample the
//! frame was made from (its acquisition time on the same monotonic clock).
//!
//! Two figures per frame: sample → wire (acquisition to arrival: the
//! sample's age when sent plus the service's and the link's share) and
//! send → wire (the link's share alone).

use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot};

use crate::config::Config;
use crate::config::SensorSource;
use crate::daemon::service::{self, Observation, Runtime};
use crate::hw::clock::MonotonicClock;
use crate::link::ids::ComponentId;
use crate::units::Seconds;

/// What to measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyConfig {
    /// How long to measure (after a warm-up of 2 s).
    pub duration_s: f64,
    /// The sampler's rate.
    pub sample_rate_hz: f64,
    /// BATTERY_STATUS rate.
    pub battery_status_hz: f64,
}

impl Default for LatencyConfig {
    fn default() -> Self {
        Self {
            duration_s: 30.0,
            sample_rate_hz: 512.0,
            battery_status_hz: 10.0,
        }
    }
}

/// Order statistics of one latency, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Distribution {
    pub median_ms: f64,
    pub p90_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

impl Distribution {
    /// None for no values.
    pub fn of(values: &mut [f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        values.sort_by(f64::total_cmp);
        let q = |p: f64| values[((values.len() - 1) as f64 * p).round() as usize] * 1000.0;
        Some(Self {
            median_ms: q(0.5),
            p90_ms: q(0.9),
            p99_ms: q(0.99),
            max_ms: q(1.0),
        })
    }
}

/// The benchmark's figures.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyReport {
    pub frames: usize,
    pub sample_rate_hz: f64,
    pub battery_status_hz: f64,
    /// Sample acquisition → frame received.
    pub sample_to_wire: Distribution,
    /// Frame handed to the link → frame received.
    pub send_to_wire: Distribution,
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum LatencyError {
    #[error("invalid benchmark setting: {0}")]
    Invalid(String),
    #[error("cannot set up the loopback socket: {0}")]
    Io(#[from] std::io::Error),
    #[error("the service failed: {0}")]
    Service(String),
    #[error("no BATTERY_STATUS arrived")]
    NoFrames,
}

/// Runs the benchmark (blocks for the duration plus the warm-up).
pub fn run(cfg: &LatencyConfig) -> Result<LatencyReport, LatencyError> {
    if !(cfg.duration_s.is_finite() && (1.0..=3600.0).contains(&cfg.duration_s)) {
        return Err(LatencyError::Invalid(format!(
            "duration {} s is not between 1 and 3600",
            cfg.duration_s
        )));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(run_async(cfg))
}

async fn run_async(cfg: &LatencyConfig) -> Result<LatencyReport, LatencyError> {
    let socket = UdpSocket::bind("127.0.0.1:0").await?;
    let mut settings = Config::defaults();
    let c = &mut settings.config;
    c.sensor.source = SensorSource::Sim;
    c.sampling.rate_hz = cfg.sample_rate_hz;
    c.mavlink.battery_status_hz = cfg.battery_status_hz;
    c.mavlink.endpoints = vec![format!("udpout:{}", socket.local_addr()?)];
    c.validate()
        .map_err(|e| LatencyError::Invalid(e.to_string()))?;
    let clock = MonotonicClock::new();
    let (obs_tx, mut obs_rx) = mpsc::unbounded_channel();
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    // The service on its own thread and runtime, as `socpilot run` runs
    // it; the ground station's socket on this one.
    let mut service = service::ServiceThread::spawn(
        settings,
        Runtime {
            clock: Some(clock),
            samples: Some(crate::sim::bench_top::sampling()),
            observer: Some(obs_tx),
            ephemeral: true,
            ..Default::default()
        },
        async move {
            let _ = stop_rx.await;
        },
    )
    .map_err(|e| LatencyError::Service(e.to_string()))?;

    let warm_up = Instant::now() + Duration::from_secs(2);
    let end = warm_up + Duration::from_secs_f64(cfg.duration_s);
    // Arrival time of every BATTERY_STATUS, and the service's record of
    // every one it sent, in order.
    let mut arrivals: Vec<Instant> = Vec::new();
    let mut sent: Vec<(Seconds, Option<Seconds>)> = Vec::new();
    let mut buf = vec![0u8; 4096];
    let deadline = tokio::time::sleep_until(end.into());
    tokio::pin!(deadline);
    loop {
        tokio::select! {
            _ = &mut deadline => break,
            r = socket.recv(&mut buf) => {
                let at = Instant::now();
                let Ok(n) = r else { continue };
                let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
                while let Ok((h, m)) = reader.read_any_message::<MavMessage>() {
                    if h.component_id == ComponentId::BATTERY.get()
                        && matches!(m, MavMessage::BATTERY_STATUS(_))
                    {
                        arrivals.push(at);
                    }
                }
            }
            Some(o) = obs_rx.recv() => {
                if let Observation::BatteryStatus { sent_at, sample_t } = o {
                    sent.push((sent_at, sample_t));
                }
            }
        }
    }
    let _ = stop_tx.send(());
    service
        .ended()
        .await
        .map_err(|e| LatencyError::Service(e.to_string()))?;
    // The last frames may still be in flight; pair what both sides saw.
    let mut sample_to_wire = Vec::new();
    let mut send_to_wire = Vec::new();
    // Each frame is the last one the service sent before it arrived (the
    // service stamps a frame before handing it to the link; frames are
    // 1/rate apart, far more than the link takes).
    for at in arrivals.iter().filter(|at| **at >= warm_up) {
        let Some(&(sent_at, sample_t)) =
            sent.iter().rev().find(|(s, _)| clock.instant_at(*s) <= *at)
        else {
            continue;
        };
        let since = |t: Seconds| {
            at.saturating_duration_since(clock.instant_at(t))
                .as_secs_f64()
        };
        send_to_wire.push(since(sent_at));
        if let Some(t) = sample_t {
            sample_to_wire.push(since(t));
        }
    }
    let frames = send_to_wire.len();
    Ok(LatencyReport {
        frames,
        sample_rate_hz: cfg.sample_rate_hz,
        battery_status_hz: cfg.battery_status_hz,
        sample_to_wire: Distribution::of(&mut sample_to_wire).ok_or(LatencyError::NoFrames)?,
        send_to_wire: Distribution::of(&mut send_to_wire).ok_or(LatencyError::NoFrames)?,
    })
}

/// The report as a short table.
pub fn render(r: &LatencyReport) -> String {
    let row = |name: &str, d: &Distribution| {
        format!(
            "{name:<16} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
            d.median_ms, d.p90_ms, d.p99_ms, d.max_ms
        )
    };
    format!(
        "BATTERY_STATUS latency over loopback UDP: {} frames, sampling at {} Hz, \
         BATTERY_STATUS at {} Hz\n{:<16} {:>9} {:>9} {:>9} {:>9}\n{}{}",
        r.frames,
        r.sample_rate_hz,
        r.battery_status_hz,
        "ms",
        "median",
        "p90",
        "p99",
        "max",
        row("sample -> wire", &r.sample_to_wire),
        row("send -> wire", &r.send_to_wire),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distribution_takes_order_statistics() {
        let mut v: Vec<f64> = (1..=100).map(|i| f64::from(i) / 1000.0).collect();
        v.reverse();
        let d = Distribution::of(&mut v).unwrap();
        assert!((d.median_ms - 51.0).abs() < 1e-9, "{d:?}");
        assert!((d.max_ms - 100.0).abs() < 1e-9);
        assert!((d.p99_ms - 99.0).abs() < 1e-9);
        assert!(Distribution::of(&mut []).is_none());
    }
}
