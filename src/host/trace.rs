//! The compass trace format, version 1 (host only, `std` feature).
//!
//! A trace is what a flight controller sees, one row per IMU tick, as CSV. The
//! simulator writes it, the host tools read it, and recorded flights are
//! converted to it, so that all three travel the same way. The full
//! specification is `trace-format.md`; this is the summary the code follows.
//!
//! # Layout
//!
//! ```text
//! # format=compass-trace-1          metadata lines, `# key=value`, first
//! # kind=flight
//! # declination_rad=0.05
//! # motors=6
//! # any_other_key=kept in TraceMeta::extra
//! # a line starting with `#` that is not `key=value` is a comment
//! t,mag_x,mag_y,mag_z,roll,pitch,m1,...,m6,gnss,vel_n,vel_e,vel_d,...   header
//! 0.005,0.21,-0.03,0.43,0.01,-0.02,0.5,...                              rows
//! ```
//!
//! - Comma separated, no quoting; `\n` line ends (`\r\n` is accepted too).
//!   Spaces around a field are ignored; blank lines are skipped, and so are
//!   `#` lines after the header (comments).
//! - Columns are found by name, in any order; unknown columns are ignored
//!   (but still counted: every row must have as many fields as the header).
//! - An empty field means "not available on this tick".
//!
//! | column(s) | required | [`TraceRow`] field |
//! |---|---|---|
//! | `t` | yes | `t_s` (`f64`) |
//! | `mag_x`, `mag_y`, `mag_z` | yes (the columns) | `mag_g`, body FRD, gauss; all three empty on a row with no compass sample |
//! | `roll`, `pitch` | yes | `roll_rad`, `pitch_rad` |
//! | `m1` ... `mN` | yes, N = 1..12, contiguous from `m1` | `motors` |
//! | `gyro_x/_y/_z`, `acc_x/_y/_z` | no | `gyro_rad_s`, `acc_m_s2` |
//! | `gnss` | no, `0` or `1` (empty = `0`) | `gnss` |
//! | `vel_n`, `vel_e`, `vel_d` | no | `vel_ned_m_s` |
//! | `fwd_only` | no, `0` or `1` (empty = not known) | `forward_only` |
//! | `supply_v` | no | `supply_v` (this crate's extension, see below) |
//! | `lat_deg`, `lon_deg`, `alt_m` | no, on GNSS rows | `lat_deg`, `lon_deg`, `alt_m` |
//! | `true_yaw`, `true_hard_iron_x/_y/_z`, `true_motor_x/_y/_z`, `ref_yaw`, `ap_mag_x/_y/_z`, `armed` | no | reference fields |
//! | `ref_yaw_gsf` | no | `ref_yaw_gsf_rad`: a recorded flight's own GNSS yaw estimate (this crate's extension, like `supply_v`), reference only |
//!
//! A 3-vector column group is `Some` on a row only when all three of its fields
//! are there; with one or two of them empty it is `None`.
//!
//! Metadata keys: `format` (must be `compass-trace-1` when present), `kind`
//! (`flight`, the default, or `motor-ramp`), `declination_rad` (true heading =
//! magnetic heading plus declination; default 0) and `motors`. Every other key is kept, in file
//! order, in [`TraceMeta::extra`]; `motors` is informative, and on reading
//! [`TraceMeta::motors`] is set to the number of motor columns (a `motors`
//! line that disagrees with the columns is a file error: one of them is wrong).
//!
//! # The `supply_v` extension
//!
//! Version 1 has no battery voltage, but the motor interference scales with
//! the motor current, which for a given command depends on the supply voltage.
//! This crate adds the optional column `supply_v` (volts, empty when not
//! measured). Readers of plain version 1 ignore it as an unknown column, so
//! the files stay version 1.
//!
//! # The `autopilot_soft_iron` key
//!
//! Beside `autopilot_hard_iron_g`, this crate's importer writes the recording
//! autopilot's ground-calibrated soft-iron matrix `W` (body FRD, the matrix
//! that multiplies the field less the offset, diagonal near 1) as
//! `autopilot_soft_iron=xx,yy,zz,xy,xz,yz`: ArduPilot's `COMPASS_DIA_X/Y/Z`
//! and `COMPASS_ODI_X/Y/Z`; PX4's `CAL_MAGn_XSCALE/YSCALE/ZSCALE` and
//! `XODIAG/YODIAG/ZODIAG` turned to body axes (`R S R^T`); the identity where
//! the logged field is calibrated already. A yardstick for the one learned
//! in flight, never an input: [`TraceMeta::autopilot_soft_iron`] reads it,
//! and readers that do not know it ignore it as any unknown key.
//!
//! # Errors
//!
//! Bad **data** is not a file error: `nan`, `inf`, `-inf` (any case, as Rust
//! parses them), times that repeat or go backwards and absurd values are read
//! as they are and passed on to the pipeline, which must reject them. Bad
//! **files** give a [`TraceError`] naming the 1-based line and, where there is
//! one, the column:
//!
//! - a required column missing from the header, or a column named twice;
//! - motor columns that do not run `m1..mN` without a gap, or more than 12;
//! - a row with a different number of fields from the header;
//! - a field that is not a number, or a required field that is empty;
//! - `gnss` or `fwd_only` other than `0`, `1` or empty;
//! - a metadata value that cannot be read (`kind`, `declination_rad`,
//!   `motors`), or a `format` other than `compass-trace-1`;
//! - text that is not UTF-8, or no header line at all.
//!
//! An I/O error (a file that cannot be opened, a read that fails) is reported
//! with line 0 and no column; [`TraceError::is_io`] tells it apart.
//!
//! # Writing
//!
//! [`write_trace`] writes `format`, `kind`, `declination_rad`, `motors`, then
//! the extra keys, the header and the rows. Optional columns are written only
//! when some row has them (an empty field where a row lacks them; the `gnss`
//! column goes with the velocity columns). Numbers are written with Rust's
//! shortest round-trip formatting, so reading a written trace gives back the
//! identical `f32`/`f64` values: write then read is exact (a NaN comes back a
//! NaN, though not necessarily with the same payload bits). The writer refuses
//! (with [`std::io::ErrorKind::InvalidInput`]) a trace it could not read back
//! as written: rows with differing motor counts, zero or more than 12 motors,
//! or extra metadata that would not survive the trip.

use std::borrow::ToOwned;
use std::fmt;
use std::format;
use std::fs::File;
use std::io::{self, BufRead, BufReader, BufWriter, Write};
use std::path::Path;
use std::string::{String, ToString};
use std::vec::Vec;

use crate::frame::Vec3;

/// The value of the `format` key this module reads and writes.
pub const FORMAT: &str = "compass-trace-1";

/// The largest number of motor columns (`m1..m12`).
pub const MAX_MOTORS: usize = 12;

/// What a trace records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TraceKind {
    /// A flight (the default when the `kind` key is absent).
    #[default]
    Flight,
    /// A ground test: vehicle still and level, motors ramped one at a time.
    MotorRamp,
}

impl TraceKind {
    /// The value of the `kind` key: `flight` or `motor-ramp`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Flight => "flight",
            Self::MotorRamp => "motor-ramp",
        }
    }

    /// The kind a `kind` value names, if any.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "flight" => Some(Self::Flight),
            "motor-ramp" => Some(Self::MotorRamp),
            _ => None,
        }
    }
}

/// The metadata lines of a trace (`# key=value`).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct TraceMeta {
    /// `kind`.
    pub kind: TraceKind,
    /// `declination_rad`: true = magnetic + declination. Default 0.
    pub declination_rad: f64,
    /// `motors`, informative.
    pub motors: Option<usize>,
    /// Every other `key=value` pair, in file order (written back as they are).
    pub extra: Vec<(String, String)>,
}

/// One row: one IMU tick.
///
/// Optional columns are `None` when the column is absent or the field empty.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct TraceRow {
    /// `t`, s, monotonic from any origin.
    pub t_s: f64,
    /// `mag_x`, `mag_y`, `mag_z`: raw field, body FRD, gauss; `None` on a
    /// row with no new compass sample (all three empty).
    pub mag_g: Option<Vec3>,
    /// `roll`, rad.
    pub roll_rad: f32,
    /// `pitch`, rad.
    pub pitch_rad: f32,
    /// `gyro_x..z`, body FRD, rad/s.
    pub gyro_rad_s: Option<Vec3>,
    /// `acc_x..z`, body FRD specific force, m/s^2.
    pub acc_m_s2: Option<Vec3>,
    /// `m1..mN`, normalised motor commands.
    pub motors: Vec<f32>,
    /// `gnss`: a new GNSS velocity sample arrived on this tick.
    pub gnss: bool,
    /// `vel_n`, `vel_e`, `vel_d`, m/s (NED).
    pub vel_ned_m_s: Option<[f32; 3]>,
    /// `fwd_only`: `Some` only when the column is present and the field not empty.
    pub forward_only: Option<bool>,
    /// `supply_v`: battery voltage, V. A column this crate adds to format 1
    /// (unknown columns are ignored by other readers).
    pub supply_v: Option<f32>,
    /// `true_yaw`, rad (reference only).
    pub true_yaw_rad: Option<f32>,
    /// `true_hard_iron_x..z`, gauss (reference only).
    pub true_hard_iron_g: Option<Vec3>,
    /// `true_motor_x..z`, gauss (reference only).
    pub true_motor_g: Option<Vec3>,
    /// `ref_yaw`, rad (reference only).
    pub ref_yaw_rad: Option<f32>,
    /// `lat_deg`, WGS-84 degrees, on GNSS rows.
    pub lat_deg: Option<f64>,
    /// `lon_deg`, WGS-84 degrees, on GNSS rows.
    pub lon_deg: Option<f64>,
    /// `alt_m`, m (reference in the `alt_reference` metadata), on GNSS rows.
    pub alt_m: Option<f32>,
    /// `ap_mag_x..z`: the field as the recording autopilot corrected it with
    /// its own ground calibration, body FRD, gauss (reference only).
    pub ap_mag_g: Option<Vec3>,
    /// `armed`: the recording autopilot's armed state, when logged
    /// (reference only).
    pub armed: Option<bool>,
    /// `ref_yaw_gsf`: the recording autopilot's own yaw from GNSS velocity
    /// and the IMU (its Gaussian-sum filter, PX4's `yaw_estimator_status`),
    /// rad, where it was logged and valid (reference only).
    pub ref_yaw_gsf_rad: Option<f32>,
}

impl TraceRow {
    /// The GNSS position this row carries: latitude and longitude, degrees,
    /// and the altitude, m, when all three are there.
    pub fn position(&self) -> Option<(f64, f64, f32)> {
        Some((self.lat_deg?, self.lon_deg?, self.alt_m?))
    }

    /// The GNSS velocity this row carries: only on a row flagged `gnss` that
    /// has all three velocity fields.
    pub fn gnss_velocity(&self) -> Option<crate::yaw_bias::GnssVelocity> {
        if !self.gnss {
            return None;
        }
        self.vel_ned_m_s.map(|v| crate::yaw_bias::GnssVelocity {
            north_m_s: v[0],
            east_m_s: v[1],
            down_m_s: Some(v[2]),
            speed_accuracy_m_s: None,
        })
    }
}

impl TraceMeta {
    /// The value of an extra metadata key, as written.
    pub fn value(&self, key: &str) -> Option<&str> {
        self.extra
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// `date`: the UTC date of the flight as (year, month, day), when present
    /// and of the form `YYYY-MM-DD`.
    pub fn date(&self) -> Option<(i32, u8, u8)> {
        let mut it = self.value("date")?.trim().splitn(3, '-');
        let y = it.next()?.parse().ok()?;
        let m = it.next()?.parse().ok()?;
        let d = it.next()?.parse().ok()?;
        ((1..=12).contains(&m) && (1..=31).contains(&d)).then_some((y, m, d))
    }

    /// `autopilot_hard_iron_g`: the hard iron, body FRD, gauss, that the
    /// recording autopilot's own ground calibration implies (a yardstick,
    /// never an input).
    pub fn autopilot_hard_iron_g(&self) -> Option<Vec3> {
        let v: Vec<f32> = self
            .value("autopilot_hard_iron_g")?
            .split(',')
            .map(|x| x.trim().parse().ok())
            .collect::<Option<_>>()?;
        match v.as_slice() {
            [x, y, z] => Some(Vec3::new(*x, *y, *z)),
            _ => None,
        }
    }
}

impl TraceMeta {
    /// `autopilot_soft_iron`: the soft-iron matrix `W` of the recording
    /// autopilot's ground calibration, body FRD, as `xx,yy,zz,xy,xz,yz` (a
    /// yardstick for the one learned in flight, never an input); `None` when
    /// absent or not six numbers.
    pub fn autopilot_soft_iron(&self) -> Option<crate::soft_iron::SoftIron> {
        let v: Vec<f32> = self
            .value("autopilot_soft_iron")?
            .split(',')
            .map(|x| x.trim().parse().ok())
            .collect::<Option<_>>()?;
        let a: [f32; 6] = v.try_into().ok()?;
        a.iter()
            .all(|x| x.is_finite())
            .then(|| crate::soft_iron::SoftIron::from_array(a))
    }
}

/// A whole trace.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Trace {
    /// Metadata lines.
    pub meta: TraceMeta,
    /// Data rows, in file order.
    pub rows: Vec<TraceRow>,
}

/// Why a trace could not be read.
///
/// Displays as `line 12, column mag_x: not a number: "abc"`, or without the
/// column part when the error is not about one column.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TraceError {
    /// 1-based line of the file; 0 for an I/O error (see [`TraceError::is_io`]).
    pub line: usize,
    /// The column concerned, by its header name, when there is one.
    pub column: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl TraceError {
    fn at(line: usize, column: Option<&str>, message: impl Into<String>) -> Self {
        Self {
            line,
            column: column.map(ToOwned::to_owned),
            message: message.into(),
        }
    }

    fn io(context: &str, e: &io::Error) -> Self {
        Self::at(0, None, format!("{context}: {e}"))
    }

    /// `true` when the file could not be opened or read, rather than read and found wrong.
    pub fn is_io(&self) -> bool {
        self.line == 0
    }
}

impl fmt::Display for TraceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_io() {
            return write!(f, "I/O error: {}", self.message);
        }
        write!(f, "line {}", self.line)?;
        if let Some(c) = &self.column {
            write!(f, ", column {c}")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for TraceError {}

/// Reads a trace file. See [`read_trace`].
pub fn read_trace_file(path: impl AsRef<Path>) -> Result<Trace, TraceError> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| TraceError::io(&path.display().to_string(), &e))?;
    read_trace(BufReader::new(file))
}

/// Writes a trace to a file (created or truncated). See [`write_trace`].
pub fn write_trace_file(path: impl AsRef<Path>, trace: &Trace) -> io::Result<()> {
    let mut w = BufWriter::new(File::create(path)?);
    write_trace(&mut w, trace)?;
    w.flush()
}

// ---------------------------------------------------------------------------
// Reading

/// Where each known column sits in a row, found from the header.
#[derive(Default)]
struct Columns {
    count: usize,
    t: usize,
    mag: [usize; 3],
    roll: usize,
    pitch: usize,
    motors: Vec<usize>,
    gyro: [Option<usize>; 3],
    acc: [Option<usize>; 3],
    gnss: Option<usize>,
    vel: [Option<usize>; 3],
    forward_only: Option<usize>,
    supply_v: Option<usize>,
    true_yaw: Option<usize>,
    true_hard_iron: [Option<usize>; 3],
    true_motor: [Option<usize>; 3],
    ref_yaw: Option<usize>,
    lat: Option<usize>,
    lon: Option<usize>,
    alt: Option<usize>,
    ap_mag: [Option<usize>; 3],
    armed: Option<usize>,
    ref_yaw_gsf: Option<usize>,
}

/// `Some(k)` for a motor column name `mK`: `m` then decimal digits.
/// `Err` for such a name that cannot be a motor (`m0`, `m01`, too large).
fn motor_number(name: &str) -> Option<Result<usize, ()>> {
    let digits = name.strip_prefix('m')?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if digits.starts_with('0') {
        return Some(Err(()));
    }
    Some(digits.parse::<usize>().map_err(|_| ()))
}

impl Columns {
    fn from_header(line_no: usize, names: &[&str]) -> Result<Self, TraceError> {
        for (i, a) in names.iter().enumerate() {
            if a.is_empty() {
                return Err(TraceError::at(
                    line_no,
                    None,
                    format!("header field {} is empty", i + 1),
                ));
            }
            if names.iter().skip(i + 1).any(|b| b == a) {
                return Err(TraceError::at(line_no, Some(a), "column named twice"));
            }
        }
        let find = |name: &str| names.iter().position(|n| *n == name);
        let need = |name: &str| {
            find(name).ok_or_else(|| TraceError::at(line_no, Some(name), "required column missing"))
        };
        let group =
            |prefix: &str, suffixes: [&str; 3]| suffixes.map(|s| find(&format!("{prefix}{s}")));

        let t = need("t")?;
        let mag = [need("mag_x")?, need("mag_y")?, need("mag_z")?];
        let roll = need("roll")?;
        let pitch = need("pitch")?;

        // Motor columns: every `mK`, then check they are exactly m1..mN.
        let mut found: Vec<(usize, usize)> = Vec::new();
        for (i, name) in names.iter().enumerate() {
            match motor_number(name) {
                None => {}
                Some(Ok(k)) if (1..=MAX_MOTORS).contains(&k) => found.push((k, i)),
                Some(Ok(_)) => {
                    return Err(TraceError::at(
                        line_no,
                        Some(name),
                        format!("more than {MAX_MOTORS} motor columns"),
                    ));
                }
                Some(Err(())) => {
                    return Err(TraceError::at(
                        line_no,
                        Some(name),
                        format!("motor columns must be named m1..m{MAX_MOTORS}"),
                    ));
                }
            }
        }
        found.sort_unstable();
        let n = found.len();
        if n == 0 {
            return Err(TraceError::at(
                line_no,
                Some("m1"),
                "required column missing",
            ));
        }
        // Names are unique, so the sorted numbers are 1..=n exactly when the
        // largest is n; otherwise the first gap is the missing column.
        if let Some(gap) = (1..=n).zip(&found).find(|(k, (m, _))| k != m) {
            return Err(TraceError::at(
                line_no,
                Some(&format!("m{}", gap.0)),
                "motor columns are not contiguous from m1: this one is missing",
            ));
        }

        Ok(Self {
            count: names.len(),
            t,
            mag,
            roll,
            pitch,
            motors: found.into_iter().map(|(_, i)| i).collect(),
            gyro: group("gyro_", ["x", "y", "z"]),
            acc: group("acc_", ["x", "y", "z"]),
            gnss: find("gnss"),
            vel: group("vel_", ["n", "e", "d"]),
            forward_only: find("fwd_only"),
            supply_v: find("supply_v"),
            true_yaw: find("true_yaw"),
            true_hard_iron: group("true_hard_iron_", ["x", "y", "z"]),
            true_motor: group("true_motor_", ["x", "y", "z"]),
            ref_yaw: find("ref_yaw"),
            lat: find("lat_deg"),
            lon: find("lon_deg"),
            alt: find("alt_m"),
            ap_mag: group("ap_mag_", ["x", "y", "z"]),
            armed: find("armed"),
            ref_yaw_gsf: find("ref_yaw_gsf"),
        })
    }
}

/// One data row being parsed: its fields and the header, for error messages.
struct RowFields<'a> {
    line: usize,
    fields: &'a [&'a str],
    names: &'a [String],
}

impl RowFields<'_> {
    fn err(&self, i: usize, message: impl Into<String>) -> TraceError {
        TraceError::at(self.line, self.names.get(i).map(String::as_str), message)
    }

    fn raw(&self, i: usize) -> &str {
        self.fields.get(i).copied().unwrap_or("")
    }

    fn opt<T: core::str::FromStr>(&self, i: Option<usize>) -> Result<Option<T>, TraceError> {
        let Some(i) = i else { return Ok(None) };
        let s = self.raw(i);
        if s.is_empty() {
            return Ok(None);
        }
        s.parse::<T>()
            .map(Some)
            .map_err(|_| self.err(i, format!("not a number: \"{s}\"")))
    }

    fn req<T: core::str::FromStr>(&self, i: usize) -> Result<T, TraceError> {
        self.opt(Some(i))?
            .ok_or_else(|| self.err(i, "required field is empty"))
    }

    fn flag(&self, i: Option<usize>) -> Result<Option<bool>, TraceError> {
        let Some(i) = i else { return Ok(None) };
        match self.raw(i) {
            "" => Ok(None),
            "0" => Ok(Some(false)),
            "1" => Ok(Some(true)),
            s => Err(self.err(i, format!("must be 0 or 1: \"{s}\""))),
        }
    }

    /// Parses all three (so that a bad one is reported), `Some` when all are there.
    fn vec3(&self, cols: [Option<usize>; 3]) -> Result<Option<[f32; 3]>, TraceError> {
        let [a, b, c] = cols;
        Ok(match (self.opt(a)?, self.opt(b)?, self.opt(c)?) {
            (Some(x), Some(y), Some(z)) => Some([x, y, z]),
            _ => None,
        })
    }

    fn parse(&self, c: &Columns) -> Result<TraceRow, TraceError> {
        let [mx, my, mz] = c.mag;
        let motors = c
            .motors
            .iter()
            .map(|&i| self.req::<f32>(i))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(TraceRow {
            t_s: self.req(c.t)?,
            mag_g: match (
                self.opt(Some(mx))?,
                self.opt(Some(my))?,
                self.opt(Some(mz))?,
            ) {
                (Some(x), Some(y), Some(z)) => Some(Vec3::new(x, y, z)),
                (None, None, None) => None,
                (x, y, _) => {
                    let empty = if x.is_none() {
                        mx
                    } else if y.is_none() {
                        my
                    } else {
                        mz
                    };
                    return Err(self.err(
                        empty,
                        "required field is empty (mag_x, mag_y and mag_z are all present or all empty)",
                    ));
                }
            },
            roll_rad: self.req(c.roll)?,
            pitch_rad: self.req(c.pitch)?,
            gyro_rad_s: self.vec3(c.gyro)?.map(Vec3::from_array),
            acc_m_s2: self.vec3(c.acc)?.map(Vec3::from_array),
            motors,
            gnss: self.flag(c.gnss)?.unwrap_or(false),
            vel_ned_m_s: self.vec3(c.vel)?,
            forward_only: self.flag(c.forward_only)?,
            supply_v: self.opt(c.supply_v)?,
            true_yaw_rad: self.opt(c.true_yaw)?,
            true_hard_iron_g: self.vec3(c.true_hard_iron)?.map(Vec3::from_array),
            true_motor_g: self.vec3(c.true_motor)?.map(Vec3::from_array),
            ref_yaw_rad: self.opt(c.ref_yaw)?,
            lat_deg: self.opt(c.lat)?,
            lon_deg: self.opt(c.lon)?,
            alt_m: self.opt(c.alt)?,
            ap_mag_g: self.vec3(c.ap_mag)?.map(Vec3::from_array),
            armed: self.flag(c.armed)?,
            ref_yaw_gsf_rad: self.opt(c.ref_yaw_gsf)?,
        })
    }
}

/// `Some((key, value))` for a metadata line `# key=value`: a key with no
/// spaces, the value taken as it is (it may contain `=` and spaces).
fn metadata(line: &str) -> Option<(&str, &str)> {
    let body = line.strip_prefix('#')?.trim_start_matches([' ', '\t']);
    let (key, value) = body.split_once('=')?;
    if key.is_empty() || key.contains(char::is_whitespace) {
        return None;
    }
    Some((key, value))
}

fn apply_metadata(
    meta: &mut TraceMeta,
    declared_motors: &mut Option<(usize, usize)>,
    line_no: usize,
    key: &str,
    value: &str,
) -> Result<(), TraceError> {
    let bad = |what: &str| {
        TraceError::at(
            line_no,
            None,
            format!("metadata {key}: {what}: \"{value}\""),
        )
    };
    match key {
        "format" => {
            if value != FORMAT {
                return Err(bad(&format!(
                    "unsupported format (this reader reads {FORMAT})"
                )));
            }
        }
        "kind" => meta.kind = TraceKind::from_name(value).ok_or_else(|| bad("unknown kind"))?,
        "declination_rad" => {
            meta.declination_rad = value.trim().parse().map_err(|_| bad("not a number"))?;
        }
        "motors" => {
            let n = value.trim().parse().map_err(|_| bad("not a motor count"))?;
            *declared_motors = Some((n, line_no));
        }
        _ => meta.extra.push((key.to_owned(), value.to_owned())),
    }
    Ok(())
}

/// Reads a trace in format version 1 (see the module docs for the rules and
/// the errors).
pub fn read_trace<R: BufRead>(mut r: R) -> Result<Trace, TraceError> {
    let mut trace = Trace::default();
    let mut declared_motors: Option<(usize, usize)> = None;
    let mut header: Option<(Vec<String>, Columns)> = None;
    let mut buf = Vec::new();
    let mut line_no = 0usize;
    loop {
        buf.clear();
        let n = r
            .read_until(b'\n', &mut buf)
            .map_err(|e| TraceError::io(&format!("reading line {}", line_no + 1), &e))?;
        if n == 0 {
            break;
        }
        line_no += 1;
        let text = core::str::from_utf8(&buf)
            .map_err(|_| TraceError::at(line_no, None, "not UTF-8 text"))?;
        let line = text.strip_suffix('\n').unwrap_or(text);
        let line = line.strip_suffix('\r').unwrap_or(line);
        if line.trim().is_empty() {
            continue;
        }
        match &header {
            None => {
                if line.starts_with('#') {
                    if let Some((key, value)) = metadata(line) {
                        apply_metadata(&mut trace.meta, &mut declared_motors, line_no, key, value)?;
                    }
                    continue;
                }
                let names: Vec<&str> = line.split(',').map(str::trim).collect();
                let columns = Columns::from_header(line_no, &names)?;
                let n = columns.motors.len();
                if let Some((declared, at)) = declared_motors
                    && declared != n
                {
                    return Err(TraceError::at(
                        at,
                        None,
                        format!("metadata motors={declared} but the header has {n} motor columns"),
                    ));
                }
                trace.meta.motors = Some(n);
                header = Some((names.into_iter().map(ToOwned::to_owned).collect(), columns));
            }
            Some((names, columns)) => {
                if line.starts_with('#') {
                    continue;
                }
                let fields: Vec<&str> = line.split(',').map(str::trim).collect();
                if fields.len() != columns.count {
                    return Err(TraceError::at(
                        line_no,
                        None,
                        format!(
                            "row has {} fields, the header has {}",
                            fields.len(),
                            columns.count
                        ),
                    ));
                }
                let row = RowFields {
                    line: line_no,
                    fields: &fields,
                    names,
                };
                trace.rows.push(row.parse(columns)?);
            }
        }
    }
    if header.is_none() {
        return Err(TraceError::at(line_no + 1, None, "no header line"));
    }
    Ok(trace)
}

// ---------------------------------------------------------------------------
// Writing

fn invalid(msg: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, msg)
}

/// A field that may be missing on a row: the number, or nothing.
fn opt_field<T: fmt::Display>(out: &mut String, v: Option<T>) {
    out.push(',');
    if let Some(v) = v {
        out.push_str(&v.to_string());
    }
}

fn opt_group(out: &mut String, v: Option<[f32; 3]>) {
    for i in 0..3 {
        opt_field(out, v.and_then(|a| a.get(i).copied()));
    }
}

/// Which optional column groups to write: those some row has.
struct Present {
    gyro: bool,
    acc: bool,
    gnss: bool,
    forward_only: bool,
    supply_v: bool,
    true_yaw: bool,
    true_hard_iron: bool,
    true_motor: bool,
    ref_yaw: bool,
    position: bool,
    ap_mag: bool,
    armed: bool,
    ref_yaw_gsf: bool,
}

impl Present {
    fn of(rows: &[TraceRow]) -> Self {
        let any = |f: fn(&TraceRow) -> bool| rows.iter().any(f);
        Self {
            gyro: any(|r| r.gyro_rad_s.is_some()),
            acc: any(|r| r.acc_m_s2.is_some()),
            gnss: any(|r| r.gnss || r.vel_ned_m_s.is_some()),
            forward_only: any(|r| r.forward_only.is_some()),
            supply_v: any(|r| r.supply_v.is_some()),
            true_yaw: any(|r| r.true_yaw_rad.is_some()),
            true_hard_iron: any(|r| r.true_hard_iron_g.is_some()),
            true_motor: any(|r| r.true_motor_g.is_some()),
            ref_yaw: any(|r| r.ref_yaw_rad.is_some()),
            position: any(|r| r.lat_deg.is_some() || r.lon_deg.is_some() || r.alt_m.is_some()),
            ap_mag: any(|r| r.ap_mag_g.is_some()),
            armed: any(|r| r.armed.is_some()),
            ref_yaw_gsf: any(|r| r.ref_yaw_gsf_rad.is_some()),
        }
    }
}

fn check_extra(key: &str, value: &str) -> io::Result<()> {
    let reserved = ["format", "kind", "declination_rad", "motors"];
    if key.is_empty()
        || key.contains(char::is_whitespace)
        || key.contains('=')
        || reserved.contains(&key)
    {
        return Err(invalid(format!(
            "metadata key {key:?} cannot be written as an extra"
        )));
    }
    if value.contains(['\n', '\r']) {
        return Err(invalid(format!("metadata {key}: value holds a line break")));
    }
    Ok(())
}

/// Writes a trace in format version 1 (see the module docs).
///
/// `motors=N` is written from the rows' motor count (from [`TraceMeta::motors`]
/// when there are no rows). Fails with [`io::ErrorKind::InvalidInput`], before
/// writing anything, for a trace that could not be read back as written.
pub fn write_trace<W: Write>(mut w: W, trace: &Trace) -> io::Result<()> {
    let rows = &trace.rows;
    let n = match rows.first() {
        Some(r) => r.motors.len(),
        None => trace.meta.motors.unwrap_or(0),
    };
    if !(1..=MAX_MOTORS).contains(&n) {
        return Err(invalid(format!(
            "{n} motors: a trace has 1 to {MAX_MOTORS}"
        )));
    }
    if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.motors.len() != n) {
        return Err(invalid(format!(
            "row {i} has {} motors, row 0 has {n}",
            r.motors.len()
        )));
    }
    for (k, v) in &trace.meta.extra {
        check_extra(k, v)?;
    }

    let m = &trace.meta;
    writeln!(w, "# format={FORMAT}")?;
    writeln!(w, "# kind={}", m.kind.as_str())?;
    writeln!(w, "# declination_rad={}", m.declination_rad)?;
    writeln!(w, "# motors={n}")?;
    for (k, v) in &m.extra {
        writeln!(w, "# {k}={v}")?;
    }

    let p = Present::of(rows);
    let mut line = String::from("t,mag_x,mag_y,mag_z,roll,pitch");
    let names = |line: &mut String, on: bool, names: &[&str]| {
        if on {
            for name in names {
                line.push(',');
                line.push_str(name);
            }
        }
    };
    names(&mut line, p.gyro, &["gyro_x", "gyro_y", "gyro_z"]);
    names(&mut line, p.acc, &["acc_x", "acc_y", "acc_z"]);
    for k in 1..=n {
        line.push_str(&format!(",m{k}"));
    }
    names(&mut line, p.gnss, &["gnss", "vel_n", "vel_e", "vel_d"]);
    names(&mut line, p.forward_only, &["fwd_only"]);
    names(&mut line, p.supply_v, &["supply_v"]);
    names(&mut line, p.true_yaw, &["true_yaw"]);
    names(
        &mut line,
        p.true_hard_iron,
        &["true_hard_iron_x", "true_hard_iron_y", "true_hard_iron_z"],
    );
    names(
        &mut line,
        p.true_motor,
        &["true_motor_x", "true_motor_y", "true_motor_z"],
    );
    names(&mut line, p.ref_yaw, &["ref_yaw"]);
    names(&mut line, p.position, &["lat_deg", "lon_deg", "alt_m"]);
    names(&mut line, p.ap_mag, &["ap_mag_x", "ap_mag_y", "ap_mag_z"]);
    names(&mut line, p.armed, &["armed"]);
    names(&mut line, p.ref_yaw_gsf, &["ref_yaw_gsf"]);
    writeln!(w, "{line}")?;

    for r in rows {
        line.clear();
        line.push_str(&format!("{}", r.t_s));
        opt_group(&mut line, r.mag_g.map(Vec3::to_array));
        line.push_str(&format!(",{},{}", r.roll_rad, r.pitch_rad));
        if p.gyro {
            opt_group(&mut line, r.gyro_rad_s.map(Vec3::to_array));
        }
        if p.acc {
            opt_group(&mut line, r.acc_m_s2.map(Vec3::to_array));
        }
        for v in &r.motors {
            line.push_str(&format!(",{v}"));
        }
        if p.gnss {
            line.push_str(if r.gnss { ",1" } else { ",0" });
            opt_group(&mut line, r.vel_ned_m_s);
        }
        if p.forward_only {
            opt_field(&mut line, r.forward_only.map(u8::from));
        }
        if p.supply_v {
            opt_field(&mut line, r.supply_v);
        }
        if p.true_yaw {
            opt_field(&mut line, r.true_yaw_rad);
        }
        if p.true_hard_iron {
            opt_group(&mut line, r.true_hard_iron_g.map(Vec3::to_array));
        }
        if p.true_motor {
            opt_group(&mut line, r.true_motor_g.map(Vec3::to_array));
        }
        if p.ref_yaw {
            opt_field(&mut line, r.ref_yaw_rad);
        }
        if p.position {
            opt_field(&mut line, r.lat_deg);
            opt_field(&mut line, r.lon_deg);
            opt_field(&mut line, r.alt_m);
        }
        if p.ap_mag {
            opt_group(&mut line, r.ap_mag_g.map(Vec3::to_array));
        }
        if p.armed {
            opt_field(&mut line, r.armed.map(u8::from));
        }
        if p.ref_yaw_gsf {
            opt_field(&mut line, r.ref_yaw_gsf_rad);
        }
        writeln!(w, "{line}")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(s: &str) -> Result<Trace, TraceError> {
        read_trace(s.as_bytes())
    }

    #[test]
    fn motor_names() {
        assert_eq!(motor_number("m1"), Some(Ok(1)));
        assert_eq!(motor_number("m12"), Some(Ok(12)));
        assert_eq!(motor_number("m0"), Some(Err(())));
        assert_eq!(motor_number("m01"), Some(Err(())));
        assert_eq!(motor_number("m"), None);
        assert_eq!(motor_number("mag_x"), None);
        assert_eq!(motor_number("m1x"), None);
        assert_eq!(motor_number("m99999999999999999999999"), Some(Err(())));
    }

    #[test]
    fn metadata_lines() {
        assert_eq!(metadata("# a=b"), Some(("a", "b")));
        assert_eq!(metadata("#a=b=c d"), Some(("a", "b=c d")));
        assert_eq!(
            metadata("# rows=one per sample"),
            Some(("rows", "one per sample"))
        );
        assert_eq!(metadata("# just a comment"), None);
        assert_eq!(metadata("# two words=x"), None);
        assert_eq!(metadata("# =x"), None);
    }

    #[test]
    fn smallest_trace() {
        let t = read("t,mag_x,mag_y,mag_z,roll,pitch,m1\n0,1,2,3,0.1,0.2,0.5\n").unwrap();
        assert_eq!(t.meta.motors, Some(1));
        assert_eq!(t.rows.len(), 1);
        let r = &t.rows[0];
        assert_eq!(r.mag_g, Some(Vec3::new(1.0, 2.0, 3.0)));
        assert_eq!(r.motors, [0.5]);
        assert!(!r.gnss);
        assert_eq!(r.forward_only, None);
    }

    #[test]
    fn error_display() {
        let e = TraceError::at(12, Some("mag_x"), "not a number: \"abc\"");
        assert_eq!(
            e.to_string(),
            "line 12, column mag_x: not a number: \"abc\""
        );
        let e = TraceError::at(3, None, "row has 2 fields, the header has 7");
        assert_eq!(e.to_string(), "line 3: row has 2 fields, the header has 7");
        assert!(!e.is_io());
    }

    #[test]
    fn writer_refuses_what_it_could_not_read_back() {
        let mut t = Trace::default();
        assert!(write_trace(Vec::new(), &t).is_err());
        t.rows.push(TraceRow {
            motors: std::vec![0.1; 4],
            ..TraceRow::default()
        });
        assert!(write_trace(Vec::new(), &t).is_ok());
        t.rows.push(TraceRow {
            motors: std::vec![0.1; 3],
            ..TraceRow::default()
        });
        assert!(write_trace(Vec::new(), &t).is_err());
        t.rows.pop();
        t.meta.extra.push(("kind".into(), "x".into()));
        assert!(write_trace(Vec::new(), &t).is_err());
    }
}
