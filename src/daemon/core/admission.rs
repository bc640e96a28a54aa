//! Requests: the E-stop taken in every mode, the rest admitted by the bus, the running
//! job and the mode, or refused with the reason.

use std::time::Instant;

use super::{Admitted, Core, Job};
use crate::canopen::NodeId;
use crate::daemon::events::{Event, Kind, Severity};
use crate::daemon::request::{Refusal, Request};
use crate::daemon::status::Mode;

impl Core {
    /// A request, at `now`. E-stop is taken in every mode and stops a running job.
    pub fn handle_request(&mut self, r: Request, now: Instant) -> Result<Admitted, Refusal> {
        self.handle_request_from(r, None, now)
    }

    /// A request and who sent it (for the event log); a refusal is an event too.
    pub fn handle_request_from(
        &mut self,
        r: Request,
        source: Option<String>,
        now: Instant,
    ) -> Result<Admitted, Refusal> {
        let moves = matches!(r, Request::Setpoint(_) | Request::FlightCase(_));
        let what = r.describe();
        let result = self.take_request(r, source.as_deref(), now);
        if moves {
            match result {
                Ok(_) => self.counters.setpoints_accepted += 1,
                Err(_) => self.counters.setpoints_refused += 1,
            }
        }
        if let Err(e) = &result {
            let severity = if matches!(e, Refusal::EstopNotSent { .. }) { Severity::Error } else { Severity::Info };
            let mut ev = Event::new(severity, Kind::Refusal, format!("{what} refused: {e}")).mode(self.mode);
            if let Some(s) = &source {
                ev = ev.source(s.clone());
            }
            self.note(ev);
        }
        result
    }

    pub(super) fn take_request(&mut self, r: Request, source: Option<&str>, now: Instant) -> Result<Admitted, Refusal> {
        self.now = now;
        let mode = self.mode;
        if r == Request::Estop {
            let why = match source {
                Some(s) => format!("E-stop by the operator ({s})"),
                None => "E-stop by the operator".to_string(),
            };
            self.estop_from(&why, source);
            if !self.bus.up {
                return Err(Refusal::EstopNotSent {
                    bus: self.bus.name.clone(),
                    reason: self.bus.down_reason.clone().unwrap_or_default(),
                });
            }
            return Ok(Admitted::Done);
        }
        if let Some(refusal) = self.bus_refusal() {
            return Err(refusal);
        }
        if let Some(job) = &self.job {
            return Err(Refusal::Busy { running: job.name() });
        }
        match r {
            Request::Estop => unreachable!("taken above"),
            Request::Reset => {
                let recommission: Vec<NodeId> = std::mem::take(&mut self.needs_commission).into_iter().collect();
                // The stops still in flight go with the reset, delivered before it enables
                // anything; the core sends no more of its own to those drives.
                let mut stop_first = Vec::new();
                for d in &mut self.drives {
                    if d.stopping.take().is_some() {
                        stop_first.push(d.node);
                    }
                }
                self.start(Job::Reset { recommission, enable: self.all_nodes(), stop_first });
                Ok(Admitted::Started)
            }
            _ if mode == Mode::Estop => Err(Refusal::InEstop),
            Request::Setpoint(dy) if mode == Mode::Manual => {
                self.apply_setpoints(dy.clone(), now)?;
                self.note(Event::info(Kind::Setpoint, format!("set-point {dy:?} mm")).setpoint(&dy, None).mode(mode));
                Ok(Admitted::Done)
            }
            Request::Setpoint(_) => Err(Refusal::WrongMode { what: "setpoints", needed: Mode::Manual, actual: mode }),
            Request::FlightCase(id) if mode == Mode::FlightCase => {
                let case = self
                    .table
                    .get(id)
                    .cloned()
                    .ok_or_else(|| Refusal::UnknownFlightCase { id, table: self.table.source.clone() })?;
                self.apply_setpoints(case.dy_mm.clone(), now)?;
                self.flight_case = Some(id);
                let text = format!(
                    "flight case {id}: Ma {}, alpha {} deg, delta {} deg -> {:?} mm",
                    case.mach, case.alpha_deg, case.delta_deg, case.dy_mm
                );
                self.note(Event::info(Kind::Setpoint, text).setpoint(&case.dy_mm, Some(id)).mode(mode));
                Ok(Admitted::Done)
            }
            Request::FlightCase(_) => {
                Err(Refusal::WrongMode { what: "flight cases", needed: Mode::FlightCase, actual: mode })
            }
            Request::Rereference => self.rereference().map(|()| Admitted::Started),
            Request::Mode(Mode::Estop) => Err(Refusal::EstopIsNotAMode),
            Request::Mode(Mode::Homing) => {
                self.mode = Mode::Homing;
                // A set-point still waiting for the handshake is of the old zero: sent
                // after the homing it would move the drives to it in the new frame.
                if let Some(targets) = self.pending.take() {
                    let text = format!("set-point {targets:?} mm dropped by the homing before the drives took it");
                    self.note(Event::warn(Kind::Setpoint, text).setpoint(&targets, None));
                }
                self.start(Job::Homing(self.all_nodes()));
                Ok(Admitted::Started)
            }
            Request::Mode(m) => {
                self.mode = m;
                self.flight_case = None;
                self.note(Event::info(Kind::Mode, format!("mode {m}")).mode(m));
                Ok(Admitted::Done)
            }
        }
    }
}
