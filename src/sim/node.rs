//! The simulated EPOS2 as a CANopen node, sans I/O: NMT slave, boot-up and heartbeat
//! producer, EMCY producer with 0x1001/0x1003, the SDO server on the dictionary, PDOs
//! configured over SDO (SYNC and event TPDOs, RPDOs applied on reception or at SYNC),
//! store/restore, and injected faults. Frames and `now` in; frames and the next
//! deadline out. It never reads the clock.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::drive::{self, Drive};
use super::epos2::Axis;
use super::faults::{Fault, FaultState};
use super::lvdt::Lvdt;
use super::pdo_rules;
use super::plant::Plant;
use super::store::Store;
use crate::canopen::emcy::codes;
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::canopen::sdo::AbortCode;
use crate::canopen::sdo::server::{ObjectAccess, SdoServer};
use crate::canopen::sdo::wire;
use crate::canopen::{CobId, Frame, NodeId, ObjectIndex, cob};
use crate::cia402::State;
use crate::config::Config;
use crate::od::{ObjectDictionary, Value};

use crate::od::objects::{self as o, LOAD, SAVE};

const PDO_INVALID: u64 = 0x8000_0000;
/// How long the simulated drive takes to confirm a store (0x1010): its flash write.
/// ASSUMPTION: maxon gives no figure; 400 ms, longer than the default SDO timeout
/// (200 ms), so a master that does not give a store its own timeout fails against it.
pub const FLASH_WRITE: Duration = Duration::from_millis(400);

/// What a test or the API can see of a simulated drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub node: NodeId,
    pub nmt: NmtState,
    pub state: State,
    pub statusword: u16,
    pub position_mm: f64,
    pub skin_mm: f64,
    pub lvdt_mv: i16,
    pub current_a: f64,
    pub fault: Option<u16>,
    /// The profile position target (mm) and the set-points taken since power-on.
    pub target_mm: f64,
    pub set_points_taken: u64,
    /// Regulation time dropped so far because the host ran the simulation too late
    /// ([`SimNode::drop_lag`]); zero on a virtual clock and on an idle host.
    pub regulation_dropped: Duration,
}

#[derive(Debug)]
pub struct SimNode {
    node: NodeId,
    store: Store,
    server: SdoServer,
    pub drive: Drive,
    lvdt: Lvdt,
    nmt: NmtState,
    pub faults: FaultState,
    /// A store was accepted: its confirmation waits for the flash write.
    flash_write: bool,
    /// Physics time reached, and the next application cycle.
    now: Instant,
    next_cycle: Instant,
    heartbeat_next: Option<Instant>,
    /// Frames to send, each not before its release time.
    out: VecDeque<(Instant, Frame)>,
    sync_rpdo: [Option<Vec<u8>>; 4],
    tpdo_sync_count: [u32; 4],
    tpdo_last: [Option<Vec<u8>>; 4],
    tpdo_last_at: [Option<Instant>; 4],
    mm_per_count: f64,
    /// The last heartbeat of the node 0x1016:01 watches; monitoring starts with the first.
    consumer_last: Option<Instant>,
    /// Regulation time dropped because the host ran the simulation too late
    /// ([`SimNode::drop_lag`]).
    dropped: Duration,
}

impl SimNode {
    /// A drive that has just been powered: it sends its boot-up message.
    pub fn new(node: NodeId, config: &Config, od: Arc<ObjectDictionary>, now: Instant) -> SimNode {
        let counts = config.mechanism.encoder_counts_per_rev;
        let mut axis = Axis::new(Plant::true_of(config), config.sim.time_step.as_secs_f64(), counts);
        axis.encoder_wired_reversed = config.sim.encoder_reversed.contains(&node);
        let calibration =
            config.drives.iter().find(|d| d.node_id == node).map(|d| d.lvdt).unwrap_or(config.drives[0].lvdt);
        let mut store = Store::new(od, node);
        // A vendor EDS may leave the identity without a default: the drive still has one.
        store.set_own(o::VENDOR_ID, Value::Unsigned(u64::from(config.identity.vendor_id)));
        store.set_own(o::PRODUCT_CODE, Value::Unsigned(u64::from(config.identity.product_code)));
        let mut n = SimNode {
            node,
            store,
            // An EPOS2 lists expedited and segmented SDO only.
            server: SdoServer::without_block_transfer(),
            drive: Drive::new(axis, counts),
            lvdt: Lvdt::new(calibration, config.sim.lvdt_noise_mv, config.sim.seed.wrapping_add(u64::from(node.get()))),
            nmt: NmtState::PreOperational,
            faults: FaultState::default(),
            flash_write: false,
            now,
            next_cycle: now,
            heartbeat_next: None,
            out: VecDeque::new(),
            sync_rpdo: Default::default(),
            tpdo_sync_count: [0; 4],
            tpdo_last: Default::default(),
            tpdo_last_at: [None; 4],
            mm_per_count: config.mechanism.travel_mm_per_rev / f64::from(config.mechanism.encoder_counts_per_rev),
            consumer_last: None,
            dropped: Duration::ZERO,
        };
        // The rig's switches are wired as the configuration says, and not pressed: each
        // configured input at its inactive level (`input:PIN:high|low` changes that).
        for input in &config.digital_inputs {
            n.drive.set_input(input.pin, input.active_low);
        }
        n.boot(now);
        n
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    fn send(&mut self, frame: Frame) {
        self.out.push_back((self.now, frame));
    }

    fn boot(&mut self, now: Instant) {
        self.nmt = NmtState::PreOperational;
        self.server.reset();
        self.sync_rpdo = Default::default();
        self.tpdo_last = Default::default();
        self.consumer_last = None;
        self.send(NmtState::BootUp.heartbeat_frame(self.node));
        self.restart_heartbeat(now);
        self.drive.cycle(&mut self.store);
        self.sample_inputs();
    }

    fn restart_heartbeat(&mut self, now: Instant) {
        let ms = self.store.unsigned(o::PRODUCER_HEARTBEAT);
        self.heartbeat_next = (ms > 0).then(|| now + Duration::from_millis(ms));
    }

    fn sample_inputs(&mut self) {
        let mv = self.lvdt.sample_mv(self.drive.axis.physics.skin_mm());
        self.store.set(drive::ANALOG_INPUT_1, Value::Signed(i64::from(mv)));
    }

    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            node: self.node,
            nmt: self.nmt,
            state: self.drive.state,
            statusword: self.store.unsigned(drive::STATUSWORD) as u16,
            position_mm: self.drive.actual_counts() * self.mm_per_count,
            skin_mm: self.drive.axis.physics.skin_mm(),
            lvdt_mv: self.store.signed(drive::ANALOG_INPUT_1) as i16,
            current_a: self.drive.axis.physics.motion.current_a,
            fault: self.drive.fault,
            target_mm: self.drive.target_counts() * self.mm_per_count,
            set_points_taken: self.drive.set_points_taken,
            regulation_dropped: self.dropped,
        }
    }

    /// Drops the application cycles more than `max` behind `now`, whole milliseconds:
    /// they are not run, so the regulation and the physics stand still over them, as if
    /// the drive's processor had been halted; the time is counted
    /// ([`Snapshot::regulation_dropped`]). A real drive never falls behind its bus; a
    /// simulated one on a starved host does, and one that caught up every cycle before
    /// it answered would answer its bus late, or never when its regulation runs slower
    /// than real time (a debug build on a loaded machine), and look absent. For the
    /// runner in real time only: on a virtual clock nothing falls behind. Returns the
    /// time dropped now.
    pub fn drop_lag(&mut self, now: Instant, max: Duration) -> Duration {
        let behind = now.saturating_duration_since(self.next_cycle);
        if behind <= max {
            return Duration::ZERO;
        }
        let skip = Duration::from_millis(u64::try_from((behind - max).as_millis()).unwrap_or(u64::MAX));
        self.next_cycle += skip;
        self.dropped += skip;
        skip
    }

    /// The consumer heartbeat entry 0x1016:01: the watched node and its time.
    fn consumer(&self) -> Option<(u16, Duration)> {
        let v = self.store.unsigned(o::CONSUMER_HEARTBEAT_1);
        let (node, ms) = (((v >> 16) & 0x7F) as u16, v & 0xFFFF);
        (node != 0 && ms != 0).then(|| (node, Duration::from_millis(ms)))
    }

    /// Heartbeat consumer (CiA 301): a watched producer silent for longer than its time
    /// is a heartbeat error (EMCY 0x8130), and the drive enters fault.
    fn check_consumer(&mut self) {
        let (Some((node, time)), Some(last)) = (self.consumer(), self.consumer_last) else { return };
        if self.now > last + time {
            self.consumer_last = None;
            let silent = (self.now - last).as_millis().min(u128::from(u16::MAX)) as u16;
            let b = silent.to_le_bytes();
            let info = [node as u8, b[0], b[1], 0, 0];
            // What 0x6007 asks (CiA 402 abort connection option): 1 fault; 2 disable
            // voltage, 3 quick stop, 0 nothing, each with the EMCY that says why
            // (ASSUMPTION: an EPOS2 reports the loss by EMCY whatever it does).
            match self.store.signed(o::ABORT_CONNECTION_OPTION) {
                1 => {
                    self.drive.raise(codes::HEARTBEAT, info);
                    if self.drive.raised.is_empty() {
                        // Already in fault: the drive is stopped; report the error anyway.
                        self.emcy(codes::HEARTBEAT, info);
                    }
                }
                option => {
                    self.emcy(codes::HEARTBEAT, info);
                    self.drive.abort_connection(option);
                }
            }
            self.announce_faults();
        }
    }

    /// Advances the 1 ms application cycles (each one motion period of the regulation)
    /// up to `now`.
    fn advance(&mut self, now: Instant) {
        while self.next_cycle <= now {
            let cycle_end = self.next_cycle + Duration::from_millis(1);
            self.now = self.next_cycle;
            self.check_consumer();
            self.drive.remote = self.nmt == NmtState::Operational;
            self.drive.cycle(&mut self.store);
            self.announce_faults();
            self.sample_inputs();
            self.event_tpdos();
            self.drive.run_motion_period(&self.store);
            self.now = self.next_cycle;
            self.next_cycle = cycle_end;
        }
        self.now = self.now.max(now);
    }

    fn announce_faults(&mut self) {
        for r in std::mem::take(&mut self.drive.raised) {
            self.emcy(r.code, r.manufacturer);
        }
    }

    /// Sends an EMCY and records it in 0x1001 and the 0x1003 history.
    fn emcy(&mut self, code: u16, manufacturer: [u8; 5]) {
        let register: u8 = match code >> 12 {
            0 => 0x00,
            0x2 => 0x03,
            0x3 => 0x05,
            0x4 => 0x09,
            0x8 if code >> 8 == 0x81 => 0x11,
            0x8 => 0x21,
            _ => 0x81,
        };
        if code != 0 {
            for sub in (2..=5u8).rev() {
                let older = self.store.unsigned(ObjectIndex::new(o::ERROR_HISTORY, sub - 1));
                self.store.set(ObjectIndex::new(o::ERROR_HISTORY, sub), Value::Unsigned(older));
            }
            self.store.set(ObjectIndex::new(o::ERROR_HISTORY, 1), Value::Unsigned(u64::from(code)));
            let n = (self.store.unsigned(ObjectIndex::new(o::ERROR_HISTORY, 0)) + 1).min(5);
            self.store.set(ObjectIndex::new(o::ERROR_HISTORY, 0), Value::Unsigned(n));
        }
        self.store.set(o::ERROR_REGISTER, Value::Unsigned(u64::from(register)));
        let e = crate::canopen::emcy::Emcy { node: self.node, code, register, manufacturer };
        self.send(Frame::new(cob::emcy(self.node), &e.encode()).expect("8 bytes"));
    }

    pub fn inject(&mut self, fault: Fault, now: Instant) {
        self.advance(now);
        match fault {
            Fault::DropSdoReplies(n) => self.faults.drop_sdo_replies = n,
            Fault::DelaySdoReplies(d) => self.faults.sdo_delay = d,
            Fault::AbortNext { object, code } => self.faults.abort_next = Some((object, code)),
            Fault::AbortNextWrite { object, code } => self.faults.abort_next_write = Some((object, code)),
            Fault::StopHeartbeat => self.faults.heartbeat_stopped = true,
            Fault::ResumeHeartbeat => {
                self.faults.heartbeat_stopped = false;
                self.restart_heartbeat(now);
            }
            Fault::Emcy { code, manufacturer } => {
                self.drive.raise(code, manufacturer);
                self.announce_faults();
            }
            Fault::Reboot => self.reboot(now),
            Fault::Jam(on) => self.drive.axis.physics.locked = on,
            Fault::Input { pin, high } => self.drive.set_input(pin, high),
        }
    }

    fn reboot(&mut self, now: Instant) {
        self.store.reboot();
        self.drive.reboot();
        self.faults.heartbeat_stopped = false;
        self.boot(now);
    }

    /// A frame from the bus.
    pub fn handle_frame(&mut self, frame: Frame, now: Instant) {
        self.advance(now);
        let id = frame.raw_id();
        if id == cob::NMT {
            if let Some((command, target)) = NmtCommand::decode(frame.data())
                && (target.is_none() || target == Some(self.node))
            {
                self.nmt_command(command, now);
            }
            return;
        }
        if let Some((node, _)) = self.consumer()
            && id == cob::HEARTBEAT_BASE + node
            && frame.len() == 1
        {
            self.consumer_last = Some(now);
        }
        if self.nmt == NmtState::Stopped {
            return;
        }
        if id == cob::SDO_RX_BASE + u16::from(self.node.get()) {
            self.sdo_request(frame.data());
            return;
        }
        if id == cob::SYNC {
            self.on_sync();
            return;
        }
        if self.nmt == NmtState::Operational {
            for n in 0..4u8 {
                let comm = self.store.unsigned(ObjectIndex::new(o::RPDO_COMMUNICATION + u16::from(n), o::PDO_COB_ID));
                if comm & PDO_INVALID == 0 && (comm & 0x7FF) as u16 == id {
                    self.rpdo(n, frame.data());
                }
            }
        }
    }

    fn nmt_command(&mut self, command: NmtCommand, now: Instant) {
        match command {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::PreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode => self.reboot(now),
            NmtCommand::ResetCommunication => {
                self.store.reset_communication();
                self.boot(now);
            }
        }
    }

    fn sdo_request(&mut self, data: &[u8]) {
        if self.faults.drop_sdo_replies > 0 {
            self.faults.drop_sdo_replies -= 1;
            return;
        }
        let command = data.first().map(|&b| wire::ClientCommand::of(b));
        let is_initiate = data.len() == 8
            && matches!(command, Some(wire::ClientCommand::InitiateDownload | wire::ClientCommand::InitiateUpload));
        if let (true, Some((object, code))) = (is_initiate, self.faults.abort_next) {
            let asked = ObjectIndex::new(u16::from_le_bytes([data[1], data[2]]), data[3]);
            if object.is_none_or(|o| o == asked) {
                self.faults.abort_next = None;
                let reply = wire::abort(asked, code);
                self.push_sdo_reply(reply);
                return;
            }
        }
        let is_download = data.len() == 8 && command == Some(wire::ClientCommand::InitiateDownload);
        if let (true, Some((object, code))) = (is_download, self.faults.abort_next_write) {
            let asked = ObjectIndex::new(u16::from_le_bytes([data[1], data[2]]), data[3]);
            if object == asked {
                self.faults.abort_next_write = None;
                self.push_sdo_reply(wire::abort(asked, code));
                return;
            }
        }
        let mut server = std::mem::take(&mut self.server);
        let replies = server.handle(data, self);
        self.server = server;
        for reply in replies {
            self.push_sdo_reply(reply);
        }
    }

    fn push_sdo_reply(&mut self, reply: [u8; 8]) {
        let frame = Frame::new(cob::sdo_tx(self.node), &reply).expect("8 bytes");
        let flash = if std::mem::take(&mut self.flash_write) { FLASH_WRITE } else { Duration::ZERO };
        self.out.push_back((self.now + self.faults.sdo_delay + flash, frame));
    }

    fn rpdo(&mut self, n: u8, data: &[u8]) {
        let Some(map) = pdo_rules::mapping(&self.store, o::RPDO_MAPPING + u16::from(n)) else { return };
        let bytes: usize = map.iter().map(|(_, size)| size).sum();
        if data.len() != bytes {
            // CiA 301: a PDO of the wrong length is not applied and is reported.
            self.emcy(codes::PDO_LENGTH, [data.len() as u8, bytes as u8, 0, 0, 0]);
            return;
        }
        let trans = self.store.unsigned(ObjectIndex::new(o::RPDO_COMMUNICATION + u16::from(n), o::PDO_TRANSMISSION));
        if trans <= 240 {
            self.sync_rpdo[usize::from(n)] = Some(data.to_vec());
        } else {
            self.apply_rpdo(&map, data);
        }
    }

    /// Applies a whole RPDO, then its controlword: a drive takes a PDO as one unit, so a
    /// new set-point edge sees the target position of the same frame.
    fn apply_rpdo(&mut self, map: &[(ObjectIndex, usize)], data: &[u8]) {
        // The mapping may have changed since the PDO came (held for the SYNC): a PDO that
        // no longer fits its mapping is not applied, and is reported, as on reception.
        let bytes: usize = map.iter().map(|(_, size)| size).sum();
        if data.len() != bytes {
            self.emcy(codes::PDO_LENGTH, [data.len() as u8, bytes as u8, 0, 0, 0]);
            return;
        }
        let mut at = 0;
        let mut controlword = None;
        for &(o, size) in map {
            let Ok(e) = self.store.entry(o) else { return };
            let t = e.data_type;
            let Some(bytes) = data.get(at..at + size) else { return };
            if let Ok(v) = Value::from_bytes(t, bytes) {
                if o == drive::CONTROLWORD {
                    controlword = v.as_i128();
                }
                self.store.set(o, v);
            }
            at += size;
        }
        if let Some(word) = controlword {
            self.on_controlword(word as u16);
        }
    }

    fn on_controlword(&mut self, word: u16) {
        self.drive.on_controlword(word, &self.store);
        self.drive.cycle(&mut self.store);
        self.announce_faults();
    }

    /// Stores a checked value and runs its side effect.
    fn apply(&mut self, o: ObjectIndex, v: Value) {
        let word = v.as_i128().unwrap_or(0);
        self.store.set(o, v);
        if o == drive::CONTROLWORD {
            self.on_controlword(word as u16);
        }
    }

    fn tpdo_data(&self, n: u8) -> Option<Vec<u8>> {
        let map = pdo_rules::mapping(&self.store, o::TPDO_MAPPING + u16::from(n))?;
        let mut out = Vec::with_capacity(8);
        for (o, _) in map {
            let e = self.store.entry(o).ok()?;
            out.extend(self.store.get(o)?.to_bytes(e.data_type).ok()?);
        }
        Some(out)
    }

    /// TPDO n's COB-ID and transmission type, if it is valid.
    fn tpdo_params(&self, n: u8) -> Option<(CobId, u64)> {
        let comm = self.store.unsigned(ObjectIndex::new(o::TPDO_COMMUNICATION + u16::from(n), o::PDO_COB_ID));
        if comm & PDO_INVALID != 0 {
            return None;
        }
        let trans = self.store.unsigned(ObjectIndex::new(o::TPDO_COMMUNICATION + u16::from(n), o::PDO_TRANSMISSION));
        Some((CobId::new((comm & 0x7FF) as u16).ok()?, trans))
    }

    fn send_tpdo(&mut self, n: u8, cob_id: CobId, data: Vec<u8>) {
        self.send(Frame::new(cob_id, &data).expect("at most 8 bytes"));
        self.tpdo_last[usize::from(n)] = Some(data);
        self.tpdo_last_at[usize::from(n)] = Some(self.now);
    }

    fn on_sync(&mut self) {
        if self.nmt != NmtState::Operational {
            return;
        }
        // Synchronous TPDOs sample first, then RPDOs received since the last SYNC apply.
        for n in 0..4u8 {
            let Some((cob_id, trans)) = self.tpdo_params(n) else { continue };
            let Some(data) = self.tpdo_data(n) else { continue };
            let i = usize::from(n);
            match trans {
                0 if self.tpdo_last[i].as_ref() != Some(&data) => self.send_tpdo(n, cob_id, data),
                1..=240 => {
                    self.tpdo_sync_count[i] += 1;
                    if u64::from(self.tpdo_sync_count[i]) >= trans {
                        self.tpdo_sync_count[i] = 0;
                        self.send_tpdo(n, cob_id, data);
                    }
                }
                _ => {}
            }
        }
        for n in 0..4u8 {
            if let Some(data) = self.sync_rpdo[usize::from(n)].take()
                && let Some(map) = pdo_rules::mapping(&self.store, o::RPDO_MAPPING + u16::from(n))
            {
                self.apply_rpdo(&map, &data);
            }
        }
    }

    /// Event-driven TPDOs (254/255): sent when their data changes, at most once per
    /// application cycle and not within the inhibit time.
    fn event_tpdos(&mut self) {
        if self.nmt != NmtState::Operational {
            return;
        }
        for n in 0..4u8 {
            let Some((cob_id, trans)) = self.tpdo_params(n) else { continue };
            if trans < 254 {
                continue;
            }
            let Some(data) = self.tpdo_data(n) else { continue };
            let inhibit = Duration::from_micros(
                100 * self.store.unsigned(ObjectIndex::new(o::TPDO_COMMUNICATION + u16::from(n), o::PDO_INHIBIT)),
            );
            let free = self.tpdo_last_at[usize::from(n)].is_none_or(|t| self.now >= t + inhibit);
            if free && self.tpdo_last[usize::from(n)].as_ref() != Some(&data) {
                self.send_tpdo(n, cob_id, data);
            }
        }
    }

    pub fn handle_timeout(&mut self, now: Instant) {
        self.advance(now);
        while let Some(t) = self.heartbeat_next.filter(|&t| t <= now) {
            if !self.faults.heartbeat_stopped {
                let f = self.nmt.heartbeat_frame(self.node);
                self.out.push_back((t, f));
            }
            let period = Duration::from_millis(self.store.unsigned(o::PRODUCER_HEARTBEAT).max(1));
            self.heartbeat_next = Some(t + period);
        }
    }

    /// The next frame due by `now`.
    pub fn poll_transmit(&mut self, now: Instant) -> Option<Frame> {
        let pos = self.out.iter().position(|(t, _)| *t <= now)?;
        self.out.remove(pos).map(|(_, f)| f)
    }

    pub fn poll_timeout(&self) -> Instant {
        let mut t = self.next_cycle;
        if let Some(h) = self.heartbeat_next {
            t = t.min(h);
        }
        if let Some(&(r, _)) = self.out.iter().find(|(r, _)| *r > self.now) {
            t = t.min(r);
        }
        t
    }
}

impl ObjectAccess for SimNode {
    fn read(&mut self, at: ObjectIndex) -> Result<Vec<u8>, AbortCode> {
        self.store.read(at)
    }

    fn check_writable(&mut self, at: ObjectIndex) -> Result<(), AbortCode> {
        self.store.check_writable(at)
    }

    fn write(&mut self, at: ObjectIndex, data: &[u8]) -> Result<(), AbortCode> {
        let v = self.store.check_write(at, data)?;
        let raw = v.as_i128().unwrap_or(0);
        let error_history_count = ObjectIndex::new(o::ERROR_HISTORY, 0);
        match at {
            _ if at == o::STORE_ALL => {
                if raw as u64 != SAVE {
                    return Err(AbortCode::CANNOT_STORE);
                }
                if self.drive.state.power_on() {
                    return Err(AbortCode::CANNOT_STORE_STATE);
                }
                self.store.save();
                self.flash_write = true;
                return Ok(());
            }
            _ if at == o::RESTORE_ALL => {
                if raw as u64 != LOAD {
                    return Err(AbortCode::CANNOT_STORE);
                }
                self.store.restore_defaults();
                return Ok(());
            }
            _ if at == error_history_count && raw != 0 => return Err(AbortCode::VALUE_RANGE),
            _ if at == error_history_count => {
                for sub in 1..=5 {
                    self.store.set(ObjectIndex::new(o::ERROR_HISTORY, sub), Value::Unsigned(0));
                }
            }
            _ if at == o::MODES_OF_OPERATION && !drive::SUPPORTED_MODES.contains(&(raw as i8)) => {
                return Err(AbortCode::VALUE_RANGE);
            }
            _ if drive::needs_power_off(at) && !drive::power_stage_off(self.drive.state) => {
                return Err(AbortCode::CANNOT_STORE_STATE);
            }
            _ => pdo_rules::check_write(&self.store, at, &v)?,
        }
        self.apply(at, v);
        if at == o::PRODUCER_HEARTBEAT {
            let now = self.now;
            self.restart_heartbeat(now);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
