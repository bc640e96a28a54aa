//! Ordinary least squares for the few parameters of a fit, with standard errors that
//! allow for residuals correlated from one sample to the next (filtered signals are).

/// A fitted linear model `y = X beta`.
#[derive(Debug, Clone, PartialEq)]
pub struct Ols {
    pub beta: Vec<f64>,
    /// Standard error of each coefficient, widened by `inflation`.
    pub se: Vec<f64>,
    /// Root mean square of the residuals, in the unit of `y`.
    pub residual_rms: f64,
    /// Root mean square of `y` itself (so the residual can be given as a share of it).
    pub y_rms: f64,
    pub n: usize,
    /// The variance inflation for correlated residuals, (1 + rho) / (1 - rho) with rho the
    /// residuals' lag-one autocorrelation (1 when they are uncorrelated): the effective
    /// number of samples is `n / inflation`.
    pub inflation: f64,
}

impl Ols {
    /// The 95 % interval of coefficient `j` (normal quantile: the fits have hundreds of
    /// samples or more).
    pub fn ci95(&self, j: usize) -> [f64; 2] {
        [self.beta[j] - 1.96 * self.se[j], self.beta[j] + 1.96 * self.se[j]]
    }
}

/// Fits `y` on the rows of `x` (each row one sample's regressors). `None` when there are
/// no more samples than parameters or the regressors are (nearly) collinear.
pub fn ols(x: &[Vec<f64>], y: &[f64]) -> Option<Ols> {
    let n = y.len();
    let p = x.first()?.len();
    if n != x.len() || n <= p + 1 || p == 0 {
        return None;
    }
    // Columns scaled to unit RMS, so the normal equations are well conditioned whatever
    // the units (an inertia of 1e-6 beside a constant of 1).
    let scale: Vec<f64> = (0..p)
        .map(|j| {
            let s = (x.iter().map(|r| r[j] * r[j]).sum::<f64>() / n as f64).sqrt();
            if s > 0.0 { s } else { 1.0 }
        })
        .collect();
    let mut a = vec![vec![0.0; p]; p];
    let mut b = vec![0.0; p];
    for (row, &yi) in x.iter().zip(y) {
        for i in 0..p {
            let xi = row[i] / scale[i];
            b[i] += xi * yi;
            for j in 0..p {
                a[i][j] += xi * row[j] / scale[j];
            }
        }
    }
    let inv = invert(a)?;
    let beta_scaled: Vec<f64> = (0..p).map(|i| (0..p).map(|j| inv[i][j] * b[j]).sum()).collect();
    let beta: Vec<f64> = (0..p).map(|i| beta_scaled[i] / scale[i]).collect();
    let residuals: Vec<f64> =
        x.iter().zip(y).map(|(row, &yi)| yi - row.iter().zip(&beta).map(|(a, b)| a * b).sum::<f64>()).collect();
    let ssr: f64 = residuals.iter().map(|r| r * r).sum();
    let sigma2 = ssr / (n - p) as f64;
    let lag1: f64 = residuals.windows(2).map(|w| w[0] * w[1]).sum();
    let rho = if ssr > 0.0 { (lag1 / ssr).clamp(0.0, 0.995) } else { 0.0 };
    let inflation = (1.0 + rho) / (1.0 - rho);
    let se = (0..p).map(|i| (sigma2 * inv[i][i] * inflation).sqrt() / scale[i]).collect();
    Some(Ols {
        beta,
        se,
        residual_rms: (ssr / n as f64).sqrt(),
        y_rms: (y.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt(),
        n,
        inflation,
    })
}

/// Gauss-Jordan with partial pivoting; `None` for a singular matrix.
fn invert(mut a: Vec<Vec<f64>>) -> Option<Vec<Vec<f64>>> {
    let p = a.len();
    let mut inv: Vec<Vec<f64>> = (0..p).map(|i| (0..p).map(|j| if i == j { 1.0 } else { 0.0 }).collect()).collect();
    let norm = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for c in 0..p {
        let pivot = (c..p).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[pivot][c].abs() <= norm * 1e-12 {
            return None;
        }
        a.swap(c, pivot);
        inv.swap(c, pivot);
        let d = a[c][c];
        for j in 0..p {
            a[c][j] /= d;
            inv[c][j] /= d;
        }
        for i in 0..p {
            if i != c {
                let f = a[i][c];
                for j in 0..p {
                    a[i][j] -= f * a[c][j];
                    inv[i][j] -= f * inv[c][j];
                }
            }
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line through known points: the exact coefficients, and for y = 1 + 2x + e with
    /// e alternating +-0.1 the textbook standard error of the slope (sigma / sqrt(Sxx)).
    #[test]
    fn a_line_and_its_standard_error_by_hand() {
        let xs: Vec<f64> = (0..10).map(f64::from).collect();
        let rows: Vec<Vec<f64>> = xs.iter().map(|&x| vec![1.0, x]).collect();
        let exact: Vec<f64> = xs.iter().map(|&x| 1.0 + 2.0 * x).collect();
        let f = ols(&rows, &exact).unwrap();
        assert!((f.beta[0] - 1.0).abs() < 1e-12 && (f.beta[1] - 2.0).abs() < 1e-12, "{:?}", f.beta);
        assert!(f.residual_rms < 1e-12);
        // Alternating errors are negatively correlated: rho clamps to 0, no inflation.
        let noisy: Vec<f64> = exact.iter().enumerate().map(|(i, y)| y + if i % 2 == 0 { 0.1 } else { -0.1 }).collect();
        let f = ols(&rows, &noisy).unwrap();
        assert_eq!(f.inflation, 1.0);
        let sxx: f64 = xs.iter().map(|x| (x - 4.5) * (x - 4.5)).sum();
        let ssr: f64 = xs.iter().zip(&noisy).map(|(x, y)| y - f.beta[0] - f.beta[1] * x).map(|r| r * r).sum();
        let by_hand = (ssr / 8.0 / sxx).sqrt();
        assert!((f.se[1] - by_hand).abs() < 1e-12, "{} against {by_hand}", f.se[1]);
        let [lo, hi] = f.ci95(1);
        assert!(lo < 2.0 && 2.0 < hi);
    }

    /// Errors that drift slowly are one sample's worth of information many times over:
    /// the interval widens by the inflation.
    #[test]
    fn correlated_residuals_widen_the_interval() {
        let rows: Vec<Vec<f64>> = (0..400).map(|i| vec![1.0, f64::from(i)]).collect();
        let y: Vec<f64> = (0..400).map(|i| f64::from(i) + (f64::from(i) / 40.0).sin()).collect();
        let f = ols(&rows, &y).unwrap();
        assert!(f.inflation > 50.0, "{}", f.inflation);
    }

    #[test]
    fn collinear_or_too_few_samples_give_none() {
        let rows: Vec<Vec<f64>> = (0..10).map(|i| vec![f64::from(i), 2.0 * f64::from(i)]).collect();
        assert!(ols(&rows, &[0.0; 10]).is_none());
        assert!(ols(&[vec![1.0, 2.0], vec![1.0, 3.0]], &[1.0, 2.0]).is_none());
    }
}
