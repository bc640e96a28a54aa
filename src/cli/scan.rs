//! `morphd scan`: what is on the bus, read-only. Every node 1..=127 is asked its device
//! type (0x1000) over SDO, all at once; each that answers is read further (identity
//! 0x1018:01-04, the software and hardware version 0x2003:01/02 where the EDS has them,
//! the error register 0x1001 and the error history 0x1003); heartbeats heard meanwhile
//! give each node's NMT state. Each node is marked against the configuration. No NMT
//! command, no SDO download: nothing on the bus changes.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::Duration;

use serde::Serialize;

use super::ConfigArg;
use super::bus_arg::{MasterBusArg, load_od, runtime};
use crate::bus::BusHandle;
use crate::canopen::nmt::NmtState;
use crate::canopen::sdo::SdoConfig;
use crate::canopen::{NodeId, ObjectIndex};
use crate::od::{DataType, ObjectDictionary, objects};

#[derive(Debug, clap::Args)]
pub struct ScanArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: MasterBusArg,
    /// How long each SDO request waits for its answer, in ms (one try: a node that does
    /// not answer in this time is listed only if its heartbeat is heard).
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(10..=10_000))]
    pub timeout_ms: u64,
    /// Print a JSON list, one object per node, each with a "node" number.
    #[arg(long)]
    pub json: bool,
}

/// One node as the scan found it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Found {
    pub node: u8,
    /// `configured` (a drive of the configuration, found), `missing` (configured, not
    /// found) or `unexpected` (found, not configured).
    pub status: &'static str,
    /// The configured drive's name.
    pub name: Option<String>,
    pub answers_sdo: bool,
    pub device_type: Option<u32>,
    pub vendor_id: Option<u32>,
    pub product_code: Option<u32>,
    pub revision: Option<u32>,
    pub serial: Option<u32>,
    pub software_version: Option<u32>,
    pub hardware_version: Option<u32>,
    /// From its heartbeat, if one was heard.
    pub nmt: Option<String>,
    pub error_register: Option<u8>,
    /// 0x1003:01.. newest first: each as 0xIIIICCCC (manufacturer info, error code), with
    /// the code's text.
    pub error_history: Vec<String>,
}

async fn read_u32(h: &BusHandle, node: NodeId, at: ObjectIndex, t: DataType) -> Option<u32> {
    h.read(node, at, t).await.ok()?.as_i128().and_then(|v| u32::try_from(v).ok())
}

/// Everything the scan reads of one node that answered 0x1000.
async fn read_node(h: &BusHandle, od: &ObjectDictionary, node: NodeId, device_type: u32) -> Found {
    let identity = |sub| read_u32(h, node, ObjectIndex::new(0x1018, sub), DataType::Unsigned32);
    let version = |sub| async move {
        let at = ObjectIndex::new(objects::VERSION, sub);
        let entry = od.entry(at)?;
        h.read(node, at, entry.data_type).await.ok()?.as_i128().and_then(|v| u32::try_from(v).ok())
    };
    let error_register =
        read_u32(h, node, objects::ERROR_REGISTER, DataType::Unsigned8).await.and_then(|v| u8::try_from(v).ok());
    let count = read_u32(h, node, ObjectIndex::new(objects::ERROR_HISTORY, 0), DataType::Unsigned8).await.unwrap_or(0);
    let mut error_history = Vec::new();
    for sub in 1..=u8::try_from(count.min(254)).expect("at most 254") {
        let at = ObjectIndex::new(objects::ERROR_HISTORY, sub);
        if let Some(e) = read_u32(h, node, at, DataType::Unsigned32).await {
            let code = u16::try_from(e & 0xFFFF).expect("16 bits");
            error_history.push(format!("0x{e:08X} ({})", crate::canopen::emcy::describe_epos2(code)));
        }
    }
    Found {
        node: node.get(),
        status: "",
        name: None,
        answers_sdo: true,
        device_type: Some(device_type),
        vendor_id: identity(1).await,
        product_code: identity(2).await,
        revision: identity(3).await,
        serial: identity(4).await,
        software_version: version(1).await,
        hardware_version: version(2).await,
        nmt: None,
        error_register,
        error_history,
    }
}

fn silent(node: u8) -> Found {
    Found {
        node,
        status: "",
        name: None,
        answers_sdo: false,
        device_type: None,
        vendor_id: None,
        product_code: None,
        revision: None,
        serial: None,
        software_version: None,
        hardware_version: None,
        nmt: None,
        error_register: None,
        error_history: Vec::new(),
    }
}

pub async fn scan(
    h: &BusHandle,
    config: &crate::config::Config,
    od: &ObjectDictionary,
    listen: Duration,
) -> Vec<Found> {
    let mut tap = h.tap().ok();
    let t0 = tokio::time::Instant::now();
    let asked = (1..=127u8).map(|k| {
        let node = NodeId::new(k).expect("1..=127");
        async move { (node, read_u32(h, node, objects::DEVICE_TYPE, DataType::Unsigned32).await) }
    });
    let answered = futures_util::future::join_all(asked).await;
    let mut found: BTreeMap<u8, Found> = BTreeMap::new();
    for (node, device_type) in answered {
        if let Some(t) = device_type {
            found.insert(node.get(), read_node(h, od, node, t).await);
        }
    }
    // Heartbeats: listened for at least `listen` in all (one heartbeat period and more).
    tokio::time::sleep_until(t0 + listen).await;
    let mut heard: BTreeMap<u8, NmtState> = BTreeMap::new();
    if let Some(tap) = tap.as_mut() {
        while let Ok(t) = tap.try_recv() {
            let Some(f) = t.canopen() else { continue };
            let id = f.raw_id();
            if (0x701..=0x77F).contains(&id)
                && let Some(state) = NmtState::from_heartbeat(f.data())
            {
                heard.insert(u8::try_from(id - 0x700).expect("1..=127"), state);
            }
        }
    }
    for (&node, state) in &heard {
        // A boot-up message is the node entering pre-operational by itself (CiA 301).
        let nmt = match state {
            NmtState::BootUp => "pre-operational (boot-up heard)".to_string(),
            s => s.to_string(),
        };
        found.entry(node).or_insert_with(|| silent(node)).nmt = Some(nmt);
    }
    for d in &config.drives {
        let k = d.node_id.get();
        let entry = found.entry(k).or_insert_with(|| Found { status: "missing", ..silent(k) });
        entry.name = Some(d.name.clone());
        if entry.status.is_empty() {
            entry.status = "configured";
        }
    }
    for f in found.values_mut().filter(|f| f.status.is_empty()) {
        f.status = "unexpected";
    }
    found.into_values().collect()
}

fn hex(v: Option<u32>) -> String {
    v.map_or("-".into(), |v| format!("0x{v:08X}"))
}

/// Exit 0, or 3 when a configured drive was not found.
pub fn run(args: &ScanArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = load_od(&config)?;
    runtime()?.block_on(async {
        let opened = args.bus.open(&config, &od, "scan")?;
        let timeout = Duration::from_millis(args.timeout_ms);
        let sdo = SdoConfig { timeout, upload_retries: 0, ..super::commission::sdo_config(&config) };
        let (h, _task) = crate::bus::spawn_precise(opened.port, sdo);
        let listen = timeout.max(config.network.heartbeat_period * 3 / 2);
        let found = scan(&h, &config, &od, listen).await;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&found)?);
        } else {
            println!("node  status      name    device type  vendor      product     revision    serial      NMT                             errors");
            for f in &found {
                let errors = match (f.error_register, f.error_history.len()) {
                    (None, _) => "-".to_string(),
                    (Some(r), 0) => format!("register 0x{r:02X}"),
                    (Some(r), n) => format!("register 0x{r:02X}; history ({n}): {}", f.error_history.join(", ")),
                };
                println!(
                    "{:<5} {:<11} {:<7} {:<12} {:<11} {:<11} {:<11} {:<11} {:<31} {errors}",
                    f.node,
                    f.status,
                    f.name.as_deref().unwrap_or("-"),
                    hex(f.device_type),
                    hex(f.vendor_id),
                    hex(f.product_code),
                    hex(f.revision),
                    hex(f.serial),
                    f.nmt.as_deref().unwrap_or(if f.answers_sdo { "(no heartbeat)" } else { "-" }),
                );
                if f.software_version.is_some() || f.hardware_version.is_some() {
                    println!("      software {} hardware {}", hex(f.software_version), hex(f.hardware_version));
                }
            }
        }
        let missing = found.iter().any(|f| f.status == "missing");
        Ok(super::exit::exit(if missing { super::exit::DRIVES } else { super::exit::OK }))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scan_lists_the_drives_marks_a_stranger_and_a_missing_drive_and_writes_nothing() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().start_paused(true).build().unwrap();
        rt.block_on(async {
            use crate::bus::{BusPort, MemoryBus, TapDirection};
            let bus = MemoryBus::new();
            let config = crate::config::builtin();
            let od = std::sync::Arc::new(crate::od::epos2());
            // Drives 1..3 of the four configured, and node 9, which no drive is.
            let nodes: Vec<NodeId> = [1, 2, 3, 9].iter().map(|&k| NodeId::new(k).unwrap()).collect();
            let (_sims, _t) = crate::sim::runner::spawn(BusPort::Memory(bus.port()), &config, od.clone(), &nodes);
            let sdo = SdoConfig { timeout: Duration::from_millis(50), upload_retries: 0, ..SdoConfig::default() };
            let (h, _d) = crate::bus::spawn(BusPort::Memory(bus.port()), sdo);
            // Node 2 produces a heartbeat (the others' default 0x1017 is 0: none).
            let hb = crate::od::Value::Unsigned(50);
            h.write(NodeId::new(2).unwrap(), objects::PRODUCER_HEARTBEAT, &hb, DataType::Unsigned16).await.unwrap();
            let mut tap = h.tap().unwrap();
            let found = scan(&h, &config, &od, Duration::from_millis(300)).await;
            let by = |k: u8| found.iter().find(|f| f.node == k).unwrap();
            assert_eq!(found.len(), 5, "{found:?}");
            assert_eq!((by(1).status, by(1).name.as_deref()), ("configured", Some("act1")));
            assert_eq!(by(9).status, "unexpected");
            assert_eq!(by(4).status, "missing");
            assert!(!by(4).answers_sdo && by(4).nmt.is_none());
            assert_eq!(by(2).device_type, Some(0x0002_0192));
            assert_eq!(by(2).vendor_id, Some(0xFB));
            assert_eq!(by(2).nmt.as_deref(), Some("pre-operational"), "{:?}", by(2));
            assert_eq!(by(2).error_register, Some(0));
            while let Ok(t) = tap.try_recv() {
                let Some(f) = t.canopen() else { continue };
                if t.direction == TapDirection::Tx {
                    let download = (0x601..=0x67F).contains(&f.raw_id()) && f.data()[0] >> 5 <= 1;
                    assert!(!download && f.raw_id() != 0, "the scan sent {f:?}");
                }
            }
        });
    }
}
