//! The simulated EPOS2 walked from outside over the in-process bus, using only the
//! project's CANopen master (BusHandle), plus raw frames for the protocol errors our own
//! client never makes.

use std::sync::Arc;
use std::time::Duration;

use morphd::bus::{self, BusHandle, BusPort, MemoryBus, RequestError};
use morphd::canopen::heartbeat::{HeartbeatEvent, HeartbeatRule};
use morphd::canopen::master::MasterEvent;
use morphd::canopen::nmt::NmtCommand;
use morphd::canopen::pdo::{Direction, PdoConfig, PdoMap};
use morphd::canopen::sdo::{AbortCode, SdoConfig, SdoError, wire};
use morphd::canopen::sync::sync_frame;
use morphd::canopen::{Frame, NodeId, ObjectIndex};
use morphd::cia402::State;
use morphd::od::{Access, DataType, ObjectDictionary, Value};
use morphd::sim::faults::Fault;
use morphd::sim::runner::{self, SimHandle};

const N: NodeId = match NodeId::new(1) {
    Ok(n) => n,
    Err(_) => panic!(),
};

struct Rig {
    h: BusHandle,
    sim: SimHandle,
    bus: MemoryBus,
}

fn od() -> ObjectDictionary {
    let mut od = morphd::od::epos2();
    // The EPOS2 objects we describe have no write-only entry; make one to provoke 0x06010001.
    od.objects.get_mut(&0x2062).unwrap().entries.get_mut(&0).unwrap().access = Access::WriteOnly;
    od
}

fn rig() -> Rig {
    rig_with(&morphd::config::builtin())
}

fn rig_with(config: &morphd::config::Config) -> Rig {
    let bus = MemoryBus::new();
    let (sim, _t) = runner::spawn(BusPort::Memory(bus.port()), config, Arc::new(od()), &[N]);
    let cfg = SdoConfig { timeout: Duration::from_millis(50), upload_retries: 0, ..SdoConfig::default() };
    let (h, _d) = bus::spawn(BusPort::Memory(bus.port()), cfg);
    Rig { h, sim, bus }
}

fn o(index: u16, sub: u8) -> ObjectIndex {
    ObjectIndex::new(index, sub)
}

fn abort_of(r: Result<impl std::fmt::Debug, RequestError>) -> AbortCode {
    match r {
        Err(RequestError::Sdo(SdoError::Aborted { code, .. })) => code,
        other => panic!("expected an abort, got {other:?}"),
    }
}

async fn u(h: &BusHandle, at: ObjectIndex, t: DataType) -> u64 {
    match h.read(N, at, t).await.unwrap() {
        Value::Unsigned(v) => v,
        Value::Signed(v) => v as u64,
        v => panic!("{v:?}"),
    }
}

async fn w16(h: &BusHandle, at: ObjectIndex, v: u64) -> Result<(), RequestError> {
    h.write(N, at, &Value::Unsigned(v), DataType::Unsigned16).await
}

/// The regulator gains are INTEGER16 on an EPOS2.
async fn gain(h: &BusHandle, at: ObjectIndex, v: i64) -> Result<(), RequestError> {
    h.write(N, at, &Value::Signed(v), DataType::Integer16).await
}

/// The gains configs/wing.toml converts to (what commissioning writes): current PI
/// 359/66, speed PI 1458/292, position PID 158/404/327 with feedforward 125/146.
async fn wing_gains(h: &BusHandle) {
    for (at, v) in [(o(0x60F6, 1), 359), (o(0x60F6, 2), 66), (o(0x60F9, 1), 1458), (o(0x60F9, 2), 292)] {
        gain(h, at, v).await.unwrap();
    }
    for (at, v) in [(o(0x60FB, 1), 158), (o(0x60FB, 2), 404), (o(0x60FB, 3), 327)] {
        gain(h, at, v).await.unwrap();
    }
    for (at, v) in [(o(0x60FB, 4), 125), (o(0x60FB, 5), 146)] {
        w16(h, at, v).await.unwrap();
    }
}

async fn controlword(h: &BusHandle, word: u16) {
    h.write(N, o(0x6040, 0), &Value::Unsigned(u64::from(word)), DataType::Unsigned16).await.unwrap();
}

async fn state(h: &BusHandle) -> State {
    State::from_statusword(u(h, o(0x6041, 0), DataType::Unsigned16).await as u16)
}

#[tokio::test(start_paused = true)]
async fn identity_and_segmented_name() {
    let r = rig();
    assert_eq!(u(&r.h, o(0x1000, 0), DataType::Unsigned32).await, 0x0002_0192);
    assert_eq!(u(&r.h, o(0x1018, 1), DataType::Unsigned32).await, 0xFB);
    assert_eq!(r.h.read(N, o(0x1008, 0), DataType::VisibleString).await.unwrap(), Value::Text("EPOS2".into()));
}

#[tokio::test(start_paused = true)]
async fn every_abort_code_the_client_can_provoke() {
    let r = rig();
    let h = &r.h;
    assert_eq!(abort_of(h.upload(N, o(0x5000, 0)).await), AbortCode::NO_OBJECT);
    assert_eq!(abort_of(h.upload(N, o(0x60F6, 9)).await), AbortCode::NO_SUB_INDEX);
    assert_eq!(abort_of(w16(h, o(0x6041, 0), 1).await), AbortCode::WRITE_OF_READ_ONLY);
    assert_eq!(abort_of(h.upload(N, o(0x2062, 0)).await), AbortCode::READ_OF_WRITE_ONLY);
    assert_eq!(abort_of(h.download(N, o(0x60F6, 1), vec![1, 0, 0, 0]).await), AbortCode::LENGTH_TOO_HIGH);
    assert_eq!(abort_of(h.download(N, o(0x60F6, 1), vec![1]).await), AbortCode::LENGTH_TOO_LOW);
    // Mode 4 (profile torque) is not an EPOS2 mode.
    assert_eq!(abort_of(h.write(N, o(0x6060, 0), &Value::Signed(4), DataType::Integer8).await), AbortCode::VALUE_RANGE);
    assert_eq!(abort_of(w16(h, o(0x6410, 5), 6000).await), AbortCode::VALUE_TOO_HIGH);
    assert_eq!(
        abort_of(h.write(N, o(0x2210, 1), &Value::Unsigned(8), DataType::Unsigned32).await),
        AbortCode::VALUE_TOO_LOW
    );
    assert_eq!(
        abort_of(h.write(N, o(0x1010, 1), &Value::Unsigned(0x1234), DataType::Unsigned32).await),
        AbortCode::CANNOT_STORE
    );
    // Mapping the motor type into a TPDO: not mappable (the gains are, on an EPOS2).
    h.write(N, o(0x1800, 1), &Value::Unsigned(0x8000_0181), DataType::Unsigned32).await.unwrap();
    h.write(N, o(0x1A00, 0), &Value::Unsigned(0), DataType::Unsigned8).await.unwrap();
    assert_eq!(
        abort_of(h.write(N, o(0x1A00, 1), &Value::Unsigned(0x6402_0010), DataType::Unsigned32).await),
        AbortCode::NOT_MAPPABLE
    );
    // An EPOS2 has no quick stop option code.
    assert_eq!(abort_of(h.upload(N, o(0x605A, 0)).await), AbortCode::NO_OBJECT);
}

#[tokio::test(start_paused = true)]
async fn raw_protocol_errors_get_their_codes() {
    let r = rig();
    let mut peer = r.bus.port();
    tokio::time::sleep(Duration::from_millis(5)).await;
    while peer.try_recv().is_some() {}
    let ask = |p: [u8; 8]| Frame::new(morphd::canopen::CobId::new(0x601).unwrap(), &p).unwrap();
    async fn reply(peer: &mut morphd::bus::MemoryPort) -> [u8; 8] {
        loop {
            let f = peer.recv().await.unwrap();
            if f.raw_id() == 0x581 {
                return f.padded();
            }
        }
    }
    // 0x06070010: a segmented download announcing 10 bytes that sends 3.
    peer.send(ask(wire::download_initiate_segmented(o(0x6065, 0), 10))).await.unwrap();
    assert_eq!(reply(&mut peer).await[0], 0x60);
    peer.send(ask(wire::segment(&[1, 2, 3], false, true))).await.unwrap();
    assert_eq!(wire::abort_code(&reply(&mut peer).await), AbortCode::LENGTH_MISMATCH);
    // 0x05040001: an unknown command specifier.
    peer.send(ask([0xE0, 0, 0, 0, 0, 0, 0, 0])).await.unwrap();
    assert_eq!(wire::abort_code(&reply(&mut peer).await), AbortCode::BAD_COMMAND);
    // 0x05030000: an upload segment request with the wrong toggle.
    peer.send(ask(wire::upload_request(o(0x1008, 0)))).await.unwrap();
    assert_eq!(reply(&mut peer).await[0], 0x41);
    peer.send(ask(wire::upload_segment_request(true))).await.unwrap();
    assert_eq!(wire::abort_code(&reply(&mut peer).await), AbortCode::TOGGLE_NOT_ALTERNATED);
}

#[tokio::test(start_paused = true)]
async fn tpdo_remapping_and_sync_tpdos() {
    let r = rig();
    let map = PdoMap::from_od(&morphd::od::epos2(), &[o(0x6041, 0), o(0x6064, 0), o(0x207C, 1)]).unwrap();
    let cfg = PdoConfig {
        direction: Direction::Tpdo,
        number: 1,
        cob_id: PdoConfig::default_cob_id(Direction::Tpdo, 1, N),
        transmission: morphd::canopen::pdo::Transmission::every_sync(2).unwrap(),
        inhibit_100us: None,
        map: map.clone(),
    };
    for (at, v, t) in cfg.writes().unwrap() {
        r.h.write(N, at, &v, t).await.unwrap();
    }
    // Read the mapping back: what we wrote is what the drive holds.
    assert_eq!(u(&r.h, o(0x1A00, 0), DataType::Unsigned8).await, 3);
    assert_eq!(u(&r.h, o(0x1A00, 3), DataType::Unsigned32).await, 0x207C_0110);
    let mut events = r.h.subscribe().unwrap();
    r.h.nmt(NmtCommand::Start, Some(N)).await.unwrap();
    for _ in 0..6 {
        r.h.send(vec![sync_frame()]).await.unwrap();
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let mut tpdos = Vec::new();
    while let Ok(ev) = events.try_recv() {
        if let MasterEvent::Pdo { node, number: 1, frame } = ev {
            assert_eq!(node, N);
            tpdos.push(map.decode(frame.data()).unwrap());
        }
    }
    assert_eq!(tpdos.len(), 3, "every 2nd of 6 SYNCs");
    let mv = tpdos[0][2].1.as_i128().unwrap();
    assert!((2490..=2510).contains(&mv), "LVDT at 0 mm reads about 2500 mV: {mv}");
    // Remapping while the PDO is valid is refused.
    let e = r.h.write(N, o(0x1A00, 0), &Value::Unsigned(0), DataType::Unsigned8).await;
    assert_eq!(abort_of(e), AbortCode::PARAMETER_INCOMPATIBLE);
}

#[tokio::test(start_paused = true)]
async fn the_statusword_has_maxons_bits_8_and_9_and_6502_lists_the_modes() {
    let r = rig();
    let h = &r.h;
    let sw = || u(h, o(0x6041, 0), DataType::Unsigned16);
    // Bits 8 (current offset measured), 9 (remote), 15 (referenced) and the state bits.
    let bits = |w: u64| w & 0x836F;
    assert_eq!(bits(sw().await), 0x0140, "switch on disabled, offset measured, pre-operational: no bit 9");
    h.nmt(morphd::canopen::nmt::NmtCommand::Start, Some(N)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert_eq!(bits(sw().await), 0x0340, "NMT operational: bit 9, remote; not homed: no bit 15");
    // Profile position (bit 0) and homing (bit 5), as python-canopen's op_mode checks.
    assert_eq!(u(h, o(0x6502, 0), DataType::Unsigned32).await & 0x21, 0x21);
}

#[tokio::test(start_paused = true)]
async fn cia402_transitions_fault_and_fault_reset() {
    let r = rig();
    let h = &r.h;
    let mut events = h.subscribe().unwrap();
    assert_eq!(state(h).await, State::SwitchOnDisabled);
    controlword(h, 0x06).await;
    assert_eq!(state(h).await, State::ReadyToSwitchOn);
    controlword(h, 0x07).await;
    assert_eq!(state(h).await, State::SwitchedOn);
    controlword(h, 0x0F).await;
    assert_eq!(state(h).await, State::OperationEnabled);
    controlword(h, 0x07).await;
    assert_eq!(state(h).await, State::SwitchedOn, "disable operation");
    controlword(h, 0x0F).await;
    // Quick stop: an EPOS2 (no 0x605A) brakes with 0x6085, then goes to switch on
    // disabled (CiA 402 option 2).
    controlword(h, 0x02).await;
    tokio::time::sleep(Duration::from_millis(20)).await;
    assert_eq!(state(h).await, State::SwitchOnDisabled);
    // Fault: an injected following error.
    controlword(h, 0x06).await;
    controlword(h, 0x0F).await;
    assert_eq!(state(h).await, State::OperationEnabled, "ready + enable operation = transitions 3 and 4");
    r.sim.inject(N, Fault::Emcy { code: 0x8611, manufacturer: [1, 2, 3, 4, 5] });
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert_eq!(state(h).await, State::Fault);
    assert_eq!(u(h, o(0x1001, 0), DataType::Unsigned8).await & 0x01, 1);
    assert_eq!(u(h, o(0x1003, 0), DataType::Unsigned8).await, 1);
    assert_eq!(u(h, o(0x1003, 1), DataType::Unsigned32).await & 0xFFFF, 0x8611);
    controlword(h, 0x0F).await;
    assert_eq!(state(h).await, State::Fault, "no way out of fault but a reset");
    controlword(h, 0x80).await;
    assert_eq!(state(h).await, State::SwitchOnDisabled);
    let emcys: Vec<_> = std::iter::from_fn(|| events.try_recv().ok())
        .filter_map(|e| if let MasterEvent::Emcy(e) = e { Some(e) } else { None })
        .collect();
    // The fault, then the reset said as an EPOS2 says it: EMCY 0x0000, error register 0.
    assert_eq!(emcys.len(), 2, "{emcys:?}");
    assert_eq!((emcys[0].code, emcys[0].manufacturer), (0x8611, [1, 2, 3, 4, 5]));
    assert_eq!((emcys[1].code, emcys[1].register), (0x0000, 0));
    assert!(emcys[1].is_reset());
    assert_eq!(u(h, o(0x1001, 0), DataType::Unsigned8).await, 0);
    assert_eq!(u(h, o(0x1003, 0), DataType::Unsigned8).await, 1, "the history keeps the fault");
    // Saving while the power stage is on is refused.
    controlword(h, 0x06).await;
    controlword(h, 0x0F).await;
    let e = h.write(N, o(0x1010, 1), &Value::Unsigned(0x6576_6173), DataType::Unsigned32).await;
    assert_eq!(abort_of(e), AbortCode::CANNOT_STORE_STATE);
}

#[tokio::test(start_paused = true)]
async fn store_and_reboot_keeps_stored_parameters_only() {
    let r = rig();
    let h = &r.h;
    let mut events = h.subscribe().unwrap();
    gain(h, o(0x60F6, 1), 359).await.unwrap();
    h.write(N, o(0x1010, 1), &Value::Unsigned(0x6576_6173), DataType::Unsigned32).await.unwrap();
    gain(h, o(0x60F6, 2), 66).await.unwrap();
    h.nmt(NmtCommand::ResetNode, Some(N)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(10)).await;
    assert_eq!(u(h, o(0x60F6, 1), DataType::Integer16).await, 359, "stored");
    assert_eq!(u(h, o(0x60F6, 2), DataType::Integer16).await, 100, "not stored: maxon's default");
    let booted =
        std::iter::from_fn(|| events.try_recv().ok()).any(|e| e == MasterEvent::Heartbeat(HeartbeatEvent::BootUp(N)));
    assert!(booted, "a boot-up message after the reset");
    // Restore defaults ("load") takes effect at the next boot.
    h.write(N, o(0x1011, 1), &Value::Unsigned(0x6461_6F6C), DataType::Unsigned32).await.unwrap();
    r.sim.inject(N, Fault::Reboot);
    tokio::time::sleep(Duration::from_millis(10)).await;
    assert_eq!(u(h, o(0x60F6, 1), DataType::Integer16).await, 300);
}

#[tokio::test(start_paused = true)]
async fn profile_position_move_reaches_its_target() {
    let r = rig();
    let h = &r.h;
    wing_gains(h).await;
    // Profile of wing.toml: 120 rpm = 1 mm/s, 240 rpm/s.
    for (at, v) in [(o(0x6081, 0), 120), (o(0x6083, 0), 240), (o(0x6084, 0), 240), (o(0x6065, 0), 6000)] {
        h.write(N, at, &Value::Unsigned(v), DataType::Unsigned32).await.unwrap();
    }
    controlword(h, 0x06).await;
    controlword(h, 0x0F).await;
    let counts = (2.0 * 2048.0 / 0.5) as i64; // 2 mm at 2048 counts per 0.5 mm
    h.write(N, o(0x607A, 0), &Value::Signed(counts), DataType::Integer32).await.unwrap();
    controlword(h, 0x3F).await; // new set-point, change immediately
    let sw = u(h, o(0x6041, 0), DataType::Unsigned16).await;
    assert!(sw & (1 << 12) != 0, "set-point acknowledged");
    controlword(h, 0x2F).await;
    tokio::time::sleep(Duration::from_secs(15)).await;
    let sw = u(h, o(0x6041, 0), DataType::Unsigned16).await;
    assert!(sw & (1 << 10) != 0, "target reached: statusword {sw:04X}");
    let snap = r.sim.snapshot(N).await.unwrap();
    assert!((snap.position_mm - 2.0).abs() < 0.01, "{snap:?}");
    // The skin follows through the compliance and the LVDT reads it.
    let lvdt_mm = (f64::from(snap.lvdt_mv) - 2500.0) / 500.0;
    assert!((lvdt_mm - snap.skin_mm).abs() < 0.01, "{snap:?}");
    // A target outside the software limits is a fault (0xFF09).
    h.write(N, o(0x607D, 2), &Value::Signed(counts), DataType::Integer32).await.unwrap();
    h.write(N, o(0x607A, 0), &Value::Signed(counts + 100), DataType::Integer32).await.unwrap();
    controlword(h, 0x3F).await;
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert_eq!(state(h).await, State::Fault);
    assert_eq!(r.sim.snapshot(N).await.unwrap().fault, Some(0xFF09));
}

#[tokio::test(start_paused = true)]
async fn jam_gives_a_following_error() {
    let r = rig();
    let h = &r.h;
    wing_gains(h).await;
    controlword(h, 0x06).await;
    controlword(h, 0x0F).await;
    r.sim.inject(N, Fault::Jam(true));
    h.write(N, o(0x607A, 0), &Value::Signed(16000), DataType::Integer32).await.unwrap();
    controlword(h, 0x3F).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(state(h).await, State::Fault);
    assert_eq!(r.sim.snapshot(N).await.unwrap().fault, Some(0x8611));
}

#[tokio::test(start_paused = true)]
async fn injected_sdo_and_heartbeat_faults() {
    let r = rig();
    let h = &r.h;
    r.sim.inject(N, Fault::DropSdoReplies(1));
    let e = h.upload(N, o(0x1000, 0)).await.unwrap_err();
    assert!(matches!(e, RequestError::Sdo(SdoError::Timeout { .. })), "{e}");
    assert!(h.upload(N, o(0x1000, 0)).await.is_ok(), "only one dropped");
    r.sim.inject(N, Fault::AbortNext { object: None, code: AbortCode::HARDWARE_ERROR });
    assert_eq!(abort_of(h.upload(N, o(0x1000, 0)).await), AbortCode::HARDWARE_ERROR);
    r.sim.inject(N, Fault::DelaySdoReplies(Duration::from_millis(80)));
    assert!(matches!(h.upload(N, o(0x1000, 0)).await, Err(RequestError::Sdo(SdoError::Timeout { .. }))));
    r.sim.inject(N, Fault::DelaySdoReplies(Duration::ZERO));
    tokio::time::sleep(Duration::from_millis(100)).await;
    // Heartbeat: 50 ms producer, consumer loses it after 3 periods once stopped.
    let mut events = h.subscribe().unwrap();
    h.write(N, o(0x1017, 0), &Value::Unsigned(50), DataType::Unsigned16).await.unwrap();
    h.watch_heartbeat(
        N,
        HeartbeatRule { period: Duration::from_millis(50), loss_factor: 3, boot_timeout: Duration::from_secs(1) },
    )
    .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    r.sim.inject(N, Fault::StopHeartbeat);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let lost = std::iter::from_fn(|| events.try_recv().ok())
        .any(|e| matches!(e, MasterEvent::Heartbeat(HeartbeatEvent::Lost { node, .. }) if node == N));
    assert!(lost);
}

#[tokio::test(start_paused = true)]
async fn rpdos_apply_at_sync_and_wrong_lengths_are_reported() {
    let r = rig();
    let h = &r.h;
    let map = PdoMap::from_od(&morphd::od::epos2(), &[o(0x6040, 0), o(0x607A, 0)]).unwrap();
    let cfg = PdoConfig {
        direction: Direction::Rpdo,
        number: 1,
        cob_id: PdoConfig::default_cob_id(Direction::Rpdo, 1, N),
        transmission: morphd::canopen::pdo::Transmission::every_sync(1).unwrap(),
        inhibit_100us: None,
        map,
    };
    for (at, v, t) in cfg.writes().unwrap() {
        h.write(N, at, &v, t).await.unwrap();
    }
    let mut events = h.subscribe().unwrap();
    h.nmt(NmtCommand::Start, Some(N)).await.unwrap();
    let frame = cfg.frame(&[Value::Unsigned(0x06), Value::Signed(1234)]).unwrap();
    h.send(vec![frame]).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert_eq!(u(h, o(0x607A, 0), DataType::Integer32).await, 0, "held until SYNC");
    h.send(vec![sync_frame()]).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    assert_eq!(u(h, o(0x607A, 0), DataType::Integer32).await, 1234);
    assert_eq!(state(h).await, State::ReadyToSwitchOn, "the controlword in the RPDO was applied");
    h.send(vec![Frame::new(cfg.cob_id, &[0x06, 0x00, 1]).unwrap()]).await.unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;
    let emcy = std::iter::from_fn(|| events.try_recv().ok())
        .find_map(|e| if let MasterEvent::Emcy(e) = e { Some(e) } else { None });
    assert_eq!(emcy.map(|e| e.code), Some(0x8210), "PDO length error");
}

#[tokio::test(start_paused = true)]
async fn faults_from_the_configuration_apply_at_start() {
    let bus = MemoryBus::new();
    let mut config = morphd::config::builtin();
    config.sim.faults = vec![(N, Fault::AbortNext { object: None, code: AbortCode::HARDWARE_ERROR })];
    let (_sim, _t) = runner::spawn(BusPort::Memory(bus.port()), &config, Arc::new(od()), &[N]);
    let (h, _d) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    assert_eq!(abort_of(h.upload(N, o(0x1000, 0)).await), AbortCode::HARDWARE_ERROR);
    assert!(h.upload(N, o(0x1000, 0)).await.is_ok());
}

/// The drive's own reaction when the master's heartbeat stops is 0x6007's (CiA 402 abort
/// connection option): a fault (1), a quick stop (3, braked, then power off) or power off
/// (2); each is said by EMCY 0x8130.
#[tokio::test(start_paused = true)]
async fn a_lost_master_heartbeat_does_what_0x6007_says() {
    for (option, want) in [(1, State::Fault), (3, State::SwitchOnDisabled), (2, State::SwitchOnDisabled)] {
        let r = rig();
        let h = &r.h;
        let mut events = h.subscribe().unwrap();
        h.write(N, o(0x6007, 0), &Value::Signed(option), DataType::Integer16).await.unwrap();
        // The drive watches node 127's heartbeat with a 300 ms budget; it comes every 100 ms.
        h.write(N, o(0x1016, 1), &Value::Unsigned((127 << 16) | 300), DataType::Unsigned32).await.unwrap();
        h.start_heartbeat(NodeId::new(127).unwrap(), Duration::from_millis(100)).unwrap();
        tokio::time::sleep(Duration::from_millis(250)).await;
        controlword(h, 0x06).await;
        controlword(h, 0x0F).await;
        assert_eq!(state(h).await, State::OperationEnabled);
        h.stop_heartbeat().unwrap();
        tokio::time::sleep(Duration::from_millis(600)).await;
        assert_eq!(state(h).await, want, "0x6007 = {option}");
        let emcys: Vec<u16> = std::iter::from_fn(|| events.try_recv().ok())
            .filter_map(|e| if let MasterEvent::Emcy(e) = e { Some(e.code) } else { None })
            .collect();
        assert_eq!(emcys, vec![0x8130], "0x6007 = {option}");
    }
}

/// A fault while the drive moves is stopped as 0x605E says: 2 (an EPOS2's default) brakes
/// on the quick stop ramp in "fault reaction active", then is in fault; 0 is in fault at
/// once with the power stage off.
#[tokio::test(start_paused = true)]
async fn a_fault_while_moving_stops_as_0x605e_says() {
    for option in [2i64, 0] {
        let r = rig();
        let h = &r.h;
        wing_gains(h).await;
        // 120 rpm = 1 mm/s; a quick stop ramp of 120 rpm/s brakes it in 1 s over 0.5 mm.
        for (at, v) in
            [(o(0x6081, 0), 120), (o(0x6083, 0), 2400), (o(0x6084, 0), 2400), (o(0x6085, 0), 120), (o(0x6065, 0), 6000)]
        {
            h.write(N, at, &Value::Unsigned(v), DataType::Unsigned32).await.unwrap();
        }
        h.write(N, o(0x605E, 0), &Value::Signed(option), DataType::Integer16).await.unwrap();
        controlword(h, 0x06).await;
        controlword(h, 0x0F).await;
        h.write(N, o(0x607A, 0), &Value::Signed(4 * 4096), DataType::Integer32).await.unwrap();
        controlword(h, 0x3F).await;
        controlword(h, 0x2F).await;
        tokio::time::sleep(Duration::from_millis(1000)).await;
        let at_fault = r.sim.snapshot(N).await.unwrap().position_mm;
        r.sim.inject(N, Fault::Emcy { code: 0x3210, manufacturer: [0; 5] });
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mid = state(h).await;
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let end = r.sim.snapshot(N).await.unwrap();
        assert_eq!(end.state, State::Fault, "0x605E = {option}");
        let braked = end.position_mm - at_fault;
        if option == 2 {
            assert_eq!(mid, State::FaultReactionActive, "braking on the quick stop ramp");
            assert!((0.4..0.6).contains(&braked), "braked over {braked} mm, 0.5 mm expected");
        } else {
            assert_eq!(mid, State::Fault, "power off at once");
            assert!(braked < 0.1, "coasted {braked} mm against the skin");
        }
        assert_eq!(end.current_a, 0.0, "power stage off in fault");
    }
}

/// The encoder's polarity (0x2210:04 bit 0) must match its wiring: on a drive whose
/// encoder counts against the motor, "normal" turns the position loop into positive
/// feedback (a following error), "inverted" makes a clean move; on a normally wired one,
/// the other way round.
#[tokio::test(start_paused = true)]
async fn the_encoder_polarity_must_match_its_wiring() {
    for (reversed, inverted, moves) in [(true, false, false), (true, true, true), (false, true, false)] {
        let mut config = morphd::config::builtin();
        if reversed {
            config.sim.encoder_reversed = vec![N];
        }
        let r = rig_with(&config);
        let h = &r.h;
        wing_gains(h).await;
        for (at, v) in [(o(0x6081, 0), 120), (o(0x6083, 0), 240), (o(0x6084, 0), 240), (o(0x6065, 0), 2000)] {
            h.write(N, at, &Value::Unsigned(v), DataType::Unsigned32).await.unwrap();
        }
        w16(h, o(0x2210, 4), u64::from(inverted)).await.unwrap();
        controlword(h, 0x06).await;
        controlword(h, 0x0F).await;
        h.write(N, o(0x607A, 0), &Value::Signed(4096), DataType::Integer32).await.unwrap();
        controlword(h, 0x3F).await;
        controlword(h, 0x2F).await;
        tokio::time::sleep(Duration::from_secs(3)).await;
        let snap = r.sim.snapshot(N).await.unwrap();
        let case = format!("wired reversed {reversed}, 0x2210:04 = {}", u8::from(inverted));
        if moves {
            assert_eq!(snap.fault, None, "{case}: {snap:?}");
            assert!((snap.position_mm - 1.0).abs() < 0.01, "{case}: {snap:?}");
            assert!((snap.skin_mm - 1.0).abs() < 0.05, "{case}: the skin moves the commanded way: {snap:?}");
        } else {
            assert_eq!(snap.fault, Some(0x8611), "{case}: {snap:?}");
        }
    }
}

/// A stray high level on input 6 (maxon's routing: the negative limit switch) does
/// nothing while 0x2071 enables and executes no function, as commissioning leaves it by
/// default; once the limit switch is enabled and executed, it faults the enabled drive
/// with 0xFF06. An executed quick stop input (routed to bit 5) stops it.
#[tokio::test(start_paused = true)]
async fn digital_inputs_act_only_when_0x2071_enables_and_executes_their_function() {
    for (mask, route_pin_6, want_fault, want_state) in [
        (0x0000u64, None, None, State::OperationEnabled),
        (0x0001, None, Some(0xFF06), State::Fault),
        (0x0020, Some(5), None, State::SwitchOnDisabled),
    ] {
        let r = rig();
        let h = &r.h;
        r.sim.inject(N, Fault::Input { pin: 6, high: true });
        if let Some(bit) = route_pin_6 {
            w16(h, o(0x2070, 6), bit).await.unwrap();
        }
        for sub in [2, 4] {
            w16(h, o(0x2071, sub), mask).await.unwrap();
        }
        controlword(h, 0x06).await;
        controlword(h, 0x07).await;
        controlword(h, 0x0F).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
        let snap = r.sim.snapshot(N).await.unwrap();
        assert_eq!((snap.fault, snap.state), (want_fault, want_state), "mask 0x{mask:04X}");
        assert_eq!(u(h, o(0x2071, 1), DataType::Unsigned16).await, mask, "the functionality state, masked");
    }
}

/// `[sim.plant]`: the simulated drive's true pitch is not the model's. A move of 4096
/// counts (1 mm by the model's 0.5 mm per revolution) moves the actuator 0.8 mm at the
/// true 0.4 mm, and the LVDT reads the skin's (the linkage's divider) share of that.
#[tokio::test(start_paused = true)]
async fn the_true_plant_moves_the_skin_by_its_own_pitch() {
    let mut config = morphd::config::builtin();
    config.sim.plant.travel_mm_per_rev = Some(0.4);
    let r = rig_with(&config);
    let h = &r.h;
    wing_gains(h).await;
    for (at, v) in [(o(0x6081, 0), 120), (o(0x6083, 0), 240), (o(0x6084, 0), 240), (o(0x6065, 0), 6000)] {
        h.write(N, at, &Value::Unsigned(v), DataType::Unsigned32).await.unwrap();
    }
    controlword(h, 0x06).await;
    controlword(h, 0x0F).await;
    h.write(N, o(0x607A, 0), &Value::Signed(4096), DataType::Integer32).await.unwrap();
    controlword(h, 0x3F).await;
    controlword(h, 0x2F).await;
    tokio::time::sleep(Duration::from_secs(4)).await;
    let snap = r.sim.snapshot(N).await.unwrap();
    assert!((snap.position_mm - 1.0).abs() < 0.01, "the drive's own 4096 counts, in the model's mm: {snap:?}");
    let divider = 1000.0 / (1000.0 + 30.0);
    assert!((snap.skin_mm - 0.8 * divider).abs() < 0.01, "{snap:?}");
}
