//! Turns the raw TOML structure into the validated model, one checked key at a time.

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use toml::Spanned;

use super::error::{ConfigError, SourceMap};
use super::model::*;
use super::raw::*;
use crate::canopen::NodeId;
use crate::model::{Factors, GainsSpec, LoopSpec, SiLoop};

/// CiA 301 bit rates a CANopen device may support.
const BITRATES: [i64; 8] = [10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000];

pub struct Validator<'a> {
    pub map: SourceMap<'a>,
    /// The folder relative paths are taken from; `None` for the built-in config.
    pub dir: Option<&'a Path>,
}

type R<T> = Result<T, ConfigError>;

mod drive_io;

/// Whose range the motor's limits are.
const MOTOR: &str = "a small DC motor such as the paper's maxon EC";
/// Whose range a skin displacement is.
const SKIN: &str = "a skin actuator's travel";

impl Validator<'_> {
    fn err<T>(&self, v: &Spanned<T>, key: &str, message: impl Into<String>) -> ConfigError {
        self.map.error(v.span().start, key, message)
    }

    fn positive(&self, v: &Spanned<f64>, key: &str, unit: &str) -> R<f64> {
        let x = *v.get_ref();
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            Err(self.err(v, key, format!("{x} is not accepted: a positive number of {unit} is required")))
        }
    }

    /// A number in the physically sensible range `lo..=hi` (`why` says whose range).
    fn within(&self, v: &Spanned<f64>, key: &str, lo: f64, hi: f64, unit: &str, why: &str) -> R<f64> {
        let x = *v.get_ref();
        if x.is_finite() && (lo..=hi).contains(&x) {
            Ok(x)
        } else {
            Err(self.err(v, key, format!("{x} is out of range: accepted {lo}..={hi} {unit} ({why})")))
        }
    }

    fn finite(&self, v: &Spanned<f64>, key: &str) -> R<f64> {
        let x = *v.get_ref();
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.err(v, key, format!("{x} is not accepted: a finite number is required")))
        }
    }

    fn int_in(&self, v: &Spanned<i64>, key: &str, lo: i64, hi: i64, unit: &str) -> R<i64> {
        let x = *v.get_ref();
        if (lo..=hi).contains(&x) {
            Ok(x)
        } else {
            Err(self.err(v, key, format!("{x} is out of range: accepted {lo}..={hi} {unit}")))
        }
    }

    fn ms(&self, v: &Spanned<i64>, key: &str, hi: i64) -> R<Duration> {
        Ok(Duration::from_millis(self.int_in(v, key, 1, hi, "ms")? as u64))
    }

    pub fn config(&self, raw: RawConfig) -> R<Config> {
        let drives = self.drives(&raw.drives)?;
        if let Some(v) = &raw.network.master_node_id
            && let Some(d) = drives.iter().find(|d| i64::from(d.node_id.get()) == *v.get_ref())
        {
            return Err(self.err(
                v,
                "network.master_node_id",
                format!("node id {} is drive {:?}'s: the master needs its own", d.node_id, d.name),
            ));
        }
        let supervision = self.supervision(&raw.supervision, &drives)?;
        Ok(Config {
            source: self.map.file.to_string(),
            bus: self.bus(&raw.bus)?,
            network: self.network(&raw.network)?,
            identity: Identity {
                vendor_id: self.int_in(&raw.drive.vendor_id, "drive.vendor_id", 0, u32::MAX as i64, "")? as u32,
                product_code: self.int_in(&raw.drive.product_code, "drive.product_code", 0, u32::MAX as i64, "")?
                    as u32,
            },
            eds: match &raw.drive.eds {
                None => None,
                Some(p) => Some(self.path(p, "drive.eds")?),
            },
            motor: self.motor(&raw.motor)?,
            mechanism: Mechanism {
                travel_mm_per_rev: self.within(
                    &raw.mechanism.travel_mm_per_rev,
                    "mechanism.travel_mm_per_rev",
                    0.001,
                    100.0,
                    "mm",
                    "a screw or gear stage's travel per motor revolution",
                )?,
                encoder_counts_per_rev: self.int_in(
                    &raw.mechanism.encoder_counts_per_rev,
                    "mechanism.encoder_counts_per_rev",
                    4,
                    10_000_000,
                    "counts",
                )? as u32,
                sensors: self.sensors(&raw.mechanism)?,
            },
            gains: GainsSpec {
                current: self.loop_spec(&raw.gains.current, "gains.current", false)?,
                speed: self.loop_spec(&raw.gains.speed, "gains.speed", false)?,
                position: self.loop_spec(&raw.gains.position, "gains.position", true)?,
            },
            factors: self.factors(&raw.gains.factors)?,
            max_overshoot_pct: match &raw.gains.max_overshoot_pct {
                Some(v) => self.within(v, "gains.max_overshoot_pct", 0.0, 100.0, "%", "an overshoot limit")?,
                None => 10.0,
            },
            loop_limits: self.loop_limits(&raw.gains)?,
            profile: self.profile(&raw.profile)?,
            supervision,
            control: self.control(&raw.control)?,
            sim: self.sim(&raw.sim)?,
            digital_inputs: self.digital_inputs(raw.digital_inputs.as_ref())?,
            drives,
        })
    }

    fn control(&self, c: &RawControl) -> R<Control> {
        let d = Control::default();
        if let Some(v) = &c.max_missed_feedback {
            // Supervision counts time, not frames (a host stall delays frames, not time).
            return Err(self.err(
                v,
                "control.max_missed_feedback",
                "this key counted SYNC periods and is gone: use control.host_feedback_timeout_ms (host_cascade, \
                 10..=5000 ms, default 100); in drive_position a late feedback is a fault only after the drives' \
                 own watch of the master (network.master_heartbeat_ms x network.heartbeat_loss_factor)",
            ));
        }
        let strategy = match &c.strategy {
            None => d.strategy,
            Some(v) => Strategy::parse(v.get_ref()).ok_or_else(|| {
                self.err(
                    v,
                    "control.strategy",
                    format!("unknown strategy {:?}: accepted \"drive_position\", \"host_cascade\"", v.get_ref()),
                )
            })?,
        };
        let feedback = match &c.feedback {
            None => d.feedback,
            Some(v) => match v.get_ref().as_str() {
                "lvdt" => FeedbackSource::Lvdt,
                "encoder" => FeedbackSource::Encoder,
                other => {
                    return Err(self.err(
                        v,
                        "control.feedback",
                        format!("unknown feedback {other:?}: accepted \"lvdt\", \"encoder\""),
                    ));
                }
            },
        };
        Ok(Control {
            strategy,
            feedback,
            position_kp_per_s: match &c.position_kp_per_s {
                Some(v) => self.within(
                    v,
                    "control.position_kp_per_s",
                    0.01,
                    1000.0,
                    "1/s",
                    "a position loop closed at the SYNC rate",
                )?,
                None => d.position_kp_per_s,
            },
            host_feedback_timeout: match &c.host_feedback_timeout_ms {
                Some(v) => {
                    Duration::from_millis(self.int_in(v, "control.host_feedback_timeout_ms", 10, 5000, "ms")? as u64)
                }
                None => d.host_feedback_timeout,
            },
            setpoint_ack_timeout: match &c.setpoint_ack_timeout_ms {
                Some(v) => {
                    Duration::from_millis(self.int_in(v, "control.setpoint_ack_timeout_ms", 20, 10000, "ms")? as u64)
                }
                None => d.setpoint_ack_timeout,
            },
        })
    }

    fn sim(&self, s: &RawSim) -> R<Sim> {
        let d = Sim::default();
        Ok(Sim {
            time_step: match &s.time_step_us {
                Some(v) => {
                    let us = self.int_in(v, "sim.time_step_us", 1, 100, "us")?;
                    // The simulated EPOS2's current regulator samples every 100 us.
                    if 100 % us != 0 {
                        return Err(self.err(
                            v,
                            "sim.time_step_us",
                            format!("{us} us does not divide the current regulator's 100 us period: accepted 1, 2, 4, 5, 10, 20, 25, 50 or 100"),
                        ));
                    }
                    Duration::from_micros(us as u64)
                }
                None => d.time_step,
            },
            skin_stiffness_n_per_mm: match &s.skin_stiffness_n_per_mm {
                Some(v) => self.within(v, "sim.skin_stiffness_n_per_mm", 0.0, 1e5, "N/mm", "a wing skin")?,
                None => d.skin_stiffness_n_per_mm,
            },
            mechanism_stiffness_n_per_mm: match &s.mechanism_stiffness_n_per_mm {
                Some(v) => {
                    self.within(v, "sim.mechanism_stiffness_n_per_mm", 0.0, 1e6, "N/mm", "an actuator's linkage")?
                }
                None => d.mechanism_stiffness_n_per_mm,
            },
            lvdt_noise_mv: match &s.lvdt_noise_mv {
                Some(v) => self.within(v, "sim.lvdt_noise_mv", 0.0, 1000.0, "mV", "an LVDT's noise")?,
                None => d.lvdt_noise_mv,
            },
            seed: match &s.seed {
                Some(v) => self.int_in(v, "sim.seed", 0, i64::MAX, "")? as u64,
                None => d.seed,
            },
            faults: match &s.faults {
                None => Vec::new(),
                Some(list) => list
                    .get_ref()
                    .iter()
                    .map(|f| {
                        crate::model::faults::Fault::parse_for_node(f).map_err(|e| self.err(list, "sim.faults", e))
                    })
                    .collect::<R<Vec<_>>>()?,
            },
            plant: self.true_plant(s.plant.as_ref())?,
            encoder_reversed: self.encoder_reversed(s.encoder_reversed.as_ref())?,
        })
    }

    fn path(&self, p: &Spanned<String>, key: &str) -> R<std::path::PathBuf> {
        if p.get_ref().trim().is_empty() {
            return Err(self.err(p, key, "an empty path is not accepted"));
        }
        Ok(match self.dir {
            Some(d) => d.join(p.get_ref()),
            None => std::path::PathBuf::from(p.get_ref()),
        })
    }

    fn bus(&self, b: &RawBus) -> R<Bus> {
        let name = b.interface.get_ref();
        if !crate::wire::is_interface_name(name) {
            return Err(self.err(
                &b.interface,
                "bus.interface",
                format!(
                    "{name:?} is not a Linux interface name (1..15 characters, no '/' or blanks), e.g. can0, vcan0"
                ),
            ));
        }
        let rate = *b.bitrate.get_ref();
        if !BITRATES.contains(&rate) {
            return Err(self.err(
                &b.bitrate,
                "bus.bitrate",
                format!("{rate} bit/s is not a CANopen bit rate; accepted: {BITRATES:?}"),
            ));
        }
        Ok(Bus { interface: name.clone(), bitrate: rate as u32 })
    }

    fn network(&self, n: &RawNetwork) -> R<Network> {
        Ok(Network {
            // 0x1017 is UNSIGNED16 ms; 0 would switch the heartbeat off, which supervision needs.
            heartbeat_period: self.ms(&n.heartbeat_period_ms, "network.heartbeat_period_ms", 65535)?,
            heartbeat_loss_factor: self.int_in(
                &n.heartbeat_loss_factor,
                "network.heartbeat_loss_factor",
                1,
                100,
                "periods",
            )? as u32,
            boot_timeout: self.ms(&n.boot_timeout_ms, "network.boot_timeout_ms", 600_000)?,
            sync_period: self.ms(&n.sync_period_ms, "network.sync_period_ms", 65_535)?,
            sdo_timeout: self.ms(&n.sdo_timeout_ms, "network.sdo_timeout_ms", 60_000)?,
            sdo_retries: self.int_in(&n.sdo_retries, "network.sdo_retries", 0, 10, "retries")? as u32,
            store_timeout: match &n.store_timeout_ms {
                Some(v) => self.ms(v, "network.store_timeout_ms", 60_000)?,
                None => crate::canopen::sdo::STORE_TIMEOUT,
            },
            master_node_id: match &n.master_node_id {
                Some(v) => {
                    NodeId::try_from(*v.get_ref()).map_err(|e| self.err(v, "network.master_node_id", e.to_string()))?
                }
                None => NodeId::new(127).expect("127 is a node id"),
            },
            master_heartbeat: match &n.master_heartbeat_ms {
                Some(v) if *v.get_ref() == 0 => None,
                // The drives' consumer time (period x loss factor) must fit 0x1016's 16 bits.
                Some(v) => Some(self.ms(v, "network.master_heartbeat_ms", 6553)?),
                None => Some(Duration::from_millis(100)),
            },
        })
    }

    fn motor(&self, m: &RawMotor) -> R<Motor> {
        if m.max_current_ma.get_ref() < m.continuous_current_ma.get_ref() {
            return Err(self.err(
                &m.max_current_ma,
                "motor.max_current_ma",
                format!(
                    "{} mA is below motor.continuous_current_ma ({} mA): the peak current is at least the continuous one",
                    m.max_current_ma.get_ref(),
                    m.continuous_current_ma.get_ref()
                ),
            ));
        }
        Ok(Motor {
            resistance_ohm: self.within(&m.resistance_ohm, "motor.resistance_ohm", 0.01, 100.0, "ohm", MOTOR)?,
            inductance_h: self.within(&m.inductance_h, "motor.inductance_h", 1e-6, 0.1, "H", MOTOR)?,
            torque_constant_nm_per_a: self.within(
                &m.torque_constant_nm_per_a,
                "motor.torque_constant_nm_per_a",
                1e-4,
                5.0,
                "N m/A",
                MOTOR,
            )?,
            back_emf_v_s_per_rad: self.within(
                &m.back_emf_v_s_per_rad,
                "motor.back_emf_v_s_per_rad",
                1e-4,
                5.0,
                "V s/rad",
                MOTOR,
            )?,
            inertia_kg_m2: self.within(&m.inertia_kg_m2, "motor.inertia_kg_m2", 1e-9, 0.01, "kg m^2", MOTOR)?,
            friction_nm_s_per_rad: self.within(
                &m.friction_nm_s_per_rad,
                "motor.friction_nm_s_per_rad",
                0.0,
                1.0,
                "N m s/rad",
                MOTOR,
            )?,
            supply_v: self.within(&m.supply_v, "motor.supply_v", 5.0, 100.0, "V", "the EPOS2 family runs on 9-70 V")?,
            pole_pairs: self.int_in(&m.pole_pairs, "motor.pole_pairs", 1, 255, "")? as u8,
            continuous_current_ma: self.int_in(
                &m.continuous_current_ma,
                "motor.continuous_current_ma",
                1,
                65535,
                "mA",
            )? as u16,
            max_current_ma: self.int_in(&m.max_current_ma, "motor.max_current_ma", 1, 65535, "mA")? as u16,
            max_speed_rpm: self.int_in(&m.max_speed_rpm, "motor.max_speed_rpm", 1, 100_000, "rpm")? as u32,
            thermal_time_constant_s: {
                let t = self.positive(&m.thermal_time_constant_s, "motor.thermal_time_constant_s", "s")?;
                if !(0.1..=6553.5).contains(&t) {
                    return Err(self.err(
                        &m.thermal_time_constant_s,
                        "motor.thermal_time_constant_s",
                        format!("{t} s is out of range: accepted 0.1..=6553.5 s (0x6410:05 is in 0.1 s)"),
                    ));
                }
                t
            },
        })
    }

    /// `position` selects the position loop's rules: it is the EPOS2's PID with
    /// feedforward, designed by pole placement or given explicitly; the current and speed
    /// loops are PIs, by IMC or explicit.
    fn loop_spec(&self, g: &RawLoopGains, key: &str, position: bool) -> R<LoopSpec> {
        let forbid = |v: &Option<Spanned<f64>>, name: &str, why: &str| -> R<()> {
            match v {
                Some(v) => Err(self.err(v, &format!("{key}.{name}"), why.to_string())),
                None => Ok(()),
            }
        };
        let designed = |what: &str| -> R<f64> {
            let derived = format!("method = \"{what}\" derives the gains; remove it or use method = \"explicit\"");
            for (v, name) in [
                (&g.kp, "kp"),
                (&g.ki, "ki"),
                (&g.kd, "kd"),
                (&g.velocity_ff, "velocity_ff"),
                (&g.acceleration_ff, "acceleration_ff"),
            ] {
                forbid(v, name, &derived)?;
            }
            let Some(w) = &g.bandwidth_rad_s else {
                return Err(self.err(
                    &g.method,
                    &format!("{key}.bandwidth_rad_s"),
                    format!("method = \"{what}\" needs bandwidth_rad_s (the closed-loop bandwidth in rad/s)"),
                ));
            };
            self.within(
                w,
                &format!("{key}.bandwidth_rad_s"),
                0.01,
                62_832.0,
                "rad/s",
                "below the EPOS2's 10 kHz current loop sampling",
            )
        };
        match g.method.get_ref() {
            RawMethod::Imc if position => Err(self.err(
                &g.method,
                &format!("{key}.method"),
                "method = \"imc\" gives the paper's position P gain in 1/s (a speed reference per position error), \
                 which an EPOS2 cannot run: its position regulator is a PID whose output is the current. \
                 Accepted: method = \"pole_placement\" with bandwidth_rad_s, or method = \"explicit\" with kp, ki, kd \
                 (A/rad, A/(rad s), A s/rad) and velocity_ff, acceleration_ff (A s/rad, A s^2/rad)"
                    .to_string(),
            )),
            RawMethod::PolePlacement if !position => Err(self.err(
                &g.method,
                &format!("{key}.method"),
                "method = \"pole_placement\" is the position PID's design; this loop is a PI: use \"imc\" or \"explicit\""
                    .to_string(),
            )),
            RawMethod::InnerLoop if key != "gains.speed" => Err(self.err(
                &g.method,
                &format!("{key}.method"),
                "method = \"inner_loop\" designs the speed PI as a cascade's inner loop; this loop takes \"imc\" or \"explicit\" (the position loop \"pole_placement\")"
                    .to_string(),
            )),
            RawMethod::InnerLoop => Ok(LoopSpec::InnerLoop { bandwidth_rad_s: designed("inner_loop")? }),
            RawMethod::Imc => Ok(LoopSpec::Imc { bandwidth_rad_s: designed("imc")? }),
            RawMethod::PolePlacement => Ok(LoopSpec::PolePlacement { bandwidth_rad_s: designed("pole_placement")? }),
            RawMethod::Explicit => {
                forbid(
                    &g.bandwidth_rad_s,
                    "bandwidth_rad_s",
                    "method = \"explicit\" takes kp, ki (and kd, velocity_ff, acceleration_ff for position), not a bandwidth",
                )?;
                if !position {
                    forbid(&g.kd, "kd", "this loop is PI: an EPOS2 has no D gain for it")?;
                    forbid(&g.velocity_ff, "velocity_ff", "morphd writes feedforward only for the position regulator")?;
                    forbid(&g.acceleration_ff, "acceleration_ff", "morphd writes feedforward only for the position regulator")?;
                }
                let Some(kp) = &g.kp else {
                    return Err(self.err(&g.method, &format!("{key}.kp"), "method = \"explicit\" needs kp"));
                };
                let opt = |v: &Option<Spanned<f64>>, name: &str| -> R<f64> {
                    v.as_ref().map(|v| self.finite(v, &format!("{key}.{name}"))).unwrap_or(Ok(0.0))
                };
                if !position && g.ki.is_none() {
                    return Err(self.err(
                        &g.method,
                        &format!("{key}.ki"),
                        "method = \"explicit\" needs ki for a PI loop",
                    ));
                }
                Ok(LoopSpec::Explicit(SiLoop {
                    kp: self.finite(kp, &format!("{key}.kp"))?,
                    ki: opt(&g.ki, "ki")?,
                    kd: opt(&g.kd, "kd")?,
                    velocity_ff: opt(&g.velocity_ff, "velocity_ff")?,
                    acceleration_ff: opt(&g.acceleration_ff, "acceleration_ff")?,
                }))
            }
        }
    }

    /// A named table (`table = "epos2"`, the default, or `"paper"`), then any factor
    /// given one by one on top.
    fn factors(&self, f: &RawFactors) -> R<Factors> {
        let d = match &f.table {
            None => Factors::EPOS2,
            Some(name) => Factors::named(name.get_ref()).ok_or_else(|| {
                let names: Vec<String> = Factors::TABLES.iter().map(|(n, _)| format!("\"{n}\"")).collect();
                self.err(
                    name,
                    "gains.factors.table",
                    format!("unknown factor table \"{}\": accepted {}", name.get_ref(), names.join(", ")),
                )
            })?,
        };
        let get = |v: &Option<Spanned<f64>>, name: &str, default: f64| -> R<f64> {
            match v {
                Some(v) => self.positive(v, &format!("gains.factors.{name}"), "SI units per EPOS unit"),
                None => Ok(default),
            }
        };
        Ok(Factors {
            current_p: get(&f.current_p, "current_p", d.current_p)?,
            current_i: get(&f.current_i, "current_i", d.current_i)?,
            speed_p: get(&f.speed_p, "speed_p", d.speed_p)?,
            speed_i: get(&f.speed_i, "speed_i", d.speed_i)?,
            position_p: get(&f.position_p, "position_p", d.position_p)?,
            position_i: get(&f.position_i, "position_i", d.position_i)?,
            position_d: get(&f.position_d, "position_d", d.position_d)?,
            position_velocity_ff: get(&f.position_velocity_ff, "position_velocity_ff", d.position_velocity_ff)?,
            position_acceleration_ff: get(
                &f.position_acceleration_ff,
                "position_acceleration_ff",
                d.position_acceleration_ff,
            )?,
        })
    }

    fn profile(&self, p: &RawProfile) -> R<Profile> {
        let u = |v: &Spanned<i64>, name: &str, unit: &str| -> R<u32> {
            Ok(self.int_in(v, &format!("profile.{name}"), 1, u32::MAX as i64, unit)? as u32)
        };
        Ok(Profile {
            velocity_rpm: u(&p.velocity_rpm, "velocity_rpm", "rpm")?,
            acceleration_rpm_s: u(&p.acceleration_rpm_s, "acceleration_rpm_s", "rpm/s")?,
            deceleration_rpm_s: u(&p.deceleration_rpm_s, "deceleration_rpm_s", "rpm/s")?,
            quick_stop_deceleration_rpm_s: u(
                &p.quick_stop_deceleration_rpm_s,
                "quick_stop_deceleration_rpm_s",
                "rpm/s",
            )?,
            max_following_error_counts: u(&p.max_following_error_counts, "max_following_error_counts", "counts")?,
            // 0xFFFFFFFF would switch the window off again.
            position_window_counts: self.int_in(
                &p.position_window_counts,
                "profile.position_window_counts",
                0,
                i64::from(u32::MAX) - 1,
                "counts",
            )? as u32,
            position_window_time_ms: self.int_in(
                &p.position_window_time_ms,
                "profile.position_window_time_ms",
                0,
                i64::from(u16::MAX),
                "ms",
            )? as u16,
        })
    }

    fn supervision(&self, s: &RawSupervision, drives: &[DriveConfig]) -> R<Supervision> {
        let by_name: HashMap<&str, usize> = drives.iter().enumerate().map(|(i, d)| (d.name.as_str(), i)).collect();
        let mut neighbours = Vec::new();
        for [a, b] in s.neighbours.get_ref() {
            let find = |n: &String| {
                by_name.get(n.as_str()).copied().ok_or_else(|| {
                    let names: Vec<&str> = drives.iter().map(|d| d.name.as_str()).collect();
                    self.err(
                        &s.neighbours,
                        "supervision.neighbours",
                        format!("{n:?} is not a drive name; the drives are {names:?}"),
                    )
                })
            };
            let (ia, ib) = (find(a)?, find(b)?);
            if ia == ib {
                return Err(self.err(
                    &s.neighbours,
                    "supervision.neighbours",
                    format!("{a:?} cannot be its own neighbour"),
                ));
            }
            neighbours.push((ia, ib));
        }
        let flight_cases = if self.dir.is_none() && s.flight_cases.get_ref() == "flight-cases.csv" {
            FlightCaseSource::BuiltIn
        } else {
            FlightCaseSource::File(self.path(&s.flight_cases, "supervision.flight_cases")?)
        };
        let fault_reaction = match &s.fault_reaction {
            None => FaultReaction::QuickStopAll,
            Some(v) => match v.get_ref().as_str() {
                "quick_stop_all" => FaultReaction::QuickStopAll,
                "quick_stop_faulty" => FaultReaction::QuickStopFaulty,
                "none" => FaultReaction::None,
                other => {
                    return Err(self.err(
                        v,
                        "supervision.fault_reaction",
                        format!("{other:?} is not accepted: \"quick_stop_all\", \"quick_stop_faulty\" or \"none\""),
                    ));
                }
            },
        };
        let drive_on_master_lost = match &s.drive_on_master_lost {
            None => MasterLost::Fault,
            Some(v) => match v.get_ref().as_str() {
                "fault" => MasterLost::Fault,
                "disable_voltage" => MasterLost::DisableVoltage,
                "quick_stop" => MasterLost::QuickStop,
                other => {
                    return Err(self.err(
                        v,
                        "supervision.drive_on_master_lost",
                        format!(
                            "{other:?} is not accepted: \"fault\", \"disable_voltage\" or \"quick_stop\" (a drive that does nothing when the master is gone is not offered)"
                        ),
                    ));
                }
            },
        };
        let api_token = match &s.api_token {
            Some(t) => {
                super::model::check_api_token(t.get_ref()).map_err(|e| self.err(t, "supervision.api_token", e))?;
                Some(t.get_ref().clone())
            }
            None => None,
        };
        Ok(Supervision {
            flight_cases,
            max_neighbour_difference_mm: self.within(
                &s.max_neighbour_difference_mm,
                "supervision.max_neighbour_difference_mm",
                0.01,
                100.0,
                "mm",
                SKIN,
            )?,
            neighbours,
            lvdt_trim_per_s: match &s.lvdt_trim_per_s {
                Some(v) => self.within(
                    v,
                    "supervision.lvdt_trim_per_s",
                    0.0,
                    20.0,
                    "1/s",
                    "an integral trim on the LVDT; faster would fight the drives' own loops",
                )?,
                None => 1.0,
            },
            lvdt_trim_max_mm: match &s.lvdt_trim_max_mm {
                Some(v) => self.within(
                    v,
                    "supervision.lvdt_trim_max_mm",
                    0.0,
                    5.0,
                    "mm",
                    "a trim corrects the skin's compliance, it does not move the wing",
                )?,
                None => 0.3,
            },
            reference_tolerance_mm: match &s.reference_tolerance_mm {
                Some(v) => self.within(
                    v,
                    "supervision.reference_tolerance_mm",
                    0.001,
                    1.0,
                    "mm",
                    "an LVDT's agreement with the encoder",
                )?,
                None => 0.02,
            },
            fault_reaction,
            drive_on_master_lost,
            enable_timeout: match &s.enable_timeout_ms {
                Some(v) => self.ms(v, "supervision.enable_timeout_ms", 60_000)?,
                None => Duration::from_secs(2),
            },
            api_token,
            realtime: s.realtime.as_ref().is_some_and(|v| *v.get_ref()),
        })
    }

    fn drives(&self, list: &Spanned<Vec<RawDrive>>) -> R<Vec<DriveConfig>> {
        if let Err(message) = super::model::check_drive_count(list.get_ref().len()) {
            return Err(self.err(list, "drives", message));
        }
        let mut out: Vec<DriveConfig> = Vec::new();
        for (i, d) in list.get_ref().iter().enumerate() {
            let key = |k: &str| format!("drives[{}].{k}", i + 1);
            let name = d.name.get_ref().trim().to_string();
            if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
                return Err(self.err(
                    &d.name,
                    &key("name"),
                    format!("{name:?} is not accepted: use letters, digits, '-' and '_'"),
                ));
            }
            let node_id = NodeId::try_from(*d.node_id.get_ref())
                .map_err(|e| self.err(&d.node_id, &key("node_id"), e.to_string()))?;
            if let Some(other) = out.iter().find(|o| o.node_id == node_id) {
                return Err(self.err(
                    &d.node_id,
                    &key("node_id"),
                    format!(
                        "node id {node_id} is already used by drive {:?}: every drive needs its own node id",
                        other.name
                    ),
                ));
            }
            if out.iter().any(|o| o.name == name) {
                return Err(self.err(&d.name, &key("name"), format!("drive name {name:?} is used twice")));
            }
            let chord = self.positive(&d.chord_percent, &key("chord_percent"), "% of chord")?;
            if chord >= 100.0 {
                return Err(self.err(
                    &d.chord_percent,
                    &key("chord_percent"),
                    format!("{chord} is not accepted: a chord position is 0..100 %"),
                ));
            }
            let mv_per_mm = self.finite(&d.lvdt.mv_per_mm, &key("lvdt.mv_per_mm"))?;
            if mv_per_mm == 0.0 {
                return Err(self.err(
                    &d.lvdt.mv_per_mm,
                    &key("lvdt.mv_per_mm"),
                    "0 is not accepted: the LVDT sensitivity must be non-zero",
                ));
            }
            let offset_mv = self.within(
                &d.lvdt.offset_mv,
                &key("lvdt.offset_mv"),
                -10_000.0,
                10_000.0,
                "mV",
                "the EPOS2's analog input reads 0..5 V",
            )?;
            if !(0.01..=10_000.0).contains(&mv_per_mm.abs()) {
                return Err(self.err(
                    &d.lvdt.mv_per_mm,
                    &key("lvdt.mv_per_mm"),
                    format!(
                        "{mv_per_mm} is out of range: accepted 0.01..=10000 mV/mm either sign (an LVDT's sensitivity)"
                    ),
                ));
            }
            let min = match &d.travel_min_mm {
                Some(v) => self.within(v, &key("travel_min_mm"), -50.0, 50.0, "mm", SKIN)?,
                None => -3.0,
            };
            let max = match &d.travel_max_mm {
                Some(v) => self.within(v, &key("travel_max_mm"), -50.0, 50.0, "mm", SKIN)?,
                None => 3.0,
            };
            if min >= max {
                let at = d.travel_min_mm.as_ref().or(d.travel_max_mm.as_ref()).unwrap_or(&d.chord_percent);
                return Err(self.err(
                    at,
                    &key("travel_min_mm"),
                    format!("travel {min}..{max} mm is empty: travel_min_mm must be below travel_max_mm"),
                ));
            }
            out.push(DriveConfig {
                name,
                node_id,
                chord_percent: chord,
                lvdt: Lvdt { offset_mv, mv_per_mm },
                travel_min_mm: min,
                travel_max_mm: max,
            });
        }
        Ok(out)
    }
}
