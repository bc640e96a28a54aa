//! How the drives' gains are specified (per loop: IMC, pole placement or explicit) and
//! the SI gains the engine computes from that specification.

/// How one loop's gains are obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopSpec {
    /// Internal Model Control with closed-loop bandwidth `w_c` (current and speed PI).
    Imc { bandwidth_rad_s: f64 },
    /// The EPOS2 position PID with feedforward, its three closed-loop poles at
    /// -bandwidth (position loop only; `gains::imc::position_pid`).
    PolePlacement { bandwidth_rad_s: f64 },
    /// The speed PI as an inner loop (speed loop only; `gains::imc::speed_inner_loop`):
    /// crossover at `bandwidth_rad_s`, the PI's zero a quarter of it.
    InnerLoop { bandwidth_rad_s: f64 },
    /// Gains written in SI units.
    Explicit(SiLoop),
}

/// The gain specification of the three loops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainsSpec {
    pub current: LoopSpec,
    pub speed: LoopSpec,
    pub position: LoopSpec,
}

/// Gains of one loop in SI units (kd and the feedforwards only for the position loop).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SiLoop {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Velocity feedforward (position loop: A s/rad).
    pub velocity_ff: f64,
    /// Acceleration feedforward (position loop: A s^2/rad).
    pub acceleration_ff: f64,
}

impl SiLoop {
    pub const fn pi(kp: f64, ki: f64) -> SiLoop {
        SiLoop { kp, ki, kd: 0.0, velocity_ff: 0.0, acceleration_ff: 0.0 }
    }
}

/// The SI gains the drives get: current PI (V/A, V/(A s)), speed PI (A s/rad, A/rad),
/// position PID with feedforward (A/rad, A/(rad s), A s/rad, A s/rad, A s^2/rad: the
/// EPOS2's position regulator outputs a current). The paper's own position P gain (1/s, a
/// speed reference per position error) is not an EPOS2 quantity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiGains {
    pub current: SiLoop,
    pub speed: SiLoop,
    pub position: SiLoop,
}
