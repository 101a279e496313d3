#![doc = include_str!("../README.md")]
#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

pub mod earth_field;
pub mod error;
pub mod frame;
pub mod hard_iron;
pub mod heading;
pub mod math;
pub mod motor;
pub mod motor_fit;
pub mod persist;
pub mod pipeline;
pub mod yaw_bias;

#[cfg(feature = "std")]
pub mod host;

// The rule: every type a caller of `CompassPipeline` (and of the ground
// fit) names is here at the root; each stage's own types for using it
// alone, and its status details, stay in its module.
pub use earth_field::{CalendarDate, EarthField, EarthFieldError, GeoPosition};
pub use error::ConfigError;
pub use frame::{Attitude, AttitudeError, Tilt, Vec3, wrap_pi};
pub use hard_iron::{HardIronConfig, HardIronEstimator};
pub use heading::{HeadingConfig, HeadingError, magnetic_heading, true_heading};
pub use motor::{MotorError, MotorModel};
pub use motor_fit::{MotorFit, MotorFitConfig};
pub use pipeline::{
    Calibration, CompassPipeline, Diagnostics, DisturbanceConfig, NoHeading, Output,
    PipelineConfig, Status, Tick, TickError,
};
pub use yaw_bias::{GnssVelocity, YawBiasConfig, YawBiasEstimator};
