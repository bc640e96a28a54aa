//! Reference signals for offline runs of the actuator model: the step of the paper's
//! Fig. 10 and the repeated ramp sequence of Fig. 11.

/// The repeated sequence (period 20 s): 0 -> +3 mm in 3 s, hold 4 s, +3 -> -3 mm in 6 s,
/// hold 4 s, -3 -> 0 mm in 3 s. Ramps at 1 mm/s between the actuation limits -3..+3 mm.
pub fn ramp_sequence_mm(t: f64) -> f64 {
    let t = t.rem_euclid(20.0);
    match t {
        t if t < 3.0 => t,
        t if t < 7.0 => 3.0,
        t if t < 13.0 => 3.0 - (t - 7.0),
        t if t < 17.0 => -3.0,
        t => -3.0 + (t - 17.0),
    }
}

/// A step to `height_mm` at `at_s`.
pub fn step_mm(t: f64, at_s: f64, height_mm: f64) -> f64 {
    if t >= at_s { height_mm } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_sequence_stays_within_the_actuation_limits() {
        let mut lo: f64 = 0.0;
        let mut hi: f64 = 0.0;
        for k in 0..4000 {
            let y = ramp_sequence_mm(k as f64 * 0.01);
            lo = lo.min(y);
            hi = hi.max(y);
        }
        assert_eq!((lo, hi), (-3.0, 3.0));
        assert_eq!(ramp_sequence_mm(20.0), 0.0);
        assert_eq!(step_mm(0.5, 1.0, 2.0), 0.0);
        assert_eq!(step_mm(1.0, 1.0, 2.0), 2.0);
    }
}
