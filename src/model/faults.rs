//! Faults a test or an engineer can inject into a simulated drive.

use std::time::Duration;

use crate::canopen::ObjectIndex;
use crate::canopen::sdo::AbortCode;

/// One fault to inject.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fault {
    /// Do not answer the next `n` SDO requests.
    DropSdoReplies(u32),
    /// Answer every SDO request this much later (zero: no delay).
    DelaySdoReplies(Duration),
    /// Answer the next SDO request (to `object`, or to any) with this abort.
    AbortNext {
        object: Option<ObjectIndex>,
        code: AbortCode,
    },
    /// Answer the next SDO write (download) to `object` with this abort.
    AbortNextWrite {
        object: ObjectIndex,
        code: AbortCode,
    },
    StopHeartbeat,
    ResumeHeartbeat,
    /// Raise an EMCY with this code and enter the CiA 402 fault state.
    Emcy {
        code: u16,
        manufacturer: [u8; 5],
    },
    /// Power cycle: saved values stay, the rest return to defaults, the encoder restarts at 0.
    Reboot,
    /// Lock (true) or free (false) the mechanism.
    Jam(bool),
    /// Put digital input `pin` (1..=10) at a high (true) or low (false) level: a switch,
    /// or a stray signal on a loose wire.
    Input {
        pin: u8,
        high: bool,
    },
}

/// The faults in force.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FaultState {
    pub drop_sdo_replies: u32,
    pub sdo_delay: Duration,
    pub abort_next: Option<(Option<ObjectIndex>, AbortCode)>,
    pub abort_next_write: Option<(ObjectIndex, AbortCode)>,
    pub heartbeat_stopped: bool,
}

impl Fault {
    /// Parses `NODE:FAULT`, e.g. `2:drop-sdo:3` (the `--fault` flag and `sim.faults`).
    pub fn parse_for_node(s: &str) -> Result<(crate::canopen::NodeId, Fault), String> {
        let (node, fault) =
            s.split_once(':').ok_or_else(|| format!("fault {s:?}: expected NODE:FAULT, e.g. 2:drop-sdo:3"))?;
        let node: crate::canopen::NodeId = node.parse().map_err(|e: String| format!("fault {s:?}: {e}"))?;
        Ok((node, Fault::parse(fault)?))
    }

    /// Parses the CLI form: `drop-sdo:N`, `delay-sdo:MS`, `abort:INDEX:SUB:CODE` or
    /// `abort:CODE`, `no-heartbeat`, `emcy:CODE`, `jam`.
    pub fn parse(s: &str) -> Result<Fault, String> {
        let int = |t: &str| crate::od::value::parse_integer(t).map_err(|e| format!("fault {s:?}: {e}"));
        let parts: Vec<&str> = s.split(':').collect();
        Ok(match parts.as_slice() {
            ["drop-sdo", n] => {
                Fault::DropSdoReplies(u32::try_from(int(n)?).map_err(|_| format!("fault {s:?}: count out of range"))?)
            }
            ["delay-sdo", ms] => Fault::DelaySdoReplies(Duration::from_millis(
                u64::try_from(int(ms)?).map_err(|_| format!("fault {s:?}: negative delay"))?,
            )),
            ["abort", code] => Fault::AbortNext {
                object: None,
                code: AbortCode(u32::try_from(int(code)?).map_err(|_| format!("fault {s:?}: abort code is 32-bit"))?),
            },
            ["abort", index, sub, code] => Fault::AbortNext {
                object: Some(ObjectIndex::new(
                    u16::try_from(int(index)?).map_err(|_| format!("fault {s:?}: index is 16-bit"))?,
                    u8::try_from(int(sub)?).map_err(|_| format!("fault {s:?}: sub-index is 8-bit"))?,
                )),
                code: AbortCode(u32::try_from(int(code)?).map_err(|_| format!("fault {s:?}: abort code is 32-bit"))?),
            },
            ["no-heartbeat"] => Fault::StopHeartbeat,
            ["emcy", code] => Fault::Emcy {
                code: u16::try_from(int(code)?).map_err(|_| format!("fault {s:?}: EMCY code is 16-bit"))?,
                manufacturer: [0; 5],
            },
            ["jam"] => Fault::Jam(true),
            ["input", pin, level @ ("high" | "low")] => Fault::Input {
                pin: u8::try_from(int(pin)?)
                    .ok()
                    .filter(|p| (1..=crate::od::objects::DIGITAL_INPUT_PINS).contains(p))
                    .ok_or_else(|| format!("fault {s:?}: an EPOS2's inputs are 1..=10"))?,
                high: *level == "high",
            },
            _ => {
                return Err(format!(
                    "unknown fault {s:?}; accepted: drop-sdo:N, delay-sdo:MS, abort:CODE, abort:INDEX:SUB:CODE, no-heartbeat, emcy:CODE, jam, input:PIN:high|low"
                ));
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cli_forms() {
        assert_eq!(Fault::parse("drop-sdo:3"), Ok(Fault::DropSdoReplies(3)));
        assert_eq!(Fault::parse("delay-sdo:50"), Ok(Fault::DelaySdoReplies(Duration::from_millis(50))));
        assert_eq!(
            Fault::parse("abort:0x60F9:1:0x06090031"),
            Ok(Fault::AbortNext { object: Some(ObjectIndex::new(0x60F9, 1)), code: AbortCode::VALUE_TOO_HIGH })
        );
        assert_eq!(Fault::parse("emcy:0x8611"), Ok(Fault::Emcy { code: 0x8611, manufacturer: [0; 5] }));
        assert!(Fault::parse("explode").unwrap_err().contains("accepted"));
        assert!(Fault::parse("drop-sdo:-1").is_err());
        assert_eq!(Fault::parse("input:6:high"), Ok(Fault::Input { pin: 6, high: true }));
        assert!(Fault::parse("input:11:high").unwrap_err().contains("1..=10"));
        assert!(Fault::parse("input:6:on").unwrap_err().contains("input:PIN:high|low"));
    }
}
