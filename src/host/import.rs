//! Autopilot logs read straight into compass traces (host only, `import`
//! feature): PX4 ULog (`.ulg`) and ArduPilot DataFlash (`.bin`, `.BIN`).
//!
//! The result is a [`Trace`] as `../shared/trace-format.md` describes it, one
//! row per new magnetometer sample, ready for [`crate::host::replay::replay`] or for
//! [`crate::host::trace::write_trace`]. The metadata lines say where every column
//! came from (`mag_source`, `motor_source`, `ref_yaw_source`, `gnss_source`,
//! `declination_source`), which compasses and flights the log holds
//! (`compasses`, `flights`) and which were chosen.
//!
//! # What each column is
//!
//! | column | ArduPilot DataFlash | PX4 ULog |
//! |---|---|---|
//! | `mag_*` | `MAG`/`MAG2`/`MAG3` (`MAG` with instance `I` on 4.x) with the logged calibration undone: `raw = inv(M) (Mag - MOfs) - Ofs`, divided by `COMPASS_SCALE` where set, mG / 1000. `M` is the soft-iron matrix from `COMPASS_DIA*`/`COMPASS_ODI*`; `Ofs` the message's `OfsX/Y/Z`; `MOfs` its `MOfsX/Y/Z` (`MOX/MOY/MOZ` on 4.x). Already body FRD (the orientation is applied before logging). | [`Px4Mag::Raw`] (default): `sensor_mag` of the chosen device, rotated to body FRD by `CAL_MAGn_ROT` (or, for an internal compass, `ROT = -1`, by `SENS_BOARD_ROT` and `SENS_BOARD_X/Y/Z_OFF`). [`Px4Mag::Calibrated`]: `vehicle_magnetometer`, already body FRD and calibrated |
//! | `ap_mag_*` | `MagX/Y/Z` as logged / 1000 | `Raw`: the ground calibration applied to the raw sample as PX4's `sensors` module does, `R S (m - off)` (without the in-flight bias of `magnetometer_bias_estimate`). `Calibrated`: none |
//! | `autopilot_hard_iron_g` | `-COMPASS_OFS*` / 1000 | `Raw`: `R off`; `Calibrated`: `0,0,0` with `autopilot_cal_applied=1` |
//! | `roll`, `pitch`, `ref_yaw` | latest `ATT` at or before the row | latest `vehicle_attitude` (quaternion) |
//! | `gyro_*`, `acc_*` | mean of the `IMU` samples since the previous magnetometer sample | mean of `sensor_combined` likewise |
//! | `m1..mN` | latest `RCOU`, `(pwm - min) / (max - min)` clipped to 0..1, with `MOT_PWM_MIN/MAX` when both are set, else `RC3_MIN/MAX` | latest `actuator_motors` (`NaN` = stopped = 0), or `actuator_outputs` with `PWM_MAIN_MINn/MAXn` |
//! | `gnss`, `vel_*`, `lat_deg`, `lon_deg`, `alt_m` | `GPS` with `Status >= 3`: north and east from `Spd` and `GCrs`, down `VZ`; MSL altitude | `vehicle_gps_position` (or `sensor_gps`) with `fix_type >= 3` |
//! | `armed` | `EV` 10 (armed) / 11 (disarmed) | `actuator_armed` |
//! | `declination_rad` | `COMPASS_DEC` | `EKF2_MAG_DECL` |
//! | `date` | GPS week and time of week, less the leap seconds | `time_utc_usec` of the first fix |
//!
//! A `GPS` sample is new on the first row at or after it. Rows before the
//! first attitude or motor sample are dropped (the trace format requires
//! both).
//!
//! # Choices the log leaves open
//!
//! - **Compass**: by default the one the estimator used (ArduPilot:
//!   `COMPASS_PRIMARY`; PX4: `estimator_selector_status.mag_device_id`, else
//!   instance 0); [`ImportOptions::mag`] picks another (0-based: ArduPilot
//!   `MAG`, `MAG2`, `MAG3`; PX4 the `vehicle_magnetometer` instance).
//! - **Flight**: the whole log by default; [`ImportOptions::flight`] picks the
//!   K-th armed stretch (1-based) and [`ImportOptions::from_s`] /
//!   [`ImportOptions::to_s`] a window in log time (seconds since boot, as the
//!   `log_time_origin_s` metadata counts). Row times start at 0 on the first
//!   row kept.
//! - **Declination**: ArduPilot with `COMPASS_DEC = 0` and
//!   `COMPASS_AUTODEC = 1` set its declination at run time from its own table
//!   and did not log it; the trace then says so in `declination_source` and
//!   keeps 0 unless [`ImportOptions::declination_rad`] is given (from the World
//!   Magnetic Model at the first fix, for example).
//!
//! # Errors
//!
//! A log that cannot be read, or lacks what a trace needs, gives an
//! [`ImportError`] naming what is missing (`no ATT messages`, `no
//! vehicle_attitude topic`), never a panic. A log truncated in the middle of a
//! record keeps the rows before the cut; the trace says so in a `note`.
//!
//! The old PX4 sdlog2 format (`.px4log`) is not read: neither parser used here
//! knows it.

mod dataflash;
mod ulog;

use std::format;
use std::path::Path;
use std::string::{String, ToString};
use std::vec::Vec;

use crate::frame::Vec3;
use crate::host::trace::{Trace, TraceMeta, TraceRow};

/// Which PX4 topic gives the `mag_*` columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Px4Mag {
    /// `sensor_mag`: the raw sample, rotated to body FRD; the autopilot's
    /// correction goes in `ap_mag_*`. Falls back to `Calibrated`, with a note,
    /// when the log holds no `sensor_mag` of the chosen device.
    #[default]
    Raw,
    /// `vehicle_magnetometer`: PX4's calibrated field (`autopilot_cal_applied=1`).
    Calibrated,
}

/// What to import from a log. The default takes the whole log, the compass the
/// estimator used, and the log's own declination.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportOptions {
    /// Compass instance, 0-based (see the module docs); `None` = the estimator's.
    pub mag: Option<usize>,
    /// The K-th armed stretch of the log, 1-based; `None` = the whole log.
    pub flight: Option<usize>,
    /// Keep rows at or after this log time, s.
    pub from_s: Option<f64>,
    /// Keep rows at or before this log time, s.
    pub to_s: Option<f64>,
    /// Declination to write, rad, in place of the log's.
    pub declination_rad: Option<f64>,
    /// Number of motors, in place of what the log's frame says.
    pub motors: Option<usize>,
    /// PX4 only: which topic gives `mag_*`.
    pub px4_mag: Px4Mag,
}

/// Why a log could not be imported. Displays as the message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImportError {
    /// What is wrong, naming the file part, message or topic concerned.
    pub message: String,
}

impl ImportError {
    pub(crate) fn new(message: impl Into<String>) -> Self {
        Self {
            message: message.into(),
        }
    }
}

impl core::fmt::Display for ImportError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ImportError {}

/// The log formats this module reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFormat {
    /// PX4 ULog.
    Ulog,
    /// ArduPilot DataFlash binary log.
    DataFlash,
}

impl LogFormat {
    /// The format a file name's extension names (`.ulg`; `.bin`, any case),
    /// if any.
    pub fn from_path(path: impl AsRef<Path>) -> Option<Self> {
        let ext = path.as_ref().extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "ulg" => Some(Self::Ulog),
            "bin" => Some(Self::DataFlash),
            _ => None,
        }
    }
}

/// Reads a log file, its format chosen by the extension, into a trace.
pub fn import_file(path: impl AsRef<Path>, opts: &ImportOptions) -> Result<Trace, ImportError> {
    let path = path.as_ref();
    let shown = path.display();
    let format = LogFormat::from_path(path).ok_or_else(|| {
        ImportError::new(format!(
            "{shown}: not a log this tool reads (.ulg for PX4, .bin for ArduPilot; \
             the old PX4 .px4log format is not supported)"
        ))
    })?;
    let bytes = std::fs::read(path).map_err(|e| ImportError::new(format!("{shown}: {e}")))?;
    let mut trace = import_bytes(&bytes, format, opts)
        .map_err(|e| ImportError::new(format!("{shown}: {e}")))?;
    if let Some(name) = path.file_stem().and_then(|s| s.to_str()) {
        trace
            .meta
            .extra
            .insert(0, ("name".into(), name.to_string()));
    }
    if let Some(name) = path.file_name().and_then(|s| s.to_str()) {
        trace
            .meta
            .extra
            .insert(1, ("source".into(), name.to_string()));
    }
    Ok(trace)
}

/// Reads a log held in memory into a trace.
pub fn import_bytes(
    bytes: &[u8],
    format: LogFormat,
    opts: &ImportOptions,
) -> Result<Trace, ImportError> {
    // The parsers are not ours: should one of them panic on a corrupt file
    // despite its checks, the caller still gets an error, not a crash.
    let run = || match format {
        LogFormat::Ulog => ulog::read(bytes, opts),
        LogFormat::DataFlash => dataflash::read(bytes, opts),
    };
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)) {
        Ok(r) => r,
        Err(_) => Err(ImportError::new(
            "the log parser gave up on corrupt data (no trace could be made)",
        )),
    }
}

// ---------------------------------------------------------------------------
// What both formats reduce to: time-stamped streams, then rows.

/// One magnetometer sample: the raw field and the autopilot's correction of
/// it, gauss, body FRD.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MagSample {
    pub raw: Vec3,
    pub ap: Option<Vec3>,
}

/// One GNSS sample with a 3D fix.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GnssSample {
    pub vel_ned: [f32; 3],
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f32,
}

/// Attitude as Euler angles, rad.
#[derive(Clone, Copy, Debug)]
pub(crate) struct AttSample {
    pub roll: f32,
    pub pitch: f32,
    pub yaw: f32,
}

/// Everything a log gives, each stream in time order (log seconds).
#[derive(Default)]
pub(crate) struct Streams {
    pub mag: Vec<(f64, MagSample)>,
    pub att: Vec<(f64, AttSample)>,
    pub imu: Vec<(f64, Vec3, Vec3)>,
    pub motors: Vec<(f64, Vec<f32>)>,
    pub gnss: Vec<(f64, GnssSample)>,
    pub armed: Vec<(f64, bool)>,
}

impl Streams {
    fn sort(&mut self) {
        let by_t = |a: f64, b: f64| a.total_cmp(&b);
        self.mag.sort_by(|a, b| by_t(a.0, b.0));
        self.att.sort_by(|a, b| by_t(a.0, b.0));
        self.imu.sort_by(|a, b| by_t(a.0, b.0));
        self.motors.sort_by(|a, b| by_t(a.0, b.0));
        self.gnss.sort_by(|a, b| by_t(a.0, b.0));
        self.armed.sort_by(|a, b| by_t(a.0, b.0));
    }

    /// The armed stretches, (start, end) in log seconds; one still armed at
    /// the end of the log ends at its last magnetometer sample.
    pub fn flights(&self) -> Vec<(f64, f64)> {
        let end_of_log = self.mag.last().map_or(0.0, |m| m.0);
        let mut out = Vec::new();
        let mut start: Option<f64> = None;
        for &(t, armed) in &self.armed {
            match (armed, start) {
                (true, None) => start = Some(t),
                (false, Some(s)) => {
                    out.push((s, t));
                    start = None;
                }
                _ => {}
            }
        }
        if let Some(s) = start {
            out.push((s, end_of_log.max(s)));
        }
        out
    }
}

/// Index of the last element with time <= t, by binary search.
fn latest<T>(v: &[(f64, T)], t: f64) -> Option<usize> {
    let n = v.partition_point(|e| e.0 <= t);
    n.checked_sub(1)
}

/// The window of log time to keep, from the options and the flights.
fn window(streams: &Streams, opts: &ImportOptions) -> Result<(f64, f64), ImportError> {
    let mut lo = opts.from_s.unwrap_or(f64::NEG_INFINITY);
    let mut hi = opts.to_s.unwrap_or(f64::INFINITY);
    if let Some(k) = opts.flight {
        let flights = streams.flights();
        let (a, b) = k
            .checked_sub(1)
            .and_then(|i| flights.get(i).copied())
            .ok_or_else(|| {
                ImportError::new(format!(
                    "flight {k} asked for, the log has {} armed stretch(es){}",
                    flights.len(),
                    if streams.armed.is_empty() {
                        " (no arming state logged)"
                    } else {
                        ""
                    }
                ))
            })?;
        lo = lo.max(a);
        hi = hi.min(b);
    }
    if lo.is_nan() || hi.is_nan() || lo > hi {
        return Err(ImportError::new(format!(
            "empty time window: from {lo} s to {hi} s"
        )));
    }
    Ok((lo, hi))
}

/// Joins the streams into trace rows, one per magnetometer sample in the
/// window. Returns the rows and the log time of the first one.
pub(crate) fn assemble(
    mut streams: Streams,
    opts: &ImportOptions,
    n_motors: usize,
    meta: &mut TraceMeta,
) -> Result<Vec<TraceRow>, ImportError> {
    streams.sort();
    if streams.mag.is_empty() {
        return Err(ImportError::new("no magnetometer samples"));
    }
    if streams.att.is_empty() {
        return Err(ImportError::new("no attitude samples"));
    }
    if streams.motors.is_empty() {
        return Err(ImportError::new("no motor outputs"));
    }
    let flights = streams.flights();
    let listed: Vec<String> = flights
        .iter()
        .enumerate()
        .map(|(i, (a, b))| format!("{}:{a:.3}-{b:.3}", i + 1))
        .collect();
    meta.extra.push((
        "flights".into(),
        if listed.is_empty() {
            "none found (no arming state logged)".into()
        } else {
            format!("armed stretches, log s: {}", listed.join(" "))
        },
    ));
    let (lo, hi) = window(&streams, opts)?;
    let s = &streams;
    let mut rows = Vec::new();
    let mut origin: Option<f64> = None;
    let mut dropped = 0usize;
    for (i, &(t, mag)) in s.mag.iter().enumerate() {
        if t < lo || t > hi {
            continue;
        }
        // What arrived since the previous magnetometer sample belongs to this
        // row; on the first row kept, only what arrived inside the window.
        let prev_t = if i == 0 { t } else { s.mag[i - 1].0 };
        let prev_gnss_t = prev_t.max(lo);
        let (Some(a), Some(m)) = (latest(&s.att, t), latest(&s.motors, t)) else {
            dropped += 1;
            continue;
        };
        let att = s.att[a].1;
        let mut motors = s.motors[m].1.clone();
        motors.resize(n_motors, 0.0);
        // The IMU samples since the previous row, averaged; on a row with
        // none (the first), the latest one.
        let i_hi = s.imu.partition_point(|e| e.0 <= t);
        let i_lo = s.imu.partition_point(|e| e.0 <= prev_gnss_t);
        let i_lo = if i_lo < i_hi {
            i_lo
        } else {
            i_hi.saturating_sub(1)
        };
        let (gyro, acc) = if i_hi > i_lo {
            let n = (i_hi - i_lo) as f32;
            let (mut g, mut a) = (Vec3::ZERO, Vec3::ZERO);
            for e in &s.imu[i_lo..i_hi] {
                g += e.1;
                a += e.2;
            }
            (Some(g * (1.0 / n)), Some(a * (1.0 / n)))
        } else {
            (None, None)
        };
        // The newest GNSS sample in (prev_t, t], if any, is new on this row.
        let gnss = latest(&s.gnss, t)
            .filter(|&k| s.gnss[k].0 > prev_gnss_t)
            .map(|k| s.gnss[k].1);
        let armed = latest(&s.armed, t).map(|k| s.armed[k].1);
        let t0 = *origin.get_or_insert(t);
        rows.push(TraceRow {
            t_s: t - t0,
            mag_g: Some(mag.raw),
            roll_rad: att.roll,
            pitch_rad: att.pitch,
            gyro_rad_s: gyro,
            acc_m_s2: acc,
            motors,
            gnss: gnss.is_some(),
            vel_ned_m_s: gnss.map(|g| g.vel_ned),
            ref_yaw_rad: Some(att.yaw),
            lat_deg: gnss.map(|g| g.lat_deg),
            lon_deg: gnss.map(|g| g.lon_deg),
            alt_m: gnss.map(|g| g.alt_m),
            ap_mag_g: mag.ap,
            armed,
            ..TraceRow::default()
        });
    }
    let Some(t0) = origin else {
        return Err(ImportError::new(format!(
            "no magnetometer sample with attitude and motor outputs in the window \
             (log {:.3} s to {:.3} s)",
            s.mag.first().map_or(0.0, |m| m.0),
            s.mag.last().map_or(0.0, |m| m.0)
        )));
    };
    meta.extra
        .push(("log_time_origin_s".into(), format!("{t0:.6}")));
    meta.extra.push((
        "rows".into(),
        "one per new magnetometer sample (not per IMU tick)".into(),
    ));
    if dropped > 0 {
        meta.extra.push((
            "note_dropped".into(),
            format!("{dropped} magnetometer samples before the first attitude or motor sample"),
        ));
    }
    Ok(rows)
}

/// Builds the trace: the rows, and the metadata the format defines.
pub(crate) struct Header {
    pub declination_rad: f64,
    pub date: Option<(i32, u32, u32)>,
    pub hard_iron_g: Vec3,
    pub cal_applied: bool,
}

pub(crate) fn finish(
    mut meta: TraceMeta,
    rows: Vec<TraceRow>,
    h: Header,
    opts: &ImportOptions,
) -> Trace {
    meta.declination_rad = opts.declination_rad.unwrap_or(h.declination_rad);
    meta.motors = rows.first().map(|r| r.motors.len());
    if let Some((y, m, d)) = h.date {
        meta.extra
            .push(("date".into(), format!("{y:04}-{m:02}-{d:02}")));
    }
    meta.extra.push(("alt_reference".into(), "msl".into()));
    let hi = h.hard_iron_g;
    meta.extra.push((
        "autopilot_hard_iron_g".into(),
        format!("{:.5},{:.5},{:.5}", hi.x, hi.y, hi.z),
    ));
    meta.extra.push((
        "autopilot_cal_applied".into(),
        if h.cal_applied { "1" } else { "0" }.into(),
    ));
    meta.extra.push((
        "note_extra_columns".into(),
        "ref_yaw, ap_mag_*, armed are reference columns, never inputs".into(),
    ));
    Trace { meta, rows }
}

/// Civil date (year, month, day) of a count of days since 1970-01-01
/// (Howard Hinnant's algorithm).
pub(crate) fn civil_from_days(z: i64) -> (i32, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    ((if m <= 2 { y + 1 } else { y }) as i32, m, d)
}

/// An angle in rad wrapped to (-pi, pi], as the trace's yaw columns are.
pub(crate) fn wrap_rad(a: f64) -> f32 {
    crate::frame::wrap_pi(a as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(16_477), (2015, 2, 11));
        assert_eq!(civil_from_days(19_783), (2024, 3, 1));
    }

    #[test]
    fn formats_by_extension() {
        assert_eq!(LogFormat::from_path("a/b.ulg"), Some(LogFormat::Ulog));
        assert_eq!(LogFormat::from_path("x.BIN"), Some(LogFormat::DataFlash));
        assert_eq!(LogFormat::from_path("x.px4log"), None);
        assert_eq!(LogFormat::from_path("x"), None);
    }
}
