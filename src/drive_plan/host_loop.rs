//! Strategy `host_cascade`: the paper's position P loop (K_Pp, Eq. 25) closed by the
//! host at every SYNC over drives in velocity mode. Pure arithmetic.

/// The velocity setting for one drive, in rpm (0x206B): K_Pp times the position error,
/// turned from mm/s into motor rpm through the mechanism, and limited to +-`limit_rpm`
/// (the motor's maximal speed, 0x6410:04, as the paper's cascade saturates its speed
/// reference; K_Pp times the largest error of the travel stays far below it). The
/// profile velocity is not the limit: a ramp at that speed could never be caught up.
pub fn velocity_rpm(kp_per_s: f64, target_mm: f64, measured_mm: f64, mm_per_rev: f64, limit_rpm: f64) -> i64 {
    let mm_per_s = kp_per_s * (target_mm - measured_mm);
    let rpm = mm_per_s / mm_per_rev * 60.0;
    rpm.clamp(-limit_rpm, limit_rpm).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_pp_times_the_error_in_motor_rpm_within_the_limit() {
        // 2 1/s x 0.5 mm = 1 mm/s; at 0.5 mm per revolution: 2 rev/s = 120 rpm.
        assert_eq!(velocity_rpm(2.0, 1.0, 0.5, 0.5, 1000.0), 120);
        assert_eq!(velocity_rpm(2.0, 0.0, 0.5, 0.5, 1000.0), -120);
        // Limited to the profile velocity.
        assert_eq!(velocity_rpm(2.0, 3.0, -3.0, 0.5, 120.0), 120);
        assert_eq!(velocity_rpm(2.0, 1.0, 1.0, 0.5, 120.0), 0);
    }
}
