//! Host tools (`std` feature): nothing here links into firmware, and no
//! firmware module imports from here.
//!
//! - [`trace`]: the CSV trace format, read and written.
//! - [`sim`]: a seeded flight simulator that writes traces.
//! - [`replay`]: a trace through the pipeline, tick by tick.
//! - [`evaluate`]: ground ramps fitted, heading errors scored.
//! - [`calibration_file`]: the fitted calibration as JSON.
//! - [`report`]: a recorded flight's heading three ways, against its reference.
//! - `import` (`import` feature): PX4 ULog and ArduPilot DataFlash logs as traces.

pub mod calibration_file;
pub mod evaluate;
#[cfg(feature = "import")]
pub mod import;
pub mod replay;
pub mod report;
pub mod sim;
pub mod trace;
