//! Helpers shared by the integration tests.
//!
//! Each test file compiles this module on its own and uses only part of it.
#![allow(dead_code)]

use std::f64::consts::{PI, TAU};
use std::path::PathBuf;

use multirotor_compass::host::trace::{Trace, read_trace_file};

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

/// Every trace in [`real_logs_dir`], by file stem, in name order; none when
/// the folder is absent.
pub fn real_traces() -> Vec<(String, Trace)> {
    let Some(dir) = real_logs_dir() else {
        return Vec::new();
    };
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("readable folder")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "csv"))
        .collect();
    paths.sort();
    assert!(!paths.is_empty(), "no trace in {}", dir.display());
    paths
        .into_iter()
        .map(|p| {
            let t = read_trace_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            (name, t)
        })
        .collect()
}
