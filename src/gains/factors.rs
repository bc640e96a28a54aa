//! SI-to-EPOS conversion factors: the SI value of one EPOS unit of each gain.

/// SI value per EPOS unit. Defaults are the paper's Eqs 26-28 where it has them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Factors {
    /// V/A per unit (Eq. 26). The EPOS2 application notes imply 1/256 = 3.906e-3.
    pub current_p: f64,
    /// V/(A s) per unit (Eq. 26 prints 3.91; the application-note example implies 39.1).
    pub current_i: f64,
    /// A s/rad per unit (Eq. 27).
    pub speed_p: f64,
    /// A/rad per unit (Eq. 27).
    pub speed_i: f64,
    /// Per unit (Eq. 28).
    pub position_p: f64,
    /// Not in the paper: ratio of the application-note example, 93.1 A/(s rad) = 1193.
    pub position_i: f64,
    /// Not in the paper: ratio of the application-note example, 49.3 mA s/rad = 616.
    pub position_d: f64,
}

impl Default for Factors {
    fn default() -> Self {
        Factors {
            current_p: 3.91e-3,
            current_i: 3.91,
            speed_p: 2e-5,
            speed_i: 5e-3,
            position_p: 1e-2,
            position_i: 0.078,
            position_d: 8.0e-5,
        }
    }
}
