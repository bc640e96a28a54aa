//! The seeded simulation of the whole rig (in the manner of FoundationDB's and
//! TigerBeetle's simulation testing): the supervisor's core, the master and four
//! simulated EPOS2s on a virtual CAN bus and a virtual clock, with random host stalls,
//! lost frames, bursts of set-points and flight cases, E-stops at random instants,
//! drive reboots, bus outages and another master on the bus; each scenario from one
//! seed, the invariants checked after every step (`world/invariants.rs`).
//!
//! `MORPHD_WORLD_SEEDS=N` runs N seeds (default 120, in two tests that run in
//! parallel); `MORPHD_WORLD_SEED=S` replays one; `MORPHD_WORLD_SECONDS` sets each
//! scenario's length (default 6 s of virtual time).

#[path = "world/exec.rs"]
mod exec;
#[path = "world/invariants.rs"]
mod invariants;
#[path = "world/rig.rs"]
mod rig;
#[path = "world/scenario.rs"]
mod scenario;

use std::time::Duration;

#[test]
fn a_quiet_world_brings_the_rig_up_and_holds_it() {
    let mut w = rig::World::new(morphd::config::builtin(), 1);
    w.run_for(Duration::from_secs(1));
    let s = w.core.status();
    assert!(
        s.drives.iter().all(|d| d.fault.is_none() && d.state == Some(morphd::cia402::State::OperationEnabled)),
        "{:?}",
        s.drives
    );
    w.request(morphd::daemon::request::Request::Setpoint(vec![0.5, 0.4, 0.5, 0.4]));
    w.run_for(Duration::from_secs(2));
    for s in &w.sims {
        let snap = s.snapshot();
        assert!((snap.position_mm - snap.target_mm).abs() < 0.01, "{snap:?}");
    }
}

fn env_u64(name: &str) -> Option<u64> {
    let v = std::env::var(name).ok()?;
    Some(v.parse().unwrap_or_else(|_| panic!("{name}={v:?}: expected a whole number")))
}

/// Seeds `part`, `part + parts`, ... below the seed count, or the one to replay.
fn seeds(part: u64, parts: u64) {
    let length = Duration::from_secs(env_u64("MORPHD_WORLD_SECONDS").unwrap_or(6));
    let list: Vec<u64> = match env_u64("MORPHD_WORLD_SEED") {
        Some(s) if s % parts == part => vec![s],
        Some(_) => Vec::new(),
        None => (0..env_u64("MORPHD_WORLD_SEEDS").unwrap_or(120)).filter(|s| s % parts == part).collect(),
    };
    let mut total = invariants::Stats::default();
    let mut actions = 0;
    for &seed in &list {
        match scenario::run(seed, length) {
            Ok(o) => {
                actions += o.actions;
                total.setpoints_accepted += o.stats.setpoints_accepted;
                total.setpoints_taken += o.stats.setpoints_taken;
                total.setpoints_reported += o.stats.setpoints_reported;
                total.estops += o.stats.estops;
                total.repowered_by_foreign += o.stats.repowered_by_foreign;
                total.faults += o.stats.faults;
                total.stops_by_sdo += o.stats.stops_by_sdo;
                total.lost_to_foreign += o.stats.lost_to_foreign;
            }
            Err(e) => panic!("{e}\nreplay: MORPHD_WORLD_SEED={seed} cargo test --test world"),
        }
    }
    println!("{} seeds x {} s, {actions} scenario steps: {total:?}", list.len(), length.as_secs());
    if list.len() >= 20 {
        // The scenarios must exercise what the invariants guard, or they prove nothing.
        assert!(total.setpoints_taken > 0 && total.estops > 0 && total.faults > 0, "{total:?}");
    }
}

#[test]
fn every_invariant_holds_on_even_seeds() {
    seeds(0, 2);
}

#[test]
fn every_invariant_holds_on_odd_seeds() {
    seeds(1, 2);
}
