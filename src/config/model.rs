//! Stage two of configuration: the validated model the rest of morphd uses.
//! Nothing downstream re-validates these values.

use std::path::PathBuf;
use std::time::Duration;

use crate::canopen::NodeId;
pub use crate::model::Motor;
use crate::model::{Factors, GainsSpec};

/// The whole validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// Where it came from, for messages: a path, or `configs/wing.toml (built in)`.
    pub source: String,
    pub bus: Bus,
    pub network: Network,
    pub identity: Identity,
    /// The object dictionary file; `None` means the built-in `od/epos2.eds`.
    pub eds: Option<PathBuf>,
    pub motor: Motor,
    pub mechanism: Mechanism,
    pub gains: GainsSpec,
    pub factors: Factors,
    /// `[gains] max_overshoot_pct`: the gain check refuses a larger step overshoot.
    pub max_overshoot_pct: f64,
    /// `[gains]`'s limits on the sampled position loop's margins (`drive_position`).
    pub loop_limits: LoopLimits,
    pub profile: Profile,
    pub supervision: Supervision,
    pub control: Control,
    pub sim: Sim,
    /// `[[digital_inputs]]`: what each drive's inputs do (0x2070, 0x2071); empty: none.
    pub digital_inputs: Vec<super::drive_io::DigitalInput>,
    pub drives: Vec<DriveConfig>,
}

/// Parameters of the simulated drive only (never used with real hardware).
#[derive(Debug, Clone, PartialEq)]
pub struct Sim {
    /// The fixed internal step of the actuator model.
    pub time_step: Duration,
    /// Skin load: force = stiffness x skin displacement.
    pub skin_stiffness_n_per_mm: f64,
    /// Compliance between actuator and skin; 0 means rigid.
    pub mechanism_stiffness_n_per_mm: f64,
    /// Standard deviation of the LVDT's noise.
    pub lvdt_noise_mv: f64,
    /// Seed of the noise; each node adds its node id.
    pub seed: u64,
    /// Faults the simulated drives start with, as (node, fault).
    pub faults: Vec<(NodeId, crate::model::faults::Fault)>,
    /// Drives whose encoder is wired to count against the motor's positive direction: on
    /// them 0x2210:04 must say "inverted" (`mechanism.encoder_polarity`), or the position
    /// loop runs away into a following error, as on a real drive.
    pub encoder_reversed: Vec<NodeId>,
    /// `[sim.plant]`: the simulated drives' true plant where it differs from the model the
    /// gains are designed on (the motor, mechanism and skin keys above).
    pub plant: TruePlant,
}

/// What the simulated drives' physics take instead of the model's values; `None`: the
/// model's. The gain check always uses the model, as on a real rig.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TruePlant {
    pub inertia_kg_m2: Option<f64>,
    pub friction_nm_s_per_rad: Option<f64>,
    /// Coulomb (dry) friction, N m; the model has none.
    pub coulomb_friction_nm: Option<f64>,
    pub torque_constant_nm_per_a: Option<f64>,
    pub travel_mm_per_rev: Option<f64>,
    pub skin_stiffness_n_per_mm: Option<f64>,
}

impl TruePlant {
    /// What differs, "key: model -> true" each, for `morphd gains` and the logs.
    pub fn differences(&self, c: &Config) -> Vec<String> {
        let pairs = [
            ("inertia_kg_m2", c.motor.inertia_kg_m2, self.inertia_kg_m2),
            ("friction_nm_s_per_rad", c.motor.friction_nm_s_per_rad, self.friction_nm_s_per_rad),
            ("coulomb_friction_nm", 0.0, self.coulomb_friction_nm),
            ("torque_constant_nm_per_a", c.motor.torque_constant_nm_per_a, self.torque_constant_nm_per_a),
            ("travel_mm_per_rev", c.mechanism.travel_mm_per_rev, self.travel_mm_per_rev),
            ("skin_stiffness_n_per_mm", c.sim.skin_stiffness_n_per_mm, self.skin_stiffness_n_per_mm),
        ];
        pairs
            .into_iter()
            .filter_map(|(k, model, truth)| truth.filter(|t| *t != model).map(|t| format!("{k}: {model} -> {t}")))
            .collect()
    }
}

impl Default for Sim {
    fn default() -> Self {
        Sim {
            time_step: Duration::from_micros(10),
            skin_stiffness_n_per_mm: 30.0,
            mechanism_stiffness_n_per_mm: 1000.0,
            lvdt_noise_mv: 0.5,
            seed: 1,
            faults: Vec::new(),
            encoder_reversed: Vec::new(),
            plant: TruePlant::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Bus {
    pub interface: String,
    pub bitrate: u32,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Network {
    pub heartbeat_period: Duration,
    pub heartbeat_loss_factor: u32,
    pub boot_timeout: Duration,
    pub sync_period: Duration,
    pub sdo_timeout: Duration,
    pub sdo_retries: u32,
    /// The timeout of a store (0x1010) or restore (0x1011) request: the drive answers
    /// only once its flash is written.
    pub store_timeout: Duration,
    /// The node id the daemon's own heartbeat is sent with (0x700 + id).
    pub master_node_id: crate::canopen::NodeId,
    /// The daemon's heartbeat period; the drives treat its loss as a fault
    /// (0x1016 consumer). `None`: no master heartbeat.
    pub master_heartbeat: Option<Duration>,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub vendor_id: u32,
    pub product_code: u32,
}

/// The rotation-to-travel mechanism (not in the paper: assumptions of the config).
#[derive(Debug, Clone, PartialEq)]
pub struct Mechanism {
    pub travel_mm_per_rev: f64,
    pub encoder_counts_per_rev: u32,
    /// The position sensor and its polarity (0x2210:02/04).
    pub sensors: super::drive_io::Sensors,
}

impl Mechanism {
    pub fn counts_per_mm(&self) -> f64 {
        f64::from(self.encoder_counts_per_rev) / self.travel_mm_per_rev
    }
}

/// Profile parameters in drive units.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Profile {
    pub velocity_rpm: u32,
    pub acceleration_rpm_s: u32,
    pub deceleration_rpm_s: u32,
    pub quick_stop_deceleration_rpm_s: u32,
    pub max_following_error_counts: u32,
    /// 0x6067: target reached within this many counts of the target...
    pub position_window_counts: u32,
    /// 0x6068: ... for this long (maxon's default window is off: commissioning writes both).
    pub position_window_time_ms: u16,
}

/// Where the flight-case table is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FlightCaseSource {
    /// `configs/flight-cases.csv` as compiled into the binary.
    BuiltIn,
    File(PathBuf),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Supervision {
    pub flight_cases: FlightCaseSource,
    pub max_neighbour_difference_mm: f64,
    /// Pairs of indices into `Config::drives` whose setpoints may differ by at most
    /// `max_neighbour_difference_mm`.
    pub neighbours: Vec<(usize, usize)>,
    /// Integral gain of the outer loop on the LVDT (1/s); 0 switches it off.
    pub lvdt_trim_per_s: f64,
    /// The trim never exceeds this (mm), and says so when it is at the limit.
    pub lvdt_trim_max_mm: f64,
    /// Re-referencing a drive from its LVDT (after a reboot or a bus outage): after it,
    /// the drive's position and its LVDT must agree to within this (mm), or it stays
    /// unreferenced with a fault.
    pub reference_tolerance_mm: f64,
    pub fault_reaction: FaultReaction,
    /// What each drive does by itself when it loses the master's heartbeat (0x6007).
    pub drive_on_master_lost: MasterLost,
    /// How long a drive may take to reach operation enabled.
    pub enable_timeout: Duration,
    /// Required on every API request but GET /api/status when listening off loopback
    /// (the environment variable MORPHD_API_TOKEN overrides it).
    pub api_token: Option<String>,
    /// SCHED_FIFO for the daemon's thread and locked memory (`cli::realtime`); off by
    /// default.
    pub realtime: bool,
}

/// Who closes the position loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// Profile position mode: the drive's own position PID with feedforward.
    DrivePosition,
    /// The paper's Fig. 7 on real drives: each drive in velocity mode (-2) with its speed
    /// and current PIs; morphd closes the position P loop (K_Pp) at every SYNC.
    HostCascade,
}

impl Strategy {
    pub fn name(self) -> &'static str {
        match self {
            Strategy::DrivePosition => "drive_position",
            Strategy::HostCascade => "host_cascade",
        }
    }

    pub fn parse(s: &str) -> Option<Strategy> {
        match s {
            "drive_position" => Some(Strategy::DrivePosition),
            "host_cascade" => Some(Strategy::HostCascade),
            _ => None,
        }
    }
}

/// What the host's position loop measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedbackSource {
    /// The skin displacement (the paper's "control feedback").
    Lvdt,
    /// The actuator's own position (encoder counts).
    Encoder,
}

/// `[control]`: the strategy and the host loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Control {
    pub strategy: Strategy,
    pub feedback: FeedbackSource,
    /// K_Pp of the host loop, 1/s: a speed reference per position error (paper, Eq. 25).
    pub position_kp_per_s: f64,
    /// `host_cascade`: how long a drive's feedback TPDO may be late before a quick stop;
    /// the host holds the drive (velocity 0) at the first late one, since it closes the
    /// loop. Protects against a drive moving on a stale velocity.
    pub host_feedback_timeout: Duration,
    /// Profile position: how long a drive may take to raise set-point acknowledge
    /// (statusword bit 12) after bit 4 went high, or to lower it after bit 4 went low,
    /// before it is a fault. Protects against a set-point the drive never took.
    pub setpoint_ack_timeout: Duration,
}

impl Default for Control {
    fn default() -> Self {
        Control {
            strategy: Strategy::DrivePosition,
            feedback: FeedbackSource::Lvdt,
            position_kp_per_s: 2.0,
            host_feedback_timeout: Duration::from_millis(100),
            setpoint_ack_timeout: Duration::from_millis(250),
        }
    }
}

/// What a drive does by itself when the master's heartbeat stops (the host died or its
/// bus link did): written to each drive's 0x6007. Never nothing: the skin would go on
/// being pushed by a drive nobody supervises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MasterLost {
    /// Fault (0x6007 = 1, the EPOS2's default): the fault reaction stops it and the
    /// fault stays latched until a reset.
    Fault,
    /// Disable voltage (2): the power stage off at once; a self-locking mechanism holds.
    DisableVoltage,
    /// Quick stop (3): braked with the quick stop deceleration, then power off.
    QuickStop,
}

impl MasterLost {
    /// The value of 0x6007.
    pub fn code(self) -> i64 {
        match self {
            MasterLost::Fault => 1,
            MasterLost::DisableVoltage => 2,
            MasterLost::QuickStop => 3,
        }
    }
}

/// What the supervisor does when a drive faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultReaction {
    /// Quick stop on every drive at once (the default: the skin is one piece).
    QuickStopAll,
    /// Quick stop on the faulty drive only.
    QuickStopFaulty,
    /// Report only.
    None,
}

/// LVDT calibration: `displacement_mm = (input_mv - offset_mv) / mv_per_mm`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lvdt {
    pub offset_mv: f64,
    pub mv_per_mm: f64,
}

impl Lvdt {
    pub fn displacement_mm(&self, input_mv: f64) -> f64 {
        (input_mv - self.offset_mv) / self.mv_per_mm
    }

    pub fn input_mv(&self, displacement_mm: f64) -> f64 {
        self.offset_mv + displacement_mm * self.mv_per_mm
    }
}

/// How many drives a configuration may have: the wing has four, a test bench fewer; 16
/// keeps a SYNC cycle's frames (a feedback TPDO and a setpoint RPDO each, plus SYNC) under
/// 4 ms of a 1 Mbit/s bus, well inside the 10 ms SYNC period.
pub const DRIVES_MIN: usize = 1;
pub const DRIVES_MAX: usize = 16;

/// The one rule for the number of drives.
pub fn check_drive_count(n: usize) -> Result<(), String> {
    if (DRIVES_MIN..=DRIVES_MAX).contains(&n) {
        Ok(())
    } else {
        Err(format!(
            "{n} [[drives]] tables given: accepted {DRIVES_MIN}..={DRIVES_MAX} (the wing has four actuators; a bench may have fewer)"
        ))
    }
}

/// The shortest API token taken.
pub const TOKEN_MIN_CHARS: usize = 16;

/// The one rule for an API token (`supervision.api_token`, MORPHD_API_TOKEN): at least
/// 16 characters, each a visible ASCII character (a letter, a digit or punctuation). A
/// space or a control character (a token pasted with its newline or padding) could never
/// be sent back in an `Authorization` header as it is, and would lock every client out.
pub fn check_api_token(t: &str) -> Result<(), String> {
    if let Some((i, c)) = t.char_indices().find(|(_, c)| !c.is_ascii_graphic()) {
        let what = if c.is_control() {
            "a control character"
        } else if c.is_whitespace() {
            "a space"
        } else {
            "not ASCII"
        };
        return Err(format!(
            "character {} ({c:?}) is {what}: a token is visible ASCII only (letters, digits, punctuation; no spaces, no newline)",
            t[..i].chars().count() + 1
        ));
    }
    let n = t.chars().count();
    if n < TOKEN_MIN_CHARS {
        return Err(format!("{n} characters: a token of at least {TOKEN_MIN_CHARS} characters is required"));
    }
    Ok(())
}

/// Limits the gain check holds the drive's sampled position loop to: at the nominal plant,
/// and (weaker) with the inertia, the delay, the pitch or the skin changed.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopLimits {
    pub min_phase_margin_deg: f64,
    pub min_gain_margin: f64,
    pub max_peak_sensitivity: f64,
    pub robust_min_phase_margin_deg: f64,
    pub robust_min_gain_margin: f64,
    pub robust_max_peak_sensitivity: f64,
    /// The current's peak-to-peak from one encoder count of dither through K_D, A.
    pub max_standstill_ripple_a: f64,
}

impl Default for LoopLimits {
    fn default() -> Self {
        LoopLimits {
            min_phase_margin_deg: 40.0,
            min_gain_margin: 2.0,
            max_peak_sensitivity: 2.0,
            robust_min_phase_margin_deg: 20.0,
            robust_min_gain_margin: 1.5,
            robust_max_peak_sensitivity: 4.0,
            max_standstill_ripple_a: 1.0,
        }
    }
}

/// One actuator and its drive.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveConfig {
    pub name: String,
    pub node_id: NodeId,
    pub chord_percent: f64,
    pub lvdt: Lvdt,
    pub travel_min_mm: f64,
    pub travel_max_mm: f64,
}
