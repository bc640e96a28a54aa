//! What the drives' sensors and digital inputs are, as commissioning writes them: the
//! position sensor and its polarity (0x2210:02/04) and the functions of the digital
//! inputs (0x2070, 0x2071). The paper says nothing of either: the defaults are
//! ASSUMPTIONs stated in `configs/wing.toml`.

/// 0x2210:02, the sensor the position and velocity regulators read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PositionSensor {
    /// Incremental encoder 1 with index channel (1).
    EncoderWithIndex,
    /// Incremental encoder 1 without index (2).
    EncoderWithoutIndex,
    /// The Hall sensors alone (3): 6 counts per electrical revolution.
    HallSensors,
}

impl PositionSensor {
    pub const NAMES: &'static str = "\"encoder_with_index\", \"encoder_without_index\" or \"hall_sensors\"";

    pub fn parse(s: &str) -> Option<PositionSensor> {
        match s {
            "encoder_with_index" => Some(PositionSensor::EncoderWithIndex),
            "encoder_without_index" => Some(PositionSensor::EncoderWithoutIndex),
            "hall_sensors" => Some(PositionSensor::HallSensors),
            _ => None,
        }
    }

    /// The value of 0x2210:02 (maxon's numbering).
    pub fn code(self) -> u16 {
        match self {
            PositionSensor::EncoderWithIndex => 1,
            PositionSensor::EncoderWithoutIndex => 2,
            PositionSensor::HallSensors => 3,
        }
    }
}

/// Whether a sensor counts the way the motor turns (normal) or the other way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Polarity {
    Normal,
    Inverted,
}

impl Polarity {
    pub fn parse(s: &str) -> Option<Polarity> {
        match s {
            "normal" => Some(Polarity::Normal),
            "inverted" => Some(Polarity::Inverted),
            _ => None,
        }
    }
}

/// `[mechanism] position_sensor`, `encoder_polarity`, `hall_polarity`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sensors {
    pub position_sensor: PositionSensor,
    pub encoder: Polarity,
    pub hall: Polarity,
}

impl Default for Sensors {
    fn default() -> Self {
        Sensors { position_sensor: PositionSensor::EncoderWithIndex, encoder: Polarity::Normal, hall: Polarity::Normal }
    }
}

impl Sensors {
    /// The value of 0x2210:04: bit 0 the encoder inverted, bit 1 the Hall sensors.
    pub fn polarity_bits(&self) -> u16 {
        u16::from(self.encoder == Polarity::Inverted) | (u16::from(self.hall == Polarity::Inverted) << 1)
    }
}

/// What a digital input may do: an EPOS2 functionality, by its bit in 0x2071.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputFunction {
    NegativeLimitSwitch,
    PositiveLimitSwitch,
    HomeSwitch,
    DriveEnable,
    QuickStop,
}

impl InputFunction {
    pub const NAMES: &'static str =
        "\"negative_limit_switch\", \"positive_limit_switch\", \"home_switch\", \"drive_enable\" or \"quick_stop\"";

    pub fn parse(s: &str) -> Option<InputFunction> {
        match s {
            "negative_limit_switch" => Some(InputFunction::NegativeLimitSwitch),
            "positive_limit_switch" => Some(InputFunction::PositiveLimitSwitch),
            "home_switch" => Some(InputFunction::HomeSwitch),
            "drive_enable" => Some(InputFunction::DriveEnable),
            "quick_stop" => Some(InputFunction::QuickStop),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            InputFunction::NegativeLimitSwitch => "negative_limit_switch",
            InputFunction::PositiveLimitSwitch => "positive_limit_switch",
            InputFunction::HomeSwitch => "home_switch",
            InputFunction::DriveEnable => "drive_enable",
            InputFunction::QuickStop => "quick_stop",
        }
    }

    /// Its bit in 0x2071:02-04, which is also the value 0x2070:n takes to route input n
    /// to it. Bits 0-2 (limit switches, home switch) and 4 (drive enable) are as public
    /// EPOS2 code uses them; ASSUMPTION: quick stop is bit 5 (maxon's firmware
    /// specification, not at hand).
    pub fn bit(self) -> u8 {
        match self {
            InputFunction::NegativeLimitSwitch => 0,
            InputFunction::PositiveLimitSwitch => 1,
            InputFunction::HomeSwitch => 2,
            InputFunction::DriveEnable => 4,
            InputFunction::QuickStop => 5,
        }
    }
}

/// One `[[digital_inputs]]` entry: input `pin` (1..=10) feeds `function`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DigitalInput {
    pub pin: u8,
    pub function: InputFunction,
    pub active_low: bool,
}

/// The masks of 0x2071 for a set of inputs: only the configured functions are enabled
/// and executed, so with none configured no input can stop, fault or home a drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputMasks {
    pub enabled: u16,
    pub active_low: u16,
    pub executed: u16,
}

pub fn input_masks(inputs: &[DigitalInput]) -> InputMasks {
    let mut m = InputMasks { enabled: 0, active_low: 0, executed: 0 };
    for i in inputs {
        let bit = 1u16 << i.function.bit();
        m.enabled |= bit;
        m.executed |= bit;
        if i.active_low {
            m.active_low |= bit;
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polarity_bits_and_masks() {
        let s = Sensors { encoder: Polarity::Inverted, ..Sensors::default() };
        assert_eq!(s.polarity_bits(), 1);
        assert_eq!(Sensors { hall: Polarity::Inverted, ..s }.polarity_bits(), 3);
        assert_eq!(Sensors::default().polarity_bits(), 0);
        assert_eq!(input_masks(&[]), InputMasks { enabled: 0, active_low: 0, executed: 0 });
        let m = input_masks(&[
            DigitalInput { pin: 6, function: InputFunction::NegativeLimitSwitch, active_low: true },
            DigitalInput { pin: 1, function: InputFunction::QuickStop, active_low: false },
        ]);
        assert_eq!(m, InputMasks { enabled: 0x21, active_low: 0x01, executed: 0x21 });
    }
}
