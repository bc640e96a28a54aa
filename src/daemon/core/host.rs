//! Strategy `host_cascade`: the host closes each drive's position loop at its feedback.

use super::{Action, Core, host_loop};
use crate::cia402::{State, controlword as cw};
use crate::config::FeedbackSource;
use crate::daemon::status::Mode;

impl Core {
    /// Whether the host's loop drives the motion now (a setpoint stands, no E-stop, no
    /// homing, no job).
    pub(super) fn host_loop_active(&self) -> bool {
        self.host()
            && self.desired.is_some()
            && self.job.is_none()
            && matches!(self.mode, Mode::Manual | Mode::FlightCase)
    }

    /// Strategy `host_cascade`: drive `i`'s new feedback closes its position loop.
    pub(super) fn host_step(&mut self, i: usize) {
        if !self.host_loop_active() {
            return;
        }
        let d = &self.drives[i];
        let measured = match self.config.control.feedback {
            FeedbackSource::Lvdt => d.lvdt_mm,
            FeedbackSource::Encoder => d.position_mm,
        };
        let (Some(measured), Some(State::OperationEnabled)) = (measured, d.state) else { return };
        let c = &self.config;
        let rpm = host_loop::velocity_rpm(
            c.control.position_kp_per_s,
            d.sent_mm,
            measured,
            c.mechanism.travel_mm_per_rev,
            f64::from(c.motor.max_speed_rpm),
        );
        let node = d.node;
        let mut values = vec![0; self.drives.len()];
        values[i] = rpm;
        let frames = self.frames(cw::ENABLE_OPERATION_CMD, &values, Some(&[node]));
        self.actions.push_back(Action::Send(frames));
    }
}
