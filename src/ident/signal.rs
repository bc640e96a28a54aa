//! Smoothing and differentiation of sampled signals for the fits. The same linear,
//! zero-phase smoothing is applied to every signal of a relation, so a relation that holds
//! sample by sample (torque = J alpha + ...) holds between the smoothed signals too, and
//! the second difference of a smoothed position is an acceleration with little of the
//! encoder's quantisation in it.

/// Zero-phase smoothing: a first-order low-pass run forward and then backward, twice
/// (a fourth-order response with no delay), with time constant `tau_s` on the samples'
/// own times `t` (seconds), so uneven sample spacing is followed.
pub fn smooth(t: &[f64], x: &[f64], tau_s: f64) -> Vec<f64> {
    let mut y = x.to_vec();
    for _ in 0..2 {
        pass(t, &mut y, tau_s, false);
        pass(t, &mut y, tau_s, true);
    }
    y
}

fn pass(t: &[f64], y: &mut [f64], tau_s: f64, backward: bool) {
    let n = y.len();
    if n < 2 {
        return;
    }
    let idx: Box<dyn Iterator<Item = usize>> = if backward { Box::new((0..n - 1).rev()) } else { Box::new(1..n) };
    for k in idx {
        let prev = if backward { k + 1 } else { k - 1 };
        let dt = (t[k] - t[prev]).abs();
        let a = 1.0 - (-dt / tau_s).exp();
        y[k] = y[prev] + a * (y[k] - y[prev]);
    }
}

/// Central first and second differences on uneven times; the ends are 0 (callers drop
/// the edges of a segment anyway).
pub fn derivatives(t: &[f64], x: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let mut v = vec![0.0; n];
    let mut a = vec![0.0; n];
    for k in 1..n.saturating_sub(1) {
        let (h1, h2) = (t[k] - t[k - 1], t[k + 1] - t[k]);
        if h1 <= 0.0 || h2 <= 0.0 {
            continue;
        }
        let (s1, s2) = ((x[k] - x[k - 1]) / h1, (x[k + 1] - x[k]) / h2);
        v[k] = (s1 * h2 + s2 * h1) / (h1 + h2);
        a[k] = 2.0 * (s2 - s1) / (h1 + h2);
    }
    (v, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A parabola's derivatives are exact on uneven times; a constant and a line pass the
    /// smoothing unchanged (no delay, no gain error) away from the ends.
    #[test]
    fn derivatives_of_a_parabola_and_smoothing_of_a_line() {
        let t: Vec<f64> = (0..50).map(|k| f64::from(k) * 1e-3 + if k % 3 == 0 { 2e-4 } else { 0.0 }).collect();
        let x: Vec<f64> = t.iter().map(|&t| 3.0 * t * t + 2.0 * t).collect();
        let (v, a) = derivatives(&t, &x);
        for k in 1..49 {
            assert!((v[k] - (6.0 * t[k] + 2.0)).abs() < 1e-9, "{k}: {}", v[k]);
            assert!((a[k] - 6.0).abs() < 1e-6, "{k}: {}", a[k]);
        }
        let t: Vec<f64> = (0..400).map(|k| f64::from(k) * 1e-3).collect();
        let line: Vec<f64> = t.iter().map(|&t| 5.0 + 100.0 * t).collect();
        let s = smooth(&t, &line, 4e-3);
        for k in 100..300 {
            assert!((s[k] - line[k]).abs() < 1e-6, "{k}: {} against {}", s[k], line[k]);
        }
    }

    /// Quantisation of a sine to whole counts: smoothed, its second difference follows
    /// the true acceleration to a few per cent of its amplitude.
    #[test]
    fn smoothing_takes_the_quantisation_out_of_an_acceleration() {
        let w = std::f64::consts::TAU * 5.0;
        let t: Vec<f64> = (0..1000).map(|k| f64::from(k) * 1e-3).collect();
        let counts: Vec<f64> = t.iter().map(|&t| (300.0 * (w * t).sin()).round()).collect();
        let (_, raw) = derivatives(&t, &counts);
        let (_, a) = derivatives(&t, &smooth(&t, &counts, 2e-3));
        let amp = 300.0 * w * w;
        let err = |acc: &[f64]| {
            (200..800).map(|k| (acc[k] + 300.0 * w * w * (w * t[k]).sin()).abs()).fold(0.0f64, f64::max) / amp
        };
        assert!(err(&raw) > 1.0, "raw second differences of counts are mostly noise: {}", err(&raw));
        // The smoothing's own gain at 5 Hz (4 poles at 1/2 ms) is ~1 %: the rest is noise.
        assert!(err(&a) < 0.1, "{}", err(&a));
    }
}
