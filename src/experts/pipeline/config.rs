//! The pipeline's configuration: [`PipelineConfig`] with its
//! [`DisturbanceConfig`], their defaults and validation, and `Settings`, the
//! part of it the pipeline keeps.

use super::*;
use crate::error::check_range;
use crate::gnss_yaw::GnssYawConfig;
use crate::hard_iron::HardIronConfig;
use crate::soft_iron::SoftIronConfig;

/// Limits of the navigation-frame disturbance detector.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DisturbanceConfig {
    /// Largest departure of the corrected field strength from the learned one,
    /// as a fraction of it. Default 0.08: well above what 3 mG of noise and a
    /// fitted motor model leave (about 1 %), well below what a car or a steel
    /// beam a metre away does (tens of percent).
    pub field_tolerance: f32,
    /// Largest departure of the inclination from the learned one, rad.
    /// Default 0.1 rad (about 6 deg), for the same reasons.
    pub inclination_tolerance_rad: f32,
    /// Time constant of the learned inclination, s. Default 20 s.
    pub inclination_tau_s: f32,
    /// A disturbance that lasts longer than this is taken as the new normal and
    /// the learned inclination restarts from it, s. Default 60 s: longer than
    /// any take-off beside a vehicle or flight past a structure, so the learners
    /// are not starved for ever after moving to another site.
    pub recovery_s: f32,
    /// Smallest gate of the gyro gate (see the pipeline's `gate` module): a
    /// compass sample whose heading departs from the gyro's prediction by
    /// more than this, and by more than [`gyro_gate_sigmas`](Self::gyro_gate_sigmas)
    /// of the learned scatter, is held out; rad, in [0.02, pi]. Default
    /// 0.26 (15 deg): a working compass stays within a degree or two of the
    /// gyro over a sample's interval. Pi turns the gate off.
    pub gyro_gate_floor_rad: f32,
    /// The gyro gate in multiples of the learned scatter of the innovation,
    /// in [1, 100]. Default 5.
    pub gyro_gate_sigmas: f32,
    /// Longest time a compass is held out in a row before it is believed
    /// again, s, in [0, 60]. Default 5 s: longer than flying past a
    /// structure, short enough for the gyro's drift (a few tenths of a
    /// degree) not to matter.
    pub gyro_hold_max_s: f32,
}

impl DisturbanceConfig {
    /// The documented defaults, as a constant (for `const`s and `static`s).
    /// Build a configuration from it by struct update, `Self { field: value,
    /// ..Self::DEFAULT }`: configurations are not `#[non_exhaustive]` so that
    /// this works outside the crate, and a field added later comes with its
    /// default (only code that names every field breaks).
    pub const DEFAULT: Self = Self {
        field_tolerance: 0.08,
        inclination_tolerance_rad: 0.1,
        inclination_tau_s: 20.0,
        recovery_s: 60.0,
        gyro_gate_floor_rad: 0.26,
        gyro_gate_sigmas: 5.0,
        gyro_hold_max_s: 5.0,
    };
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Everything the pipeline is configured with.
///
/// Built by struct update from [`PipelineConfig::DEFAULT`] (or
/// `PipelineConfig::default()`), e.g.
/// `PipelineConfig { declination_rad: Some(0.05), ..PipelineConfig::DEFAULT }`,
/// and checked by [`validate`](Self::validate) when a pipeline is started with it.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PipelineConfig {
    /// Magnetic declination, rad: true = magnetic + declination. `None`
    /// (the default): the World Magnetic Model's, once
    /// [`CompassPipeline::set_earth_field`] has been given one, and 0 until
    /// then. `Some` fixes it whatever the model says.
    pub declination_rad: Option<f32>,
    /// Smallest mean motor command at which the learners run, in [0, 1].
    /// Default 0.1: on the ground with the motors stopped or idling the
    /// vehicle neither turns nor carries the motor field it flies with, so
    /// its samples would only tie the estimate to a field it will not see
    /// again. 0 learns always (a bench, or a vehicle with a motor model).
    pub learn_min_command: f32,
    /// Heading limits.
    pub heading: HeadingConfig,
    /// Hard-iron estimator.
    pub hard_iron: HardIronConfig,
    /// Soft-iron estimator.
    pub soft_iron: SoftIronConfig,
    /// Heading-bias estimator.
    pub yaw_bias: YawBiasConfig,
    /// The yaw from GNSS and the IMU alone, and the compass check against
    /// it; validated always, used with the feature `gnss-yaw`.
    pub gnss_yaw: GnssYawConfig,
    /// Disturbance detector.
    pub disturbance: DisturbanceConfig,
    /// Time constant of the gyro-aided field filter in front of the heading,
    /// s; 0 turns it off. Default 0.1 s. Between ticks the filtered field is
    /// turned by the gyro (`db/dt = -w x b`, a fixed navigation-frame field
    /// seen from a rotating body), then pulled toward the measurement: white
    /// compass noise drops by about `sqrt(dt / 2 tau)` (0.7 deg of heading noise
    /// to about 0.1 deg at 200 Hz) with no lag in turns, since the gyro carries
    /// the rotation. Ticks without a gyro reading use the raw field.
    pub field_filter_tau_s: f32,
    /// Largest tick interval the learners see, s. Default 0.25 s: covers a
    /// 10 Hz magnetometer log with margin; a longer gap is flagged.
    pub max_dt_s: f32,
    /// Largest step of [`Tick::time_us`] accepted as the next tick, s. Default
    /// 1 s: hundreds of ticks at IMU rates, a few at the slowest compass, so
    /// that no driver's jitter or stall reaches it, while a glitched time
    /// stamp does; it is rejected ([`TickError::TimeJump`]), and a run of
    /// [`crate::clock::RESYNC_TICKS`] ticks on a new time base is taken as
    /// the clock after a gap.
    pub max_time_jump_s: f32,
    /// Largest plausible field magnitude, gauss. Default 8 G, the full scale of
    /// common compass chips: anything beyond is a fault, not a field.
    pub max_field_g: f32,
    /// Shape of the collective motor field learned in flight: the
    /// coefficients `[a, b, c]` of the cubic `g(u) = a u^3 + b u^2 + c u`,
    /// in the order of [`MotorModel::coeffs`](crate::MotorModel::coeffs),
    /// with `|a| + |b| + |c|` at most 10. The motor term the hard-iron stage
    /// learns against is `h = mean_i g(u_i)` (see [`crate::hard_iron`]).
    /// Default `[0, 1, 0]`: a motor's current, and with it its field, grows
    /// about as its thrust, the square of the command.
    pub motor_shape: [f32; 3],
}

impl PipelineConfig {
    /// The documented defaults, as a constant (for `const`s and `static`s).
    /// Build a configuration from it by struct update, `Self { field: value,
    /// ..Self::DEFAULT }`: configurations are not `#[non_exhaustive]` so that
    /// this works outside the crate, and a field added later comes with its
    /// default (only code that names every field breaks).
    pub const DEFAULT: Self = Self {
        declination_rad: None,
        learn_min_command: 0.1,
        heading: HeadingConfig::DEFAULT,
        hard_iron: HardIronConfig::DEFAULT,
        soft_iron: SoftIronConfig::DEFAULT,
        yaw_bias: YawBiasConfig::DEFAULT,
        gnss_yaw: GnssYawConfig::DEFAULT,
        disturbance: DisturbanceConfig::DEFAULT,
        field_filter_tau_s: 0.1,
        max_dt_s: 0.25,
        max_time_jump_s: 1.0,
        max_field_g: 8.0,
        motor_shape: [0.0, 1.0, 0.0],
    };
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl PipelineConfig {
    /// `Ok` when every field, the stages' configurations included, is
    /// finite and in its documented range; else the error naming the first
    /// that is not. The constructors call it; firmware may call it on a
    /// configuration read from its parameter store.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(d) = self.declination_rad {
            check_range(
                Parameter::DeclinationRad,
                d,
                -core::f32::consts::PI,
                core::f32::consts::PI,
            )?;
        }
        check_range(Parameter::LearnMinCommand, self.learn_min_command, 0.0, 1.0)?;
        // |g(u)| <= |a| + |b| + |c| on [0, 1]: within what the hard-iron
        // stage accepts as a motor term.
        let reach: f32 = self.motor_shape.iter().map(|c| c.abs()).sum();
        check_range(
            Parameter::MotorShape,
            reach,
            0.0,
            crate::hard_iron::MAX_MOTOR_TERM,
        )?;
        check_range(
            Parameter::HeadingMinHorizontalRatio,
            self.heading.min_horizontal_ratio,
            0.0,
            1.0,
        )?;
        check_range(
            Parameter::HeadingMinNoseHorizontal,
            self.heading.min_nose_horizontal,
            0.0,
            1.0,
        )?;
        let d = &self.disturbance;
        check_range(
            Parameter::DisturbanceFieldTolerance,
            d.field_tolerance,
            1e-3,
            10.0,
        )?;
        check_range(
            Parameter::DisturbanceInclinationToleranceRad,
            d.inclination_tolerance_rad,
            1e-3,
            3.2,
        )?;
        check_range(
            Parameter::DisturbanceInclinationTauS,
            d.inclination_tau_s,
            1e-2,
            1e6,
        )?;
        check_range(Parameter::DisturbanceRecoveryS, d.recovery_s, 0.0, 1e6)?;
        check_range(
            Parameter::DisturbanceGyroGateFloorRad,
            d.gyro_gate_floor_rad,
            0.02,
            core::f32::consts::PI,
        )?;
        check_range(
            Parameter::DisturbanceGyroGateSigmas,
            d.gyro_gate_sigmas,
            1.0,
            100.0,
        )?;
        check_range(
            Parameter::DisturbanceGyroHoldMaxS,
            d.gyro_hold_max_s,
            0.0,
            60.0,
        )?;
        check_range(
            Parameter::FieldFilterTauS,
            self.field_filter_tau_s,
            0.0,
            10.0,
        )?;
        check_range(Parameter::MaxDtS, self.max_dt_s, 1e-4, 10.0)?;
        // At least the learners' largest step, so a gap they are told of is
        // not a jump.
        check_range(
            Parameter::MaxTimeJumpS,
            self.max_time_jump_s,
            self.max_dt_s,
            3600.0,
        )?;
        check_range(Parameter::MaxFieldG, self.max_field_g, 1e-3, 1e3)?;
        self.hard_iron.validate()?;
        self.soft_iron.validate()?;
        self.yaw_bias.validate()?;
        self.gnss_yaw.validate()
    }
}

/// The part of [`PipelineConfig`] the pipeline itself uses.
#[derive(Clone, Copy, Debug)]
pub(super) struct Settings {
    pub(super) learn_min_command: f32,
    pub(super) motor_shape: [f32; 3],
    pub(super) heading: HeadingConfig,
    pub(super) disturbance: DisturbanceConfig,
    pub(super) field_filter_tau_s: f32,
    pub(super) max_dt_s: f32,
    pub(super) max_time_jump_s: f32,
    pub(super) max_time_jump_us: u64,
    pub(super) max_field_g: f32,
}
