//! Bus errors: what failed, on which interface, and what to do about it.

use std::io;

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(
        "cannot open CAN interface {iface:?}: this kernel has no SocketCAN (AF_CAN not supported). \
         Use `--bus mem` for the in-process bus, or run scripts/vcan-test.sh, which boots a kernel with vcan"
    )]
    NoSocketCan { iface: String },
    #[error(
        "there is no CAN interface named {iface:?} (see `ip link show type can` and `ip link show type vcan`; \
         a virtual one is made with `ip link add dev {iface} type vcan && ip link set up {iface}`)"
    )]
    NoSuchInterface { iface: String },
    #[error(
        "{iface:?} is a network interface, but not a CAN one (its link type is {link_type}, CAN is 280): \
         give a CAN interface (`ip link show type can`, `ip link show type vcan`)"
    )]
    NotCan { iface: String, link_type: String },
    #[error("{iface:?} is not a Linux interface name: 1..15 characters, no '/' or blanks (e.g. can0, vcan0)")]
    BadName { iface: String },
    #[error("CAN interface {iface:?}: {cause}")]
    Io { iface: String, cause: io::Error },
    #[error("CAN interface {iface:?} is down (or its controller is bus-off)")]
    LinkDown { iface: String },
    #[error("the bus driver has stopped")]
    Closed,
}

/// The kernel's link type of a CAN interface (`/sys/class/net/IFACE/type`).
const ARPHRD_CAN: &str = "280";

impl BusError {
    pub fn from_io(iface: &str, e: io::Error) -> BusError {
        let iface = iface.to_string();
        match e.raw_os_error() {
            Some(97) => BusError::NoSocketCan { iface }, // EAFNOSUPPORT
            Some(19) => {
                // ENODEV is also the answer for an interface that exists but is not CAN
                // (`--bus lo`): tell them apart by the kernel's link type.
                let path = format!("/sys/class/net/{iface}/type");
                match std::fs::read_to_string(&path) {
                    Ok(t) if t.trim() != ARPHRD_CAN => BusError::NotCan { link_type: t.trim().to_string(), iface },
                    _ => BusError::NoSuchInterface { iface },
                }
            }
            _ => BusError::Io { iface, cause: e },
        }
    }
}

/// Checks a Linux interface name (IFNAMSIZ - 1 bytes, no '/' or whitespace).
pub fn check_interface_name(iface: &str) -> Result<(), BusError> {
    if !crate::wire::is_interface_name(iface) {
        return Err(BusError::BadName { iface: iface.to_string() });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_interface_that_is_not_can_is_named_as_such() {
        // Every Linux host has a loopback interface, of link type 772.
        let e = BusError::from_io("lo", io::Error::from_raw_os_error(19));
        assert!(matches!(&e, BusError::NotCan { link_type, .. } if link_type == "772"), "{e}");
        assert!(!e.to_string().contains("ip link add"), "{e}");
        let e = BusError::from_io("nosuchcan9", io::Error::from_raw_os_error(19));
        assert!(matches!(e, BusError::NoSuchInterface { .. }), "{e}");
    }
}
