//! Every stage on its own, for experts: the estimators, their
//! configurations, statuses and tuning constants, the maths of the per-tick
//! path, and the module docs that derive each stage (the paper's equation
//! numbers, the frames, the sign conventions).
//!
//! A firmware that runs [`CompassPipeline`](crate::CompassPipeline) names
//! nothing here but the configurations it tunes
//! ([`pipeline::DisturbanceConfig`], [`hard_iron::HardIronConfig`], ...):
//! what it calls and reads is at the crate root.

pub mod clock;
pub mod earth_field;
pub mod frame;
pub mod gnss_yaw;
pub mod hard_iron;
pub mod heading;
pub mod math;
pub mod motor;
pub mod motor_fit;
pub mod pipeline;
pub mod soft_iron;
pub mod yaw_bias;
