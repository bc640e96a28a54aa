//! The LVDT and its conditioning: skin displacement to analog input (0x207C:01, mV),
//! with calibration, Gaussian noise from a seeded generator, and the 0..5000 mV range
//! of the EPOS2 analog input (it saturates there, as an ADC does).

use crate::config::Lvdt as Calibration;

/// The analog input's range in mV.
pub const INPUT_RANGE_MV: (f64, f64) = (0.0, 5000.0);

#[derive(Debug, Clone)]
pub struct Lvdt {
    pub calibration: Calibration,
    pub noise_mv: f64,
    rng: u64,
    spare: Option<f64>,
}

impl Lvdt {
    pub fn new(calibration: Calibration, noise_mv: f64, seed: u64) -> Lvdt {
        // xorshift64* must not start at 0.
        Lvdt { calibration, noise_mv, rng: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1, spare: None }
    }

    fn uniform(&mut self) -> f64 {
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        let x = self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D);
        ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// A standard normal sample (Box-Muller, both halves used).
    fn gaussian(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let (u, v) = (self.uniform(), self.uniform());
        let r = (-2.0 * u.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * v).sin_cos();
        self.spare = Some(r * s);
        r * c
    }

    /// The analog input for a skin displacement, in whole mV.
    pub fn sample_mv(&mut self, skin_mm: f64) -> i16 {
        let noise = if self.noise_mv > 0.0 { self.noise_mv * self.gaussian() } else { 0.0 };
        let mv = self.calibration.input_mv(skin_mm) + noise;
        mv.round().clamp(INPUT_RANGE_MV.0, INPUT_RANGE_MV.1) as i16
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_noise_and_determinism() {
        let cal = Calibration { offset_mv: 2500.0, mv_per_mm: 500.0 };
        let mut quiet = Lvdt::new(cal, 0.0, 1);
        assert_eq!(quiet.sample_mv(0.0), 2500);
        assert_eq!(quiet.sample_mv(3.0), 4000);
        assert_eq!(quiet.sample_mv(-3.0), 1000);
        assert_eq!(quiet.sample_mv(20.0), 5000, "saturates like the ADC");
        let mut a = Lvdt::new(cal, 2.0, 7);
        let mut b = Lvdt::new(cal, 2.0, 7);
        let xs: Vec<i16> = (0..2000).map(|_| a.sample_mv(0.0)).collect();
        let ys: Vec<i16> = (0..2000).map(|_| b.sample_mv(0.0)).collect();
        assert_eq!(xs, ys, "same seed, same noise");
        let mean = xs.iter().map(|&x| f64::from(x)).sum::<f64>() / 2000.0;
        let sd = (xs.iter().map(|&x| (f64::from(x) - mean).powi(2)).sum::<f64>() / 2000.0).sqrt();
        assert!((mean - 2500.0).abs() < 0.2, "{mean}");
        assert!((sd - 2.0).abs() < 0.2, "{sd}");
    }
}
