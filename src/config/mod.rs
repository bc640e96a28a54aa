//! Configuration in two stages: `raw` (the TOML as written) and `model` (validated).

pub mod drive_io;
pub mod error;
pub mod model;
pub mod raw;
mod validate;

use std::path::Path;

pub use drive_io::*;
pub use error::ConfigError;
pub use model::*;

/// `configs/wing.toml`, compiled in so morphd works with no `--config` from any folder.
pub const WING_TOML: &str = include_str!("../../configs/wing.toml");
pub const BUILT_IN_NAME: &str = "configs/wing.toml (built in)";

/// Reads and validates a configuration file; relative paths in it are taken from its folder.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let file = path.display().to_string();
    let text = crate::input_file::read_text(path).map_err(|e| ConfigError {
        file: file.clone(),
        line: 0,
        column: 0,
        key: "(file)".into(),
        message: format!("cannot read the configuration: {e}"),
    })?;
    let dir = path.parent().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p });
    parse(&text, &file, dir)
}

/// The built-in default configuration.
pub fn builtin() -> Config {
    parse(WING_TOML, BUILT_IN_NAME, None).expect("the shipped configs/wing.toml is valid; its tests check it")
}

/// `--config FILE` if given, else the built-in one.
pub fn load_or_builtin(path: Option<&Path>) -> Result<Config, ConfigError> {
    match path {
        Some(p) => load(p),
        None => Ok(builtin()),
    }
}

/// Parses configuration text. `file` names it in errors; `dir` is where relative
/// paths start (`None`: the built-in config, whose paths name built-in files).
pub fn parse(text: &str, file: &str, dir: Option<&Path>) -> Result<Config, ConfigError> {
    let map = error::SourceMap { file, text };
    let raw: raw::RawConfig = toml::from_str(text).map_err(|e| map.from_toml(&e))?;
    validate::Validator { map, dir }.config(raw)
}

#[cfg(test)]
mod tests;
