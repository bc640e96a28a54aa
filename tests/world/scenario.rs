//! One seed, one scenario: what an operator, the host and the rest of the bus do to the
//! rig, chosen at random steps of virtual time. The benign things (set-point bursts,
//! flight cases, mode changes, E-stops and resets at any instant, homing, host stalls up
//! to 80 ms, a lost frame now and then) must never fault a drive; the harmful ones (a
//! stall past the budgets, a storm of lost frames, a reboot, an EMCY, another master's
//! NMT, SDO or RPDO, a bus outage) are declared as causes (`World::cause`), and the
//! invariants decide what they may lead to.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use morphd::canopen::nmt::NmtCommand;
use morphd::canopen::{CobId, Frame};
use morphd::daemon::request::Request;
use morphd::daemon::status::Mode;
use morphd::od::Value;
use morphd::sim::faults::Fault;

use super::invariants::{Checker, Stats};
use super::rig::World;

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

fn frame(id: u16, data: &[u8]) -> Frame {
    Frame::new(CobId::new(id).expect("11-bit"), data).expect("fits")
}

/// Something to undo later (the end of a lost-frame storm, of an outage).
enum Undo {
    RxDrop(f64),
    LinkUp,
}

pub struct Outcome {
    pub stats: Stats,
    pub actions: usize,
}

/// Runs seed `seed` for `length` of virtual time, then leaves the rig alone for 2 s;
/// the first broken invariant ends it, with the scenario's last steps.
pub fn run(seed: u64, length: Duration) -> Result<Outcome, String> {
    let mut w = World::new(morphd::config::builtin(), seed);
    let mut c = Checker::new(&w);
    let mut trace: VecDeque<String> = VecDeque::new();
    let mut undo: Vec<(Instant, Undo)> = Vec::new();
    let end = w.now + length;
    let mut actions = 0;
    let fail = |v: String, trace: &VecDeque<String>| {
        let steps: Vec<&str> = trace.iter().map(String::as_str).collect();
        format!("seed {seed}: {v}\nlast steps:\n  {}", steps.join("\n  "))
    };
    while w.now < end {
        let gap = if w.rng.chance(0.3) { ms(w.rng.below(16)) } else { ms(5 + w.rng.below(150)) };
        let mut until = w.now + gap;
        if let Some(t) = undo.iter().map(|(t, _)| *t).min() {
            until = until.min(t);
        }
        let d = until.saturating_duration_since(w.now);
        w.run_checked(d, &mut |w| c.check(w));
        if let Some(v) = c.violation.take() {
            return Err(fail(v, &trace));
        }
        let now = w.now;
        let mut i = 0;
        while i < undo.len() {
            if undo[i].0 <= now {
                match undo.remove(i).1 {
                    Undo::RxDrop(p) => w.rx_drop = p,
                    Undo::LinkUp => w.link(true),
                }
            } else {
                i += 1;
            }
        }
        if let Some(what) = act(&mut w, &mut undo) {
            actions += 1;
            trace.push_back(format!("{:.4} s: {what}", w.t_s()));
            if trace.len() > 40 {
                trace.pop_front();
            }
        }
    }
    for (_, u) in undo.drain(..) {
        match u {
            Undo::RxDrop(p) => w.rx_drop = p,
            Undo::LinkUp => w.link(true),
        }
    }
    w.run_checked(Duration::from_secs(2), &mut |w| c.check(w));
    c.finish(&w);
    if let Some(v) = c.violation.take() {
        return Err(fail(v, &trace));
    }
    Ok(Outcome { stats: c.stats.clone(), actions })
}

/// Four displacements near a common level, inside the travel and the neighbour limit.
fn random_setpoint(w: &mut World) -> Vec<f64> {
    let level = (w.rng.f() - 0.5) * 2.0;
    (0..w.sims.len()).map(|_| ((level + (w.rng.f() - 0.5) * 0.4) * 1000.0).round() / 1000.0).collect()
}

/// One step of the scenario; what it did, if anything.
fn act(w: &mut World, undo: &mut Vec<(Instant, Undo)>) -> Option<String> {
    let mode = w.core.mode();
    let n = w.sims.len();
    let roll = w.rng.below(100);
    let r = match roll {
        0..=29 => match mode {
            Mode::Manual => Request::Setpoint(random_setpoint(w)),
            Mode::FlightCase => {
                let cases = &w.table.cases;
                Request::FlightCase(cases[w.rng.below(cases.len() as u64) as usize].id)
            }
            Mode::Estop if !w.job_running() => Request::Reset,
            _ => return None,
        },
        30..=35 => Request::Mode(Mode::Manual),
        36..=39 => Request::Mode(Mode::FlightCase),
        40..=43 => Request::Estop,
        // An E-stop while a reset or a homing runs.
        44..=47 if w.job_running() => Request::Estop,
        44..=47 if mode == Mode::Estop => Request::Reset,
        48..=49 => Request::Mode(Mode::Homing),
        50 => Request::Rereference,
        51..=64 => {
            let d = ms(5 + w.rng.below(76));
            w.stall(d);
            return Some(format!("host stalls {} ms", d.as_millis()));
        }
        65 => {
            let d = ms(150 + w.rng.below(450));
            w.cause(d, format!("host stall of {} ms", d.as_millis()));
            w.stall(d);
            return Some(format!("host stalls {} ms (past the budgets)", d.as_millis()));
        }
        66..=67 => {
            let p = if w.rng.chance(0.5) { 0.0 } else { 0.002 };
            w.rx_drop = p;
            return Some(format!("the host loses {:.1} % of received frames", p * 100.0));
        }
        68 => {
            let d = ms(50 + w.rng.below(250));
            let before = w.rx_drop;
            w.rx_drop = 0.6;
            w.cause(d, "a storm of lost frames".into());
            undo.push((w.now + d, Undo::RxDrop(before)));
            return Some(format!("the host loses 60 % of received frames for {} ms", d.as_millis()));
        }
        69 => {
            let i = w.rng.below(n as u64) as usize;
            let now = w.now;
            w.cause(Duration::ZERO, format!("drive {i} reboots"));
            w.sims[i].inject(Fault::Reboot, now);
            return Some(format!("drive {i} reboots"));
        }
        70 => {
            let i = w.rng.below(n as u64) as usize;
            let now = w.now;
            w.cause(Duration::ZERO, format!("drive {i} raises EMCY 0x8611"));
            w.sims[i].inject(Fault::Emcy { code: 0x8611, manufacturer: [0; 5] }, now);
            return Some(format!("drive {i} raises EMCY 0x8611 (following error)"));
        }
        71..=72 => return Some(foreign(w)),
        73 if !w.link_down => {
            let d = ms(20 + w.rng.below(480));
            w.cause(d, "a bus outage".into());
            w.link(false);
            undo.push((w.now + d, Undo::LinkUp));
            return Some(format!("the bus goes down for {} ms", d.as_millis()));
        }
        _ => return None,
    };
    let what = format!("{r:?}");
    w.request(r);
    Some(what)
}

/// Another master on the bus: an NMT command, an SDO enable and move, or a forged
/// set-point RPDO.
fn foreign(w: &mut World) -> String {
    let i = w.rng.below(w.sims.len() as u64) as usize;
    let node = w.config.drives[i].node_id;
    let cpm = w.config.mechanism.counts_per_mm();
    let target = ((w.rng.f() - 0.5) * 1.0 * cpm).round() as i32;
    w.cause(Duration::from_secs(6), format!("another master acts on node {node}"));
    match w.rng.below(3) {
        0 => {
            let c = if w.rng.chance(0.5) { NmtCommand::Stop } else { NmtCommand::PreOperational };
            w.foreign(c.frame(Some(node)), i, false);
            format!("another master: NMT {c:?} to node {node}")
        }
        1 => {
            let sdo = 0x600 + u16::from(node.get());
            let t = target.to_le_bytes();
            w.foreign(frame(sdo, &[0x23, 0x7A, 0x60, 0, t[0], t[1], t[2], t[3]]), i, false);
            for word in [0x06u16, 0x07, 0x0F, 0x3F] {
                let b = word.to_le_bytes();
                w.foreign(frame(sdo, &[0x2B, 0x40, 0x60, 0, b[0], b[1], 0, 0]), i, true);
            }
            format!("another master: SDO enable and move node {node} to {target} counts")
        }
        _ => {
            let f = w.rpdos[i].frame(&[Value::Unsigned(0x3F), Value::Signed(target.into())]).expect("the mapping");
            w.foreign(f, i, true);
            format!("another master: forged RPDO1 to node {node}, target {target} counts")
        }
    }
}
