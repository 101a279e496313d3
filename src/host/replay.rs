//! Feeding traces through the pipeline (host only, `std` feature).
//!
//! What the `replay` and `simulate` examples and the tests share: turning a
//! [`TraceRow`] into a [`Tick`], a trace's seconds into the pipeline's
//! microseconds, and a whole trace into the output rows of the `replay`
//! contract (`../shared/trace-format.md` of the project, summarised in the README).

use std::io::{self, Write};
use std::string::String;
use std::vec::Vec;

use crate::earth_field::{CalendarDate, EarthField, GeoPosition};
use crate::frame::Attitude;
use crate::host::trace::{Trace, TraceRow};
use crate::pipeline::{Calibration, CompassPipeline, Diagnostics, Output, PipelineConfig, Tick};

/// Maps a trace's `t` (seconds from any origin, `f64`) to the pipeline's `u64`
/// microseconds, counted from the first finite time stamp plus one.
///
/// A non-finite time maps to 0 and a time before the first one saturates at
/// 0, so both reach the pipeline as a time that does not increase and are
/// rejected there, as the trace contract asks.
#[derive(Clone, Copy, Debug, Default)]
pub struct TimeBase {
    origin_s: Option<f64>,
}

impl TimeBase {
    /// Microseconds for `t_s`.
    pub fn time_us(&mut self, t_s: f64) -> u64 {
        if !t_s.is_finite() {
            return 0;
        }
        let origin = *self.origin_s.get_or_insert(t_s);
        let us = ((t_s - origin) * 1e6).round();
        if us < 0.0 {
            0
        } else {
            (us as u64).saturating_add(1)
        }
    }
}

/// The tick a trace row carries. Motor columns beyond `N` are ignored and
/// missing ones read as 0 (the caller picks `N` from the trace).
pub fn tick_from_row<const N: usize>(row: &TraceRow, time_us: u64) -> Tick<N> {
    let mut motors = [0.0f32; N];
    for (m, &u) in motors.iter_mut().zip(&row.motors) {
        *m = u;
    }
    let gnss = row.gnss_velocity();
    Tick {
        time_us,
        field_g: row.mag_g,
        field_age_us: 0,
        attitude: Attitude::Euler {
            roll: row.roll_rad,
            pitch: row.pitch_rad,
        },
        motors,
        supply_v: row.supply_v,
        gnss,
        forward_only: row.forward_only,
        gyro_rad_s: row.gyro_rad_s,
        accel_m_s2: row.acc_m_s2,
    }
}

/// Runs every row of `trace` through a fresh pipeline with default gains, the
/// trace's declination and the given calibration; one output per row. With
/// GNSS positions and a `date` in the trace, the World Magnetic Model's field
/// is handed to the pipeline as firmware would: at the first fix and again
/// whenever the vehicle has moved [`crate::earth_field::REEVALUATE_DISTANCE_M`].
pub fn replay<const N: usize>(
    trace: &Trace,
    cal: &Calibration<N>,
) -> Result<Vec<Output>, crate::InitError> {
    replay_run(trace, cal, true).map(|r| r.outputs)
}

/// What [`replay_run`] gives back.
#[derive(Clone, Debug)]
pub struct ReplayRun {
    /// One output per row.
    pub outputs: Vec<Output>,
    /// The last Earth field handed to the pipeline, if any.
    pub earth_field: Option<EarthField>,
    /// The pipeline's diagnostics after the last row.
    pub diagnostics: Diagnostics,
    /// The field strength the pipeline learned, G, when it has.
    pub field_strength_g: Option<f32>,
}

/// [`replay`], with the World Magnetic Model used or not (`earth_field`),
/// and the model's field and the final diagnostics returned as well.
pub fn replay_run<const N: usize>(
    trace: &Trace,
    cal: &Calibration<N>,
    earth_field: bool,
) -> Result<ReplayRun, crate::InitError> {
    replay_run_with(trace, cal, earth_field, PipelineConfig::default())
}

/// [`replay_run`] with a chosen configuration (its declination replaced by
/// the trace's).
pub fn replay_run_with<const N: usize>(
    trace: &Trace,
    cal: &Calibration<N>,
    earth_field: bool,
    config: PipelineConfig,
) -> Result<ReplayRun, crate::InitError> {
    let config = PipelineConfig {
        declination_rad: Some(trace.meta.declination_rad as f32),
        ..config
    };
    let mut pipeline = CompassPipeline::with_calibration(config, cal)?;
    let mut time = TimeBase::default();
    let date = trace
        .meta
        .date()
        .map(|(year, month, day)| CalendarDate { year, month, day });
    let mut field: Option<EarthField> = None;
    let mut outputs = Vec::with_capacity(trace.rows.len());
    for row in &trace.rows {
        if let (true, Some(date), Some((lat, lon, alt))) = (earth_field, date, row.position()) {
            let pos = GeoPosition {
                latitude_deg: lat as f32,
                longitude_deg: lon as f32,
                altitude_m: alt,
            };
            if field.is_none_or(|f| f.needs_update(&pos))
                && let Ok(f) = EarthField::at(pos, date)
            {
                pipeline.set_earth_field(Some(&f));
                field = Some(f);
            }
        }
        outputs.push(pipeline.step(&tick_from_row::<N>(row, time.time_us(row.t_s))));
    }
    Ok(ReplayRun {
        outputs,
        earth_field: field,
        diagnostics: pipeline.diagnostics(),
        field_strength_g: pipeline.calibration().field_strength_g,
    })
}

/// Writes the `replay` output CSV: `t,heading,mag_x,mag_y,mag_z,hard_iron_x,
/// hard_iron_y,hard_iron_z,yaw_bias,gnss_yaw,gnss_yaw_sigma,compass_inconsistent`,
/// one row per input row; `heading` empty when the pipeline gave none,
/// `gnss_yaw` and `gnss_yaw_sigma` (rad) empty until the GNSS yaw is
/// trustworthy, `compass_inconsistent` 0 or 1
/// ([`Status::COMPASS_INCONSISTENT`](crate::pipeline::Status::COMPASS_INCONSISTENT)).
/// The GNSS yaw's columns come after those written before it existed, so
/// that readers by position still work.
pub fn write_outputs<W: Write>(mut w: W, trace: &Trace, outputs: &[Output]) -> io::Result<()> {
    writeln!(
        w,
        "t,heading,mag_x,mag_y,mag_z,hard_iron_x,hard_iron_y,hard_iron_z,yaw_bias,\
         gnss_yaw,gnss_yaw_sigma,compass_inconsistent"
    )?;
    for (row, out) in trace.rows.iter().zip(outputs) {
        let heading = match out.heading_rad {
            Ok(h) => format_f32(h),
            Err(_) => String::new(),
        };
        let optional = |v: Option<f32>| v.map(format_f32).unwrap_or_default();
        let inconsistent = out
            .status
            .contains(crate::pipeline::Status::COMPASS_INCONSISTENT);
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            row.t_s,
            heading,
            format_f32(out.field_g.x),
            format_f32(out.field_g.y),
            format_f32(out.field_g.z),
            format_f32(out.hard_iron_g.x),
            format_f32(out.hard_iron_g.y),
            format_f32(out.hard_iron_g.z),
            format_f32(out.yaw_bias_rad),
            optional(out.gnss_yaw_rad),
            optional(out.gnss_yaw_sigma_rad),
            u8::from(inconsistent),
        )?;
    }
    Ok(())
}

fn format_f32(v: f32) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = write!(s, "{v}");
    s
}

/// Calls `$body` with the const generic `N` bound to a runtime motor count
/// from 1 to 12; evaluates to `None` for any other count.
#[macro_export]
macro_rules! with_motor_count {
    ($n:expr, $N:ident => $body:expr) => {
        match $n {
            1 => {
                const $N: usize = 1;
                Some($body)
            }
            2 => {
                const $N: usize = 2;
                Some($body)
            }
            3 => {
                const $N: usize = 3;
                Some($body)
            }
            4 => {
                const $N: usize = 4;
                Some($body)
            }
            5 => {
                const $N: usize = 5;
                Some($body)
            }
            6 => {
                const $N: usize = 6;
                Some($body)
            }
            7 => {
                const $N: usize = 7;
                Some($body)
            }
            8 => {
                const $N: usize = 8;
                Some($body)
            }
            9 => {
                const $N: usize = 9;
                Some($body)
            }
            10 => {
                const $N: usize = 10;
                Some($body)
            }
            11 => {
                const $N: usize = 11;
                Some($body)
            }
            12 => {
                const $N: usize = 12;
                Some($body)
            }
            _ => None,
        }
    };
}

/// RMS, 95th percentile and maximum of a set of absolute errors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorStats {
    /// Root mean square.
    pub rms: f64,
    /// 95th percentile of the absolute values.
    pub p95: f64,
    /// Largest absolute value.
    pub max: f64,
    /// Number of values.
    pub count: usize,
}

impl ErrorStats {
    /// Statistics of `values` (signed errors; their absolute values count).
    /// All NaN for an empty set.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.into_iter().map(f64::abs).collect();
        v.sort_by(f64::total_cmp);
        let count = v.len();
        if count == 0 {
            return Self {
                rms: f64::NAN,
                p95: f64::NAN,
                max: f64::NAN,
                count,
            };
        }
        let rms = (v.iter().map(|x| x * x).sum::<f64>() / count as f64).sqrt();
        let p95 = v[(count * 95 / 100).min(count - 1)];
        Self {
            rms,
            p95,
            max: v[count - 1],
            count,
        }
    }
}
