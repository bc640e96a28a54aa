//! Configuration: the shipped files load, and every kind of bad input names file, line and key.

use super::*;

fn bad(edit: impl Fn(&str) -> String) -> ConfigError {
    let text = edit(WING_TOML);
    parse(&text, "bad.toml", None).expect_err("must be refused")
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).expect("needle in text") + 1
}

#[test]
fn builtin_config_loads_with_the_papers_motor() {
    let c = builtin();
    assert_eq!(c.drives.len(), 4);
    assert_eq!(c.motor.resistance_ohm, 1.715);
    assert_eq!(c.motor.inductance_h, 0.935e-3);
    assert_eq!(c.motor.torque_constant_nm_per_a, 0.024);
    assert_eq!(c.motor.inertia_kg_m2, 3.5e-6);
    assert_eq!(c.motor.friction_nm_s_per_rad, 3e-6);
    assert_eq!(c.drives[0].travel_min_mm, -3.0);
    assert_eq!(c.drives[3].travel_max_mm, 3.0);
    assert_eq!(c.drives.iter().map(|d| d.chord_percent).collect::<Vec<_>>(), [32.0, 48.0, 32.0, 48.0]);
    assert_eq!(c.supervision.flight_cases, FlightCaseSource::BuiltIn);
    assert_eq!(c.supervision.neighbours.len(), 4);
    assert_eq!(c.network.heartbeat_period.as_millis(), 100);
    assert_eq!(c.factors, crate::gains::Factors::default());
}

#[test]
fn paper_gains_config_loads() {
    let c = load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper-gains.toml"))).unwrap();
    match c.supervision.flight_cases {
        FlightCaseSource::File(p) => assert!(p.ends_with("configs/flight-cases.csv"), "{p:?}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn missing_key_is_named() {
    let e = bad(|t| t.replace("inductance_h = 0.935e-3", ""));
    assert_eq!(e.key, "motor.inductance_h", "{e}");
    assert_eq!(e.file, "bad.toml");
    assert_eq!(e.line, line_of(WING_TOML, "[motor]"));
    assert!(e.to_string().contains("missing field"), "{e}");
}

#[test]
fn unknown_key_is_refused() {
    let e = bad(|t| t.replace("supply_v = 24.0", "supply_v = 24.0\ncolour = \"red\""));
    assert_eq!(e.key, "motor.colour", "{e}");
    assert_eq!(e.line, line_of(WING_TOML, "supply_v = 24.0") + 1);
    assert!(e.message.contains("unknown field"), "{e}");
}

#[test]
fn negative_resistance_is_refused() {
    let e = bad(|t| t.replace("resistance_ohm = 1.715", "resistance_ohm = -1.715"));
    assert_eq!(e.key, "motor.resistance_ohm");
    assert_eq!(e.line, line_of(WING_TOML, "resistance_ohm = 1.715"));
    assert!(e.message.contains("out of range: accepted 0.01..=100 ohm"), "{e}");
}

#[test]
fn node_id_out_of_range() {
    for id in ["0", "128"] {
        let e = bad(|t| t.replacen("\nnode_id = 1\n", &format!("\nnode_id = {id}\n"), 1));
        assert_eq!(e.key, "drives[1].node_id", "{e}");
        assert!(e.message.contains("1..=127"), "{e}");
        assert_eq!(e.line, WING_TOML.lines().position(|l| l == "node_id = 1").unwrap() + 1);
    }
}

#[test]
fn two_drives_on_one_node_id() {
    let e = bad(|t| t.replacen("node_id = 2", "node_id = 1", 1));
    assert_eq!(e.key, "drives[2].node_id", "{e}");
    assert!(e.message.contains("already used by drive \"act1\""), "{e}");
}

#[test]
fn wrong_type_names_the_key() {
    let e = bad(|t| t.replace("bitrate = 1_000_000", "bitrate = \"fast\""));
    assert_eq!(e.key, "bus.bitrate", "{e}");
    let e = bad(|t| t.replace("bitrate = 1_000_000", "bitrate = 999"));
    assert!(e.message.contains("not a CANopen bit rate"), "{e}");
}

#[test]
fn other_semantic_refusals() {
    let cases: &[(&str, &str, &str)] = &[
        ("interface = \"can0\"", "interface = \"a/b\"", "bus.interface"),
        ("heartbeat_period_ms = 100", "heartbeat_period_ms = 70000", "network.heartbeat_period_ms"),
        ("bandwidth_rad_s = 1500.0", "bandwidth_rad_s = 0.0", "gains.current.bandwidth_rad_s"),
        ("bandwidth_rad_s = 1500.0", "kp = 1.0", "gains.current.kp"),
        ("table = \"epos2\"", "table = \"epos2\"\ncurrent_p = -1.0", "gains.factors.current_p"),
        ("table = \"epos2\"", "table = \"epos4\"", "gains.factors.table"),
        (
            "method = \"pole_placement\"\nbandwidth_rad_s = 60.0",
            "method = \"imc\"\nbandwidth_rad_s = 2.0",
            "gains.position.method",
        ),
        ("bandwidth_rad_s = 1500.0", "bandwidth_rad_s = 1500.0\nkd = 0.1", "gains.current.kd"),
        ("time_step_us = 10", "time_step_us = 30", "sim.time_step_us"),
        ("travel_mm_per_rev = 0.5", "travel_mm_per_rev = 0.0", "mechanism.travel_mm_per_rev"),
        ("[\"act1\", \"act2\"]", "[\"act1\", \"act9\"]", "supervision.neighbours"),
        (
            "lvdt = { offset_mv = 2500.0, mv_per_mm = 500.0 }",
            "lvdt = { offset_mv = 2500.0, mv_per_mm = 0.0 }",
            "drives[1].lvdt.mv_per_mm",
        ),
        ("name = \"act2\"", "name = \"act1\"", "drives[2].name"),
    ];
    for (from, to, key) in cases {
        let e = bad(|t| t.replacen(from, to, 1));
        assert_eq!(&e.key, key, "{from} -> {to}: {e}");
    }
}

#[test]
fn the_paper_position_p_in_1_per_s_is_refused_with_what_would_be_accepted() {
    let e = bad(|t| t.replacen("method = \"pole_placement\"\nbandwidth_rad_s", "method = \"imc\"\nbandwidth_rad_s", 1));
    for needle in ["1/s", "PID", "pole_placement", "explicit", "A/rad"] {
        assert!(e.message.contains(needle), "{needle} missing: {e}");
    }
}

#[test]
fn factor_tables_by_name_with_overrides() {
    use crate::gains::Factors;
    let c = parse(&WING_TOML.replacen("table = \"epos2\"", "table = \"paper\"", 1), "p.toml", None).unwrap();
    assert_eq!(c.factors, Factors::PAPER);
    let c = parse(&WING_TOML.replacen("table = \"epos2\"", "table = \"paper\"\ncurrent_i = 39.1", 1), "p.toml", None)
        .unwrap();
    assert_eq!(c.factors, Factors::EPOS2);
}

#[test]
fn the_drive_count_rule() {
    // Three drives (a bench) are accepted, neighbours naming only those.
    let cut = WING_TOML.rfind("[[drives]]").unwrap();
    let three = WING_TOML[..cut].replace(
        "neighbours = [[\"act1\", \"act2\"], [\"act3\", \"act4\"], [\"act1\", \"act3\"], [\"act2\", \"act4\"]]",
        "neighbours = [[\"act1\", \"act2\"]]",
    );
    assert_eq!(parse(&three, "three.toml", None).unwrap().drives.len(), 3);
    // None, or seventeen, are refused with the accepted range.
    let first = WING_TOML.find("[[drives]]").unwrap();
    let e = parse(&format!("drives = []\n{}", &WING_TOML[..first]), "bad.toml", None).unwrap_err();
    assert_eq!(e.key, "drives", "{e}");
    assert!(e.message.contains("accepted 1..=16"), "{e}");
    assert!(super::model::check_drive_count(17).is_err());
    assert!(super::model::check_drive_count(16).is_ok());
}

#[test]
fn travel_limits_must_be_ordered() {
    let e = bad(|t| {
        t.replacen("chord_percent = 32.0", "chord_percent = 32.0\ntravel_min_mm = 2.0\ntravel_max_mm = 1.0", 1)
    });
    assert_eq!(e.key, "drives[1].travel_min_mm", "{e}");
}

#[test]
fn unreadable_file_is_an_error() {
    let e = load(std::path::Path::new("/nonexistent/morphd.toml")).unwrap_err();
    assert!(e.to_string().starts_with("/nonexistent/morphd.toml:0:0:"), "{e}");
}

#[test]
fn master_heartbeat_settings() {
    let c = builtin();
    assert_eq!(c.network.master_node_id.get(), 127);
    assert_eq!(c.network.master_heartbeat, Some(std::time::Duration::from_millis(100)));
    let e = bad(|t| t.replace("master_node_id = 127", "master_node_id = 3"));
    assert_eq!(e.key, "network.master_node_id");
    assert!(e.message.contains("act3"), "{e}");
    let off = parse(&WING_TOML.replace("master_heartbeat_ms = 100", "master_heartbeat_ms = 0"), "t", None).unwrap();
    assert_eq!(off.network.master_heartbeat, None);
    let e = bad(|t| t.replace("master_heartbeat_ms = 100", "master_heartbeat_ms = 9000"));
    assert_eq!(e.key, "network.master_heartbeat_ms");
}

#[test]
fn sim_faults_from_the_configuration() {
    let c = parse(&WING_TOML.replace("# faults = [", "faults = ["), "t", None).unwrap();
    assert_eq!(c.sim.faults.len(), 2);
    assert_eq!(
        c.sim.faults[0],
        (crate::canopen::NodeId::new(2).unwrap(), crate::model::faults::Fault::DropSdoReplies(3))
    );
    let e = bad(|t| t.replace("# faults = [\"2:drop-sdo:3\"", "faults = [\"2:explode\""));
    assert_eq!(e.key, "sim.faults");
    assert!(e.message.contains("unknown fault"), "{e}");
}

/// Numbers no rig has are refused with key, line and range (they used to pass: a travel
/// of 1e7 mm made `morphd gains` abort on a 720 GB allocation; a trim gain of 1e9/s, a
/// trim limit of 100 mm, a supply of 1e9 V were taken silently).
#[test]
fn numbers_outside_a_physical_range_are_refused_with_key_line_and_range() {
    let cases = [
        ("supply_v = 24.0", "supply_v = 1e9", "motor.supply_v", "accepted 5..=100 V"),
        ("lvdt_trim_per_s = 1.0", "lvdt_trim_per_s = 1e9", "supervision.lvdt_trim_per_s", "accepted 0..=20 1/s"),
        ("lvdt_trim_max_mm = 0.3", "lvdt_trim_max_mm = 100.0", "supervision.lvdt_trim_max_mm", "accepted 0..=5 mm"),
        (
            "chord_percent = 32.0\n",
            "chord_percent = 32.0\ntravel_max_mm = 1e7\n",
            "drives[1].travel_max_mm",
            "accepted -50..=50 mm",
        ),
        (
            "chord_percent = 32.0\n",
            "chord_percent = 32.0\ntravel_min_mm = -1e7\n",
            "drives[1].travel_min_mm",
            "accepted -50..=50 mm",
        ),
        ("max_current_ma = ", "max_current_ma = 1 # ", "motor.max_current_ma", "below motor.continuous_current_ma"),
    ];
    for (from, to, key, says) in cases {
        assert!(WING_TOML.contains(from), "fixture drifted: {from}");
        let text = WING_TOML.replacen(from, to, 1);
        let e = parse(&text, "bad.toml", None).expect_err(key);
        assert_eq!(e.key, key, "{e}");
        assert_eq!(e.line, line_of(&text, to.lines().last().unwrap()), "{e}");
        assert!(e.message.contains(says), "{key}: {e}");
    }
}

#[test]
fn a_token_with_padding_or_a_control_character_is_refused() {
    for (token, says) in [
        ("\"0123456789abcdef   \"", "character 17 (' ') is a space"),
        ("\"  0123456789abcdef\"", "character 1 (' ') is a space"),
        ("\"0123456789abcdef\\n\"", "is a control character"),
        ("\"0123456789abcde\"", "15 characters"),
    ] {
        let e = bad(|t| t.replace("# api_token = \"...\"", &format!("api_token = {token}")));
        assert_eq!(e.key, "supervision.api_token", "{e}");
        assert!(e.message.contains(says), "{token}: {e}");
    }
    let ok = parse(&WING_TOML.replace("# api_token = \"...\"", "api_token = \"0123456789abcdef\""), "ok.toml", None);
    assert_eq!(ok.unwrap().supervision.api_token.as_deref(), Some("0123456789abcdef"));
}

#[test]
fn a_device_given_as_the_configuration_is_refused_at_once() {
    let e = load(std::path::Path::new("/dev/zero")).unwrap_err();
    assert!(e.message.contains("not a regular file"), "{e}");
}

#[test]
fn sensors_and_digital_inputs() {
    let c = builtin();
    assert_eq!(c.mechanism.sensors, Sensors::default());
    assert!(c.digital_inputs.is_empty(), "no input function unless configured");
    let with_inputs = WING_TOML
        .replace("# [[digital_inputs]]", "[[digital_inputs]]")
        .replace("# pin = 6", "pin = 6")
        .replace("# function = \"negative", "function = \"negative")
        .replace("# active = \"low\"", "active = \"low\"")
        .replace("encoder_polarity = \"normal\"", "encoder_polarity = \"inverted\"")
        .replace("# encoder_reversed = [2]", "encoder_reversed = [2]");
    let c = parse(&with_inputs, "t", None).unwrap();
    assert_eq!(
        c.digital_inputs,
        vec![DigitalInput { pin: 6, function: InputFunction::NegativeLimitSwitch, active_low: true }]
    );
    assert_eq!(c.mechanism.sensors.encoder, Polarity::Inverted);
    assert_eq!(c.sim.encoder_reversed, vec![crate::canopen::NodeId::new(2).unwrap()]);
    for (from, to, key, says) in [
        ("pin = 6", "pin = 11", "digital_inputs[0].pin", "accepted 1..=10"),
        ("function = \"negative_limit_switch\"", "function = \"brake\"", "digital_inputs[0].function", "quick_stop"),
        ("active = \"low\"", "active = \"off\"", "digital_inputs[0].active", "\"high\" or \"low\""),
        (
            "encoder_polarity = \"inverted\"",
            "encoder_polarity = \"reversed\"",
            "mechanism.encoder_polarity",
            "\"inverted\"",
        ),
        (
            "position_sensor = \"encoder_with_index\"",
            "position_sensor = \"ssi\"",
            "mechanism.position_sensor",
            "hall_sensors",
        ),
        ("encoder_reversed = [2]", "encoder_reversed = [0]", "sim.encoder_reversed", "1..=127"),
    ] {
        let text = with_inputs.replace(from, to);
        assert_ne!(text, with_inputs, "{from}");
        let e = parse(&text, "t", None).expect_err(from);
        assert_eq!(e.key, key, "{e}");
        assert!(e.message.contains(says), "{e}");
        assert_eq!(e.line, line_of(&text, to), "{e}");
    }
    // One input per pin and one per function.
    let twice = with_inputs
        .replace("active = \"low\"", "active = \"low\"\n[[digital_inputs]]\npin = 6\nfunction = \"quick_stop\"");
    let e = parse(&twice, "t", None).unwrap_err();
    assert_eq!(e.key, "digital_inputs[1].pin");
    assert!(e.message.contains("already digital_inputs[0]'s"), "{e}");
    let same_function =
        twice.replace("pin = 6\nfunction = \"quick_stop\"", "pin = 5\nfunction = \"negative_limit_switch\"");
    let e = parse(&same_function, "t", None).unwrap_err();
    assert_eq!(e.key, "digital_inputs[1].function");
}

#[test]
fn loop_margin_limits_are_read_and_checked() {
    let c = builtin();
    assert_eq!(c.loop_limits, LoopLimits::default());
    let e = bad(|t| t.replace("min_phase_margin_deg = 40.0", "min_phase_margin_deg = 120.0"));
    assert_eq!(e.key, "gains.min_phase_margin_deg");
    assert!(e.message.contains("accepted 0..=90 deg"), "{e}");
    let e = bad(|t| t.replace("robust_min_gain_margin = 1.5", "robust_min_gain_margin = 0.5"));
    assert_eq!(e.key, "gains.robust_min_gain_margin");
    let c = parse(&WING_TOML.replace("max_peak_sensitivity = 2.0", "max_peak_sensitivity = 1.8"), "t", None).unwrap();
    assert_eq!(c.loop_limits.max_peak_sensitivity, 1.8);
}

#[test]
fn the_simulated_drives_true_plant() {
    let text = WING_TOML
        .replace("# [sim.plant]", "[sim.plant]")
        .replace("# inertia_kg_m2 = 5.95e-6", "inertia_kg_m2 = 5.95e-6")
        .replace("# travel_mm_per_rev = 0.4", "travel_mm_per_rev = 0.4");
    let c = parse(&text, "t", None).unwrap();
    assert_eq!(c.sim.plant.travel_mm_per_rev, Some(0.4));
    assert_eq!(c.sim.plant.inertia_kg_m2, Some(5.95e-6));
    let d = c.sim.plant.differences(&c);
    assert!(d.iter().any(|x| x == "travel_mm_per_rev: 0.5 -> 0.4"), "{d:?}");
    assert_eq!(d.len(), 2, "{d:?}");
    assert!(builtin().sim.plant.differences(&builtin()).is_empty());
    let e = parse(&text.replace("travel_mm_per_rev = 0.4", "travel_mm_per_rev = -1.0"), "t", None).unwrap_err();
    assert_eq!(e.key, "sim.plant.travel_mm_per_rev");
    let e = parse(&text.replace("travel_mm_per_rev = 0.4", "pitch = 0.4"), "t", None).unwrap_err();
    assert!(e.message.contains("pitch"), "{e}");
}
