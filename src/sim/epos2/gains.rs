//! The regulator gains a simulated EPOS2 applies, in SI, read from its dictionary and
//! converted with the drive's own factor table (`Factors::EPOS2`).

use crate::gains::table::{GAIN_OBJECTS, GainObject, factor_of};
use crate::gains::{Factors, Loop, Term};
use crate::od::objects::{SPEED_ACCELERATION_FF, SPEED_VELOCITY_FF};
use crate::sim::store::Store;

/// Current PI (0x60F6).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CurrentGains {
    pub kp_v_per_a: f64,
    pub ki_v_per_a_s: f64,
}

/// Velocity PI with feedforward (0x60F9).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocityGains {
    pub kp_a_s_per_rad: f64,
    pub ki_a_per_rad: f64,
    pub velocity_ff_a_s_per_rad: f64,
    pub acceleration_ff_a_s2_per_rad: f64,
}

/// Position PID with feedforward (0x60FB).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PositionGains {
    pub kp_a_per_rad: f64,
    pub ki_a_per_rad_s: f64,
    pub kd_a_s_per_rad: f64,
    pub velocity_ff_a_s_per_rad: f64,
    pub acceleration_ff_a_s2_per_rad: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveGains {
    pub current: CurrentGains,
    pub velocity: VelocityGains,
    pub position: PositionGains,
}

impl DriveGains {
    /// The gains in the store, as the drive applies them. Objects the dictionary does not
    /// have count as 0 (the EPOS2 EDS has the speed feedforwards 0x60F9:04/05; a reduced
    /// one may not). The speed feedforward factors are not printed in the application
    /// notes; ASSUMPTION: the same as the position regulator's (1 uA per unit).
    pub fn from_store(s: &Store) -> DriveGains {
        let f = Factors::EPOS2;
        let mut g = DriveGains::default();
        for GainObject { loop_, term, object, .. } in GAIN_OBJECTS {
            let si = s.signed(object) as f64 * factor_of(&f, loop_, term);
            let slot = match (loop_, term) {
                (Loop::Current, Term::P) => &mut g.current.kp_v_per_a,
                (Loop::Current, _) => &mut g.current.ki_v_per_a_s,
                (Loop::Speed, Term::P) => &mut g.velocity.kp_a_s_per_rad,
                (Loop::Speed, _) => &mut g.velocity.ki_a_per_rad,
                (Loop::Position, Term::P) => &mut g.position.kp_a_per_rad,
                (Loop::Position, Term::I) => &mut g.position.ki_a_per_rad_s,
                (Loop::Position, Term::D) => &mut g.position.kd_a_s_per_rad,
                (Loop::Position, Term::Vff) => &mut g.position.velocity_ff_a_s_per_rad,
                (Loop::Position, Term::Aff) => &mut g.position.acceleration_ff_a_s2_per_rad,
            };
            *slot = si;
        }
        // The speed regulator's feedforwards are not in the gain map: morphd writes them
        // 0 in `host_cascade` (the only strategy that runs this regulator).
        g.velocity.velocity_ff_a_s_per_rad = s.signed(SPEED_VELOCITY_FF) as f64 * f.position_velocity_ff;
        g.velocity.acceleration_ff_a_s2_per_rad = s.signed(SPEED_ACCELERATION_FF) as f64 * f.position_acceleration_ff;
        g
    }
}
