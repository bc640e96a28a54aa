//! The flight-case table: for each case (Mach, incidence, aileron angle) the four skin
//! displacements. CSV with the header
//! `case,mach,alpha_deg,delta_deg,dy1_mm,dy2_mm,dy3_mm,dy4_mm`; `#` lines are comments.

use std::path::Path;

use serde::Serialize;

use crate::config::FlightCaseSource;

/// `configs/flight-cases.csv` as shipped (illustrative values), compiled in.
pub const BUILT_IN: &str = include_str!("../../configs/flight-cases.csv");
pub const HEADER: &str = "case,mach,alpha_deg,delta_deg,dy1_mm,dy2_mm,dy3_mm,dy4_mm";

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlightCase {
    pub id: u32,
    pub mach: f64,
    pub alpha_deg: f64,
    pub delta_deg: f64,
    pub dy_mm: [f64; 4],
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
    pub fn load(source: &FlightCaseSource) -> Result<FlightCaseTable, TableError> {
        match source {
            FlightCaseSource::BuiltIn => Self::parse(BUILT_IN, "configs/flight-cases.csv (built in)"),
            FlightCaseSource::File(p) => Self::load_file(p),
        }
    }

    pub fn load_file(path: &Path) -> Result<FlightCaseTable, TableError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| TableError {
            file: file.clone(),
            line: 0,
            message: format!("cannot read the flight-case table: {e}"),
        })?;
        Self::parse(&text, &file)
    }

    pub fn parse(text: &str, file: &str) -> Result<FlightCaseTable, TableError> {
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
                if got.join(",") != HEADER {
                    return Err(err(line, format!("the header must be {HEADER:?}, not {t:?}")));
                }
                header_seen = true;
                continue;
            }
            let fields: Vec<&str> = t.split(',').map(str::trim).collect();
            if fields.len() != 8 {
                return Err(err(line, format!("{} fields where 8 are needed ({HEADER})", fields.len())));
            }
            let names = HEADER.split(',').collect::<Vec<_>>();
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
                dy_mm: [num(4)?, num(5)?, num(6)?, num(7)?],
            });
        }
        if !header_seen {
            return Err(err(0, format!("the table is empty: it needs the header {HEADER:?} and rows")));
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
        let t = FlightCaseTable::load(&FlightCaseSource::BuiltIn).unwrap();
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
            let e = FlightCaseTable::parse(&text, "t.csv").unwrap_err();
            assert_eq!(e.line, line, "{e}");
            assert!(e.to_string().contains(needle), "{e}");
            assert!(e.to_string().starts_with(&format!("t.csv:{line}:")));
        }
    }
}
