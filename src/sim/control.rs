//! The one PI(D) step both controller models use: `kp e + integral + extra`, saturated
//! at +-limit, with anti-windup by conditional integration. Pure arithmetic.

/// Saturates `x` to +-limit; reports whether it did.
pub fn saturate(x: f64, limit: f64) -> (f64, bool) {
    if x > limit {
        (limit, true)
    } else if x < -limit {
        (-limit, true)
    } else {
        (x, false)
    }
}

/// One step: returns `kp e + integral + extra` saturated at +-limit. `integral` holds the
/// sum of `ki_per_step e` (for a sampled regulator `ki Ts`; for a continuous model
/// `ki dt`); it integrates only when that does not push further into the saturation.
/// The integral is updated after the output is formed (forward Euler), as a sampled
/// regulator does: the output at sample k uses the errors up to k - 1 in its I part.
pub fn pi_step(integral: &mut f64, kp: f64, ki_per_step: f64, e: f64, extra: f64, limit: f64) -> f64 {
    let unsat = kp * e + *integral + extra;
    let (out, sat) = saturate(unsat, limit);
    if !sat || unsat.signum() != e.signum() {
        *integral += ki_per_step * e;
    }
    out
}

/// As [`pi_step`], but integrating through the saturation: a regulator without
/// anti-windup (the gain check's counterfactual, to show what a verdict owes to it).
pub fn pi_step_winding(integral: &mut f64, kp: f64, ki_per_step: f64, e: f64, extra: f64, limit: f64) -> f64 {
    let (out, _) = saturate(kp * e + *integral + extra, limit);
    *integral += ki_per_step * e;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_after_the_output_and_stops_in_saturation() {
        let mut i = 0.0;
        // kp 1, ki per step 0.5, e = 1: outputs 1, 1.5, 2, then saturated at 2.2.
        let out: Vec<f64> = (0..5).map(|_| pi_step(&mut i, 1.0, 0.5, 1.0, 0.0, 2.2)).collect();
        assert_eq!(out, vec![1.0, 1.5, 2.0, 2.2, 2.2]);
        // Integrated over the three unsaturated samples, then frozen.
        assert_eq!(i, 1.5);
        // An error of the other sign integrates again (it leads out of the saturation).
        assert_eq!(pi_step(&mut i, 1.0, 0.5, -1.0, 0.0, 2.2), 0.5);
        assert_eq!(i, 1.0);
    }
}
