//! Throughput figures for BENCHMARKS.md (not timed tests): `cargo bench --bench throughput`.
//!
//! 1. the sans-I/O router (`Master::handle_frame` + `poll_event`) on TPDO traffic,
//! 2. frames through the whole driver task from an in-process bus to a subscriber,
//! 3. SDO round trips per second to a simulated drive on the in-process bus,
//! 4. the actuator model's steps per second,
//! 5. the simulated EPOS2 nodes (CANopen node, CiA 402 device, sampled regulators,
//!    plant) in simulated seconds per wall second, one drive and four, enabled and
//!    holding position against the skin, with a SYNC and its TPDOs every millisecond.

use std::sync::Arc;
use std::time::{Duration, Instant};

use morphd::bus::{self, BusPort, MemoryBus};
use morphd::canopen::master::{Master, MasterEvent};
use morphd::canopen::sdo::SdoConfig;
use morphd::canopen::{CobId, Frame, NodeId, ObjectIndex};

fn report(name: &str, count: u64, took: Duration, unit: &str) {
    println!(
        "{name:<48} {:>14.0} {unit}/s   ({count} in {:.3} s)",
        count as f64 / took.as_secs_f64(),
        took.as_secs_f64()
    );
}

fn router() {
    let mut m = Master::new(SdoConfig::default());
    let frames: Vec<Frame> =
        (0..4u16).map(|n| Frame::new(CobId::new(0x181 + n).unwrap(), &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap()).collect();
    let now = Instant::now();
    let total = 20_000_000u64;
    let t0 = Instant::now();
    let mut events = 0u64;
    for k in 0..total {
        m.handle_frame(frames[(k & 3) as usize], now);
        while let Some(e) = m.poll_event() {
            if let MasterEvent::Pdo { .. } = e {
                events += 1;
            }
        }
    }
    report("router: TPDO frames routed (one core)", events, t0.elapsed(), "frames");
}

fn driver_task(rt: &tokio::runtime::Runtime) {
    rt.block_on(async {
        let bus = MemoryBus::new();
        let peer = bus.port();
        let (h, _task) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
        let mut events = h.subscribe().unwrap();
        // Make sure the subscription is in place.
        h.send(vec![]).await.unwrap();
        let total = 2_000_000u64;
        let t0 = Instant::now();
        let producer = tokio::spawn(async move {
            for k in 0..total {
                peer.send(Frame::new(CobId::new(0x181 + (k & 3) as u16).unwrap(), &k.to_le_bytes()).unwrap())
                    .await
                    .unwrap();
                if k % 4096 == 0 {
                    tokio::task::yield_now().await;
                }
            }
            peer
        });
        let mut got = 0u64;
        while got < total {
            if let Some(MasterEvent::Pdo { .. }) = events.recv().await {
                got += 1;
            }
        }
        let _ = producer.await;
        report("driver task: bus -> router -> subscriber", got, t0.elapsed(), "frames");
    });
}

fn sdo_round_trips(rt: &tokio::runtime::Runtime) {
    rt.block_on(async {
        let config = morphd::config::builtin();
        let bus = MemoryBus::new();
        let n = NodeId::new(1).unwrap();
        let (_sims, _t) =
            morphd::sim::runner::spawn(BusPort::Memory(bus.port()), &config, Arc::new(morphd::od::epos2()), &[n]);
        let (h, _task) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
        let at = ObjectIndex::new(0x1000, 0);
        h.upload(n, at).await.unwrap();
        let count = 50_000u64;
        let t0 = Instant::now();
        for _ in 0..count {
            h.upload(n, at).await.unwrap();
        }
        report("SDO expedited reads, in-process, one node", count, t0.elapsed(), "round trips");
        // Four nodes at once: one SDO channel each.
        let nodes: Vec<NodeId> = (2..=5).map(|k| NodeId::new(k).unwrap()).collect();
        let (_sims4, _t4) =
            morphd::sim::runner::spawn(BusPort::Memory(bus.port()), &config, Arc::new(morphd::od::epos2()), &nodes);
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for &node in &nodes {
            let h = h.clone();
            tasks.push(tokio::spawn(async move {
                for _ in 0..count / 4 {
                    h.upload(node, at).await.unwrap();
                }
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
        report("SDO expedited reads, in-process, four nodes", count, t0.elapsed(), "round trips");
    });
}

fn physics() {
    use morphd::sim::offline::{self, GainSource, Scenario};
    let config = morphd::config::builtin();
    let od = std::sync::Arc::new(morphd::od::epos2());
    let gains = offline::paper_gains(&config, &od, GainSource::Drive).unwrap();
    let t0 = Instant::now();
    let samples = offline::run_paper(&config, gains, Scenario::Ramp, 20.0, 1.0);
    let steps = (20.0 / config.sim.time_step.as_secs_f64()) as u64;
    assert!(!samples.is_empty());
    report("paper model steps (10 us each)", steps, t0.elapsed(), "steps");
    // The simulated EPOS2: per 1 ms one position sample, ten current samples, 100 physics steps.
    let plan = morphd::daemon::plan::plan(&config, &od, &config.drives[0]).unwrap();
    let params: Vec<_> = plan.params.iter().map(|p| (p.object, p.value.clone())).collect();
    let t0 = Instant::now();
    let run = offline::run_epos2(&config, od, &params, Scenario::Ramp, 20.0, 1.0, None);
    assert!(run.faults.is_empty() && !run.samples.is_empty());
    report("simulated EPOS2 motion periods (1 ms of drive time each)", 20_000, t0.elapsed(), "periods");
}

/// An expedited SDO download of `data` (1, 2 or 4 bytes) to `node`, as a master sends it.
fn sdo_download(node: NodeId, at: ObjectIndex, data: &[u8]) -> Frame {
    let command = match data.len() {
        1 => 0x2F,
        2 => 0x2B,
        _ => 0x23,
    };
    let mut b = [command, at.index as u8, (at.index >> 8) as u8, at.sub, 0, 0, 0, 0];
    b[4..4 + data.len()].copy_from_slice(data);
    Frame::new(morphd::canopen::cob::sdo_rx(node), &b).unwrap()
}

/// Simulated seconds per wall second of `drives` simulated EPOS2s, each enabled in
/// profile position mode (NMT operational, shutdown, switch on, enable operation over
/// SDO) and holding against the skin, with a SYNC every millisecond as the daemon sends
/// it, each answered by the drive's TPDO1 (set SYNC-cyclic).
fn sim_speed(drives: u8, simulated_s: u64) {
    use morphd::od::objects as o;
    let config = morphd::config::builtin();
    let od = Arc::new(morphd::od::epos2());
    let t0 = Instant::now();
    let mut nodes: Vec<_> = (1..=drives)
        .map(|k| morphd::sim::node::SimNode::new(NodeId::new(k).unwrap(), &config, Arc::clone(&od), t0))
        .collect();
    let sync = morphd::canopen::sync::sync_frame();
    let start = Frame::new(CobId::new(0).unwrap(), &[0x01, 0]).unwrap();
    // TPDO1 (the statusword) at every SYNC, set while pre-operational.
    let tpdo1_type = ObjectIndex::new(0x1800, 2);
    let mut setup: Vec<Frame> = nodes.iter().map(|n| sdo_download(n.node(), tpdo1_type, &[1])).collect();
    setup.push(start);
    for n in &nodes {
        let node = n.node();
        setup.push(sdo_download(node, o::MODES_OF_OPERATION, &[1]));
        for cw in [6u16, 7, 15] {
            setup.push(sdo_download(node, o::CONTROLWORD, &cw.to_le_bytes()));
        }
    }
    let mut now = t0;
    let mut frames_out = 0u64;
    for f in setup {
        now += Duration::from_millis(1);
        for n in nodes.iter_mut() {
            n.handle_frame(f, now);
            while n.poll_transmit(now).is_some() {}
        }
    }
    let enabled = nodes.iter().filter(|n| n.snapshot().state == morphd::cia402::State::OperationEnabled).count();
    assert_eq!(enabled, nodes.len(), "every simulated drive enabled");
    let wall = Instant::now();
    let end = now + Duration::from_secs(simulated_s);
    let mut next_sync = now;
    while now < end {
        let due = nodes.iter().map(|n| n.poll_timeout()).min().unwrap().min(next_sync);
        now = due.max(now);
        if now >= next_sync {
            for n in nodes.iter_mut() {
                n.handle_frame(sync, now);
            }
            next_sync += Duration::from_millis(1);
        }
        for n in nodes.iter_mut() {
            n.handle_timeout(now);
            while n.poll_transmit(now).is_some() {
                frames_out += 1;
            }
        }
    }
    let took = wall.elapsed();
    assert!(frames_out >= simulated_s * 1000, "the drives answered the SYNCs ({frames_out} frames)");
    println!(
        "simulated EPOS2 x{drives}: {:>8.1} x real time   ({simulated_s} simulated s in {:.3} s, {frames_out} frames sent)",
        simulated_s as f64 / took.as_secs_f64(),
        took.as_secs_f64()
    );
}

fn main() {
    // `cargo bench --bench throughput -- sim`: only the parts whose name contains `sim`
    // (router, driver, sdo, physics, sim); every part without an argument.
    let only: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let run = |part: &str| only.is_empty() || only.iter().any(|o| part.contains(o.as_str()));
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    if run("router") {
        router();
    }
    if run("driver") {
        driver_task(&rt);
    }
    if run("sdo") {
        sdo_round_trips(&rt);
    }
    if run("physics") {
        physics();
    }
    if run("sim") {
        sim_speed(1, 20);
        sim_speed(4, 20);
    }
}
