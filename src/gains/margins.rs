//! The margins of the drive's sampled position loop (strategy `drive_position`): the
//! frequency response of L(z) = C(z) z^-d G(z) on the unit circle, its gain crossover,
//! phase margin, gain margin and peak sensitivity, and whether the closed loop settles.
//! Pure arithmetic, no I/O.
//!
//! The loop as the EPOS2 runs it (the drive behaviour these figures rest on):
//! - C(z): the position PID sampled at T = 1 ms, on the error in rad, its D the
//!   difference of two errors over T, unfiltered (as `sim::epos2::position`);
//!   ASSUMPTION: maxon's application notes give the structure, not the filtering.
//! - z^-d: its output is the current demand from the next sample on (d = 1: one sample
//!   late; ASSUMPTION: exactly one, as the simulated drive does).
//! - G(z): the current demand held over the sample (zero-order hold) through the current
//!   loop, taken as its closed-loop bandwidth w_c (a first-order lag w_c/(s + w_c), with
//!   w_c = K_P/L_a of the current PI: exact for a PI tuned by IMC, its 0.1 ms sampling and
//!   the back-EMF it rejects neglected; ASSUMPTION), into the motor k_t/(J s^2 + B s + K),
//!   K the skin's stiffness seen at the motor shaft.

use std::f64::consts::PI;

/// A complex number (the few operations the response needs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct C64 {
    pub re: f64,
    pub im: f64,
}

impl C64 {
    pub const fn new(re: f64, im: f64) -> C64 {
        C64 { re, im }
    }
    fn real(re: f64) -> C64 {
        C64 { re, im: 0.0 }
    }
    fn cis(angle: f64) -> C64 {
        C64 { re: angle.cos(), im: angle.sin() }
    }
    pub fn abs(self) -> f64 {
        self.re.hypot(self.im)
    }
    pub fn arg(self) -> f64 {
        self.im.atan2(self.re)
    }
    fn add(self, o: C64) -> C64 {
        C64::new(self.re + o.re, self.im + o.im)
    }
    fn sub(self, o: C64) -> C64 {
        C64::new(self.re - o.re, self.im - o.im)
    }
    fn mul(self, o: C64) -> C64 {
        C64::new(self.re * o.re - self.im * o.im, self.re * o.im + self.im * o.re)
    }
    fn div(self, o: C64) -> C64 {
        let d = o.re * o.re + o.im * o.im;
        C64::new((self.re * o.re + self.im * o.im) / d, (self.im * o.re - self.re * o.im) / d)
    }
    fn scale(self, k: f64) -> C64 {
        C64::new(self.re * k, self.im * k)
    }
}

/// Which of the drive's sampled loops.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopKind {
    /// The position PID on the encoder's angle (profile position and the position modes).
    Position,
    /// The velocity PI on the speed measured as the encoder's count difference over one
    /// sample (the velocity modes; `sim::epos2::velocity`): K_D is not used.
    Velocity,
}

/// The sampled loop's parameters, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopModel {
    pub kind: LoopKind,
    pub period_s: f64,
    /// Samples between the error and the current demand it makes (1 on an EPOS2).
    pub delay_samples: u32,
    /// PID, as the drive applies it: A/rad, A/(rad s), A s/rad.
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub torque_constant: f64,
    pub inertia: f64,
    pub friction: f64,
    /// The skin's stiffness at the motor shaft, N m/rad.
    pub stiffness: f64,
    /// The current loop's closed-loop bandwidth, rad/s.
    pub current_bandwidth: f64,
}

/// What the frequency response and the closed loop show.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Margins {
    /// The closed loop settles after a step (its response decays).
    pub stable: bool,
    /// The (highest) frequency at which |L| = 1.
    pub crossover_rad_s: Option<f64>,
    /// The smallest over the gain crossovers (degrees).
    pub phase_margin_deg: Option<f64>,
    /// 1/|L| where the phase crosses -180 degrees above the crossover; `None` when it never
    /// does below the Nyquist frequency.
    pub gain_margin: Option<f64>,
    /// max |1/(1 + L)|: the inverse of the closest approach to -1.
    pub peak_sensitivity: f64,
}

type M3 = [[f64; 3]; 3];

/// e^M by scaling and squaring with a Taylor series (M small after scaling).
fn expm4(m: [[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let norm = m.iter().map(|r| r.iter().map(|x| x.abs()).sum::<f64>()).fold(0.0, f64::max);
    let mut squarings = 0;
    let mut scale = 1.0;
    while norm * scale > 0.25 {
        scale /= 2.0;
        squarings += 1;
    }
    let a = m.map(|r| r.map(|x| x * scale));
    let mul = |x: &[[f64; 4]; 4], y: &[[f64; 4]; 4]| {
        let mut out = [[0.0; 4]; 4];
        for (i, row) in out.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..4).map(|k| x[i][k] * y[k][j]).sum();
            }
        }
        out
    };
    let mut sum = [[0.0; 4]; 4];
    let mut term = [[0.0; 4]; 4];
    for i in 0..4 {
        sum[i][i] = 1.0;
        term[i][i] = 1.0;
    }
    for n in 1..=16 {
        term = mul(&term, &a).map(|r| r.map(|x| x / f64::from(n)));
        for i in 0..4 {
            for j in 0..4 {
                sum[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..squarings {
        sum = mul(&sum, &sum);
    }
    sum
}

impl LoopModel {
    /// The plant's zero-order-hold discretisation: states (current, angle, speed).
    fn zoh(&self) -> (M3, [f64; 3]) {
        let (wc, j) = (self.current_bandwidth, self.inertia);
        let a: M3 =
            [[-wc, 0.0, 0.0], [0.0, 0.0, 1.0], [self.torque_constant / j, -self.stiffness / j, -self.friction / j]];
        let b = [wc, 0.0, 0.0];
        let mut m = [[0.0; 4]; 4];
        for i in 0..3 {
            for k in 0..3 {
                m[i][k] = a[i][k] * self.period_s;
            }
            m[i][3] = b[i] * self.period_s;
        }
        let e = expm4(m);
        let ad = [[e[0][0], e[0][1], e[0][2]], [e[1][0], e[1][1], e[1][2]], [e[2][0], e[2][1], e[2][2]]];
        (ad, [e[0][3], e[1][3], e[2][3]])
    }

    /// G(z) = [0 1 0] (zI - Ad)^-1 Bd: from the held current demand to the sampled angle.
    fn plant_at(ad: &M3, bd: &[f64; 3], z: C64) -> C64 {
        // Solve (zI - Ad) x = Bd by Gaussian elimination with partial pivoting.
        let mut m = [[C64::real(0.0); 4]; 3];
        for i in 0..3 {
            for k in 0..3 {
                m[i][k] = C64::real(-ad[i][k]);
            }
            m[i][i] = m[i][i].add(z);
            m[i][3] = C64::real(bd[i]);
        }
        for col in 0..3 {
            let pivot = (col..3).max_by(|&x, &y| m[x][col].abs().total_cmp(&m[y][col].abs())).expect("rows");
            m.swap(col, pivot);
            for row in col + 1..3 {
                let f = m[row][col].div(m[col][col]);
                let pivot_row = m[col];
                for (v, p) in m[row].iter_mut().zip(pivot_row).skip(col) {
                    *v = v.sub(f.mul(p));
                }
            }
        }
        let mut x = [C64::real(0.0); 3];
        for row in (0..3).rev() {
            let mut acc = m[row][3];
            for k in row + 1..3 {
                acc = acc.sub(m[row][k].mul(x[k]));
            }
            x[row] = acc.div(m[row][row]);
        }
        x[1]
    }

    /// C(z) = K_P + K_I T / (z - 1) + K_D (z - 1) / (z T), as `sim::epos2::position`; for
    /// the velocity loop the PI times the speed measurement (z - 1) / (z T) of the angle.
    fn controller_at(&self, z: C64) -> C64 {
        let t = self.period_s;
        let one = C64::real(1.0);
        let zm1 = z.sub(one);
        let pi = C64::real(self.kp).add(C64::real(self.ki * t).div(zm1));
        match self.kind {
            LoopKind::Position => pi.add(zm1.div(z).scale(self.kd / t)),
            LoopKind::Velocity => pi.mul(zm1.div(z).scale(1.0 / t)),
        }
    }

    /// L(e^{jwT}).
    pub fn loop_at(&self, w: f64) -> C64 {
        let (ad, bd) = self.zoh();
        self.loop_with(&ad, &bd, w)
    }

    fn loop_with(&self, ad: &M3, bd: &[f64; 3], w: f64) -> C64 {
        let z = C64::cis(w * self.period_s);
        let delay = C64::cis(-w * self.period_s * f64::from(self.delay_samples));
        self.controller_at(z).mul(delay).mul(Self::plant_at(ad, bd, z))
    }

    /// Whether the closed loop is stable: the linear loop's error after a one-sample
    /// reference pulse, run for 30 s, peaks over the last 5 s below 1e-6 of its first
    /// peak, or below 0.9 of its peak over the 5 s before (a slow integral still
    /// converging is stable; a sustained or growing oscillation is not). A pulse, not a
    /// step: a velocity loop against the skin's spring holds a step's speed with an
    /// error that never goes to zero, and is stable.
    pub fn settles(&self) -> bool {
        let (ad, bd) = self.zoh();
        let t = self.period_s;
        let steps = (30.0 / t).round() as usize;
        let tail = (5.0 / t).round() as usize;
        let mut x = [0.0f64; 3];
        let mut sum = 0.0;
        let mut previous: Option<f64> = None;
        let mut pending = std::collections::VecDeque::from(vec![0.0; self.delay_samples as usize]);
        let mut last_angle = 0.0;
        let (mut before_tail, mut worst_tail, mut peak): (f64, f64, f64) = (0.0, 0.0, 0.0);
        for k in 0..steps {
            let measured = match self.kind {
                LoopKind::Position => x[1],
                LoopKind::Velocity => (x[1] - last_angle) / t,
            };
            last_angle = x[1];
            let e = if k == 0 { 1.0 } else { 0.0 } - measured;
            peak = peak.max(e.abs());
            if !e.is_finite() || e.abs() > 1e9 {
                return false;
            }
            let de = previous.map_or(0.0, |p| (e - p) / t);
            previous = Some(e);
            let kd = if self.kind == LoopKind::Position { self.kd } else { 0.0 };
            let i = self.kp * e + self.ki * t * sum + kd * de;
            sum += e;
            pending.push_back(i);
            let u = pending.pop_front().unwrap_or(i);
            let next = [0, 1, 2].map(|r| (0..3).map(|c| ad[r][c] * x[c]).sum::<f64>() + bd[r] * u);
            x = next;
            if k >= steps - tail {
                worst_tail = worst_tail.max(e.abs());
            } else if k >= steps - 2 * tail {
                before_tail = before_tail.max(e.abs());
            }
        }
        worst_tail < 1e-6 * peak || worst_tail < 0.9 * before_tail
    }

    /// The margins over a log grid from 0.1 rad/s to just below the Nyquist frequency.
    pub fn margins(&self) -> Margins {
        let (ad, bd) = self.zoh();
        let nyquist = PI / self.period_s;
        let n = 6000;
        let (lo, hi) = (0.1f64.ln(), (nyquist * 0.9995).ln());
        let grid: Vec<f64> = (0..n).map(|i| (lo + (hi - lo) * i as f64 / (n - 1) as f64).exp()).collect();
        let response: Vec<C64> = grid.iter().map(|&w| self.loop_with(&ad, &bd, w)).collect();
        // The phase unwrapped along the grid, in degrees.
        let mut phase = Vec::with_capacity(n);
        let mut last = response[0].arg();
        let mut turns = 0.0;
        for l in &response {
            let a = l.arg();
            if a - last > PI {
                turns -= 2.0 * PI;
            } else if last - a > PI {
                turns += 2.0 * PI;
            }
            last = a;
            phase.push((a + turns).to_degrees());
        }
        let peak_sensitivity = response.iter().map(|l| 1.0 / C64::real(1.0).add(*l).abs()).fold(0.0, f64::max);
        let lerp = |i: usize, f0: f64, f1: f64| {
            let s = f0 / (f0 - f1);
            (grid[i].ln() + s * (grid[i + 1].ln() - grid[i].ln())).exp()
        };
        let mut crossovers = Vec::new();
        for i in 0..n - 1 {
            let (g0, g1) = (response[i].abs().ln(), response[i + 1].abs().ln());
            // Crossings downwards only: a velocity loop against a spring rises through 1 at
            // low frequency, which is no crossover.
            if g0 > 0.0 && g1 <= 0.0 {
                let w = lerp(i, g0, g1);
                let p = phase[i] + (phase[i + 1] - phase[i]) * g0 / (g0 - g1);
                crossovers.push((w, (p + 180.0).rem_euclid(360.0)));
            }
        }
        let wrap = |pm: f64| if pm > 180.0 { pm - 360.0 } else { pm };
        let crossover_rad_s =
            crossovers.iter().map(|c| c.0).fold(None, |m: Option<f64>, w| Some(m.map_or(w, |m| m.max(w))));
        let phase_margin_deg =
            crossovers.iter().map(|c| wrap(c.1)).fold(None, |m: Option<f64>, p| Some(m.map_or(p, |m| m.min(p))));
        // Phase crossings of -180 (mod 360) above the highest gain crossover.
        let mut gain_margin: Option<f64> = None;
        let above = crossover_rad_s.unwrap_or(0.0);
        for i in 0..n - 1 {
            let (a, b) = ((phase[i] + 180.0) / 360.0, (phase[i + 1] + 180.0) / 360.0);
            if a.floor() != b.floor() && grid[i] >= above {
                let edge = a.floor().max(b.floor());
                let s = (a - edge) / (a - b);
                let magnitude = response[i].abs() + s * (response[i + 1].abs() - response[i].abs());
                let gm = 1.0 / magnitude;
                gain_margin = Some(gain_margin.map_or(gm, |g| g.min(gm)));
            }
        }
        // At the Nyquist frequency L is real: negative there is a phase crossing too.
        let at_nyquist = self.loop_with(&ad, &bd, nyquist);
        if at_nyquist.re < 0.0 {
            let gm = 1.0 / at_nyquist.abs();
            gain_margin = Some(gain_margin.map_or(gm, |g| g.min(gm)));
        }
        let peak_sensitivity = peak_sensitivity.max(1.0 / C64::real(1.0).add(at_nyquist).abs());
        Margins { stable: self.settles(), crossover_rad_s, phase_margin_deg, gain_margin, peak_sensitivity }
    }
}

#[cfg(test)]
mod tests;
