//! Stage two for the sensors (`[mechanism]`) and the digital inputs (`[[digital_inputs]]`).

use toml::Spanned;

use super::super::drive_io::{DigitalInput, InputFunction, Polarity, PositionSensor, Sensors};
use super::super::model::{LoopLimits, TruePlant};
use super::super::raw::{RawDigitalInput, RawGains, RawMechanism, RawTruePlant};
use super::{R, Validator};
use crate::canopen::NodeId;
use crate::od::objects::DIGITAL_INPUT_PINS;

impl Validator<'_> {
    fn polarity(&self, v: Option<&Spanned<String>>, key: &str) -> R<Polarity> {
        let Some(v) = v else { return Ok(Polarity::Normal) };
        Polarity::parse(v.get_ref())
            .ok_or_else(|| self.err(v, key, format!("{:?} is not accepted: \"normal\" or \"inverted\"", v.get_ref())))
    }

    pub(super) fn sensors(&self, m: &RawMechanism) -> R<Sensors> {
        let position_sensor = match &m.position_sensor {
            None => PositionSensor::EncoderWithIndex,
            Some(v) => PositionSensor::parse(v.get_ref()).ok_or_else(|| {
                self.err(
                    v,
                    "mechanism.position_sensor",
                    format!("{:?} is not accepted: {}", v.get_ref(), PositionSensor::NAMES),
                )
            })?,
        };
        Ok(Sensors {
            position_sensor,
            encoder: self.polarity(m.encoder_polarity.as_ref(), "mechanism.encoder_polarity")?,
            hall: self.polarity(m.hall_polarity.as_ref(), "mechanism.hall_polarity")?,
        })
    }

    pub(super) fn loop_limits(&self, g: &RawGains) -> R<LoopLimits> {
        let d = LoopLimits::default();
        let get = |v: &Option<Spanned<f64>>, key: &str, default: f64, lo: f64, hi: f64, unit: &str| match v {
            Some(v) => self.within(v, key, lo, hi, unit, "a loop margin limit"),
            None => Ok(default),
        };
        Ok(LoopLimits {
            min_phase_margin_deg: get(
                &g.min_phase_margin_deg,
                "gains.min_phase_margin_deg",
                d.min_phase_margin_deg,
                0.0,
                90.0,
                "deg",
            )?,
            min_gain_margin: get(&g.min_gain_margin, "gains.min_gain_margin", d.min_gain_margin, 1.0, 100.0, "")?,
            max_peak_sensitivity: get(
                &g.max_peak_sensitivity,
                "gains.max_peak_sensitivity",
                d.max_peak_sensitivity,
                1.0,
                100.0,
                "",
            )?,
            robust_min_phase_margin_deg: get(
                &g.robust_min_phase_margin_deg,
                "gains.robust_min_phase_margin_deg",
                d.robust_min_phase_margin_deg,
                0.0,
                90.0,
                "deg",
            )?,
            robust_min_gain_margin: get(
                &g.robust_min_gain_margin,
                "gains.robust_min_gain_margin",
                d.robust_min_gain_margin,
                1.0,
                100.0,
                "",
            )?,
            robust_max_peak_sensitivity: get(
                &g.robust_max_peak_sensitivity,
                "gains.robust_max_peak_sensitivity",
                d.robust_max_peak_sensitivity,
                1.0,
                100.0,
                "",
            )?,
            max_standstill_ripple_a: get(
                &g.max_standstill_ripple_a,
                "gains.max_standstill_ripple_a",
                d.max_standstill_ripple_a,
                0.0,
                100.0,
                "A",
            )?,
        })
    }

    pub(super) fn true_plant(&self, raw: Option<&RawTruePlant>) -> R<TruePlant> {
        let Some(p) = raw else { return Ok(TruePlant::default()) };
        let get = |v: &Option<Spanned<f64>>, key: &str, lo: f64, hi: f64, unit: &str| match v {
            Some(v) => self.within(v, key, lo, hi, unit, "the simulated drives' true plant").map(Some),
            None => Ok(None),
        };
        Ok(TruePlant {
            inertia_kg_m2: get(&p.inertia_kg_m2, "sim.plant.inertia_kg_m2", 1e-9, 1.0, "kg m^2")?,
            friction_nm_s_per_rad: get(
                &p.friction_nm_s_per_rad,
                "sim.plant.friction_nm_s_per_rad",
                0.0,
                1.0,
                "N m s/rad",
            )?,
            coulomb_friction_nm: get(&p.coulomb_friction_nm, "sim.plant.coulomb_friction_nm", 0.0, 10.0, "N m")?,
            torque_constant_nm_per_a: get(
                &p.torque_constant_nm_per_a,
                "sim.plant.torque_constant_nm_per_a",
                1e-4,
                10.0,
                "N m/A",
            )?,
            travel_mm_per_rev: get(&p.travel_mm_per_rev, "sim.plant.travel_mm_per_rev", 0.001, 100.0, "mm")?,
            skin_stiffness_n_per_mm: get(
                &p.skin_stiffness_n_per_mm,
                "sim.plant.skin_stiffness_n_per_mm",
                0.0,
                1e5,
                "N/mm",
            )?,
        })
    }

    pub(super) fn encoder_reversed(&self, raw: Option<&Spanned<Vec<Spanned<i64>>>>) -> R<Vec<NodeId>> {
        let Some(raw) = raw else { return Ok(Vec::new()) };
        raw.get_ref()
            .iter()
            .map(|v| {
                let n = self.int_in(v, "sim.encoder_reversed", 1, 127, "(a node id)")?;
                Ok(NodeId::new(u8::try_from(n).expect("1..=127")).expect("1..=127"))
            })
            .collect()
    }

    pub(super) fn digital_inputs(&self, raw: Option<&Spanned<Vec<RawDigitalInput>>>) -> R<Vec<DigitalInput>> {
        let Some(raw) = raw else { return Ok(Vec::new()) };
        let mut out: Vec<DigitalInput> = Vec::new();
        for (i, r) in raw.get_ref().iter().enumerate() {
            let key = |k: &str| format!("digital_inputs[{i}].{k}");
            let pin = self.int_in(&r.pin, &key("pin"), 1, i64::from(DIGITAL_INPUT_PINS), "(an EPOS2 input)")?;
            let pin = u8::try_from(pin).expect("1..=10");
            let function = InputFunction::parse(r.function.get_ref()).ok_or_else(|| {
                self.err(
                    &r.function,
                    &key("function"),
                    format!("{:?} is not accepted: {}", r.function.get_ref(), InputFunction::NAMES),
                )
            })?;
            let active_low = match &r.active {
                None => false,
                Some(v) => match v.get_ref().as_str() {
                    "high" => false,
                    "low" => true,
                    other => {
                        return Err(self.err(
                            v,
                            &key("active"),
                            format!("{other:?} is not accepted: \"high\" or \"low\""),
                        ));
                    }
                },
            };
            if let Some(j) = out.iter().position(|d| d.pin == pin) {
                return Err(self.err(&r.pin, &key("pin"), format!("input {pin} is already digital_inputs[{j}]'s")));
            }
            if let Some(j) = out.iter().position(|d| d.function == function) {
                return Err(self.err(
                    &r.function,
                    &key("function"),
                    format!("{} is already digital_inputs[{j}]'s (one input per function)", function.name()),
                ));
            }
            out.push(DigitalInput { pin, function, active_low });
        }
        Ok(out)
    }
}
