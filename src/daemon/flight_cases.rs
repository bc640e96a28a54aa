//! The flight-case table: for each case (Mach, incidence, aileron angle) one skin
//! displacement per configured drive. CSV with the header
//! `case,mach,alpha_deg,delta_deg,dy1_mm,...,dyN_mm` (N drives, in the order of the
//! configuration; the wing's four: `dy1_mm..dy4_mm`); `#` lines are comments.

use std::path::Path;

use serde::Serialize;

use crate::config::FlightCaseSource;

/// `configs/flight-cases.csv` as shipped (illustrative values), compiled in.
pub const BUILT_IN: &str = include_str!("../../configs/flight-cases.csv");
/// The header of the wing's four-drive table.
pub const HEADER: &str = "case,mach,alpha_deg,delta_deg,dy1_mm,dy2_mm,dy3_mm,dy4_mm";

/// The header of a table for `drives` drives.
pub fn header(drives: usize) -> String {
    let mut h = String::from("case,mach,alpha_deg,delta_deg");
    for k in 1..=drives {
        h += &format!(",dy{k}_mm");
    }
    h
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlightCase {
    pub id: u32,
    pub mach: f64,
    pub alpha_deg: f64,
    pub delta_deg: f64,
    /// One per drive, in the order of the configuration.
    pub dy_mm: Vec<f64>,
    /// Its line in the table's file.
    #[serde(skip)]
    pub line: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {message}")]
pub struct TableError {
    pub file: String,
    pub line: usize,
    pub message: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlightCaseTable {
    pub source: String,
    pub cases: Vec<FlightCase>,
}

impl FlightCaseTable {
    /// The table for a configuration with `drives` drives.
    pub fn load(source: &FlightCaseSource, drives: usize) -> Result<FlightCaseTable, TableError> {
        match source {
            FlightCaseSource::BuiltIn => Self::parse(BUILT_IN, "configs/flight-cases.csv (built in)", drives),
            FlightCaseSource::File(p) => Self::load_file(p, drives),
        }
    }

    pub fn load_file(path: &Path, drives: usize) -> Result<FlightCaseTable, TableError> {
        let file = path.display().to_string();
        let text = crate::input_file::read_text(path).map_err(|e| TableError {
            file: file.clone(),
            line: 0,
            message: format!("cannot read the flight-case table: {e}"),
        })?;
        Self::parse(&text, &file, drives)
    }

    /// The table of a configuration, every row checked as a set-point would be (travel of
    /// each drive, neighbours' difference) when it is loaded, not when it is pushed.
    pub fn for_config(config: &crate::config::Config) -> Result<FlightCaseTable, TableError> {
        let table = Self::load(&config.supervision.flight_cases, config.drives.len())?;
        for c in &table.cases {
            if let Err(e) = super::setpoints::check(config, &c.dy_mm) {
                return Err(TableError {
                    file: table.source.clone(),
                    line: c.line,
                    message: format!("case {}: {e} (every case must be a set-point the wing may take)", c.id),
                });
            }
        }
        Ok(table)
    }

    pub fn parse(text: &str, file: &str, drives: usize) -> Result<FlightCaseTable, TableError> {
        // A spreadsheet's byte-order mark is not part of the header.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let header = header(drives);
        let columns = 4 + drives;
        let err = |line: usize, message: String| TableError { file: file.to_string(), line, message };
        let mut header_seen = false;
        let mut cases: Vec<FlightCase> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let t = raw.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            if !header_seen {
                let got: Vec<&str> = t.split(',').map(str::trim).collect();
                if got.join(",") != header {
                    return Err(err(
                        line,
                        format!(
                            "the header must be {header:?} (one dy column per configured drive: {drives}), not {t:?}"
                        ),
                    ));
                }
                header_seen = true;
                continue;
            }
            let fields: Vec<&str> = t.split(',').map(str::trim).collect();
            if fields.len() != columns {
                return Err(err(line, format!("{} fields where {columns} are needed ({header})", fields.len())));
            }
            let names = header.split(',').collect::<Vec<_>>();
            let num = |k: usize| -> Result<f64, TableError> {
                let v: f64 = fields[k]
                    .parse()
                    .map_err(|_| err(line, format!("{} = {:?} is not a number", names[k], fields[k])))?;
                if !v.is_finite() {
                    return Err(err(line, format!("{} = {:?} is not a finite number", names[k], fields[k])));
                }
                Ok(v)
            };
            let id: u32 = fields[0]
                .parse()
                .map_err(|_| err(line, format!("case = {:?} is not a whole number >= 1", fields[0])))?;
            if id == 0 {
                return Err(err(line, "case = 0: case numbers start at 1".into()));
            }
            if let Some(prev) = cases.iter().find(|c| c.id == id) {
                return Err(err(line, format!("case {id} appears twice (mach {} first)", prev.mach)));
            }
            let mach = num(1)?;
            if !(0.0..1.0).contains(&mach) {
                return Err(err(line, format!("mach = {mach} is outside 0..1 (the tunnel runs were 0.15..0.25)")));
            }
            cases.push(FlightCase {
                id,
                mach,
                alpha_deg: num(2)?,
                delta_deg: num(3)?,
                dy_mm: (4..columns).map(num).collect::<Result<_, _>>()?,
                line,
            });
        }
        if !header_seen {
            return Err(err(0, format!("the table is empty: it needs the header {header:?} and rows")));
        }
        Ok(FlightCaseTable { source: file.to_string(), cases })
    }

    pub fn get(&self, id: u32) -> Option<&FlightCase> {
        self.cases.iter().find(|c| c.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_table_has_case_19_and_says_it_is_illustrative() {
        assert!(BUILT_IN.lines().next().unwrap().contains("ILLUSTRATIVE"));
        let t = FlightCaseTable::load(&FlightCaseSource::BuiltIn, 4).unwrap();
        let c = t.get(19).unwrap();
        assert_eq!((c.mach, c.alpha_deg, c.delta_deg), (0.15, 1.5, 0.0));
        assert!(t.cases.iter().all(|c| c.dy_mm.iter().all(|d| d.abs() <= 3.0)));
    }

    #[test]
    fn bad_rows_name_their_line() {
        let h = format!("# c\n{HEADER}\n");
        let cases = [
            (format!("{h}1,0.15,0,0,0,0,0\n"), 3, "7 fields"),
            (format!("{h}1,0.15,0,0,x,0,0,0\n"), 3, "dy1_mm"),
            (format!("{h}1,0.15,0,0,0,0,0,0\n1,0.2,0,0,0,0,0,0\n"), 4, "twice"),
            (format!("{h}0,0.15,0,0,0,0,0,0\n"), 3, "start at 1"),
            (format!("{h}2,1.5,0,0,0,0,0,0\n"), 3, "mach"),
            ("case,mach\n".to_string(), 1, "header"),
            (format!("{h}3,0.15,0,0,0,0,0,inf\n"), 3, "finite"),
        ];
        for (text, line, needle) in cases {
            let e = FlightCaseTable::parse(&text, "t.csv", 4).unwrap_err();
            assert_eq!(e.line, line, "{e}");
            assert!(e.to_string().contains(needle), "{e}");
            assert!(e.to_string().starts_with(&format!("t.csv:{line}:")));
        }
    }

    /// Rows are set-points the wing may take, checked when the table is loaded (a row
    /// beyond a drive's travel used to be found only when pushed); a spreadsheet's BOM is
    /// taken; a device is refused at once.
    #[test]
    fn rows_are_checked_against_the_travel_and_neighbours_when_loaded() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cases.csv");
        let mut config = crate::config::builtin();
        config.supervision.flight_cases = FlightCaseSource::File(path.clone());
        std::fs::write(&path, format!("\u{feff}{HEADER}\n19,0.15,1.5,0,0.5,0.3,0.5,0.3\n")).unwrap();
        assert_eq!(FlightCaseTable::for_config(&config).unwrap().cases.len(), 1, "a BOM is no part of the header");
        std::fs::write(&path, format!("{HEADER}\n19,0.15,1.5,0,0.5,0.3,0.5,0.3\n# c\n20,0.2,0,0,0.5,0.3,5.0,0.3\n"))
            .unwrap();
        let e = FlightCaseTable::for_config(&config).unwrap_err();
        assert_eq!(e.line, 4, "{e}");
        assert!(e.message.starts_with("case 20: ") && e.message.contains("travel"), "{e}");
        config.supervision.flight_cases = FlightCaseSource::File("/dev/urandom".into());
        let e = FlightCaseTable::for_config(&config).unwrap_err();
        assert!(e.message.contains("not a regular file"), "{e}");
    }

    #[test]
    fn a_table_has_one_column_per_configured_drive() {
        let two = format!("{}\n19,0.15,1.5,0,0.5,-0.2\n", header(2));
        let t = FlightCaseTable::parse(&two, "two.csv", 2).unwrap();
        assert_eq!(t.get(19).unwrap().dy_mm, vec![0.5, -0.2]);
        // The wing's four-column table does not fit a two-drive configuration, and says so.
        let e = FlightCaseTable::parse(BUILT_IN, "built in", 2).unwrap_err();
        assert!(e.message.contains("dy2_mm\"") && e.message.contains("configured drive: 2"), "{e}");
        assert_eq!(header(6), "case,mach,alpha_deg,delta_deg,dy1_mm,dy2_mm,dy3_mm,dy4_mm,dy5_mm,dy6_mm");
    }
}
