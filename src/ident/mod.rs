//! Identification of the actuator on the rig (`morphd identify`), sans-I/O: the
//! experiment plan (`plan`), the fits (`fit`: pitch and skin stiffness from slow moves,
//! inertia and friction from fast ones), their least squares (`ols`) and signal
//! handling (`signal`), and the configuration rewritten with what was measured
//! (`config_edit`). The executor that runs the plan on a drive is `daemon::identify`.

pub mod config_edit;
pub mod fit;
pub mod ols;
pub mod plan;
pub mod signal;

pub use fit::{DynamicFit, Estimate, FitError, Known, Phase, Sample, StaticFit};
