//! Throughput figures for BENCHMARKS.md (not timed tests): `cargo bench --bench throughput`.
//!
//! 1. the sans-I/O router (`Master::handle_frame` + `poll_event`) on TPDO traffic,
//! 2. frames through the whole driver task from an in-process bus to a subscriber,
//! 3. SDO round trips per second to a simulated drive on the in-process bus,
//! 4. the actuator model's steps per second.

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

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    router();
    driver_task(&rt);
    sdo_round_trips(&rt);
    physics();
}
