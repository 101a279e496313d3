//! Helpers shared by the integration tests.
//!
//! Each test file compiles this module on its own and uses only part of it.
#![allow(dead_code)]

use std::f64::consts::{PI, TAU};
use std::path::PathBuf;

/// `a - b` wrapped to (-pi, pi], in f64 so the comparison adds no rounding of its own.
pub fn angle_err(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(TAU);
    if d > PI { d - TAU } else { d }
}

/// The directory of recorded flights beside the crate (`../shared/real-logs`,
/// or wherever the `COMPASS_REAL_LOGS` environment variable points), or
/// `None`, with a note on stderr, when it is not there. Those flights are not
/// redistributable, so they are never part of the crate.
pub fn real_logs_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("COMPASS_REAL_LOGS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/real-logs"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "note: {} not found; skipping the recorded-flight checks",
            dir.display()
        );
        None
    }
}
