//! The CANopen master on the in-process bus against a scripted peer: concurrent SDO
//! streams to four nodes with TPDO traffic at 4 x 1 kHz, none lost, none misrouted.

use std::time::Duration;

use morphd::bus::{self, BusPort, MemoryBus, RequestError};
use morphd::canopen::heartbeat::{HeartbeatEvent, HeartbeatRule};
use morphd::canopen::master::MasterEvent;
use morphd::canopen::nmt::{NmtCommand, NmtState};
use morphd::canopen::sdo::{AbortCode, SdoConfig, SdoError};
use morphd::canopen::{Frame, NodeId, ObjectIndex};
use morphd::od::{DataType, Value};

fn n(x: u8) -> NodeId {
    NodeId::new(x).unwrap()
}

/// A scripted peer for nodes 1..=4: answers expedited uploads with a value that names
/// the node and object, acknowledges expedited downloads, aborts index 0x6666, and sends
/// TPDO1 of each node at 1 kHz with a sequence number, `tpdo_ms` times.
async fn scripted_peer(bus: MemoryBus, tpdo_ms: u32) {
    let mut port = bus.port();
    // Give the master time to subscribe before the first TPDO.
    tokio::time::sleep(Duration::from_millis(5)).await;
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    let mut seq = 0u32;
    loop {
        tokio::select! {
            _ = tick.tick(), if seq < tpdo_ms => {
                for node in 1..=4u16 {
                    port.send(Frame::new(morphd::canopen::CobId::new(0x180 + node).unwrap(), &seq.to_le_bytes()).unwrap()).await.unwrap();
                }
                seq += 1;
            }
            f = port.recv() => {
                let Ok(f) = f else { return };
                let id = f.raw_id();
                if !(0x601..=0x604).contains(&id) { continue; }
                let node = (id - 0x600) as u8;
                let d = f.padded();
                let (index, sub) = (u16::from_le_bytes([d[1], d[2]]), d[3]);
                let mut r = [0u8; 8];
                r[1..4].copy_from_slice(&d[1..4]);
                if index == 0x6666 {
                    r[0] = 0x80;
                    r[4..8].copy_from_slice(&0x0602_0000u32.to_le_bytes());
                } else if d[0] == 0x40 {
                    r[0] = 0x43;
                    let v = (u32::from(node) << 24) | (u32::from(index) << 8) | u32::from(sub);
                    r[4..8].copy_from_slice(&v.to_le_bytes());
                } else if d[0] & 0xE0 == 0x20 {
                    r[0] = 0x60;
                } else {
                    continue;
                }
                port.send(Frame::new(morphd::canopen::CobId::new(0x580 + u16::from(node)).unwrap(), &r).unwrap()).await.unwrap();
            }
        }
    }
}

#[tokio::test(start_paused = true)]
async fn four_sdo_streams_and_4khz_tpdos_none_lost_none_misrouted() {
    let bus = MemoryBus::new();
    tokio::spawn(scripted_peer(bus.clone(), 1000));
    let (h, _task) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    let mut events = h.subscribe().unwrap();
    let mut streams = Vec::new();
    for node in 1..=4u8 {
        let h = h.clone();
        streams.push(tokio::spawn(async move {
            for i in 0..250u16 {
                let object = ObjectIndex::new(0x2000 + i, (i % 7) as u8);
                let v = h.read(n(node), object, DataType::Unsigned32).await.unwrap();
                let expect = (u64::from(node) << 24) | (u64::from(object.index) << 8) | u64::from(object.sub);
                assert_eq!(v, Value::Unsigned(expect), "node {node} got another node's or object's reply");
                h.write(n(node), object, &Value::Unsigned(1), DataType::Unsigned8).await.unwrap();
            }
        }));
    }
    for s in streams {
        s.await.unwrap();
    }
    // Let the TPDO run finish (1000 ms of 1 kHz).
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let mut next = [0u32; 5];
    while let Ok(ev) = events.try_recv() {
        if let MasterEvent::Pdo { node, number, frame } = ev {
            assert_eq!(number, 1);
            let seq = u32::from_le_bytes(frame.data().try_into().unwrap());
            let k = usize::from(node.get());
            assert_eq!(seq, next[k], "node {node}: TPDO lost or out of order");
            next[k] += 1;
        }
    }
    assert_eq!(next[1..], [1000, 1000, 1000, 1000]);
}

#[tokio::test(start_paused = true)]
async fn aborts_and_timeouts_reach_the_caller() {
    let bus = MemoryBus::new();
    tokio::spawn(scripted_peer(bus.clone(), 0));
    let cfg = SdoConfig { timeout: Duration::from_millis(50), upload_retries: 1, ..SdoConfig::default() };
    let (h, _task) = bus::spawn(BusPort::Memory(bus.port()), cfg);
    let e = h.upload(n(2), ObjectIndex::new(0x6666, 0)).await.unwrap_err();
    assert!(matches!(e, RequestError::Sdo(SdoError::Aborted { code: AbortCode::NO_OBJECT, .. })), "{e}");
    // Node 9 does not exist: two attempts, then a timeout, each closed by an abort frame.
    let mut tap = h.tap().unwrap();
    let e = h.upload(n(9), ObjectIndex::new(0x1000, 0)).await.unwrap_err();
    assert!(matches!(e, RequestError::Sdo(SdoError::Timeout { attempts: 2, .. })), "{e}");
    let sent: Vec<Frame> = std::iter::from_fn(|| tap.try_recv().ok()).filter_map(|t| t.canopen().copied()).collect();
    let aborts = sent.iter().filter(|f| f.raw_id() == 0x609 && f.data()[0] == 0x80).count();
    assert_eq!(aborts, 2);
    // A value that does not fit is refused before anything is sent.
    let e =
        h.write(n(1), ObjectIndex::new(0x6040, 0), &Value::Unsigned(70000), DataType::Unsigned16).await.unwrap_err();
    assert!(matches!(e, RequestError::Value { .. }), "{e}");
    assert!(tap.try_recv().is_err(), "nothing was sent");
}

/// The interface goes down under the driver: the transfer in progress fails at once
/// with the reason (not after its timeout), so do later requests and sends, subscribers
/// hear it, and the driver itself lives on: once the link is back, requests work again.
#[tokio::test(start_paused = true)]
async fn a_link_going_down_fails_what_is_in_progress_at_once_and_the_driver_recovers() {
    let bus = MemoryBus::new();
    tokio::spawn(scripted_peer(bus.clone(), 0));
    let cfg = SdoConfig { timeout: Duration::from_secs(5), upload_retries: 0, ..SdoConfig::default() };
    let port = bus.port();
    let link = port.link_switch();
    let (h, task) = bus::spawn(BusPort::Memory(port), cfg);
    let mut events = h.subscribe().unwrap();
    assert!(h.upload(n(1), ObjectIndex::new(0x1000, 0)).await.is_ok());
    // Node 9 never answers: the upload is in progress when the link goes down.
    let h2 = h.clone();
    let pending = tokio::spawn(async move { h2.upload(n(9), ObjectIndex::new(0x1000, 0)).await });
    tokio::time::sleep(Duration::from_millis(10)).await;
    let t0 = tokio::time::Instant::now();
    link.set_down();
    let e = pending.await.unwrap().unwrap_err();
    assert!(t0.elapsed() < Duration::from_millis(5), "failed at once, not at the 5 s timeout");
    assert!(matches!(&e, RequestError::BusDown { bus, .. } if bus == "mem"), "{e}");
    assert!(e.to_string().contains("nothing was sent"), "{e}");
    let ev = events.recv().await.unwrap();
    assert!(matches!(ev, MasterEvent::Link(morphd::bus::LinkEvent::Down { .. })), "{ev:?}");
    assert!(matches!(h.upload(n(1), ObjectIndex::new(0x1000, 0)).await, Err(RequestError::BusDown { .. })));
    assert!(matches!(
        h.send(vec![Frame::new(morphd::canopen::CobId::new(0x80).unwrap(), &[]).unwrap()]).await,
        Err(RequestError::BusDown { .. })
    ));
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(!task.is_finished(), "the driver outlives its interface");
    link.set_up();
    let ev = tokio::time::timeout(Duration::from_secs(1), events.recv()).await.unwrap().unwrap();
    assert!(matches!(ev, MasterEvent::Link(morphd::bus::LinkEvent::Up { .. })), "{ev:?}");
    assert!(h.upload(n(1), ObjectIndex::new(0x1000, 0)).await.is_ok(), "requests work again");
}

#[tokio::test(start_paused = true)]
async fn nmt_heartbeat_loss_and_boot_timeout() {
    let bus = MemoryBus::new();
    let mut peer = bus.port();
    let (h, _task) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    let mut events = h.subscribe().unwrap();
    let rule =
        HeartbeatRule { period: Duration::from_millis(100), loss_factor: 3, boot_timeout: Duration::from_secs(2) };
    h.watch_heartbeat(n(1), rule).unwrap();
    h.watch_heartbeat(n(2), rule).unwrap();
    h.nmt(NmtCommand::Start, Some(n(1))).await.unwrap();
    assert_eq!(peer.recv().await.unwrap().data(), &[0x01, 0x01]);
    for _ in 0..5 {
        peer.send(NmtState::Operational.heartbeat_frame(n(1))).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_secs(2)).await;
    let evs: Vec<MasterEvent> = std::iter::from_fn(|| events.try_recv().ok()).collect();
    let hb: Vec<&HeartbeatEvent> =
        evs.iter().filter_map(|e| if let MasterEvent::Heartbeat(h) = e { Some(h) } else { None }).collect();
    assert_eq!(hb.len(), 3, "{hb:?}");
    assert_eq!(hb[0], &HeartbeatEvent::State { node: n(1), state: NmtState::Operational });
    assert!(matches!(hb[1], HeartbeatEvent::Lost { node, .. } if *node == n(1)));
    assert!(matches!(hb[2], HeartbeatEvent::NeverHeard { node, .. } if *node == n(2)));
}

#[tokio::test(start_paused = true)]
async fn sync_producer_runs_at_its_period() {
    let bus = MemoryBus::new();
    let mut peer = bus.port();
    let (h, _task) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    h.start_sync(Duration::from_millis(10)).unwrap();
    tokio::time::sleep(Duration::from_millis(95)).await;
    h.stop_sync().unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let mut syncs = 0;
    while let Some(f) = peer.try_recv() {
        assert_eq!(f.raw_id(), 0x080);
        syncs += 1;
    }
    assert_eq!(syncs, 10, "at 0, 10, ..., 90 ms");
}

#[test]
fn unknown_interface_is_a_clear_error() {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let e = rt.block_on(async { BusPort::socketcan("nosuchcan7").unwrap_err() });
    let msg = e.to_string();
    assert!(msg.contains("nosuchcan7"), "{msg}");
    assert!(matches!(e, bus::BusError::NoSuchInterface { .. } | bus::BusError::NoSocketCan { .. }), "{msg}");
    let e = BusPort::socketcan("bad/name").unwrap_err();
    assert!(e.to_string().contains("not a Linux interface name"));
}
