//! Configurations sized by their drives: a two-drive bench and a six-drive rig run
//! `morphd demo --config FILE` and the supervisor takes setpoints of their length.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use morphd::bus::{self, BusPort, MemoryBus};
use morphd::canopen::NodeId;
use morphd::canopen::sdo::SdoConfig;
use morphd::daemon::supervisor::{self, Refusal, Request, StartOptions};
use morphd::sim::runner;

const WING: &str = include_str!("../configs/wing.toml");

/// wing.toml with `n` drives (act1.. on nodes 1..), neighbours in a chain, and a
/// flight-case table with `n` columns (case 19 included), both written into `dir`.
fn config_with_drives(dir: &Path, n: usize) -> PathBuf {
    let first = WING.find("[[drives]]").unwrap();
    let mut text = WING[..first].to_string();
    let chain: Vec<String> = (1..n).map(|k| format!("[\"act{k}\", \"act{}\"]", k + 1)).collect();
    let old = "neighbours = [[\"act1\", \"act2\"], [\"act3\", \"act4\"], [\"act1\", \"act3\"], [\"act2\", \"act4\"]]";
    assert!(text.contains(old));
    text = text.replace(old, &format!("neighbours = [{}]", chain.join(", ")));
    text = text.replace("flight_cases = \"flight-cases.csv\"", "flight_cases = \"cases.csv\"");
    for k in 1..=n {
        text += &format!(
            "\n[[drives]]\nname = \"act{k}\"\nnode_id = {k}\nchord_percent = 40.0\nlvdt = {{ offset_mv = 2500.0, mv_per_mm = 500.0 }}\n"
        );
    }
    let path = dir.join(format!("rig-{n}.toml"));
    std::fs::write(&path, text).unwrap();
    let mut table = format!("# test table for {n} drives\n{}\n", morphd::daemon::flight_cases::header(n));
    let row: Vec<String> = (0..n).map(|k| format!("{:.2}", 0.3 + 0.1 * k as f64)).collect();
    table += &format!("19,0.15,1.5,0,{}\n", row.join(","));
    std::fs::write(dir.join("cases.csv"), table).unwrap();
    path
}

#[test]
fn morphd_demo_runs_a_two_and_a_six_drive_configuration() {
    let dir = tempfile::tempdir().unwrap();
    for n in [2usize, 6] {
        let cfg = config_with_drives(dir.path(), n);
        let o = Command::new(env!("CARGO_BIN_EXE_morphd"))
            .args(["demo", "--config", cfg.to_str().unwrap(), "--seconds", "3", "--listen", "127.0.0.1:0"])
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{n} drives: {out}\n{}", String::from_utf8_lossy(&o.stderr));
        assert!(out.contains(&format!("{n} simulated EPOS2 drives")), "{out}");
        assert!(out.contains("flight case 19"), "{out}");
        for k in 1..=n {
            assert!(out.lines().any(|l| l.starts_with(&format!("{k} ")) && l.contains(&format!("act{k}"))), "{out}");
        }
    }
}

#[tokio::test(start_paused = true)]
async fn the_supervisor_takes_setpoints_of_the_configured_length() {
    let dir = tempfile::tempdir().unwrap();
    for n in [2usize, 6] {
        let config = morphd::config::load(&config_with_drives(dir.path(), n)).unwrap();
        let bus = MemoryBus::new();
        let od = Arc::new(morphd::od::epos2());
        let nodes: Vec<NodeId> = config.drives.iter().map(|d| d.node_id).collect();
        let (_sims, _t) = runner::spawn(BusPort::Memory(bus.port()), &config, Arc::clone(&od), &nodes);
        let (h, _d) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
        let sup = supervisor::start(
            h,
            Arc::new(config),
            od,
            StartOptions {
                commission: true,
                record: None,
                stop: None,
                wait_for_reset: false,
                accept_unverified: false,
            },
        )
        .await
        .unwrap();
        let e = sup.request(Request::Setpoint(vec![0.5; 4])).await.unwrap_err();
        assert!(
            matches!(&e, Refusal::Setpoint(_))
                && e.to_string().contains(&format!("4 setpoints given; this configuration has {n} drives")),
            "{e}"
        );
        sup.request(Request::Setpoint(vec![0.5; n])).await.unwrap();
        let mut reached = false;
        for _ in 0..400 {
            tokio::time::sleep(Duration::from_millis(50)).await;
            let s = sup.status();
            if s.drives.len() == n && s.drives.iter().all(|d| d.lvdt_mm.is_some_and(|l| (l - 0.5).abs() < 0.02)) {
                reached = true;
                break;
            }
        }
        assert!(reached, "{n} drives: {:?}", sup.status().drives.iter().map(|d| d.lvdt_mm).collect::<Vec<_>>());
        sup.shutdown().await;
    }
}
