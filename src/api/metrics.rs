//! `GET /metrics`: the daemon in Prometheus' text exposition format (version 0.0.4):
//! the driver's counters (frames by COB-ID class and direction, SDO requests and how
//! they ended, stale replies, SYNC intervals), the supervisor's (heartbeat losses, EMCY,
//! setpoints accepted and refused), each drive's feedback age, the bus and the mode.

use std::fmt::Write;

use crate::bus::stats::{BusCounters, CLASSES};
use crate::daemon::status::{Mode, Status};

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
}

/// Label values escaped as the format asks (backslash, quote, newline).
fn label(v: &str) -> String {
    v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

pub fn render(status: &Status, bus: &BusCounters) -> String {
    let mut o = String::new();
    family(&mut o, "morphd_frames_total", "counter", "CAN frames by COB-ID class and direction.");
    for (i, class) in CLASSES.iter().enumerate() {
        for (d, dir) in ["rx", "tx"].iter().enumerate() {
            let _ = writeln!(o, "morphd_frames_total{{class=\"{class}\",direction=\"{dir}\"}} {}", bus.frames[i][d]);
        }
    }
    let counters = [
        ("morphd_sdo_requests_total", "SDO requests sent.", bus.sdo_requests),
        ("morphd_sdo_timeouts_total", "SDO requests that timed out.", bus.sdo_timeouts),
        ("morphd_sdo_aborts_total", "SDO transfers the drive aborted.", bus.sdo_aborts),
        ("morphd_sdo_protocol_errors_total", "SDO transfers ended by a protocol error.", bus.sdo_protocol_errors),
        ("morphd_sdo_gated_total", "Powering controlwords not sent because an E-stop stood.", bus.sdo_gated),
        (
            "morphd_sdo_stale_replies_total",
            "SDO replies dropped: they answered no request in progress.",
            bus.sdo_stale_replies,
        ),
        ("morphd_sync_sent_total", "SYNC frames sent.", bus.sync_sent),
        (
            "morphd_heartbeat_losses_total",
            "Heartbeats lost (a drive silent past its loss time).",
            status.counters.heartbeat_losses,
        ),
        ("morphd_emcy_total", "EMCY messages received.", status.counters.emcy),
        (
            "morphd_feedback_late_total",
            "Drives found with late feedback TPDOs, each drive at each stall (the log tells repeats as sums).",
            status.counters.feedback_late,
        ),
        ("morphd_bus_outages_total", "Times the bus went down.", u64::from(status.bus.outages)),
        (
            "morphd_kernel_drops_total",
            "Frames the kernel dropped before morphd read them (SO_RXQ_OVFL).",
            status.bus.kernel_drops,
        ),
    ];
    for (name, help, v) in counters {
        family(&mut o, name, "counter", help);
        let _ = writeln!(o, "{name} {v}");
    }
    family(&mut o, "morphd_setpoints_total", "counter", "Setpoint and flight-case requests, by result.");
    let _ = writeln!(o, "morphd_setpoints_total{{result=\"accepted\"}} {}", status.counters.setpoints_accepted);
    let _ = writeln!(o, "morphd_setpoints_total{{result=\"refused\"}} {}", status.counters.setpoints_refused);
    family(&mut o, "morphd_sync_interval_seconds", "gauge", "The latest interval between two SYNCs sent.");
    let _ =
        writeln!(o, "morphd_sync_interval_seconds {}", bus.sync_last_interval.map_or(f64::NAN, |d| d.as_secs_f64()));
    family(
        &mut o,
        "morphd_sync_max_deviation_seconds",
        "gauge",
        "The largest deviation of a SYNC interval from the period.",
    );
    let _ = writeln!(o, "morphd_sync_max_deviation_seconds {}", bus.sync_max_deviation.as_secs_f64());
    family(&mut o, "morphd_feedback_age_seconds", "gauge", "Seconds since each drive's last feedback TPDO.");
    for d in &status.drives {
        let age = d.feedback_age_s.unwrap_or(f64::NAN);
        let _ = writeln!(o, "morphd_feedback_age_seconds{{node=\"{}\",name=\"{}\"}} {age}", d.node, label(&d.name));
    }
    family(&mut o, "morphd_drive_fault", "gauge", "1 while a drive has a fault.");
    for d in &status.drives {
        let _ = writeln!(
            o,
            "morphd_drive_fault{{node=\"{}\",name=\"{}\"}} {}",
            d.node,
            label(&d.name),
            u8::from(d.fault.is_some())
        );
    }
    family(&mut o, "morphd_bus_up", "gauge", "1 while the bus is up.");
    let _ = writeln!(o, "morphd_bus_up{{bus=\"{}\"}} {}", label(&status.bus.name), u8::from(status.bus.up));
    family(&mut o, "morphd_mode", "gauge", "1 for the supervisor's present mode.");
    for m in [Mode::Manual, Mode::FlightCase, Mode::Homing, Mode::Estop] {
        let _ = writeln!(o, "morphd_mode{{mode=\"{m}\"}} {}", u8::from(status.mode == m));
    }
    o
}
