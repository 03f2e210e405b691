//! What a 10-bit ADC behind a resistor divider and a hall-effect current
//! sensor makes of the true pack voltage and current: gain and offset
//! errors, noise, quantisation and oversampling.

use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Sensor chain parameters and their errors.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorModel {
    /// ADC reference (full scale), volts.
    pub reference_v: f64,
    /// ADC resolution in bits.
    pub bits: u32,
    /// Pack volts per ADC-input volt (divider ratio).
    pub divider_ratio: f64,
    /// Hall sensor sensitivity at the reference supply, volts per amp.
    pub sensitivity_v_per_a: f64,
    /// Hall output at zero current, as a fraction of the supply (0.5 for a
    /// bidirectional part).
    pub zero_fraction: f64,
    /// True gain of the current path relative to nominal (1.05 = +5 %).
    pub current_gain: f64,
    /// Current offset, amps (added after the gain).
    pub current_offset_a: f64,
    /// Gain of the voltage path relative to nominal.
    pub voltage_gain: f64,
    /// White noise on the measured current before quantisation, amps.
    pub current_noise_a: f64,
    /// White noise on the measured pack voltage before quantisation, volts.
    pub voltage_noise_v: f64,
    /// Conversions averaged per sample.
    pub oversample: u32,
}

impl SensorModel {
    /// The accuracy benchmark's chain: a ±50 A ACS756 (40 mV/A) and a
    /// 1:4.7 divider on a 10-bit, 5 V-reference ADC; +5 % current gain,
    /// +0.2 A offset.
    pub fn benchmark() -> Self {
        Self {
            reference_v: 5.0,
            bits: 10,
            divider_ratio: 4.7,
            sensitivity_v_per_a: 0.040,
            zero_fraction: 0.5,
            current_gain: 1.05,
            current_offset_a: 0.2,
            voltage_gain: 1.0,
            current_noise_a: 0.15,
            voltage_noise_v: 0.02,
            oversample: 8,
        }
    }

    /// The same chain with no errors beyond quantisation and noise.
    pub fn ideal() -> Self {
        Self {
            current_gain: 1.0,
            current_offset_a: 0.0,
            ..Self::benchmark()
        }
    }

    fn full_scale(&self) -> f64 {
        f64::from((1u32 << self.bits) - 1)
    }

    fn quantise(&self, pin_v: f64) -> u16 {
        let code = (pin_v / self.reference_v * f64::from(1u32 << self.bits)).floor();
        code.clamp(0.0, self.full_scale()) as u16
    }

    /// ADC code of the voltage channel for a pack voltage (with errors).
    pub fn voltage_code<R: Rng>(&self, pack_v: f64, rng: &mut R) -> u16 {
        let noise = Normal::new(0.0, self.voltage_noise_v.max(0.0)).map_or(0.0, |n| n.sample(rng));
        self.quantise((pack_v * self.voltage_gain + noise) / self.divider_ratio)
    }

    /// ADC code of the current channel for a true current (with errors).
    pub fn current_code<R: Rng>(&self, amps: f64, rng: &mut R) -> u16 {
        let noise = Normal::new(0.0, self.current_noise_a.max(0.0)).map_or(0.0, |n| n.sample(rng));
        let measured = amps * self.current_gain + self.current_offset_a + noise;
        self.quantise(self.reference_v * self.zero_fraction + measured * self.sensitivity_v_per_a)
    }

    /// Pack volts a nominal front-end reads from a code (mid-code).
    pub fn volts_from_code(&self, code: f64) -> f64 {
        (code + 0.5) / f64::from(1u32 << self.bits) * self.reference_v * self.divider_ratio
    }

    /// Amps a nominal front-end reads from a code (mid-code).
    pub fn amps_from_code(&self, code: f64) -> f64 {
        let pin = (code + 0.5) / f64::from(1u32 << self.bits) * self.reference_v;
        (pin - self.reference_v * self.zero_fraction) / self.sensitivity_v_per_a
    }

    /// One oversampled reading, as the front-end would deliver it.
    pub fn read<R: Rng>(&self, pack_v: f64, amps: f64, rng: &mut R) -> (f64, f64) {
        let n = self.oversample.max(1);
        let (mut cv, mut ci) = (0.0, 0.0);
        for _ in 0..n {
            cv += f64::from(self.voltage_code(pack_v, rng));
            ci += f64::from(self.current_code(amps, rng));
        }
        let n = f64::from(n);
        (self.volts_from_code(cv / n), self.amps_from_code(ci / n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn ideal_chain_reads_within_quantisation() {
        let s = SensorModel {
            current_noise_a: 0.0,
            voltage_noise_v: 0.0,
            ..SensorModel::ideal()
        };
        let mut rng = StdRng::seed_from_u64(1);
        let (v, i) = s.read(15.3, 12.5, &mut rng);
        let v_lsb = 5.0 / 1024.0 * 4.7;
        let i_lsb = 5.0 / 1024.0 / 0.040;
        assert!((v - 15.3).abs() <= v_lsb / 2.0, "{v}");
        assert!((i - 12.5).abs() <= i_lsb / 2.0, "{i}");
    }

    #[test]
    fn benchmark_chain_has_its_gain_and_offset() {
        let s = SensorModel::benchmark();
        let mut rng = StdRng::seed_from_u64(2);
        let n = 2000;
        let mean: f64 = (0..n).map(|_| s.read(15.0, 10.0, &mut rng).1).sum::<f64>() / f64::from(n);
        assert!((mean - 10.7).abs() < 0.03, "{mean}");
    }
}
