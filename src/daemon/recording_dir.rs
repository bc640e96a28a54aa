//! Where a recording goes, and what it says about itself. A recording never overwrites
//! an earlier one: `--record DIR` records into DIR when it is new or empty, and otherwise
//! into a new run folder inside it, `run-YYYYMMDDTHHMMSSZ` (UTC, `-2`, `-3`... if taken),
//! and says which. `meta.json` holds what makes the run reproducible: morphd's version,
//! the configuration file and its SHA-256, the gains in SI and EPOS units, the strategy,
//! the start time.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::json;
use sha2::{Digest, Sha256};

use crate::config::{BUILT_IN_NAME, Config, WING_TOML};
use crate::od::ObjectDictionary;

pub const META_FILE: &str = "meta.json";

/// `YYYY-MM-DDTHH:MM:SSZ` of a time since the epoch (UTC; days to civil after H. Hinnant).
pub fn utc(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).unwrap_or_default().as_secs();
    let secs = i64::try_from(secs).unwrap_or(i64::MAX);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// The folder to record into: `dir` itself when it does not exist or is empty, else a new
/// run folder inside it. Created here.
pub fn choose(dir: &Path, now: SystemTime) -> std::io::Result<PathBuf> {
    let empty = match std::fs::read_dir(dir) {
        Ok(mut entries) => entries.next().is_none(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => true,
        Err(e) => return Err(e),
    };
    if empty {
        std::fs::create_dir_all(dir)?;
        return Ok(dir.to_path_buf());
    }
    let stamp: String = utc(now).chars().filter(|c| c.is_ascii_alphanumeric()).collect();
    for k in 1.. {
        let name = if k == 1 { format!("run-{stamp}") } else { format!("run-{stamp}-{k}") };
        let path = dir.join(name);
        match std::fs::create_dir(&path) {
            Ok(()) => return Ok(path),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    unreachable!("a free run folder name")
}

/// The text of `meta.json`.
pub fn meta(config: &Config, od: &ObjectDictionary, bus: &str, start: SystemTime) -> String {
    let text = if config.source == BUILT_IN_NAME {
        Some(WING_TOML.as_bytes().to_vec())
    } else {
        std::fs::read(&config.source).ok()
    };
    let sha256 = text.map(|t| Sha256::digest(&t).iter().map(|b| format!("{b:02x}")).collect::<String>());
    let gains = crate::gains::table::gain_table(&config.gains.resolve(&config.motor), &config.factors, od)
        .map(|rows| serde_json::to_value(rows).unwrap_or_default())
        .unwrap_or_else(|e| json!({ "error": e.to_string() }));
    let m = json!({
        "morphd_version": env!("CARGO_PKG_VERSION"),
        "config_file": config.source,
        "config_sha256": sha256,
        "bus": bus,
        "strategy": config.control.strategy.name(),
        "drives": config.drives.iter().map(|d| json!({ "name": d.name, "node": d.node_id.get() })).collect::<Vec<_>>(),
        "gains": gains,
        "start_utc": utc(start),
        "start_unix_s": start.duration_since(UNIX_EPOCH).unwrap_or_default().as_secs_f64(),
    });
    serde_json::to_string_pretty(&m).expect("json")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn utc_by_hand() {
        assert_eq!(utc(UNIX_EPOCH), "1970-01-01T00:00:00Z");
        // 2026-12-13 14:09:35 UTC = 1,797,170,975 s.
        assert_eq!(utc(UNIX_EPOCH + Duration::from_secs(1_797_170_975)), "2026-12-13T14:09:35Z");
        // A leap day: 2024-02-29 12:00:00 = 1,709,208,000 s.
        assert_eq!(utc(UNIX_EPOCH + Duration::from_secs(1_709_208_000)), "2024-02-29T12:00:00Z");
    }

    #[test]
    fn a_second_recording_goes_into_a_run_folder_never_over_the_first() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("rec");
        let t = UNIX_EPOCH + Duration::from_secs(1_797_170_975);
        assert_eq!(choose(&dir, t).unwrap(), dir, "a new folder is used as it is");
        std::fs::write(dir.join("bus.log"), "first").unwrap();
        let second = choose(&dir, t).unwrap();
        assert_eq!(second, dir.join("run-20261213T140935Z"));
        let third = choose(&dir, t).unwrap();
        assert_eq!(third, dir.join("run-20261213T140935Z-2"), "same second: numbered");
        assert_eq!(std::fs::read_to_string(dir.join("bus.log")).unwrap(), "first");
    }

    #[test]
    fn meta_says_what_makes_the_run_reproducible() {
        let config = crate::config::builtin();
        let m: serde_json::Value =
            serde_json::from_str(&meta(&config, &crate::od::epos2(), "mem", UNIX_EPOCH)).unwrap();
        assert_eq!(m["config_file"], BUILT_IN_NAME);
        assert_eq!(m["config_sha256"].as_str().unwrap().len(), 64);
        assert_eq!(m["strategy"], "drive_position");
        assert_eq!(m["morphd_version"], env!("CARGO_PKG_VERSION"));
        assert!(m["gains"].as_array().unwrap().iter().any(|g| g["loop"] == "current"), "{}", m["gains"]);
        assert_eq!(m["start_utc"], "1970-01-01T00:00:00Z");
    }
}
