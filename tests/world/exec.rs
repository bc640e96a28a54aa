//! The world's shell for jobs: the procedures `daemon::supervisor` runs (commissioning
//! writes, NMT start, the CiA 402 enable and homing machines), here sans-I/O over the
//! world's `Master`, one task per drive. Cancelling drops every task at once, as an
//! aborted job's `JoinSet` does; the real shell's cancellation is tested on tokio
//! (`tests/supervisor.rs`).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use morphd::bus::RequestError;
use morphd::canopen::master::Master;
use morphd::canopen::nmt::NmtCommand;
use morphd::canopen::sdo::{RequestId, SdoError, SdoReply, SdoRequest};
use morphd::canopen::{NodeId, ObjectIndex};
use morphd::cia402::enable::POLL;
use morphd::cia402::{EnableStep, Enabler, Homing, HomingStep};
use morphd::daemon::failure::ProcedureError;
use morphd::od::objects::{CONTROLWORD, HOMING_METHOD, MODES_OF_OPERATION, STATUSWORD};

#[derive(Debug, Clone)]
pub enum Op {
    Write(ObjectIndex, Vec<u8>),
    Nmt(NmtCommand),
    Enable,
    /// Homing method 35, the mode put back to this one.
    Home(i8),
    /// Read the statusword; the task's result is it.
    ReadStatusword,
    /// The statusword read last shows the drive stopping or off, else the task fails (a
    /// reset's delivery of a stop still in flight, as the supervisor's).
    StopConfirmed,
}

#[derive(Debug)]
enum Cur {
    Simple,
    Enable { m: Enabler, writes: VecDeque<u16>, reading: bool },
    Home { m: Homing, polled: bool, reading: bool },
    Read,
}

#[derive(Debug)]
pub struct Task {
    pub node: NodeId,
    ops: VecDeque<Op>,
    cur: Option<Cur>,
    sdo: Option<RequestId>,
    until: Option<Instant>,
    pub word: Option<u16>,
    /// How it ended, once it has.
    pub ended: Option<Outcome>,
}

/// How a task ended.
pub type Outcome = Result<Option<u16>, ProcedureError>;

impl Task {
    pub fn new(node: NodeId, ops: Vec<Op>) -> Task {
        Task { node, ops: ops.into(), cur: None, sdo: None, until: None, word: None, ended: None }
    }

    fn sdo_error(&self, e: SdoError) -> ProcedureError {
        ProcedureError::Sdo { node: self.node, error: RequestError::Sdo(e) }
    }

    /// The link went down: a transfer in progress has failed.
    pub fn fail_pending(&mut self, e: SdoError) {
        if self.sdo.take().is_some() && self.ended.is_none() {
            self.ended = Some(Err(self.sdo_error(e)));
        }
    }

    fn request(&mut self, m: &mut Master, r: SdoRequest, now: Instant) {
        self.sdo = Some(m.sdo(self.node, r, now));
    }

    /// Runs what can run now; `Some` once the task has ended.
    pub fn step(&mut self, m: &mut Master, now: Instant, timeout: Duration) -> Option<Outcome> {
        loop {
            if self.sdo.is_some() {
                return None;
            }
            if let Some(t) = self.until {
                if now < t {
                    return None;
                }
                self.until = None;
            }
            match self.cur.take() {
                None => match self.ops.pop_front() {
                    None => return Some(Ok(self.word)),
                    Some(Op::Write(o, data)) => {
                        self.cur = Some(Cur::Simple);
                        self.request(m, SdoRequest::Download(o, data), now);
                    }
                    Some(Op::Nmt(c)) => m.nmt(c, Some(self.node)),
                    Some(Op::Enable) => {
                        self.cur = Some(Cur::Enable {
                            m: Enabler::enable(now, timeout),
                            writes: VecDeque::new(),
                            reading: false,
                        })
                    }
                    Some(Op::Home(mode)) => {
                        self.cur =
                            Some(Cur::Home { m: Homing::then_mode(now, timeout, mode), polled: false, reading: false })
                    }
                    Some(Op::ReadStatusword) => {
                        self.cur = Some(Cur::Read);
                        self.request(m, SdoRequest::Upload(STATUSWORD), now);
                    }
                    Some(Op::StopConfirmed) => {
                        let statusword = self.word.unwrap_or(0);
                        let state = morphd::cia402::State::from_statusword(statusword);
                        if matches!(state, morphd::cia402::State::SwitchedOn | morphd::cia402::State::OperationEnabled)
                        {
                            return Some(Err(ProcedureError::StopNotConfirmed { node: self.node, statusword }));
                        }
                    }
                },
                Some(Cur::Enable { m: machine, mut writes, .. }) => {
                    if let Some(w) = writes.pop_front() {
                        self.cur = Some(Cur::Enable { m: machine, writes, reading: false });
                        self.request(m, SdoRequest::Download(CONTROLWORD, w.to_le_bytes().to_vec()), now);
                    } else {
                        self.cur = Some(Cur::Enable { m: machine, writes, reading: true });
                        self.request(m, SdoRequest::Upload(STATUSWORD), now);
                    }
                }
                Some(Cur::Home { m: machine, polled, .. }) => match machine.step() {
                    HomingStep::Done => {}
                    HomingStep::Failed(error) => {
                        return Some(Err(ProcedureError::Homing { node: self.node, error, sdo: None }));
                    }
                    HomingStep::SetMode(v) => {
                        self.cur = Some(Cur::Home { m: machine, polled, reading: false });
                        self.request(m, SdoRequest::Download(MODES_OF_OPERATION, vec![v as u8]), now);
                    }
                    HomingStep::SetMethod(v) => {
                        self.cur = Some(Cur::Home { m: machine, polled, reading: false });
                        self.request(m, SdoRequest::Download(HOMING_METHOD, vec![v as u8]), now);
                    }
                    HomingStep::Controlword(w) => {
                        self.cur = Some(Cur::Home { m: machine, polled, reading: false });
                        self.request(m, SdoRequest::Download(CONTROLWORD, w.to_le_bytes().to_vec()), now);
                    }
                    HomingStep::ReadStatusword => {
                        if polled && self.until.is_none() {
                            self.until = Some(now + POLL);
                            self.cur = Some(Cur::Home { m: machine, polled: false, reading: false });
                            continue;
                        }
                        self.cur = Some(Cur::Home { m: machine, polled: true, reading: true });
                        self.request(m, SdoRequest::Upload(STATUSWORD), now);
                    }
                },
                Some(c @ (Cur::Simple | Cur::Read)) => self.cur = Some(c),
            }
        }
    }

    /// The completion of this task's SDO request; `Some` if the task ended with it.
    pub fn completed(&mut self, id: RequestId, result: Result<SdoReply, SdoError>, now: Instant) -> Option<Outcome> {
        if self.sdo != Some(id) {
            return None;
        }
        self.sdo = None;
        let word = |r: &SdoReply| match r {
            SdoReply::Uploaded(b) if b.len() >= 2 => u16::from_le_bytes([b[0], b[1]]),
            _ => 0,
        };
        match self.cur.take() {
            Some(Cur::Simple) => {
                if let Err(e) = result {
                    return Some(Err(self.sdo_error(e)));
                }
            }
            Some(Cur::Read) => match result {
                Ok(r) => self.word = Some(word(&r)),
                Err(e) => return Some(Err(self.sdo_error(e))),
            },
            Some(Cur::Enable { m: mut machine, writes, reading }) => match result {
                Err(e) => return Some(Err(self.sdo_error(e))),
                Ok(_) if !reading => self.cur = Some(Cur::Enable { m: machine, writes, reading }),
                Ok(r) => match machine.next(word(&r), now) {
                    EnableStep::Done => {}
                    EnableStep::Failed(error) => return Some(Err(ProcedureError::Enable { node: self.node, error })),
                    EnableStep::Wait => {
                        self.until = Some(now + POLL);
                        self.cur = Some(Cur::Enable { m: machine, writes, reading: false });
                    }
                    EnableStep::Write(words) => {
                        self.until = None;
                        self.cur =
                            Some(Cur::Enable { m: machine, writes: words.into_iter().collect(), reading: false });
                    }
                },
            },
            Some(Cur::Home { m: mut machine, polled, reading }) => {
                match (&result, reading) {
                    (Ok(r), true) => machine.statusword(word(r), now),
                    (Ok(_), false) => machine.written(),
                    (Err(_), _) => machine.step_failed(),
                }
                self.cur = Some(Cur::Home { m: machine, polled, reading: false });
            }
            None => {}
        }
        None
    }

    /// The next time this task wants to run (a poll wait).
    pub fn wake(&self) -> Option<Instant> {
        self.until.filter(|_| self.sdo.is_none())
    }
}
