//! The compass trace format, version 1 (host only, `std` feature).
//!
//! (reader and writer being written)

use std::string::String;
use std::vec::Vec;

use crate::frame::Vec3;

/// What a trace records.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum TraceKind {
    /// A flight (the default when the `kind` key is absent).
    #[default]
    Flight,
    /// A ground test: vehicle still and level, motors ramped one at a time.
    MotorRamp,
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
    /// `mag_x`, `mag_y`, `mag_z`: raw field, body FRD, gauss.
    pub mag_g: Vec3,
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
    pub fwd_only: Option<bool>,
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
}

/// A whole trace.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Trace {
    /// Metadata lines.
    pub meta: TraceMeta,
    /// Data rows, in file order.
    pub rows: Vec<TraceRow>,
}
