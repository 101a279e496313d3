//! Autopilot logs read straight into compass traces (host only, `import`
//! feature): PX4 ULog (`.ulg`) and ArduPilot DataFlash (`.bin`, `.BIN`).
//!
//! The result is a [`Trace`] as `../shared/trace-format.md` describes it, one
//! row per new magnetometer sample, ready for [`crate::host::replay::replay`] or for
//! [`crate::host::trace::write_trace`]. The metadata lines say where every column
//! came from (`mag_source`, `motor_source`, `ref_yaw_source`, `gnss_source`,
//! `declination_source`), which compasses and flights the log holds
//! (`compasses`, `flights`), which were chosen (`flight_taken`), what was
//! dropped as implausible (`dropped_implausible`) and what was wrong with the
//! file (`note_*`). [`read_log`] gives the same as data ([`ImportReport`]),
//! for a tool to print.
//!
//! Both readers are this module's own: they resynchronise after damage, say
//! at which byte it was, and never panic on any input.
//!
//! # What each column is
//!
//! | column | ArduPilot DataFlash | PX4 ULog |
//! |---|---|---|
//! | `mag_*` | `MAG`/`MAG2`/`MAG3` (`MAG` with instance `I` on 4.1 and later) with the logged calibration undone: `raw = inv(M) (Mag - MOfs) - Ofs`, divided by `COMPASS_SCALE` where set, mG / 1000. `M` is the soft-iron matrix from `COMPASS_DIA*`/`COMPASS_ODI*`; `Ofs` the message's `OfsX/Y/Z`; `MOfs` its `MOfsX/Y/Z` (`MOX/MOY/MOZ` on 4.x). Already body FRD (the orientation is applied before logging). | [`Px4Mag::Raw`] (default): `sensor_mag` (`x`, `y`, `z`) of the chosen device, rotated to body FRD by `CAL_MAGn_ROT` (or, for an internal compass, `ROT = -1`, by `SENS_BOARD_ROT` and `SENS_BOARD_X/Y/Z_OFF`). [`Px4Mag::Calibrated`]: `vehicle_magnetometer` (`magnetometer_ga[0..2]`), already body FRD and calibrated; on PX4 1.5–1.7, which have neither topic, `sensor_combined.magnetometer_ga` (calibrated) |
//! | `ap_mag_*` | `MagX/Y/Z` as logged / 1000 | `Raw`: the ground calibration applied to the raw sample as PX4's `sensors` module does, `R S (m - off)` (without the in-flight bias of `magnetometer_bias_estimate`). `Calibrated`: none |
//! | `autopilot_hard_iron_g` | `-COMPASS_OFS*` / 1000 | `Raw`: `R off`; `Calibrated`: `0,0,0` with `autopilot_cal_applied=1` |
//! | `autopilot_soft_iron` | `COMPASS_DIA*_X/Y/Z`, `COMPASS_ODI*_X/Y/Z` as `xx,yy,zz,xy,xz,yz` (the identity when the diagonal is all zeros, ArduPilot's "not calibrated") | `Raw`: `R S R^T` of `CAL_MAGn_XSCALE/YSCALE/ZSCALE` and `XODIAG/YODIAG/ZODIAG` (rotated to body FRD); `Calibrated`: the identity |
//! | `roll`, `pitch`, `ref_yaw` | latest `ATT` at or before the row (`Roll`, `Pitch`, `Yaw`, centidegrees or, on 4.5 and later, float degrees) | latest `vehicle_attitude` (`q[0..3]`, or `roll`/`pitch`/`yaw` where an old log has no quaternion) |
//! | `gyro_*`, `acc_*` | mean of the first IMU's samples since the previous magnetometer sample (`IMU`, or `IMU` with `I = 0` on 4.1 and later) | mean of `sensor_combined` likewise (`gyro_rad[0..2]`, or `gyro_rad_s`; `accelerometer_m_s2[0..2]`) |
//! | `m1..mN` | latest `RCOU` (`C1..C14` from 3.4, `Ch1..Ch12` on 3.3, `Chan1..Chan8` on 3.2), `(pwm - min) / (max - min)` clipped to 0..1, with `MOT_PWM_MIN/MAX` when both are set, else `RC3_MIN/MAX`; motor K on the output whose `SERVOn_FUNCTION` is motor K (3.5 and later), else output K | latest `actuator_motors` (`control[]`, `NaN` = stopped = 0), or `actuator_outputs` (`output[]`) with `PWM_MAIN_MINn/MAXn` |
//! | `gnss`, `vel_*`, `lat_deg`, `lon_deg`, `alt_m` | first `GPS` (`I = 0` on 4.1 and later) with `Status >= 3`: north and east from `Spd` and `GCrs`, down `VZ`; `Lat`, `Lng`, MSL `Alt` | `vehicle_gps_position` (or `sensor_gps`) with `fix_type >= 3`: `vel_n_m_s`…; `lat`/`lon`/`alt` (1e-7 deg, mm) or, from 1.15, `latitude_deg`/`longitude_deg`/`altitude_msl_m` |
//! | `armed` | `EV` 10 (armed) / 11 (disarmed), or `ARM` (`ArmState`) | `actuator_armed.armed`, else `vehicle_status.arming_state` (2 = armed) |
//! | `ref_yaw_gsf` | not read (`XKY0`, ArduPilot 4.1 and later, is not in the logs this importer is tested on) | latest `yaw_estimator_status.yaw_composite` at or before the row, up to 1 s old, empty where `yaw_composite_valid` is 0 (where that field is not logged: where `yaw_variance` is above (15 deg)^2); the column only when the topic is logged |
//! | `declination_rad` | `COMPASS_DEC` | `EKF2_MAG_DECL` (or `ATT_MAG_DECL`) |
//! | `date` | GPS week and time of week (`GWk`/`GMS`, on 3.2 `Week`/`TimeMS`), less the leap seconds | `time_utc_usec` of the first fix |
//!
//! Message times: `TimeUS` (3.3 and later), `TimeMS` (3.2), the boot time `T`
//! of a 3.2 `GPS`; a message with none (3.2 `PARM`, `EV`) takes the time of the
//! message before it. PX4: each topic's `timestamp`.
//!
//! A `GPS` sample is new on the first row at or after it. Rows before the
//! first attitude or motor sample are dropped (the trace format requires
//! both).
//!
//! # Choices the log leaves open
//!
//! - **Compass**: by default the one the estimator used (ArduPilot:
//!   `COMPASS_PRIMARY`, instance 0 where it is not logged, as on 4.1 and
//!   later where instance 0 is the first priority; PX4:
//!   `estimator_selector_status.mag_device_id`, else instance 0);
//!   [`ImportOptions::mag`] picks another (0-based: ArduPilot `MAG`, `MAG2`,
//!   `MAG3`; PX4 the `vehicle_magnetometer` instance).
//! - **Flight**: a flight is an armed stretch of the log (from the arming
//!   events), or, in a log with no arming state, a stretch with the mean motor
//!   command at or above [`crate::host::report::FLYING_COMMAND`] (stretches less than
//!   [`FLIGHT_GAP_S`] apart joined, ones shorter than [`FLIGHT_MIN_S`]
//!   left out). By default ([`FlightChoice::Auto`]) a log of one flight or
//!   none is taken whole, and a log of several gives its longest flight;
//!   [`FlightChoice::Number`] picks the K-th (1-based; the tools' `--flight
//!   K`), [`FlightChoice::WholeLog`] the whole log (`--flight all`).
//!   [`ImportOptions::from_s`] / [`ImportOptions::to_s`] cut a window in log
//!   time (seconds since boot, as the `log_time_origin_s` metadata counts);
//!   with a window and no flight asked for, the window is cut from the whole
//!   log. Row times start at 0 on the first row kept.
//! - **Declination**: ArduPilot with `COMPASS_DEC = 0` and
//!   `COMPASS_AUTODEC = 1` set its declination at run time from its own table
//!   and did not log it; the trace then says so in `declination_source` and
//!   keeps 0 unless [`ImportOptions::declination_rad`] is given (from the World
//!   Magnetic Model at the first fix, for example).
//!
//! # Damage and implausible values
//!
//! A damaged log keeps what can be read:
//!
//! - **DataFlash**: a record that does not start with the `A3 95` header, has
//!   a type no format defines, or is not followed by the next header is
//!   skipped, and reading resumes at the next header; a format definition
//!   that is malformed, or contradicts an earlier one for the same type, is
//!   refused (its messages are then skipped as unknown).
//! - **ULog**: a message with an impossible header is skipped up to the next
//!   plausible message; a format definition that cannot be parsed, or names
//!   a type not defined, is refused and only the topics built on it are lost;
//!   a data message whose size does not match its format is skipped.
//!
//! Each says at which byte the first damage was, and how much was skipped, in
//! a `note_damage` line. A log that ends part way through a record says so in
//! `note_truncated`, with the byte.
//!
//! Values no sensor or vehicle gives are dropped before the rows are made,
//! the sample they belong to with them, and counted per reason in
//! `dropped_implausible`:
//!
//! | what | dropped when |
//! |---|---|
//! | any value | not finite |
//! | magnetometer | a component beyond [`MAX_FIELD_G`] (10 G; the Earth's field is under 0.7 G) |
//! | gyro | a component beyond [`MAX_RATE_RAD_S`] (40 rad/s: 2000 deg/s, the largest gyro range flight controllers use, is 34.9 rad/s, and a saturated reading reads a little more once calibrated) |
//! | accelerometer | a component beyond [`MAX_ACC_M_S2`] (32 g, the largest accelerometer range flight controllers use; most are set to 16 g) |
//! | GNSS | speed beyond [`MAX_SPEED_M_S`] (200 m/s), latitude beyond 90 deg, longitude beyond 180 deg, altitude outside -1 to 100 km |
//! | attitude | roll beyond 185 deg or pitch beyond 95 deg (a wrapped angle reads a little past 180 deg) |
//! | motor output | PWM outside 0 to 3000 us, or a normalised command outside -1 to 1 |
//! | time | more than [`MAX_TIME_JUMP_S`] (2 s) after the median time of the 15 messages around it in the file (a corrupt time stamp; the messages of a log are written in time order, so a real pause moves its neighbours too); for DataFlash likewise before it; or before the previous sample of the same stream |
//!
//! # Errors
//!
//! A log that cannot be read, or lacks what a trace needs, gives an
//! [`ImportError`] naming what is missing (`no ATT messages`, `no
//! vehicle_attitude topic`), never a panic.
//!
//! The old PX4 sdlog2 format (`.px4log`) is not read.

mod dataflash;
mod ulog;

use std::collections::BTreeMap;
use std::format;
use std::path::Path;
use std::string::{String, ToString};
use std::vec::Vec;

use crate::frame::Vec3;
use crate::host::trace::{Trace, TraceMeta, TraceRow};

/// A magnetometer component beyond this, gauss, is dropped as implausible.
pub const MAX_FIELD_G: f32 = 10.0;
/// A gyro component beyond this, rad/s, is dropped as implausible: 2000
/// deg/s (34.9 rad/s) is the full scale flight controllers set, and a
/// saturated reading goes a little past it once calibrated (35.3 rad/s in the
/// crash of the shared log `dronekit-la-testdata_log171`), so the bound
/// leaves room above it.
pub const MAX_RATE_RAD_S: f32 = 40.0;
/// A roll beyond this, rad (185 deg), or a pitch beyond [`MAX_PITCH_RAD`],
/// is dropped: ArduPilot's wrapped roll reads a little past 180 deg when
/// upside down (181.2 deg in the same crash).
pub const MAX_ROLL_RAD: f32 = 185.0 * core::f32::consts::PI / 180.0;
/// A pitch beyond this, rad (95 deg), is dropped (see [`MAX_ROLL_RAD`]).
pub const MAX_PITCH_RAD: f32 = 95.0 * core::f32::consts::PI / 180.0;
/// An accelerometer component beyond this, m/s^2 (32 g), is dropped as
/// implausible.
pub const MAX_ACC_M_S2: f32 = 32.0 * 9.806_65;
/// A GNSS speed beyond this, m/s, is dropped as implausible.
pub const MAX_SPEED_M_S: f32 = 200.0;
/// A message time this far, s, from the median of its neighbours in the file
/// is dropped as a corrupt time stamp.
pub const MAX_TIME_JUMP_S: f64 = 2.0;
/// Motor-activity stretches closer than this, s, are one flight.
pub const FLIGHT_GAP_S: f64 = 10.0;
/// Motor-activity stretches shorter than this, s, are not flights.
pub const FLIGHT_MIN_S: f64 = 5.0;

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

/// Which stretch of a log to import (see the module docs, "Flight").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FlightChoice {
    /// The whole log when it holds one flight or none (or a window is given),
    /// its longest flight when it holds several.
    #[default]
    Auto,
    /// The whole log, however many flights it holds.
    WholeLog,
    /// The K-th flight, 1-based.
    Number(usize),
}

/// What to import from a log. The default takes the whole log (or the longest
/// of several flights), the compass the estimator used, and the log's own
/// declination.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportOptions {
    /// Compass instance, 0-based (see the module docs); `None` = the estimator's.
    pub mag: Option<usize>,
    /// Which flight.
    pub flight: FlightChoice,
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

/// One flight found in a log.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlightSpan {
    /// Start, log seconds.
    pub start_s: f64,
    /// End, log seconds.
    pub end_s: f64,
}

impl FlightSpan {
    /// How long it lasted, s.
    pub fn duration_s(&self) -> f64 {
        self.end_s - self.start_s
    }
}

/// What an import found besides the rows, for a tool to print: the same as
/// the trace's metadata says, as data.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ImportReport {
    /// The flights the log holds, in time order.
    pub flights: Vec<FlightSpan>,
    /// What the flights were found from: `"arming"` or `"motor activity"`
    /// (empty when none were found).
    pub flights_from: &'static str,
    /// The flight taken, 1-based; `None` = the whole log (or the window asked for).
    pub flight_taken: Option<usize>,
    /// Why that stretch was taken, in words.
    pub taken_because: String,
    /// Samples dropped as implausible, per reason (see the module docs).
    pub dropped: Vec<(String, usize)>,
    /// What was wrong with the file or could not be done as asked: damage,
    /// truncation, a fallback taken.
    pub notes: Vec<String>,
}

impl ImportReport {
    /// All samples dropped as implausible.
    pub fn dropped_total(&self) -> usize {
        self.dropped.iter().map(|d| d.1).sum()
    }
}

/// An imported log: the trace and what the import found.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Imported {
    /// The trace.
    pub trace: Trace,
    /// What the import found.
    pub report: ImportReport,
}

/// Reads a log file, its format chosen by the extension, into a trace.
pub fn import_file(path: impl AsRef<Path>, opts: &ImportOptions) -> Result<Trace, ImportError> {
    read_log(path, opts).map(|i| i.trace)
}

/// Reads a log held in memory into a trace.
pub fn import_bytes(
    bytes: &[u8],
    format: LogFormat,
    opts: &ImportOptions,
) -> Result<Trace, ImportError> {
    read_log_bytes(bytes, format, opts).map(|i| i.trace)
}

/// Reads a log file, its format chosen by the extension, into a trace and the
/// report of what was found. Errors name the file.
pub fn read_log(path: impl AsRef<Path>, opts: &ImportOptions) -> Result<Imported, ImportError> {
    let path = path.as_ref();
    let shown = path.display();
    let format = LogFormat::from_path(path).ok_or_else(|| {
        ImportError::new(format!(
            "{shown}: not a log this tool reads (.ulg for PX4, .bin for ArduPilot; \
             the old PX4 .px4log format is not supported)"
        ))
    })?;
    let bytes = std::fs::read(path).map_err(|e| ImportError::new(format!("{shown}: {e}")))?;
    let mut out = read_log_bytes(&bytes, format, opts)
        .map_err(|e| ImportError::new(format!("{shown}: {e}")))?;
    let extra = &mut out.trace.meta.extra;
    if let Some(name) = path.file_stem().and_then(|s| s.to_str()) {
        extra.insert(0, ("name".into(), name.to_string()));
    }
    if let Some(name) = path.file_name().and_then(|s| s.to_str()) {
        extra.insert(1.min(extra.len()), ("source".into(), name.to_string()));
    }
    Ok(out)
}

/// Reads a log held in memory into a trace and the report of what was found.
pub fn read_log_bytes(
    bytes: &[u8],
    format: LogFormat,
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    // Both readers index only through checked accessors; should one still
    // panic on some input, the caller gets an error, not a crash.
    let run = || match format {
        LogFormat::Ulog => ulog::read(bytes, opts),
        LogFormat::DataFlash => dataflash::read(bytes, opts),
    };
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)) {
        Ok(r) => r,
        Err(_) => Err(ImportError::new(
            "the log reader failed on this data (an internal error; no trace could be made)",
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

/// One sample of a stream: its log time, s, where its message was in the
/// file (an index into [`Streams::clock`]), and the value.
#[derive(Clone, Debug)]
pub(crate) struct Timed<T> {
    pub t: f64,
    pub seq: usize,
    pub v: T,
}

/// The [`Timed::seq`] of a sample with no time stamp to check (a message
/// with no time of its own before any message with one).
pub(crate) const NO_TIME: usize = usize::MAX;

/// Counts of samples dropped, per reason.
#[derive(Default)]
pub(crate) struct Drops(BTreeMap<&'static str, usize>);

impl Drops {
    pub fn add(&mut self, why: &'static str) {
        *self.0.entry(why).or_default() += 1;
    }
}

/// Everything a log gives, each stream in file order (log seconds).
#[derive(Default)]
pub(crate) struct Streams {
    pub mag: Vec<Timed<MagSample>>,
    pub att: Vec<Timed<AttSample>>,
    pub imu: Vec<Timed<(Vec3, Vec3)>>,
    pub motors: Vec<Timed<Vec<f32>>>,
    pub gnss: Vec<Timed<GnssSample>>,
    pub armed: Vec<Timed<bool>>,
    /// The recording autopilot's own GNSS yaw estimate (its Gaussian-sum
    /// filter's composite yaw, rad), `None` where it said it was not valid.
    pub gsf_yaw: Vec<Timed<Option<f32>>>,
    /// The time of every time-stamped message the reader decoded, in file
    /// order: what each sample's time is checked against.
    pub clock: Vec<f64>,
    /// Whether a time well before its neighbours' is corrupt (DataFlash,
    /// written in time order) or may be a stale sample (ULog writes the last
    /// sample of every topic when logging starts, however old).
    pub check_backwards: bool,
    pub drops: Drops,
    /// (metadata key, text): damage, truncation, fallbacks.
    pub notes: Vec<(String, String)>,
}

impl Streams {
    /// Records a time-stamped message; returns its place for [`Timed::seq`].
    pub fn tick(&mut self, t: f64) -> usize {
        self.clock.push(t);
        self.clock.len() - 1
    }

    pub fn note(&mut self, key: &str, text: impl Into<String>) {
        self.notes.push((key.to_string(), text.into()));
    }

    /// Drops the implausible samples (see the module docs), counting them.
    fn sanitize(&mut self) {
        let median = local_medians(&self.clock, 7);
        let back = self.check_backwards;
        let time_ok = |t: f64, seq: usize| -> Result<(), &'static str> {
            if !t.is_finite() {
                return Err("time not finite");
            }
            match median.get(seq) {
                Some(&m) if t > m + MAX_TIME_JUMP_S => Err("time jump forward"),
                Some(&m) if back && t < m - MAX_TIME_JUMP_S => Err("time jump backward"),
                _ => Ok(()),
            }
        };
        let finite3 = |v: Vec3| v.x.is_finite() && v.y.is_finite() && v.z.is_finite();
        let max3 = |v: Vec3| v.x.abs().max(v.y.abs()).max(v.z.abs());
        let drops = &mut self.drops;
        filter(&mut self.mag, drops, true, &time_ok, |m| {
            if !finite3(m.raw) || m.ap.is_some_and(|a| !finite3(a)) {
                Err("magnetometer not finite")
            } else if max3(m.raw) > MAX_FIELD_G || m.ap.is_some_and(|a| max3(a) > MAX_FIELD_G) {
                Err("magnetometer beyond 10 G")
            } else {
                Ok(())
            }
        });
        filter(&mut self.att, drops, false, &time_ok, |a| {
            if !(a.roll.is_finite() && a.pitch.is_finite() && a.yaw.is_finite()) {
                Err("attitude not finite")
            } else if a.roll.abs() > MAX_ROLL_RAD || a.pitch.abs() > MAX_PITCH_RAD {
                Err("attitude out of range")
            } else {
                Ok(())
            }
        });
        filter(&mut self.imu, drops, false, &time_ok, |&(g, a)| {
            if !finite3(g) || !finite3(a) {
                Err("IMU not finite")
            } else if max3(g) > MAX_RATE_RAD_S {
                Err("gyro beyond 40 rad/s")
            } else if max3(a) > MAX_ACC_M_S2 {
                Err("accelerometer beyond 32 g")
            } else {
                Ok(())
            }
        });
        filter(&mut self.motors, drops, false, &time_ok, |m| {
            if m.iter().all(|c| c.is_finite()) {
                Ok(())
            } else {
                Err("motor output not finite")
            }
        });
        filter(&mut self.gnss, drops, false, &time_ok, |g| {
            let v = g.vel_ned;
            if !(v.iter().all(|x| x.is_finite())
                && g.lat_deg.is_finite()
                && g.lon_deg.is_finite()
                && g.alt_m.is_finite())
            {
                Err("GNSS not finite")
            } else if (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() > MAX_SPEED_M_S {
                Err("GNSS speed beyond 200 m/s")
            } else if g.lat_deg.abs() > 90.0
                || g.lon_deg.abs() > 180.0
                || !(-1000.0..=100_000.0).contains(&g.alt_m)
            {
                Err("GNSS position out of range")
            } else {
                Ok(())
            }
        });
        filter(&mut self.armed, drops, false, &time_ok, |_| Ok(()));
        filter(&mut self.gsf_yaw, drops, false, &time_ok, |y| match y {
            Some(y) if !y.is_finite() => Err("autopilot GNSS yaw not finite"),
            _ => Ok(()),
        });
    }

    /// The flights (see the module docs), in log seconds, and what they were
    /// found from. One still going at the end of the log ends at its last
    /// magnetometer sample.
    fn flights(&self) -> (Vec<FlightSpan>, &'static str) {
        let end_of_log = self.mag.last().map_or(0.0, |m| m.t);
        let mut out = Vec::new();
        if !self.armed.is_empty() {
            let mut start: Option<f64> = None;
            for a in &self.armed {
                match (a.v, start) {
                    (true, None) => start = Some(a.t),
                    (false, Some(s)) => {
                        out.push(FlightSpan {
                            start_s: s,
                            end_s: a.t,
                        });
                        start = None;
                    }
                    _ => {}
                }
            }
            if let Some(s) = start {
                out.push(FlightSpan {
                    start_s: s,
                    end_s: end_of_log.max(s),
                });
            }
            return (out, "arming");
        }
        // No arming state: the stretches with the motors at flying power.
        let flying = crate::host::report::FLYING_COMMAND;
        let mut cur: Option<FlightSpan> = None;
        for m in &self.motors {
            let n = m.v.len().max(1) as f32;
            let on = m.v.iter().sum::<f32>() / n >= flying;
            match (&mut cur, on) {
                (None, true) => {
                    cur = Some(FlightSpan {
                        start_s: m.t,
                        end_s: m.t,
                    })
                }
                (Some(c), true) if m.t - c.end_s <= FLIGHT_GAP_S => c.end_s = m.t,
                (Some(c), true) => {
                    out.push(*c);
                    cur = Some(FlightSpan {
                        start_s: m.t,
                        end_s: m.t,
                    });
                }
                _ => {}
            }
        }
        out.extend(cur);
        out.retain(|f| f.duration_s() >= FLIGHT_MIN_S);
        let from = if out.is_empty() { "" } else { "motor activity" };
        (out, from)
    }
}

/// Keeps the samples of one stream that pass the time checks, the value
/// check, and come after the sample kept before them (strictly after, where
/// `strict`: a magnetometer time that repeats would repeat a row's time).
fn filter<T>(
    v: &mut Vec<Timed<T>>,
    drops: &mut Drops,
    strict: bool,
    time_ok: &dyn Fn(f64, usize) -> Result<(), &'static str>,
    value_ok: impl Fn(&T) -> Result<(), &'static str>,
) {
    let mut last = f64::NEG_INFINITY;
    v.retain(|s| {
        let order = if s.t < last {
            Err("time backwards")
        } else if strict && s.t == last {
            Err("time repeats")
        } else {
            Ok(())
        };
        let verdict = time_ok(s.t, s.seq).and_then(|()| value_ok(&s.v)).and(order);
        match verdict {
            Ok(()) => {
                last = s.t;
                true
            }
            Err(why) => {
                drops.add(why);
                false
            }
        }
    });
}

/// The median of each element's neighbourhood (`half` each side), the
/// non-finite left out.
fn local_medians(x: &[f64], half: usize) -> Vec<f64> {
    let mut buf = Vec::with_capacity(2 * half + 1);
    (0..x.len())
        .map(|i| {
            buf.clear();
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(x.len());
            buf.extend(x[lo..hi].iter().copied().filter(|v| v.is_finite()));
            if buf.is_empty() {
                return f64::NAN;
            }
            buf.sort_by(f64::total_cmp);
            buf[buf.len() / 2]
        })
        .collect()
}

/// Index of the last element with time <= t, by binary search.
/// Oldest autopilot GNSS yaw written on a row, s: the estimator publishes
/// at the IMU's or the EKF's rate, so an older one has stopped.
const GSF_YAW_MAX_AGE_S: f64 = 1.0;

fn latest<T>(v: &[Timed<T>], t: f64) -> Option<usize> {
    v.partition_point(|e| e.t <= t).checked_sub(1)
}

/// The window of log time to keep, from the options and the flights: (from,
/// to, the flight taken, why).
fn window(
    flights: &[FlightSpan],
    found_from: &str,
    opts: &ImportOptions,
) -> Result<(f64, f64, Option<usize>, String), ImportError> {
    let windowed = opts.from_s.is_some() || opts.to_s.is_some();
    let (taken, because) = match opts.flight {
        FlightChoice::Number(k) => {
            if k == 0 || k > flights.len() {
                return Err(ImportError::new(format!(
                    "flight {k} asked for, the log has {} flight(s){}",
                    flights.len(),
                    if found_from.is_empty() {
                        " (no arming state logged, and the motors never reach flying power)"
                            .to_string()
                    } else {
                        format!(" (from {found_from}): {}", list_flights(flights))
                    }
                )));
            }
            (Some(k), format!("flight {k}, as asked"))
        }
        FlightChoice::WholeLog => (None, "the whole log, as asked".to_string()),
        FlightChoice::Auto if windowed => (None, "the window asked for".to_string()),
        FlightChoice::Auto if flights.len() >= 2 => {
            let (i, _) = flights
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.duration_s().total_cmp(&b.1.duration_s()))
                .unwrap_or((0, &flights[0]));
            (
                Some(i + 1),
                format!(
                    "flight {}, the longest of {} (--flight K for another, --flight all for the whole log)",
                    i + 1,
                    flights.len()
                ),
            )
        }
        FlightChoice::Auto => (
            None,
            if flights.is_empty() {
                "the whole log (no flight found in it)".to_string()
            } else {
                "the whole log (one flight in it)".to_string()
            },
        ),
    };
    let mut lo = opts.from_s.unwrap_or(f64::NEG_INFINITY);
    let mut hi = opts.to_s.unwrap_or(f64::INFINITY);
    if let Some(f) = taken.and_then(|k| flights.get(k - 1)) {
        lo = lo.max(f.start_s);
        hi = hi.min(f.end_s);
    }
    if lo.is_nan() || hi.is_nan() || lo > hi {
        return Err(ImportError::new(format!(
            "empty time window: from {lo} s to {hi} s"
        )));
    }
    Ok((lo, hi, taken, because))
}

/// The flights as `1: 12.300-95.000 s (82.7 s)`, space separated.
fn list_flights(flights: &[FlightSpan]) -> String {
    flights
        .iter()
        .enumerate()
        .map(|(i, f)| {
            format!(
                "{}: {:.3}-{:.3} s ({:.1} s)",
                i + 1,
                f.start_s,
                f.end_s,
                f.duration_s()
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// What the header metadata says beyond the rows.
pub(crate) struct Header {
    pub declination_rad: f64,
    pub date: Option<(i32, u32, u32)>,
    pub hard_iron_g: Vec3,
    pub cal_applied: bool,
    /// The ground calibration's soft-iron matrix in body FRD, when the log
    /// holds one (the identity where the field is calibrated already).
    pub soft_iron: Option<[[f64; 3]; 3]>,
}

/// Checks the streams, chooses the window, joins the streams into trace rows
/// (one per magnetometer sample in the window) and writes the metadata.
pub(crate) fn assemble(
    mut streams: Streams,
    opts: &ImportOptions,
    n_motors: usize,
    mut meta: TraceMeta,
    h: Header,
) -> Result<Imported, ImportError> {
    streams.sanitize();
    let mut report = ImportReport {
        dropped: streams
            .drops
            .0
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect(),
        ..ImportReport::default()
    };
    let s = &mut streams;
    let by_t = |a: f64, b: f64| a.total_cmp(&b);
    s.mag.sort_by(|a, b| by_t(a.t, b.t));
    s.att.sort_by(|a, b| by_t(a.t, b.t));
    s.imu.sort_by(|a, b| by_t(a.t, b.t));
    s.motors.sort_by(|a, b| by_t(a.t, b.t));
    s.gnss.sort_by(|a, b| by_t(a.t, b.t));
    s.armed.sort_by(|a, b| by_t(a.t, b.t));
    s.gsf_yaw.sort_by(|a, b| by_t(a.t, b.t));
    let dropped_note = if report.dropped.is_empty() {
        String::new()
    } else {
        format!(" ({} implausible samples dropped)", report.dropped_total())
    };
    if s.mag.is_empty() {
        return Err(ImportError::new(format!(
            "no magnetometer samples{dropped_note}"
        )));
    }
    if s.att.is_empty() {
        return Err(ImportError::new(format!(
            "no attitude samples{dropped_note}"
        )));
    }
    if s.motors.is_empty() {
        return Err(ImportError::new(format!("no motor outputs{dropped_note}")));
    }
    let (flights, found_from) = s.flights();
    meta.extra.push((
        "flights".into(),
        if flights.is_empty() {
            "none found (no arming state logged, and the motors never reach flying power)".into()
        } else {
            format!(
                "{} (from {found_from}, log s): {}",
                flights.len(),
                list_flights(&flights)
            )
        },
    ));
    let (lo, hi, taken, because) = window(&flights, found_from, opts)?;
    meta.extra.push(("flight_taken".into(), because.clone()));
    report.flights = flights;
    report.flights_from = found_from;
    report.flight_taken = taken;
    report.taken_because = because;

    let s = &streams;
    let mut rows = Vec::new();
    let mut origin: Option<f64> = None;
    let mut before_inputs = 0usize;
    for (i, mag) in s.mag.iter().enumerate() {
        let t = mag.t;
        if t < lo || t > hi {
            continue;
        }
        // What arrived since the previous magnetometer sample belongs to this
        // row; on the first row kept, only what arrived inside the window.
        let prev_t = if i == 0 { t } else { s.mag[i - 1].t };
        let prev_t = prev_t.max(lo);
        let (Some(a), Some(m)) = (latest(&s.att, t), latest(&s.motors, t)) else {
            before_inputs += 1;
            continue;
        };
        let att = s.att[a].v;
        let mut motors = s.motors[m].v.clone();
        motors.resize(n_motors, 0.0);
        // The IMU samples since the previous row, averaged; on a row with
        // none (the first), the latest one.
        let i_hi = s.imu.partition_point(|e| e.t <= t);
        let i_lo = s.imu.partition_point(|e| e.t <= prev_t);
        let i_lo = if i_lo < i_hi {
            i_lo
        } else {
            i_hi.saturating_sub(1)
        };
        let (gyro, acc) = if i_hi > i_lo {
            let n = (i_hi - i_lo) as f32;
            let (mut g, mut a) = (Vec3::ZERO, Vec3::ZERO);
            for e in &s.imu[i_lo..i_hi] {
                g += e.v.0;
                a += e.v.1;
            }
            (Some(g * (1.0 / n)), Some(a * (1.0 / n)))
        } else {
            (None, None)
        };
        // The newest GNSS sample in (prev_t, t], if any, is new on this row.
        let gnss = latest(&s.gnss, t)
            .filter(|&k| s.gnss[k].t > prev_t)
            .map(|k| s.gnss[k].v);
        let armed = latest(&s.armed, t).map(|k| s.armed[k].v);
        // The autopilot's GNSS yaw as it stood at the row, if it is fresh.
        let gsf_yaw = latest(&s.gsf_yaw, t)
            .filter(|&k| t - s.gsf_yaw[k].t <= GSF_YAW_MAX_AGE_S)
            .and_then(|k| s.gsf_yaw[k].v);
        let t0 = *origin.get_or_insert(t);
        rows.push(TraceRow {
            t_s: t - t0,
            mag_g: Some(mag.v.raw),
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
            ap_mag_g: mag.v.ap,
            armed,
            ref_yaw_gsf_rad: gsf_yaw,
            ..TraceRow::default()
        });
    }
    let Some(t0) = origin else {
        return Err(ImportError::new(format!(
            "no magnetometer sample with attitude and motor outputs in the window \
             (log {:.3} s to {:.3} s){dropped_note}",
            s.mag.first().map_or(0.0, |m| m.t),
            s.mag.last().map_or(0.0, |m| m.t)
        )));
    };
    let x = &mut meta.extra;
    x.push(("log_time_origin_s".into(), format!("{t0:.6}")));
    x.push((
        "rows".into(),
        "one per new magnetometer sample (not per IMU tick)".into(),
    ));
    x.push((
        "dropped_implausible".into(),
        if report.dropped.is_empty() {
            "0".into()
        } else {
            format!(
                "{} ({})",
                report.dropped_total(),
                report
                    .dropped
                    .iter()
                    .map(|(k, v)| format!("{k}: {v}"))
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        },
    ));
    let mut notes = core::mem::take(&mut streams.notes);
    if before_inputs > 0 {
        notes.push((
            "note_dropped".into(),
            format!(
                "{before_inputs} magnetometer samples before the first attitude or motor sample"
            ),
        ));
    }
    for (k, v) in notes {
        let mut key = k.clone();
        let mut n = 2;
        while x.iter().any(|e| e.0 == key) {
            key = format!("{k}_{n}");
            n += 1;
        }
        // A metadata value is one line.
        let v = v.replace(['\n', '\r'], " ");
        x.push((key, v.clone()));
        report.notes.push(v);
    }
    meta.declination_rad = opts.declination_rad.unwrap_or(h.declination_rad);
    meta.motors = rows.first().map(|r| r.motors.len());
    if let Some((y, m, d)) = h.date {
        x.push(("date".into(), format!("{y:04}-{m:02}-{d:02}")));
    }
    x.push(("alt_reference".into(), "msl".into()));
    let hi = h.hard_iron_g;
    x.push((
        "autopilot_hard_iron_g".into(),
        format!("{:.5},{:.5},{:.5}", hi.x, hi.y, hi.z),
    ));
    if let Some(m) = h.soft_iron {
        x.push((
            "autopilot_soft_iron".into(),
            format!(
                "{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}",
                m[0][0], m[1][1], m[2][2], m[0][1], m[0][2], m[1][2]
            ),
        ));
    }
    x.push((
        "autopilot_cal_applied".into(),
        if h.cal_applied { "1" } else { "0" }.into(),
    ));
    x.push((
        "note_extra_columns".into(),
        "ref_yaw, ref_yaw_gsf, ap_mag_*, armed are reference columns, never inputs".into(),
    ));
    Ok(Imported {
        trace: Trace { meta, rows },
        report,
    })
}

/// Days since 1970-01-01 beyond which a log's time is no flight's date (the
/// year 2200): a corrupted GPS week or UTC time, refused.
const LAST_PLAUSIBLE_DAY: i64 = 84_000;

/// Civil date (year, month, day) of a count of days since 1970-01-01
/// (Howard Hinnant's algorithm); `None` before 1970 or after
/// [`LAST_PLAUSIBLE_DAY`] (a corrupted time overflowed the arithmetic here).
pub(crate) fn civil_from_days(z: i64) -> Option<(i32, u32, u32)> {
    if !(0..=LAST_PLAUSIBLE_DAY).contains(&z) {
        return None;
    }
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    Some(((if m <= 2 { y + 1 } else { y }) as i32, m, d))
}

/// An angle in rad wrapped to (-pi, pi], as the trace's yaw columns are.
pub(crate) fn wrap_rad(a: f64) -> f32 {
    crate::frame::wrap_pi(a as f32)
}

/// Little-endian readers over a byte slice that give `None` past its end,
/// for both log readers.
pub(crate) mod le {
    /// `n` bytes at `at`, if there.
    pub fn bytes(b: &[u8], at: usize, n: usize) -> Option<&[u8]> {
        b.get(at..at.checked_add(n)?)
    }
    /// A `u16` at `at`.
    pub fn u16(b: &[u8], at: usize) -> Option<u16> {
        Some(u16::from_le_bytes(bytes(b, at, 2)?.try_into().ok()?))
    }
    /// A `u64` at `at`.
    pub fn u64(b: &[u8], at: usize) -> Option<u64> {
        Some(u64::from_le_bytes(bytes(b, at, 8)?.try_into().ok()?))
    }
    /// Text up to the first NUL, trailing spaces trimmed.
    pub fn text(b: &[u8]) -> std::string::String {
        let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
        std::string::String::from_utf8_lossy(&b[..end])
            .trim_end()
            .into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates() {
        assert_eq!(civil_from_days(0), Some((1970, 1, 1)));
        assert_eq!(civil_from_days(16_477), Some((2015, 2, 11)));
        assert_eq!(civil_from_days(19_783), Some((2024, 3, 1)));
        // A corrupted time: no date, and no overflow.
        assert_eq!(civil_from_days(i64::MAX), None);
        assert_eq!(civil_from_days(-1), None);
    }

    #[test]
    fn formats_by_extension() {
        assert_eq!(LogFormat::from_path("a/b.ulg"), Some(LogFormat::Ulog));
        assert_eq!(LogFormat::from_path("x.BIN"), Some(LogFormat::DataFlash));
        assert_eq!(LogFormat::from_path("x.px4log"), None);
        assert_eq!(LogFormat::from_path("x"), None);
    }

    #[test]
    fn medians_ignore_one_wild_time() {
        let mut x: Vec<f64> = (0..30).map(|i| f64::from(i) * 0.01).collect();
        x[12] = 1.78e6;
        let m = local_medians(&x, 7);
        assert!((m[12] - 0.12).abs() < 0.05, "{}", m[12]);
        assert!(m.iter().all(|v| *v < 1.0));
    }
}
