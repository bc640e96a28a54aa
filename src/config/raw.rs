//! Stage one of configuration: the TOML file as written, with the span of every value
//! that stage two validates. Unknown keys are refused here.

use serde::Deserialize;
use toml::Spanned;

type S<T> = Spanned<T>;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    pub bus: RawBus,
    pub network: RawNetwork,
    pub drive: RawDriveType,
    pub motor: RawMotor,
    pub mechanism: RawMechanism,
    pub gains: RawGains,
    pub profile: RawProfile,
    pub supervision: RawSupervision,
    #[serde(default)]
    pub control: RawControl,
    #[serde(default)]
    pub sim: RawSim,
    pub digital_inputs: Option<S<Vec<RawDigitalInput>>>,
    pub drives: S<Vec<RawDrive>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDigitalInput {
    pub pin: S<i64>,
    pub function: S<String>,
    /// "high" (the default) or "low".
    pub active: Option<S<String>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawControl {
    pub strategy: Option<S<String>>,
    pub feedback: Option<S<String>>,
    pub position_kp_per_s: Option<S<f64>>,
    /// Replaced by `host_feedback_timeout_ms`: kept to say so.
    pub max_missed_feedback: Option<S<i64>>,
    pub host_feedback_timeout_ms: Option<S<i64>>,
    pub setpoint_ack_timeout_ms: Option<S<i64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSim {
    pub time_step_us: Option<S<i64>>,
    pub skin_stiffness_n_per_mm: Option<S<f64>>,
    pub mechanism_stiffness_n_per_mm: Option<S<f64>>,
    pub lvdt_noise_mv: Option<S<f64>>,
    pub seed: Option<S<i64>>,
    pub faults: Option<S<Vec<String>>>,
    pub encoder_reversed: Option<S<Vec<S<i64>>>>,
    pub plant: Option<RawTruePlant>,
}

/// `[sim.plant]`.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTruePlant {
    pub inertia_kg_m2: Option<S<f64>>,
    pub friction_nm_s_per_rad: Option<S<f64>>,
    pub coulomb_friction_nm: Option<S<f64>>,
    pub torque_constant_nm_per_a: Option<S<f64>>,
    pub travel_mm_per_rev: Option<S<f64>>,
    pub skin_stiffness_n_per_mm: Option<S<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawBus {
    pub interface: S<String>,
    pub bitrate: S<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawNetwork {
    pub heartbeat_period_ms: S<i64>,
    pub heartbeat_loss_factor: S<i64>,
    pub boot_timeout_ms: S<i64>,
    pub sync_period_ms: S<i64>,
    pub sdo_timeout_ms: S<i64>,
    pub sdo_retries: S<i64>,
    pub store_timeout_ms: Option<S<i64>>,
    pub master_node_id: Option<S<i64>>,
    pub master_heartbeat_ms: Option<S<i64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDriveType {
    pub vendor_id: S<i64>,
    pub product_code: S<i64>,
    pub eds: Option<S<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMotor {
    pub resistance_ohm: S<f64>,
    pub inductance_h: S<f64>,
    pub torque_constant_nm_per_a: S<f64>,
    pub back_emf_v_s_per_rad: S<f64>,
    pub inertia_kg_m2: S<f64>,
    pub friction_nm_s_per_rad: S<f64>,
    pub supply_v: S<f64>,
    pub pole_pairs: S<i64>,
    pub continuous_current_ma: S<i64>,
    pub max_current_ma: S<i64>,
    pub max_speed_rpm: S<i64>,
    pub thermal_time_constant_s: S<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawMechanism {
    pub travel_mm_per_rev: S<f64>,
    pub encoder_counts_per_rev: S<i64>,
    pub position_sensor: Option<S<String>>,
    pub encoder_polarity: Option<S<String>>,
    pub hall_polarity: Option<S<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawGains {
    pub current: RawLoopGains,
    pub speed: RawLoopGains,
    pub position: RawLoopGains,
    #[serde(default)]
    pub factors: RawFactors,
    /// The gain check's limit on a step's overshoot, percent (default 10).
    pub max_overshoot_pct: Option<S<f64>>,
    pub min_phase_margin_deg: Option<S<f64>>,
    pub min_gain_margin: Option<S<f64>>,
    pub max_peak_sensitivity: Option<S<f64>>,
    pub robust_min_phase_margin_deg: Option<S<f64>>,
    pub robust_min_gain_margin: Option<S<f64>>,
    pub robust_max_peak_sensitivity: Option<S<f64>>,
    pub max_standstill_ripple_a: Option<S<f64>>,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum RawMethod {
    Imc,
    #[serde(rename = "pole_placement")]
    PolePlacement,
    #[serde(rename = "inner_loop")]
    InnerLoop,
    Explicit,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLoopGains {
    pub method: S<RawMethod>,
    pub bandwidth_rad_s: Option<S<f64>>,
    pub kp: Option<S<f64>>,
    pub ki: Option<S<f64>>,
    pub kd: Option<S<f64>>,
    pub velocity_ff: Option<S<f64>>,
    pub acceleration_ff: Option<S<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFactors {
    pub table: Option<S<String>>,
    pub current_p: Option<S<f64>>,
    pub current_i: Option<S<f64>>,
    pub speed_p: Option<S<f64>>,
    pub speed_i: Option<S<f64>>,
    pub position_p: Option<S<f64>>,
    pub position_i: Option<S<f64>>,
    pub position_d: Option<S<f64>>,
    pub position_velocity_ff: Option<S<f64>>,
    pub position_acceleration_ff: Option<S<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawProfile {
    pub velocity_rpm: S<i64>,
    pub acceleration_rpm_s: S<i64>,
    pub deceleration_rpm_s: S<i64>,
    pub quick_stop_deceleration_rpm_s: S<i64>,
    pub max_following_error_counts: S<i64>,
    pub position_window_counts: S<i64>,
    pub position_window_time_ms: S<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSupervision {
    pub flight_cases: S<String>,
    pub max_neighbour_difference_mm: S<f64>,
    pub neighbours: S<Vec<[String; 2]>>,
    pub lvdt_trim_per_s: Option<S<f64>>,
    pub lvdt_trim_max_mm: Option<S<f64>>,
    pub reference_tolerance_mm: Option<S<f64>>,
    pub fault_reaction: Option<S<String>>,
    pub drive_on_master_lost: Option<S<String>>,
    pub enable_timeout_ms: Option<S<i64>>,
    pub api_token: Option<S<String>>,
    pub realtime: Option<S<bool>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDrive {
    pub name: S<String>,
    pub node_id: S<i64>,
    pub chord_percent: S<f64>,
    pub lvdt: RawLvdt,
    pub travel_min_mm: Option<S<f64>>,
    pub travel_max_mm: Option<S<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLvdt {
    pub offset_mv: S<f64>,
    pub mv_per_mm: S<f64>,
}
