//! `morphd gains` as a user runs it: exit codes, JSON contract, and errors for bad files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn morphd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_morphd")).args(args).current_dir(std::env::temp_dir()).output().unwrap()
}

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn builtin_config_fits_and_exits_0_from_any_folder() {
    let out = morphd(&["gains"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let table = text(&out.stdout);
    assert!(table.contains("0x60F6:01") && table.contains("359"), "{table}");
}

#[test]
fn json_has_the_documented_fields() {
    let out = morphd(&["gains", "--json"]);
    assert_eq!(out.status.code(), Some(0));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let gains = doc["gains"].as_array().unwrap();
    assert_eq!(gains.len(), 9);
    for g in gains {
        for key in ["loop", "term", "si", "epos", "object", "low", "high", "in_range", "factor", "drive_factor"] {
            assert!(g.get(key).is_some(), "{key} missing in {g}");
        }
        assert!(["current", "speed", "position"].contains(&g["loop"].as_str().unwrap()));
        assert!(["p", "i", "d", "vff", "aff"].contains(&g["term"].as_str().unwrap()));
    }
    // The drive's own factor (39.1 V/(A s) per unit) is the default: 2572.5 -> 66.
    let cur_i = gains.iter().find(|g| g["loop"] == "current" && g["term"] == "i").unwrap();
    assert_eq!(cur_i["epos"], 66);
    assert_eq!(cur_i["object"], "0x60F6:02");
    // What each named table would write, side by side.
    let tables = doc["factor_tables"].as_array().unwrap();
    let epos_of = |name: &str| {
        let t = tables.iter().find(|t| t["table"] == name).unwrap();
        t["gains"].as_array().unwrap().iter().find(|g| g["object"] == "0x60F6:02").unwrap()["epos"].clone()
    };
    assert_eq!(epos_of("epos2"), 66);
    assert_eq!(epos_of("paper"), 658);
    // The gain check: a verdict per loop from the drive's simulated loops.
    assert_eq!(doc["check_passed"], true);
    let loops = doc["check"]["loops"].as_array().unwrap();
    for l in loops {
        for key in ["loop", "stable", "overshoot_pct", "settling_ms", "gain_margin", "failures"] {
            assert!(l.get(key).is_some(), "{key} missing in {l}");
        }
    }
    let pos = loops.iter().find(|l| l["loop"] == "position").unwrap();
    assert_eq!(pos["following_error_limit_counts"], 6000);
    assert_eq!(doc["check"]["sensitivity"].as_array().unwrap().len(), 4);
    // The position loop's time responses, every figure.
    let responses = doc["check"]["responses"]["responses"].as_array().unwrap();
    assert_eq!(responses.len(), 6);
    for r in responses {
        for key in ["name", "test", "peak", "peak_unit", "settling_ms", "failures", "informative"] {
            assert!(r.get(key).is_some(), "{key} missing in {r}");
        }
    }
    assert!(doc["check"]["margins"]["plants"].as_array().is_some_and(|p| p.len() == 8), "{}", doc["check"]["margins"]);
}

#[test]
fn the_check_refuses_the_papers_factor_and_says_which_loop() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), "table = \"epos2\"", "table = \"paper\"");
    let out = morphd(&["gains", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(5), "{}", text(&out.stdout));
    let err = text(&out.stderr);
    assert!(err.contains("the gain check: current loop: unstable in the drive's sampled loops"), "{err}");
    assert!(text(&out.stdout).contains("current   UNSTABLE"), "{}", text(&out.stdout));
}

#[test]
fn the_table_shows_what_the_papers_factor_would_write_and_the_drive_apply() {
    let out = morphd(&["gains"]);
    let table = text(&out.stdout);
    assert!(table.contains("factor tables differ for the current I gain (0x60F6:02)"), "{table}");
    assert!(table.contains("658 units") && table.contains("66 units"), "{table}");
    // Configured with the paper's table, morphd warns what the drive will really do.
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), "table = \"epos2\"", "table = \"paper\"");
    let out = morphd(&["gains", "--config", cfg.to_str().unwrap()]);
    let table = text(&out.stdout);
    assert!(
        table.contains("warning: current I gain (0x60F6:02)") && table.contains("an EPOS2 applies 3.91e1"),
        "{table}"
    );
    // ... and its simulation of the drive refuses it (exit 5, a gain refusal).
    assert_eq!(out.status.code(), Some(5));
}

#[test]
fn paper_gains_exit_5_naming_the_speed_p_gain() {
    let cfg = repo("configs/paper-gains.toml");
    let out = morphd(&["gains", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(5));
    let err = text(&out.stderr);
    for needle in ["0x60F9:01", "65355", "32767"] {
        assert!(err.contains(needle), "{needle} not in {err}");
    }
    let out = morphd(&["gains", "--json", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(5));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let sp = doc["gains"].as_array().unwrap().iter().find(|g| g["object"] == "0x60F9:01").unwrap().clone();
    assert_eq!(sp["epos"], 65355);
    assert_eq!(sp["in_range"], false);
}

/// A copy of wing.toml with one edit, in a temporary folder.
fn config_with(dir: &Path, from: &str, to: &str) -> PathBuf {
    let wing = std::fs::read_to_string(repo("configs/wing.toml")).unwrap();
    assert!(wing.contains(from), "{from}");
    let path = dir.join("wing.toml");
    std::fs::write(&path, wing.replacen(from, to, 1)).unwrap();
    path
}

#[test]
fn bad_config_gives_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("resistance_ohm = 1.715", "resistance_ohm = -2.0", "motor.resistance_ohm"),
        ("\nnode_id = 1\n", "\nnode_id = 128\n", "drives[1].node_id"),
        ("node_id = 3", "node_id = 2", "drives[3].node_id"),
        ("supply_v = 24.0", "supply_v = 24.0\nvoltage = 3", "motor.voltage"),
        ("supply_v = 24.0", "", "motor.supply_v"),
    ];
    for (from, to, key) in cases {
        let cfg = config_with(dir.path(), from, to);
        let out = morphd(&["gains", "--config", cfg.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(6), "{from} -> {to}: a refused input file");
        let err = text(&out.stderr);
        assert!(err.contains(&format!("{}:", cfg.display())), "{err}");
        assert!(err.contains(key), "{key} not in {err}");
    }
}

#[test]
fn bad_eds_named_by_the_config_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let eds = std::fs::read_to_string(repo("od/epos2.eds")).unwrap();
    let cases = [
        (
            "[60F9sub1]\nParameterName=Speed Regulator P-Gain\nObjectType=0x7\nDataType=0x0003\nAccessType=rw\nDefaultValue=1000",
            "[60F9sub1]\nParameterName=Speed Regulator P-Gain\nObjectType=0x7\nDataType=0x0003\nAccessType=rw\nDefaultValue=1000\nHighLimit=32x767",
            "[60F9sub1] HighLimit",
        ),
        (
            "[60F9sub1]\nParameterName=Speed Regulator P-Gain\nObjectType=0x7\nDataType=0x0003",
            "[60F9sub1]\nParameterName=Speed Regulator P-Gain\nObjectType=0x7\nDataType=0x0030",
            "unknown DataType 0x0030",
        ),
    ];
    for (from, to, needle) in cases {
        assert!(eds.contains(from), "fixture drifted: {from}");
        std::fs::write(dir.path().join("drive.eds"), eds.replacen(from, to, 1)).unwrap();
        let cfg = config_with(dir.path(), "# eds = \"../od/epos2.eds\"", "eds = \"drive.eds\"");
        let out = morphd(&["gains", "--config", cfg.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(6), "a refused input file");
        let err = text(&out.stderr);
        assert!(err.contains("drive.eds:") && err.contains(needle), "{needle} not in {err}");
    }
}

/// Issue 22's four poorly damped position sets, each of which the profiled-move
/// simulation passes (the feedforward does the work): a D so small the loop has 6.6 deg of
/// phase margin, a D so large the loop is unstable at half the inertia, an I gain that
/// leaves 34 deg and a peak sensitivity of 4, a P that leaves 23 deg. Each is refused by
/// the sampled loop's margins, the reason named, and `commission --bus mem` writes none;
/// today's default passes (`builtin_config_fits_and_exits_0_from_any_folder`).
#[test]
fn poorly_damped_position_sets_are_refused_by_the_loop_margins_and_not_commissioned() {
    let dir = tempfile::tempdir().unwrap();
    let default = "method = \"pole_placement\"\nbandwidth_rad_s = 60.0";
    let sets = [
        ("1.575", "31.5", "0.008", "nominal plant: phase margin 6.6 deg < 40 deg"),
        ("1.575", "31.5", "0.06", "inertia x 0.5: does not settle (unstable)"),
        ("1.575", "200", "0.026125", "nominal plant: peak sensitivity 4.15 > 2"),
        ("4.0", "31.5", "0.026125", "nominal plant: phase margin 23.3 deg < 40 deg"),
    ];
    for (kp, ki, kd, reason) in sets {
        let explicit = format!(
            "method = \"explicit\"\nkp = {kp}\nki = {ki}\nkd = {kd}\nvelocity_ff = 0.000125\nacceleration_ff = 0.000146"
        );
        let cfg = config_with(dir.path(), default, &explicit);
        let cfg = cfg.to_str().unwrap();
        let out = morphd(&["gains", "--config", cfg]);
        assert_eq!(out.status.code(), Some(5), "kd {kd}: {}", text(&out.stdout));
        let err = text(&out.stderr);
        assert!(err.contains(&format!("the gain check: position loop margins: {reason}")), "{reason} not in {err}");
        assert!(
            text(&out.stdout).contains("position  stable"),
            "the profiled move alone passes: {}",
            text(&out.stdout)
        );
        let out = morphd(&["commission", "--bus", "mem", "--config", cfg, "--json"]);
        assert_ne!(out.status.code(), Some(0), "{}", text(&out.stdout));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for d in report["drives"].as_array().unwrap() {
            assert_eq!(d["written"], 0, "kd {kd}: {d}");
        }
    }
}

/// `[sim.plant]` is the simulated drives' truth; the gain check still runs the model, and
/// `morphd gains` says what differs.
#[test]
fn gains_says_when_the_simulated_plant_is_not_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let cfg =
        config_with(dir.path(), "# [sim.plant]\n# inertia_kg_m2 = 5.95e-6", "[sim.plant]\ninertia_kg_m2 = 5.95e-6");
    let out = morphd(&["gains", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(
        stdout.contains("true plant ([sim.plant]) is not this model: inertia_kg_m2: 0.0000035 -> 0.00000595"),
        "{stdout}"
    );
    let out = morphd(&["gains", "--config", cfg.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["true_plant_differs"].as_array().unwrap().len(), 1, "{v}");
}

/// In host_cascade the drive's velocity PI is judged by its sampled margins, not by a raw
/// step's overshoot: the shipped inner-loop PI (zero at a quarter of its crossover)
/// overshoots the raw step by 25 % and passes (PM 45.5 deg); one with five times the P is
/// refused by the margins.
#[test]
fn host_cascade_judges_the_velocity_pi_by_its_margins() {
    let dir = tempfile::tempdir().unwrap();
    let shipped = "method = \"inner_loop\"\nbandwidth_rad_s = 200.0";
    let out = morphd(&["gains", "--strategy", "host_cascade"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("speed loop margins") && stdout.contains("phase margin 45.5 deg"), "{stdout}");
    assert!(stdout.contains("speed     stable, overshoot 25.1 %"), "{stdout}");
    assert!(stdout.contains("mechanism.travel_mm_per_rev x2 (1): passes"), "{stdout}");
    let cfg = config_with(dir.path(), shipped, "method = \"explicit\"\nkp = 0.15\nki = 0.125");
    let out = morphd(&["gains", "--strategy", "host_cascade", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(5));
    assert!(
        text(&out.stderr).contains("the gain check: speed loop margins: nominal plant: does not settle"),
        "{}",
        text(&out.stderr)
    );
}

/// `[gains.speed] method = "inner_loop"`, the shipped speed PI: 1458 and 292 EPOS units at
/// 200 rad/s. The paper's IMC rule stays as `method = "imc"` (1458 and 5 units): harmless
/// in drive_position, where an EPOS2 does not run its speed loop, and refused in
/// host_cascade by the pitch x 2 line its zero at B/J fails (a sensitivity line that fails
/// is a refusal). The other loops refuse the method with what they take.
#[test]
fn the_inner_loop_speed_pi_passes_where_the_imc_zero_is_weak() {
    let dir = tempfile::tempdir().unwrap();
    let out = morphd(&["gains"]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("0x60F9:01") && stdout.contains(" 1458 ") && stdout.contains(" 292 "), "{stdout}");
    let imc = config_with(
        dir.path(),
        "method = \"inner_loop\"\nbandwidth_rad_s = 200.0",
        "method = \"imc\"\nbandwidth_rad_s = 200.0",
    );
    let out = morphd(&["gains", "--config", imc.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "drive_position: {}", text(&out.stderr));
    let out = morphd(&["gains", "--strategy", "host_cascade", "--config", imc.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(5));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("mechanism.travel_mm_per_rev x2 (1): FAILS"), "the IMC zero's weakness: {stdout}");
    assert!(stdout.contains("phase margin 59.8 deg"), "its margins alone pass: {stdout}");
    assert!(
        text(&out.stderr).contains("the gain check: with mechanism.travel_mm_per_rev x2 (1): position loop"),
        "{}",
        text(&out.stderr)
    );
    let cfg = config_with(
        dir.path(),
        "method = \"pole_placement\"\nbandwidth_rad_s = 60.0",
        "method = \"inner_loop\"\nbandwidth_rad_s = 60.0",
    );
    let out = morphd(&["gains", "--config", cfg.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(6));
    assert!(text(&out.stderr).contains("gains.position.method"), "{}", text(&out.stderr));
}
