//! In-flight compass calibration for multirotors. While the vehicle flies,
//! [`CompassPipeline`] learns the three errors of a multirotor's compass (the
//! motors' interference, the hard iron, the GNSS heading bias) and gives a
//! tilt-compensated true heading on every IMU tick. `no_std`, no heap, no
//! reachable panic, `f32` throughout; the method follows Cheng, Song and
//! Wang, *Calibration Method of Magnetic Compass for Multi-Rotor UAV*, with
//! the printed equations' slips corrected in each module's documentation.
//!
//! # Firmware loop
//!
//! Boot from the saved calibration (or cold), call
//! [`step`](CompassPipeline::step) on every IMU tick with whatever arrived on
//! it, and save what was learned when the status says it is worth it
//! ([`Status::CALIBRATION_WORTH_SAVING`]: converged, and moved since the
//! last save or restore). In firmware the loop body is the IMU interrupt and the flash
//! write belongs to the background loop (`examples/firmware` is a complete
//! `thumbv7em-none-eabihf` skeleton, with the ground ramp that fits the
//! motor model):
//!
//! ```
//! use multirotor_compass::persist;
//! use multirotor_compass::{
//!     Attitude, CompassPipeline, GnssVelocity, MotorModel, PipelineConfig, Status, Tick, Vec3,
//! };
//!
//! const N: usize = 4;
//! const BLOB_LEN: usize = persist::blob_len(N);
//! # fn main() -> Result<(), multirotor_compass::InitError> {
//!
//! // Boot: a good blob starts warm; none, or a corrupt one (length, magic,
//! // version, motor count, CRC-32 and every value are checked), starts cold.
//! // The blob is read from the start of the page; the rest is ignored.
//! let sector = [0xff_u8; persist::MAX_LEN]; // an erased flash page
//! let config = PipelineConfig::default();
//! let mut compass = match persist::from_bytes::<N>(&sector) {
//!     Ok(cal) => CompassPipeline::with_calibration(config, &cal)?,
//!     Err(_) => CompassPipeline::new(config, MotorModel::zero())?,
//! };
//!
//! for i in 1..=2_000_u64 {
//!     // Every IMU tick (400 Hz here): time in µs, attitude, motor commands...
//!     let level = Attitude::Down(Vec3::new(0.0, 0.0, 1.0));
//!     let mut tick = Tick::new(i * 2_500, level, [0.5; N]).with_gyro(Vec3::new(0.0, 0.0, 0.0));
//!     // ...and each slower sample on the one tick it arrives on.
//!     if i % 4 == 0 {
//!         tick = tick.with_field(Vec3::new(0.21, 0.02, 0.43)); // 100 Hz compass, gauss
//!     }
//!     if i % 80 == 0 {
//!         let gnss = GnssVelocity::new(3.0, 0.0).with_speed_accuracy_m_s(0.3);
//!         tick = tick.with_gnss(gnss); // 5 Hz GNSS velocity
//!     }
//!     let out = compass.step(&tick);
//!     // `Err` when there is no trustworthy heading on this tick (before the
//!     // first compass sample, a rejected tick): navigation then coasts.
//!     if let Ok(heading_rad) = out.heading_rad {
//!         assert!((-core::f32::consts::PI..=core::f32::consts::PI).contains(&heading_rad));
//!     }
//!     if out.status.contains(Status::CALIBRATION_WORTH_SAVING) {
//!         let mut blob = [0u8; BLOB_LEN];
//!         if let Ok(len) = persist::to_bytes(&compass.calibration(), &mut blob) {
//!             let _to_flash = &blob[..len];
//!             compass.mark_saved();
//!         }
//!     }
//! }
//! # Ok(())
//! # }
//! ```
//!
//! `step` never allocates and never returns NaN. A tick with a bad required
//! input (time not increasing, a NaN or absurd field, a bad attitude, a NaN
//! motor command) is rejected with a typed [`TickError`] and leaves the state
//! as it was; a bad optional input is dropped and flagged in [`Status`].
//! [`CompassPipeline::diagnostics`] gives every stage's internal state.
//!
//! # Frames and units
//!
//! Body FRD (x forward, y right, z down), navigation NED, aerospace Z-Y-X
//! Euler angles, heading clockwise from true north in (-pi, pi], field in
//! gauss (any unit works: every gain is relative to the field strength),
//! time in `u64` microseconds. See [`experts::frame`].
//!
//! # Modules
//!
//! The crate root is what a firmware names: the pipeline, its tick, output,
//! status and calibration, [`persist`], the frames' [`Vec3`] and
//! [`Attitude`], [`GnssVelocity`], the Earth field, the motor model and fit,
//! and the errors. Each stage on its own is under [`experts`], with the
//! module docs that derive it:
//!
//! - [`experts::motor`]: the per-motor cubic interference model (paper eq.
//!   8–9), optionally scaled by the battery voltage; [`experts::motor_fit`]
//!   fits it from a ground ramp.
//! - [`experts::hard_iron`]: the in-flight hard-iron estimator (eq. 14–19),
//!   with a collective motor field learned in flight.
//! - [`experts::soft_iron`]: the soft iron, learned where the flight shows it.
//! - [`experts::heading`]: the tilt-compensated heading (eq. 3–5, corrected).
//! - [`experts::yaw_bias`]: the GNSS heading-bias estimator (eq. 22–30,
//!   corrected, and an accelerometer-versus-GNSS method).
//! - [`experts::gnss_yaw`]: a yaw from GNSS velocity and the IMU alone (a
//!   Gaussian-sum filter after ArduPilot's and PX4's `EKFGSF_yaw`), and the
//!   check of the compass against it.
//! - [`experts::pipeline`]: [`CompassPipeline`], all of them behind one
//!   `step`, and the gyro gate.
//!
//! Around them:
//!
//! - [`persist`]: versioned, CRC-32-checked calibration blobs for flash.
//! - [`experts::earth_field`]: the World Magnetic Model (WMM2020/2025),
//!   evaluated from the GNSS task, not the IMU interrupt.
//! - [`experts::frame`]: vectors, attitude, angle wrapping;
//!   [`experts::math`]: the scalar functions of the per-tick path;
//!   [`experts::clock`]: the tick clock.
#![cfg_attr(
    feature = "std",
    doc = "- [`host`] (feature `std`): trace format, simulator, replay, evaluation, calibration files, log import."
)]
#![cfg_attr(
    not(feature = "std"),
    doc = "- `host` (feature `std`, absent from this build): trace format, simulator, replay, evaluation, calibration files, log import."
)]
//!
//! The crate root re-exports every type a caller of [`CompassPipeline`] and
//! of the ground fit names.
//!
//! # Features
//!
//! | feature | what |
//! |---|---|
//! | (none) | the firmware library: `no_std`, no `alloc`, `f32` |
//! | `std` | the `host` tools: trace format, simulator, calibration files, replay, evaluation |
//! | `import` | `std` and log import (PX4 ULog, ArduPilot DataFlash) into traces |
//! | `gnss-yaw` | the GNSS yaw in the pipeline: [`Output::gnss_yaw_rad`] and [`Status::COMPASS_INCONSISTENT`] (872 bytes of state, about 300 instructions a tick on a Cortex-M4F); on with `std` |
//! | `fast-math` | micromath's approximate `atan2`/`sin`/`cos` on the per-tick path (moves the heading by up to 0.45 deg; not recommended) |
//! | `defmt` | `defmt::Format` on public types |
//!
//! # Measurements
//!
//! The heading error on simulated and recorded flights, and the cost per
//! tick on a Cortex-M4F (instructions, stack, state, flash), are in the
//! README, with the detail and the command that regenerates each table in
//! the repository's `docs/` (`accuracy.md`, `real-flights.md`, `cost.md`,
//! `design.md`). MSRV: Rust 1.89.
// Under rustdoc's doctest collection the README is part of the crate docs
// too, so that its firmware snippet is compiled and run.
#![cfg_attr(doctest, doc = include_str!("../README.md"))]
#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

mod error;
pub mod experts;
pub mod persist;

// The crate's own paths stay `crate::hard_iron` and so on.
use experts::{
    clock, earth_field, frame, gnss_yaw, hard_iron, heading, math, motor, motor_fit, pipeline,
    soft_iron, yaw_bias,
};

#[cfg(feature = "std")]
pub mod host;

// The rule: what a firmware author names to run `CompassPipeline`, save
// and restore it and fit the ground ramp is here at the root: the pipeline
// and its tick, output, status and calibration, the frames' `Vec3` and
// `Attitude`, GNSS velocity, the Earth field, the motor model and fit, and
// the errors. Each stage's estimator, configuration and status details, the
// maths and the tuning constants stay in their modules, for experts.
pub use earth_field::{CalendarDate, EarthField, EarthFieldError, GeoPosition};
pub use error::{CalibrationError, CalibrationField, ConfigError, InitError, Parameter};
pub use frame::{Attitude, AttitudeError, Vec3};
pub use motor::{MotorError, MotorModel};
pub use motor_fit::{MotorFit, MotorFitConfig};
pub use pipeline::{
    Calibration, CompassPipeline, Diagnostics, NoHeading, Output, PipelineConfig, Status, Tick,
    TickError,
};
pub use soft_iron::SoftIron;
pub use yaw_bias::GnssVelocity;
