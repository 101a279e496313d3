#![doc = include_str!("../README.md")]
#![no_std]
#![forbid(unsafe_code)]
#![deny(missing_docs)]

#[cfg(feature = "std")]
extern crate std;

pub mod error;
pub mod frame;
pub mod hard_iron;
pub mod heading;
pub mod math;
pub mod motor;
pub mod motor_fit;
pub mod yaw_bias;

#[cfg(feature = "std")]
pub mod sim;
#[cfg(feature = "std")]
pub mod trace;

pub use error::ConfigError;
pub use frame::{Attitude, AttitudeError, Tilt, Vec3, wrap_pi};
pub use heading::{HeadingConfig, HeadingError, magnetic_heading, true_heading};
