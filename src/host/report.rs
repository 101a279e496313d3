//! Heading against a recorded flight's reference, three ways (host only):
//! the raw compass, the pipeline, and the recording
//! autopilot's own calibrated field (`ap_mag_*`), each tilt-compensated the
//! same way and compared with `ref_yaw`; and the learned hard iron beside the
//! autopilot's (`autopilot_hard_iron_g`).
//!
//! What the `replay` example prints, and what the tests compare between a log
//! and the trace made from it.

use std::vec::Vec;

use crate::frame::{Tilt, Vec3};
use crate::heading::{HeadingConfig, angle_diff, true_heading};
use crate::host::replay::ErrorStats;
use crate::host::trace::{Trace, TraceRow};
use crate::pipeline::Output;

/// The mean motor command above which a row counts as flying: well above the
/// armed idle (about 0.07 on ArduPilot's throttle range, up to about 0.15 on
/// PX4) and below any hover.
pub const FLYING_COMMAND: f32 = 0.25;

/// `true` on a row flown: not known disarmed, and the mean motor command at
/// least [`FLYING_COMMAND`].
pub fn flying(row: &TraceRow) -> bool {
    let n = row.motors.len().max(1) as f32;
    row.armed != Some(false) && row.motors.iter().sum::<f32>() / n >= FLYING_COMMAND
}

/// Heading errors against `ref_yaw` (or `true_yaw`), degrees, with the row
/// time and whether the row was flown.
#[derive(Clone, Debug, Default)]
pub struct HeadingErrors {
    /// The raw compass (`mag_*`), tilt-compensated with the trace's attitude.
    pub raw: Vec<(f64, f64, bool)>,
    /// The pipeline's heading.
    pub pipeline: Vec<(f64, f64, bool)>,
    /// The autopilot's calibrated field (`ap_mag_*`), tilt-compensated the
    /// same way as the raw one. Empty when the trace has no such column.
    pub autopilot: Vec<(f64, f64, bool)>,
}

/// The true heading, rad, of `field` tilt-compensated with `row`'s roll and
/// pitch, `declination_rad` added: how the raw and the autopilot-calibrated
/// compasses are scored. `None` where the geometry gives none.
pub fn compass_heading(field: Vec3, row: &TraceRow, declination_rad: f32) -> Option<f32> {
    let tilt = Tilt::from_euler(row.roll_rad, row.pitch_rad).ok()?;
    true_heading(field, &tilt, declination_rad, &HeadingConfig::default()).ok()
}

impl HeadingErrors {
    /// The errors of each heading on each row that has a reference.
    pub fn of(trace: &Trace, outputs: &[Output]) -> Self {
        let decl = trace.meta.declination_rad as f32;
        let mut e = Self::default();
        for (row, out) in trace.rows.iter().zip(outputs) {
            let Some(reference) = row.ref_yaw_rad.or(row.true_yaw_rad) else {
                continue;
            };
            let fly = flying(row);
            let err = |h: f32| {
                (
                    row.t_s,
                    f64::from(angle_diff(h, reference).to_degrees()),
                    fly,
                )
            };
            if let Some(h) = row.mag_g.and_then(|b| compass_heading(b, row, decl)) {
                e.raw.push(err(h));
            }
            if let Ok(h) = out.heading_rad {
                e.pipeline.push(err(h));
            }
            if let Some(h) = row.ap_mag_g.and_then(|f| compass_heading(f, row, decl)) {
                e.autopilot.push(err(h));
            }
        }
        e
    }
}

/// Statistics of the flown rows of one heading's errors.
pub fn flying_stats(errors: &[(f64, f64, bool)]) -> ErrorStats {
    ErrorStats::of(errors.iter().filter(|e| e.2).map(|e| e.1))
}

/// Statistics of all rows of one heading's errors.
pub fn all_stats(errors: &[(f64, f64, bool)]) -> ErrorStats {
    ErrorStats::of(errors.iter().map(|e| e.1))
}

/// The pipeline's last hard-iron estimate beside the autopilot's, gauss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HardIronComparison {
    /// What the pipeline learned (its last output).
    pub learned_g: Vec3,
    /// `autopilot_hard_iron_g`, when the trace has it.
    pub autopilot_g: Option<Vec3>,
}

impl HardIronComparison {
    /// From a replay's outputs and the trace's metadata; `None` without outputs.
    pub fn of(trace: &Trace, outputs: &[Output]) -> Option<Self> {
        Some(Self {
            learned_g: outputs.last()?.hard_iron_g,
            autopilot_g: trace.meta.autopilot_hard_iron_g(),
        })
    }

    /// The length of the difference, gauss, when both are known.
    pub fn difference_g(&self) -> Option<f32> {
        self.autopilot_g.map(|a| (self.learned_g - a).norm())
    }
}
