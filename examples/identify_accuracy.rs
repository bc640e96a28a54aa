//! The identification's accuracy against the simulated drives' true plant, over plants
//! and noise seeds, on tokio's paused clock (exact and the same on any machine):
//! `cargo run --release --example identify_accuracy`. Prints the table BENCHMARKS.md
//! quotes: per plant and seed, the worst relative error over the four drives of each
//! parameter, and how many of the 95 % intervals hold the true value.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use morphd::bus::{self, BusPort, MemoryBus};
use morphd::canopen::NodeId;
use morphd::canopen::sdo::SdoConfig;
use morphd::config::Config;
use morphd::daemon::commission::{Options as CommissionOptions, commission};
use morphd::daemon::identify::{RECORD_PERIOD, Referencing, identify_drive};
use morphd::ident::Estimate;
use morphd::ident::plan::Options;
use morphd::sim::runner;

struct Plant {
    name: &'static str,
    inertia_x: f64,
    pitch: f64,
    skin: f64,
    coulomb: Option<f64>,
    viscous: Option<f64>,
    noise_mv: Option<f64>,
}

const PLANTS: [Plant; 6] = [
    Plant { name: "the model", inertia_x: 1.0, pitch: 0.5, skin: 30.0, coulomb: None, viscous: None, noise_mv: None },
    Plant {
        name: "issue: J x1.7, 0.4 mm, 45 N/mm",
        inertia_x: 1.7,
        pitch: 0.4,
        skin: 45.0,
        coulomb: None,
        viscous: None,
        noise_mv: None,
    },
    Plant {
        name: "J x0.6, 0.6 mm, 20 N/mm",
        inertia_x: 0.6,
        pitch: 0.6,
        skin: 20.0,
        coulomb: None,
        viscous: None,
        noise_mv: None,
    },
    Plant {
        name: "J x2.5, 0.3 mm, 80 N/mm",
        inertia_x: 2.5,
        pitch: 0.3,
        skin: 80.0,
        coulomb: None,
        viscous: None,
        noise_mv: None,
    },
    Plant {
        name: "issue + dry 2 mN m, B 1e-6",
        inertia_x: 1.7,
        pitch: 0.4,
        skin: 45.0,
        coulomb: Some(0.002),
        viscous: Some(1e-6),
        noise_mv: None,
    },
    Plant {
        name: "issue, LVDT noise 3 mV",
        inertia_x: 1.7,
        pitch: 0.4,
        skin: 45.0,
        coulomb: None,
        viscous: None,
        noise_mv: Some(3.0),
    },
];

fn config(p: &Plant, seed: u64) -> Config {
    let mut c = morphd::config::builtin();
    c.sim.seed = seed;
    c.sim.plant.inertia_kg_m2 = Some(c.motor.inertia_kg_m2 * p.inertia_x);
    c.sim.plant.travel_mm_per_rev = Some(p.pitch);
    c.sim.plant.skin_stiffness_n_per_mm = Some(p.skin);
    c.sim.plant.coulomb_friction_nm = p.coulomb;
    c.sim.plant.friction_nm_s_per_rad = p.viscous;
    if let Some(n) = p.noise_mv {
        c.sim.lvdt_noise_mv = n;
    }
    c
}

/// Worst relative error and intervals holding the truth, per parameter.
#[derive(Default)]
struct Score {
    worst: f64,
    held: usize,
    n: usize,
}

impl Score {
    fn add(&mut self, e: &Estimate, truth: f64) {
        self.worst = self.worst.max((e.value - truth).abs() / truth);
        self.n += 1;
        if e.contains(truth) {
            self.held += 1;
        }
    }
}

async fn run(c: Config) -> Result<([Score; 3], f64), String> {
    let bus = MemoryBus::new();
    let od = Arc::new(morphd::od::epos2());
    let nodes: Vec<NodeId> = c.drives.iter().map(|d| d.node_id).collect();
    let (_sims, _) = runner::spawn(BusPort::Memory(bus.port()), &c, Arc::clone(&od), &nodes);
    let (h, _) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    let report = commission(&h, &c, &od, &CommissionOptions::default(), &[]).await.map_err(|e| e.to_string())?;
    if !report.all_ok() {
        return Err(format!("{report}"));
    }
    h.start_heartbeat(c.network.master_node_id, Duration::from_millis(100)).map_err(|e| e.to_string())?;
    h.start_sync(RECORD_PERIOD).map_err(|e| e.to_string())?;
    let opts = Options::defaults(&c);
    let truth_j = c.sim.plant.inertia_kg_m2.unwrap_or(c.motor.inertia_kg_m2);
    let truth_p = c.sim.plant.travel_mm_per_rev.unwrap_or(c.mechanism.travel_mm_per_rev);
    let truth_k = c.sim.plant.skin_stiffness_n_per_mm.unwrap_or(c.sim.skin_stiffness_n_per_mm);
    let mut s: [Score; 3] = Default::default();
    let mut dry = 0.0;
    for d in &c.drives {
        let got = identify_drive(&h, &c, &od, d, &opts, Referencing::HomeHere, Arc::new(AtomicBool::new(false)))
            .await
            .map_err(|e| e.to_string())?;
        s[0].add(&got.statics.travel_mm_per_rev, truth_p);
        s[1].add(&got.statics.skin_stiffness_n_per_mm, truth_k);
        s[2].add(&got.dynamics.inertia_kg_m2, truth_j);
        dry += got.dynamics.coulomb_friction_nm.value / c.drives.len() as f64;
    }
    Ok((s, dry))
}

fn main() {
    println!(
        "| true plant | seed | pitch: worst error, CI holds | skin stiffness | inertia | dry friction, mean found |"
    );
    println!("|---|---|---|---|---|---|");
    for p in &PLANTS {
        for seed in [1u64, 2, 3] {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().start_paused(true).build().unwrap();
            let line = match rt.block_on(run(config(p, seed))) {
                Ok((s, dry)) => {
                    let cell = |s: &Score| format!("{:.2} %, {}/{}", 100.0 * s.worst, s.held, s.n);
                    let dry = format!("{:.2} mN m (true {:.1})", dry * 1e3, p.coulomb.unwrap_or(0.0) * 1e3);
                    format!("| {} | {seed} | {} | {} | {} | {dry} |", p.name, cell(&s[0]), cell(&s[1]), cell(&s[2]))
                }
                Err(e) => format!("| {} | {seed} | failed: {} | | | |", p.name, e.replace('|', "/")),
            };
            println!("{line}");
        }
    }
}
