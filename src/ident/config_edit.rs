//! The configuration rewritten with what `morphd identify` measured: the values set in
//! place (comments, order and every other key kept), each with a comment that says what
//! was measured and what it replaced.

use toml_edit::{DocumentMut, Item, Table, value};

/// One configuration key and its measured value.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// `table.key`, e.g. `mechanism.travel_mm_per_rev`.
    pub key: &'static str,
    pub value: f64,
    /// The comment put after it.
    pub note: String,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EditError {
    #[error("{file}: not TOML that can be edited: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: [{table}] is not a table, so {key} cannot be set in it")]
    NotATable { file: String, table: String, key: String },
}

/// `text` with every setting applied. Values are rounded to 4 significant digits (the
/// fits are not better than that).
pub fn apply(text: &str, file: &str, settings: &[Setting]) -> Result<String, EditError> {
    let mut doc: DocumentMut = text
        .parse()
        .map_err(|e: toml_edit::TomlError| EditError::Parse { file: file.into(), message: e.to_string() })?;
    for s in settings {
        let (table, key) = s.key.split_once('.').expect("keys are table.key");
        let root = doc.as_table_mut();
        if !root.contains_key(table) {
            root.insert(table, Item::Table(Table::new()));
        }
        let t = root[table].as_table_like_mut().ok_or_else(|| EditError::NotATable {
            file: file.into(),
            table: table.into(),
            key: key.into(),
        })?;
        let mut v: toml_edit::Value = literal(s.value).parse().expect("a formatted float is a TOML value");
        v.decor_mut().set_prefix(" ");
        v.decor_mut().set_suffix(format!("   # {}", s.note));
        t.insert(key, value(v));
    }
    Ok(doc.to_string())
}

/// 4 significant digits, in plain notation between 0.001 and 10000, else with an exponent.
fn literal(x: f64) -> String {
    let e = if x == 0.0 { 0 } else { x.abs().log10().floor() as i32 };
    if (-3..4).contains(&e) {
        let decimals = (3 - e).max(1) as usize;
        let s = format!("{x:.decimals$}");
        let t = s.trim_end_matches('0');
        if t.ends_with('.') { format!("{t}0") } else { t.to_string() }
    } else {
        format!("{x:.3e}").replace(".000e", ".0e")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped configuration with two values changed: everything else as it was, the
    /// new values parse back, a missing table is made.
    #[test]
    fn values_are_set_in_place_and_the_rest_is_kept() {
        let text = crate::config::WING_TOML;
        let out = apply(
            text,
            "wing.toml",
            &[
                Setting { key: "mechanism.travel_mm_per_rev", value: 0.400_123_4, note: "identified".into() },
                Setting { key: "motor.inertia_kg_m2", value: 5.951e-6, note: "identified, was 3.5e-6".into() },
            ],
        )
        .unwrap();
        assert!(out.contains("travel_mm_per_rev = 0.4001   # identified"), "{out}");
        assert!(out.contains("inertia_kg_m2 = 5.951e-6   # identified, was 3.5e-6"));
        let c = crate::config::parse(&out, "out", None).unwrap();
        assert_eq!(c.mechanism.travel_mm_per_rev, 0.4001);
        assert_eq!(c.motor.inertia_kg_m2, 5.951e-6);
        let changed: Vec<(&str, &str)> = text.lines().zip(out.lines()).filter(|(a, b)| a != b).collect();
        assert_eq!(changed.len(), 2, "{changed:?}");
        assert_eq!(text.lines().count(), out.lines().count());
        let out = apply(
            "[bus]\ninterface = \"can0\"\n",
            "x",
            &[Setting { key: "sim.skin_stiffness_n_per_mm", value: 45.0, note: "n".into() }],
        )
        .unwrap();
        assert!(out.contains("[sim]\nskin_stiffness_n_per_mm = 45.0   # n"), "{out}");
    }

    #[test]
    fn literals_have_four_significant_digits() {
        assert_eq!(literal(0.400_123), "0.4001");
        assert_eq!(literal(45.04), "45.04");
        assert_eq!(literal(45.0), "45.0");
        assert_eq!(literal(5.951_2e-6), "5.951e-6");
        assert_eq!(literal(3e-6), "3.0e-6");
        assert_eq!(literal(0.002), "0.002");
    }

    #[test]
    fn a_key_that_is_not_a_table_is_refused() {
        let e =
            apply("motor = 3\n", "x.toml", &[Setting { key: "motor.inertia_kg_m2", value: 1.0, note: String::new() }])
                .unwrap_err();
        assert!(e.to_string().contains("[motor] is not a table"), "{e}");
    }
}
