//! The CiA 402 power state machine: states as the statusword shows them, commands as
//! the controlword encodes them, and the transition table between them.

use std::fmt;

use serde::Serialize;

/// Statusword bits.
pub mod statusword {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    pub const QUICK_STOP: u16 = 1 << 5;
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    pub const WARNING: u16 = 1 << 7;
    /// EPOS2: the current offset has been measured (at power-on, before anything else).
    pub const OFFSET_CURRENT_MEASURED: u16 = 1 << 8;
    /// Remote; on an EPOS2: the node is in NMT operational.
    pub const REMOTE: u16 = 1 << 9;
    /// EPOS2: the position is referenced to a home position (a homing attained since
    /// power-on).
    pub const HOME_REFERENCED: u16 = 1 << 15;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    // Bits 12 and 13 are operation-mode specific (CiA 402): one name per meaning.
    /// Profile position: set-point acknowledge.
    pub const SET_POINT_ACKNOWLEDGE: u16 = 1 << 12;
    /// Homing: homing attained (the same bit as `SET_POINT_ACKNOWLEDGE`).
    pub const HOMING_ATTAINED: u16 = 1 << 12;
    /// Profile position, position mode: following error.
    pub const FOLLOWING_ERROR: u16 = 1 << 13;
    /// Homing: homing error (the same bit as `FOLLOWING_ERROR`).
    pub const HOMING_ERROR: u16 = 1 << 13;
}

/// Controlword bits and the command words a master sends.
pub mod controlword {
    pub const SWITCH_ON: u16 = 1 << 0;
    pub const ENABLE_VOLTAGE: u16 = 1 << 1;
    pub const QUICK_STOP: u16 = 1 << 2;
    pub const ENABLE_OPERATION: u16 = 1 << 3;
    /// Profile position: new set-point. Homing: start homing.
    pub const NEW_SET_POINT: u16 = 1 << 4;
    pub const CHANGE_IMMEDIATELY: u16 = 1 << 5;
    pub const RELATIVE: u16 = 1 << 6;
    pub const FAULT_RESET: u16 = 1 << 7;
    pub const HALT: u16 = 1 << 8;

    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON_CMD: u16 = 0x0007;
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP_CMD: u16 = 0x0002;
    pub const DISABLE_OPERATION: u16 = 0x0007;
    pub const ENABLE_OPERATION_CMD: u16 = 0x000F;
    pub const FAULT_RESET_CMD: u16 = 0x0080;
}

/// A CiA 402 power state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl State {
    /// Every state of the CiA 402 machine, in the standard's order.
    pub const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    /// The state a statusword shows (CiA 402 table of statusword patterns).
    pub fn from_statusword(sw: u16) -> State {
        match (sw & 0x004F, sw & 0x006F) {
            (0x0000, _) => State::NotReadyToSwitchOn,
            (0x0040, _) => State::SwitchOnDisabled,
            (_, 0x0021) => State::ReadyToSwitchOn,
            (_, 0x0023) => State::SwitchedOn,
            (_, 0x0027) => State::OperationEnabled,
            (_, 0x0007) => State::QuickStopActive,
            (0x000F, _) => State::FaultReactionActive,
            (0x0008, _) => State::Fault,
            // Patterns the standard does not define: read the fault bit first.
            _ if sw & statusword::FAULT != 0 => State::Fault,
            _ => State::NotReadyToSwitchOn,
        }
    }

    /// The state's bits of the statusword (bits 0-3, 5, 6).
    pub fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x0000,
            State::SwitchOnDisabled => 0x0040,
            State::ReadyToSwitchOn => 0x0021,
            State::SwitchedOn => 0x0023,
            State::OperationEnabled => 0x0027,
            State::QuickStopActive => 0x0007,
            State::FaultReactionActive => 0x000F,
            State::Fault => 0x0008,
        }
    }

    /// Whether the power stage is on (the motor is under control).
    pub fn power_on(self) -> bool {
        matches!(self, State::OperationEnabled | State::QuickStopActive | State::FaultReactionActive)
    }

    /// The next command a master sends to move from this state towards `target`
    /// (operation enabled or switch on disabled), or `None` when there.
    pub fn next_command_towards(self, target: State) -> Option<u16> {
        use controlword::*;
        match (self, target) {
            (s, t) if s == t => None,
            (State::Fault, _) => Some(FAULT_RESET_CMD),
            (State::FaultReactionActive | State::NotReadyToSwitchOn, _) => None,
            (_, State::SwitchOnDisabled) => Some(DISABLE_VOLTAGE),
            (State::SwitchOnDisabled, _) => Some(SHUTDOWN),
            (State::ReadyToSwitchOn, _) => Some(SWITCH_ON_CMD),
            (State::SwitchedOn | State::QuickStopActive, _) => Some(ENABLE_OPERATION_CMD),
            (State::OperationEnabled, _) => None,
        }
    }
}

impl fmt::Display for State {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            State::NotReadyToSwitchOn => "not ready to switch on",
            State::SwitchOnDisabled => "switch on disabled",
            State::ReadyToSwitchOn => "ready to switch on",
            State::SwitchedOn => "switched on",
            State::OperationEnabled => "operation enabled",
            State::QuickStopActive => "quick stop active",
            State::FaultReactionActive => "fault reaction active",
            State::Fault => "fault",
        })
    }
}

/// A device control command, decoded from controlword bits 0-3 and 7.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    Shutdown,
    SwitchOn,
    /// Enable operation (0x0F). From ready to switch on it is switch on + enable
    /// operation: transitions 3 and 4 at once. In operation enabled, 0x07 (`SwitchOn`)
    /// is "disable operation".
    SwitchOnEnable,
    DisableVoltage,
    QuickStop,
    /// The rising edge of bit 7 is the reset; the level alone is none.
    FaultReset,
}

impl Command {
    /// Decodes a controlword; `previous` is the one before it (fault reset is an edge).
    pub fn decode(cw: u16, previous: u16) -> Option<Command> {
        if cw & controlword::FAULT_RESET != 0 {
            return (previous & controlword::FAULT_RESET == 0).then_some(Command::FaultReset);
        }
        Some(match cw & 0x000F {
            0x6 | 0xE => Command::Shutdown,
            0x7 => Command::SwitchOn,
            0xF => Command::SwitchOnEnable,
            0x2 | 0x3 | 0xA | 0xB => Command::QuickStop,
            _ => Command::DisableVoltage, // bit 1 clear
        })
    }

    /// Whether controlword `cw` can power a drive's motor (switch on, enable operation):
    /// what no one may send while an E-stop stands.
    pub fn powers(cw: u16) -> bool {
        matches!(Command::decode(cw, 0), Some(Command::SwitchOn | Command::SwitchOnEnable))
    }
}

/// The result of applying a command to a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub to: State,
    /// The CiA 402 transition number(s), for logs and tests.
    pub number: u8,
}

/// The CiA 402 transition table for a device command. `None`: the command does
/// nothing in this state. Fault reset succeeds only if `fault_cleared`.
pub fn transition(from: State, command: Command, fault_cleared: bool) -> Option<Transition> {
    use Command::*;
    use State::*;
    let t = |to, number| Some(Transition { to, number });
    match (from, command) {
        (SwitchOnDisabled, Shutdown) => t(ReadyToSwitchOn, 2),
        (ReadyToSwitchOn, SwitchOn) => t(SwitchedOn, 3),
        (ReadyToSwitchOn, SwitchOnEnable) => t(OperationEnabled, 34),
        (SwitchedOn, SwitchOnEnable) => t(OperationEnabled, 4),
        (OperationEnabled, SwitchOn) => t(SwitchedOn, 5),
        (SwitchedOn, Shutdown) => t(ReadyToSwitchOn, 6),
        (ReadyToSwitchOn, DisableVoltage | QuickStop) => t(SwitchOnDisabled, 7),
        (OperationEnabled, Shutdown) => t(ReadyToSwitchOn, 8),
        (OperationEnabled, DisableVoltage) => t(SwitchOnDisabled, 9),
        (SwitchedOn, DisableVoltage | QuickStop) => t(SwitchOnDisabled, 10),
        (OperationEnabled, QuickStop) => t(QuickStopActive, 11),
        (QuickStopActive, DisableVoltage) => t(SwitchOnDisabled, 12),
        (Fault, FaultReset) if fault_cleared => t(SwitchOnDisabled, 15),
        (QuickStopActive, SwitchOnEnable) => t(OperationEnabled, 16),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use State::*;

    #[test]
    fn statusword_patterns_round_trip() {
        for s in State::ALL {
            // Other bits (voltage enabled, remote, target reached) do not change the state.
            let sw = s.statusword_bits() | statusword::REMOTE | statusword::TARGET_REACHED;
            let sw = if s == QuickStopActive { sw } else { sw | statusword::VOLTAGE_ENABLED };
            assert_eq!(State::from_statusword(sw), s, "{sw:04X}");
        }
        assert_eq!(State::from_statusword(0x0637), OperationEnabled);
        assert_eq!(State::from_statusword(0x0218), Fault);
    }

    #[test]
    fn the_standard_table() {
        let cases = [
            (SwitchOnDisabled, 0x06, Some((ReadyToSwitchOn, 2))),
            (ReadyToSwitchOn, 0x07, Some((SwitchedOn, 3))),
            (SwitchedOn, 0x0F, Some((OperationEnabled, 4))),
            (OperationEnabled, 0x07, Some((SwitchedOn, 5))),
            (SwitchedOn, 0x06, Some((ReadyToSwitchOn, 6))),
            (ReadyToSwitchOn, 0x00, Some((SwitchOnDisabled, 7))),
            (OperationEnabled, 0x06, Some((ReadyToSwitchOn, 8))),
            (OperationEnabled, 0x00, Some((SwitchOnDisabled, 9))),
            (SwitchedOn, 0x02, Some((SwitchOnDisabled, 10))),
            (OperationEnabled, 0x02, Some((QuickStopActive, 11))),
            (QuickStopActive, 0x00, Some((SwitchOnDisabled, 12))),
            (QuickStopActive, 0x0F, Some((OperationEnabled, 16))),
            (ReadyToSwitchOn, 0x0F, Some((OperationEnabled, 34))),
            (SwitchOnDisabled, 0x0F, None),
            (Fault, 0x0F, None),
        ];
        for (from, cw, expect) in cases {
            let got = Command::decode(cw, 0).and_then(|c| transition(from, c, true)).map(|t| (t.to, t.number));
            assert_eq!(got, expect, "{from} + {cw:04X}");
        }
    }

    #[test]
    fn fault_reset_is_an_edge_and_needs_the_cause_gone() {
        assert_eq!(Command::decode(0x80, 0x00), Some(Command::FaultReset));
        assert_eq!(Command::decode(0x80, 0x80), None, "level, not edge");
        assert_eq!(transition(Fault, Command::FaultReset, false), None);
        assert_eq!(transition(Fault, Command::FaultReset, true).unwrap().to, SwitchOnDisabled);
    }

    #[test]
    fn master_walks_to_operation_enabled() {
        let mut s = SwitchOnDisabled;
        let mut steps = 0;
        while let Some(cw) = s.next_command_towards(OperationEnabled) {
            s = transition(s, Command::decode(cw, 0).unwrap(), true).unwrap().to;
            steps += 1;
        }
        assert_eq!((s, steps), (OperationEnabled, 3));
        assert_eq!(Fault.next_command_towards(OperationEnabled), Some(0x80));
        assert_eq!(OperationEnabled.next_command_towards(SwitchOnDisabled), Some(0x00));
    }
}
