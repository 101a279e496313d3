//! `CompassPipeline`: one step per IMU tick.
//!
//! # Order of operations
//!
//! Every tick, in this order (the paper's sections 2–4 and eq. 5):
//!
//! 1. **Validate** the tick. Time must go forward; the field, attitude and
//!    motor commands must be finite and in range. A tick that fails is
//!    rejected whole: nothing is learned from it and the output carries the
//!    last good estimates, with no heading ([`NoHeading::Rejected`]). Optional
//!    inputs (GNSS, gyro, accelerometer, supply voltage) that are non-finite
//!    are dropped (treated as absent) and flagged; the tick goes on without them.
//! 2. **Motor interference** (eq. 8–9): `b_m = b_raw - sum_i dm_i(u_i)`.
//! 3. **Hard iron** (eq. 16–19), with a collective motor field learned in
//!    flight: the estimator learns from `b_m`, the motor term
//!    `h = mean_i g(u_i)` ([`PipelineConfig::motor_shape`]) and the gyro,
//!    and the corrected field is `c = b_m - s_hat - h m_hat` (`m_hat` zero
//!    until the data support it). Its block solve is spread over the ticks
//!    after the block ([`HardIronEstimator::advance`], called first on every
//!    tick but a compass sample's, when the caller has ticks without one,
//!    and the one after a GNSS sample's, which carries that sample's votes).
//! 4. **Disturbance check** (the paper's fourth class, navigation-frame
//!    dynamic interference): once the hard iron has settled, the field
//!    strength and inclination of `c` are compared with their learned values
//!    (and the inclination with the World Magnetic Model's, when one was
//!    handed in and the hard-iron estimator has not found it contradicted);
//!    a departure beyond [`DisturbanceConfig`] flags the heading
//!    [`Status::DEGRADED`] and freezes both learners while it lasts.
//! 5. **Heading** (eq. 5, corrected): `psi_m = heading(c_f) + declination`,
//!    where `c_f` is `c` through a gyro-aided filter that removes white compass
//!    noise without lag ([`PipelineConfig::field_filter_tau_s`]).
//! 6. **Heading bias** (eq. 27–30): the estimator sees `psi_m` and, on ticks
//!    with a fresh GNSS sample, learns `rho_hat`; the output heading is
//!    `psi = wrap(psi_m - rho_hat)`.
//!
//! # Time
//!
//! Time is an argument: [`Tick::time_us`], a `u64` of microseconds from any
//! origin, which keeps its resolution for half a million years. A tick whose
//! time does not increase ([`TickError::TimeNotIncreasing`]) or jumps ahead by
//! more than [`PipelineConfig::max_time_jump_s`] ([`TickError::TimeJump`]) is
//! rejected without touching any estimator; a few consistent ticks on a new
//! time base (a counter that wrapped, a driver restart, a long stall) move the
//! clock to it, with everything learned kept ([`crate::clock`]). Irregular
//! spacing is fine; a gap longer than
//! [`PipelineConfig::max_dt_s`] is flagged ([`Status::TIME_GAP`]) and the
//! learners see at most `max_dt_s`, so a stalled sensor cannot make one step
//! count for seconds of flight.
//!
//! # Rates
//!
//! `step` runs on every IMU tick (200–2000 Hz); the compass (10–400 Hz) and
//! the GNSS receiver (1–10 Hz) deliver at their own rates, and each sample
//! comes in the one tick it arrives on ([`Tick::field_g`], [`Tick::gnss`]).
//!
//! - **On a tick with a compass sample** steps 2–4 run on it. Its age
//!   ([`Tick::field_age_us`], the driver's conversion and bus time) is
//!   undone by the gyro: the Earth's part of the field is turned to the
//!   tick's time (`db/dt = -w x b`), the body-fixed hard iron is not. The
//!   learners see the sample once, paired with the tick's attitude and motor
//!   commands (the ones nearest its measurement that the pipeline has), and
//!   with the interval since the previous sample's measurement as its
//!   weight. A sample not newer than the last one, or older than
//!   [`PipelineConfig::max_dt_s`], is dropped ([`Status::INPUT_DROPPED`]).
//! - **On the ticks between** the heading is carried by the gyro: the last
//!   tick's heading turned by the ZYX yaw rate `(w_y d_y + w_z d_z) /
//!   (d_y^2 + d_z^2)` (the body rates `w`, the down vector `d`), its sine
//!   and cosine turned with it, no trigonometry; the filtered field is
//!   turned by the rotation since only when the next sample needs it.
//!   Without a gyro, after a gap or a tick without a heading, the heading
//!   is computed from the held field with the tick's tilt instead. The
//!   heading-bias stage runs as on any tick. [`Output::field_age_s`] is the
//!   age of the field behind the heading; [`Status::FIELD_FRESH`] marks the
//!   ticks with a sample. Before the first sample there is no heading
//!   ([`NoHeading::NoField`]).
//!
//! On the simulator (400 Hz IMU, `tests/rates.rs`) a 25–100 Hz compass
//! whose samples are 0–20 ms old gives the heading within 0.3 deg RMS of a
//! fresh sample every tick; not told the age, a 50 Hz compass 20 ms late
//! costs 0.08–0.12 deg.
//!
//! # State and calibration
//!
//! Configuration is validated once, in [`CompassPipeline::new`]. The state is
//! plain data; everything learned comes out of [`CompassPipeline::calibration`]
//! as a [`Calibration`] that firmware saves (see [`crate::persist`]) and hands
//! back to [`CompassPipeline::restore`] after a restart.

use crate::clock::{Clock, Verdict};
use crate::earth_field::EarthField;
use crate::error::{
    CalibrationError, CalibrationField, ConfigError, InitError, Parameter, check_range,
};
use crate::frame::{Attitude, AttitudeError, Tilt, Vec3};
use crate::hard_iron::{HardIronConfig, HardIronEstimator, HardIronStatus, HardIronUpdate};
use crate::heading::{Declination, HeadingConfig, HeadingError, true_heading_sin_cos_per_nose};
use crate::math;
use crate::motor::{MotorError, MotorModel};
use crate::yaw_bias::{GnssVelocity, YawBiasConfig, YawBiasEstimator, YawBiasInput, YawBiasStatus};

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
    /// Heading-bias estimator.
    pub yaw_bias: YawBiasConfig,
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
    /// coefficients `(c1, c2, c3)` of the cubic `g(u) = c1 u + c2 u^2 + c3
    /// u^3`, with `|c1| + |c2| + |c3|` at most 10. The motor term the hard-iron stage learns
    /// against is `h = mean_i g(u_i)` (see [`crate::hard_iron`]). Default
    /// `(0, 1, 0)`: a motor's current, and with it its field, grows about
    /// as its thrust, the square of the command.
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
        yaw_bias: YawBiasConfig::DEFAULT,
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
        // |g(u)| <= |c1| + |c2| + |c3| on [0, 1]: within what the hard-iron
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
        self.yaw_bias.validate()
    }
}

/// One IMU tick, as firmware has it.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Tick<const N: usize> {
    /// Monotonic time, µs, from any origin.
    pub time_us: u64,
    /// Raw magnetometer sample, body FRD, gauss, before any correction:
    /// only on the tick it arrives (`None` on the others, see the module
    /// docs on rates).
    pub field_g: Option<Vec3>,
    /// How long before `time_us` the compass sample was measured, µs (its
    /// driver's conversion and bus time); 0 when unknown.
    pub field_age_us: u32,
    /// Attitude from the AHRS (only the tilt is used).
    pub attitude: Attitude,
    /// Motor commands, normalised: 0 stopped, 1 full; motor 1..N as in the mixer.
    pub motors: [f32; N],
    /// Battery voltage, V, when known (scales the motor model, see [`crate::motor`]).
    pub supply_v: Option<f32>,
    /// A GNSS velocity sample, only on the tick it arrives.
    pub gnss: Option<GnssVelocity>,
    /// The pilot commands forward/backward velocity alone (pitch stick) in a
    /// velocity mode; `None` when firmware does not report it.
    pub forward_only: Option<bool>,
    /// Body rates, FRD, rad/s.
    pub gyro_rad_s: Option<Vec3>,
    /// Specific force, body FRD, m/s^2 (about `(0, 0, -9.81)` level and still).
    pub accel_m_s2: Option<Vec3>,
}

impl<const N: usize> Tick<N> {
    /// A tick with the required inputs (time, attitude, motor commands) and
    /// none of the optional ones: no compass sample, no GNSS, gyro,
    /// accelerometer, voltage or stick report. Add those that this tick has
    /// with the `with_*` methods.
    pub const fn new(time_us: u64, attitude: Attitude, motors: [f32; N]) -> Self {
        Self {
            time_us,
            field_g: None,
            field_age_us: 0,
            attitude,
            motors,
            supply_v: None,
            gnss: None,
            forward_only: None,
            gyro_rad_s: None,
            accel_m_s2: None,
        }
    }

    /// With the compass sample that arrived on this tick, gauss.
    #[must_use]
    pub const fn with_field(mut self, field_g: Vec3) -> Self {
        self.field_g = Some(field_g);
        self
    }

    /// With the compass sample's age at `time_us`, µs.
    #[must_use]
    pub const fn with_field_age_us(mut self, age_us: u32) -> Self {
        self.field_age_us = age_us;
        self
    }

    /// With the GNSS velocity sample that arrived on this tick.
    #[must_use]
    pub const fn with_gnss(mut self, gnss: GnssVelocity) -> Self {
        self.gnss = Some(gnss);
        self
    }

    /// With the body rates, FRD, rad/s.
    #[must_use]
    pub const fn with_gyro(mut self, gyro_rad_s: Vec3) -> Self {
        self.gyro_rad_s = Some(gyro_rad_s);
        self
    }

    /// With the specific force, body FRD, m/s^2.
    #[must_use]
    pub const fn with_accel(mut self, accel_m_s2: Vec3) -> Self {
        self.accel_m_s2 = Some(accel_m_s2);
        self
    }

    /// With the battery voltage, V.
    #[must_use]
    pub const fn with_supply_v(mut self, supply_v: f32) -> Self {
        self.supply_v = Some(supply_v);
        self
    }

    /// With the pilot's forward-only stick report.
    #[must_use]
    pub const fn with_forward_only(mut self, forward_only: bool) -> Self {
        self.forward_only = Some(forward_only);
        self
    }
}

/// Why a tick was rejected whole.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum TickError {
    /// The pipeline is idle ([`CompassPipeline::idle`]): not started with
    /// [`CompassPipeline::init`] or [`CompassPipeline::init_with_calibration`].
    NotStarted,
    /// `time_us` is not later than the previous accepted tick's.
    TimeNotIncreasing,
    /// `time_us` is later than the previous accepted tick's by more than
    /// [`PipelineConfig::max_time_jump_s`].
    TimeJump,
    /// The field has a NaN or infinite component.
    NonFiniteField,
    /// The field is zero or above [`PipelineConfig::max_field_g`].
    FieldOutOfRange,
    /// The attitude is invalid.
    Attitude(AttitudeError),
    /// A motor command is invalid.
    Motor(MotorError),
}

impl core::fmt::Display for TickError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NotStarted => f.write_str("the compass pipeline is not started"),
            Self::TimeNotIncreasing => {
                f.write_str("tick time is not later than the previous tick's")
            }
            Self::TimeJump => f.write_str(
                "tick time is later than the previous tick's by more than max_time_jump_s",
            ),
            Self::NonFiniteField => f.write_str("compass field is not finite"),
            Self::FieldOutOfRange => f.write_str("compass field is zero or beyond max_field_g"),
            Self::Attitude(e) => write!(f, "attitude: {e}"),
            Self::Motor(e) => write!(f, "motor commands: {e}"),
        }
    }
}

impl core::error::Error for TickError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            Self::Attitude(e) => Some(e),
            Self::Motor(e) => Some(e),
            _ => None,
        }
    }
}

/// Why an output carries no heading.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum NoHeading {
    /// The tick was rejected.
    Rejected(TickError),
    /// The field sample was a spike (rejected by the hard-iron stage).
    Spike,
    /// No compass sample has arrived yet.
    NoField,
    /// The geometry gives no heading (near a pole, nose vertical, ...).
    Heading(HeadingError),
}

impl core::fmt::Display for NoHeading {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Rejected(e) => write!(f, "tick rejected: {e}"),
            Self::Spike => f.write_str("compass sample rejected as a spike"),
            Self::NoField => f.write_str("no compass sample yet"),
            Self::Heading(e) => write!(f, "no heading: {e}"),
        }
    }
}

impl core::error::Error for NoHeading {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            Self::Rejected(e) => Some(e),
            Self::Heading(e) => Some(e),
            _ => None,
        }
    }
}

bitflags::bitflags! {
    /// Status flags of one output, for logs and for the autopilot's health
    /// checks: a typed flag set (`contains`, `|`, `bits`, iteration over the
    /// set flags by name).
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Hash)]
    pub struct Status: u16 {
        /// The tick was rejected whole.
        const REJECTED = 1 << 0;
        /// A navigation-frame disturbance is present: heading degraded, learning frozen.
        const DEGRADED = 1 << 1;
        /// A motor command was outside [0, 1] and was clamped.
        const MOTOR_CLAMPED = 1 << 2;
        /// The hard-iron estimate has converged.
        const HARD_IRON_CONVERGED = 1 << 3;
        /// The heading-bias estimate has converged.
        const YAW_BIAS_CONVERGED = 1 << 4;
        /// The hard-iron stage learned on this tick.
        const HARD_IRON_LEARNED = 1 << 5;
        /// The heading-bias stage learned on this tick.
        const YAW_BIAS_LEARNED = 1 << 6;
        /// An optional input (GNSS, gyro, accelerometer, voltage) was non-finite and dropped.
        const INPUT_DROPPED = 1 << 7;
        /// The field sample was a spike.
        const SPIKE = 1 << 8;
        /// The gap since the previous tick, or since the previous compass
        /// sample, exceeded [`PipelineConfig::max_dt_s`].
        const TIME_GAP = 1 << 9;
        /// The motor model was scaled by the supply voltage.
        const VOLTAGE_SCALED = 1 << 10;
        /// The heading-bias stage cannot learn for a reason the caller controls:
        /// the last GNSS sample came with an absurd speed accuracy, or with no
        /// usable accelerometer and no forward-only stick report.
        /// [`Diagnostics::yaw_bias`]`.blocked` says which.
        const YAW_BIAS_BLOCKED = 1 << 11;
        /// The tick carried a compass sample and it was used.
        const FIELD_FRESH = 1 << 12;
        /// The calibration is worth saving: the hard iron has converged and
        /// [`CompassPipeline::calibration`] has moved by more than
        /// [`SAVE_FIELD_FRACTION`] of the field strength (hard iron or
        /// collective motor field) or, with the heading bias converged, by
        /// more than [`SAVE_YAW_BIAS_RAD`] (heading bias) since it was
        /// last saved ([`CompassPipeline::mark_saved`]) or restored; after
        /// a cold start, as soon as the hard iron has converged. Evaluated
        /// on the ticks with a compass sample, held on the others.
        const CALIBRATION_WORTH_SAVING = 1 << 13;
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for Status {
    fn format(&self, f: defmt::Formatter) {
        defmt::write!(f, "Status({=u16:#b})", self.bits());
    }
}

/// What one step gives back.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct Output {
    /// True heading, rad, clockwise from true north, (-pi, pi]; or why there is none.
    pub heading_rad: Result<f32, NoHeading>,
    /// The field after every body-frame correction (motor, hard iron), gauss.
    /// On a rejected tick, the last good one.
    pub field_g: Vec3,
    /// Current hard-iron estimate, gauss.
    pub hard_iron_g: Vec3,
    /// The collective motor field learned in flight as removed from the
    /// last compass sample (at its motor commands), body FRD, gauss: zero
    /// until the flight's data support one. The whole body-frame correction
    /// is the motor model's field, `hard_iron_g` and this.
    pub motor_collective_g: Vec3,
    /// Current heading-bias estimate `rho_hat`, rad.
    pub yaw_bias_rad: f32,
    /// Age of the compass sample behind the heading, s: 0 on a tick with a
    /// fresh sample (its `field_age_us` aside), growing while the gyro
    /// carries the heading between samples; `None` before the first.
    pub field_age_s: Option<f32>,
    /// Flags.
    pub status: Status,
}

/// Everything learned, as plain data: save it, restore it after a restart.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Calibration<const N: usize> {
    /// Motor interference model (from the ground test).
    pub motor: MotorModel<N>,
    /// Hard-iron estimate, body FRD, gauss.
    pub hard_iron_g: Vec3,
    /// Collective motor field learned in flight, body FRD, gauss at motor
    /// term `h = 1` (see [`PipelineConfig::motor_shape`]), on top of
    /// `motor`; zero until a flight's data support one.
    pub motor_collective_g: Vec3,
    /// Heading-bias estimate, rad.
    pub yaw_bias_rad: f32,
    /// Learned field strength, gauss, when known.
    pub field_strength_g: Option<f32>,
    /// Learned inclination, rad (positive down), when known.
    pub inclination_rad: Option<f32>,
}

impl<const N: usize> Calibration<N> {
    /// Nothing learned, no motor model.
    pub const fn empty() -> Self {
        Self {
            motor: MotorModel::zero(),
            hard_iron_g: Vec3::ZERO,
            motor_collective_g: Vec3::ZERO,
            yaw_bias_rad: 0.0,
            field_strength_g: None,
            inclination_rad: None,
        }
    }
}

/// A diagnostic view of the whole pipeline, for logs.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct Diagnostics {
    /// Hard-iron stage.
    pub hard_iron: HardIronStatus,
    /// Heading-bias stage.
    pub yaw_bias: YawBiasStatus,
    /// Learned inclination, rad, when known.
    pub inclination_rad: Option<f32>,
    /// How long the current disturbance has lasted, s (0 when none).
    pub disturbed_s: f32,
    /// Ticks accepted and rejected since construction.
    pub ticks_accepted: u32,
    /// Ticks rejected whole.
    pub ticks_rejected: u32,
}

/// The whole compass: motor model, hard iron, heading, heading bias.
#[derive(Clone, Debug)]
pub struct CompassPipeline<const N: usize> {
    /// The pipeline's own settings; the estimators keep theirs, so nothing is
    /// stored twice.
    config: Settings,
    declination: Declination,
    /// The configuration fixed the declination.
    declination_fixed: bool,
    earth_field: Option<EarthField>,
    motor: MotorModel<N>,
    hard_iron: HardIronEstimator,
    /// Motor term of the last compass sample.
    motor_term: f32,
    /// The last accepted tick brought a compass sample.
    last_tick_sampled: bool,
    yaw_bias: YawBiasEstimator,
    clock: Clock,
    inclination: Option<Inclination>,
    /// `cos` of [`DisturbanceConfig::inclination_tolerance_rad`] (below -1
    /// when the tolerance is pi or more), so the per-tick test needs no angle.
    inclination_tolerance_cos: f32,
    /// The World Magnetic Model's inclination and the cosine of the
    /// tolerance around it, while the disturbance check compares with it.
    model_inclination: Option<(Inclination, f32)>,
    /// Learning time since the inclination learner last ran, s.
    inclination_pending_s: f32,
    disturbed_s: f32,
    last_field: Vec3,
    filtered_field: Option<Vec3>,
    /// The body's rotation since `filtered_field` was last turned, rad.
    filter_turn: Vec3,
    /// The last tick's true heading and its per-nose sine and cosine, for
    /// the ticks between compass samples to carry by the gyro.
    carried: Option<(f32, (f32, f32))>,
    /// Measurement time of the last compass sample used, µs.
    last_field_time_us: Option<u64>,
    /// Age of the field behind the heading, s; `None` before the first.
    field_age_s: Option<f32>,
    /// The disturbance check's verdict on the last compass sample.
    degraded: bool,
    accepted: u32,
    rejected: u32,
    /// Started by `init` or `init_with_calibration`; `false` when idle.
    started: bool,
    /// The calibration last saved or restored; `None` after a cold start.
    saved: Option<Saved>,
    /// [`Status::CALIBRATION_WORTH_SAVING`] as of the last compass sample.
    worth_saving: bool,
}

impl<const N: usize> CompassPipeline<N> {
    /// A pipeline that is not started, every byte zero: a `static` holding
    /// it lands in `.bss`, with no `Option` around it and nothing copied
    /// from flash at boot. [`step`](Self::step) rejects every tick
    /// ([`TickError::NotStarted`]) until [`init`](Self::init) or
    /// [`init_with_calibration`](Self::init_with_calibration) starts it in
    /// place:
    ///
    /// ```
    /// use multirotor_compass::{CompassPipeline, MotorModel, PipelineConfig};
    ///
    /// // In firmware a `static`, e.g. `Mutex<RefCell<CompassPipeline<6>>>`
    /// // (`cortex_m::interrupt::Mutex`) initialised with
    /// // `Mutex::new(RefCell::new(CompassPipeline::idle()))`.
    /// const IDLE: CompassPipeline<6> = CompassPipeline::idle();
    /// let mut compass = IDLE;
    /// assert!(!compass.is_started());
    /// // At boot: started in place.
    /// compass.init(PipelineConfig::DEFAULT, MotorModel::zero())?;
    /// assert!(compass.is_started());
    /// # Ok::<(), multirotor_compass::InitError>(())
    /// ```
    pub const fn idle() -> Self {
        Self {
            config: Settings {
                learn_min_command: 0.0,
                motor_shape: [0.0; 3],
                heading: HeadingConfig {
                    min_horizontal_ratio: 0.0,
                    min_nose_horizontal: 0.0,
                },
                disturbance: DisturbanceConfig {
                    field_tolerance: 0.0,
                    inclination_tolerance_rad: 0.0,
                    inclination_tau_s: 0.0,
                    recovery_s: 0.0,
                },
                field_filter_tau_s: 0.0,
                max_dt_s: 0.0,
                max_time_jump_s: 0.0,
                max_time_jump_us: 0,
                max_field_g: 0.0,
            },
            declination: Declination::UNSET,
            declination_fixed: false,
            earth_field: None,
            motor: MotorModel::zero(),
            hard_iron: HardIronEstimator::idle(),
            motor_term: 0.0,
            last_tick_sampled: false,
            yaw_bias: YawBiasEstimator::idle(),
            clock: Clock::new(),
            inclination: None,
            inclination_tolerance_cos: 0.0,
            model_inclination: None,
            inclination_pending_s: 0.0,
            disturbed_s: 0.0,
            last_field: Vec3::ZERO,
            filtered_field: None,
            filter_turn: Vec3::ZERO,
            carried: None,
            last_field_time_us: None,
            field_age_s: None,
            degraded: false,
            accepted: 0,
            rejected: 0,
            started: false,
            saved: None,
            worth_saving: false,
        }
    }

    /// A pipeline with nothing learned and the given motor model. The heading
    /// bias starts at 0 with the prior of a new estimator
    /// ([`YawBiasConfig::initial_sigma_rad`]), not that of a restored one:
    /// nothing was saved. [`idle`](Self::idle) then [`init`](Self::init)
    /// does the same in place.
    pub fn new(config: PipelineConfig, motor: MotorModel<N>) -> Result<Self, InitError> {
        let mut p = Self::idle();
        p.init(config, motor)?;
        Ok(p)
    }

    /// A pipeline starting warm from a saved calibration.
    /// [`idle`](Self::idle) then
    /// [`init_with_calibration`](Self::init_with_calibration) does the same
    /// in place.
    pub fn with_calibration(
        config: PipelineConfig,
        cal: &Calibration<N>,
    ) -> Result<Self, InitError> {
        let mut p = Self::idle();
        p.init_with_calibration(config, cal)?;
        Ok(p)
    }

    /// Starts (or restarts) the pipeline in place, cold: as
    /// [`new`](Self::new), without building a second pipeline on the stack.
    /// Everything before is forgotten: the time base, what was learned, the
    /// Earth's field handed in. On an error the pipeline is left idle.
    pub fn init(&mut self, config: PipelineConfig, motor: MotorModel<N>) -> Result<(), InitError> {
        self.init_with_calibration(
            config,
            &Calibration {
                motor,
                ..Calibration::empty()
            },
        )?;
        match YawBiasEstimator::new(config.yaw_bias) {
            Ok(y) => self.yaw_bias = y,
            Err(e) => {
                *self = Self::idle();
                return Err(e.into());
            }
        }
        // Nothing saved: the first converged calibration is worth saving.
        self.saved = None;
        Ok(())
    }

    /// Starts (or restarts) the pipeline in place, warm from a saved
    /// calibration: as [`with_calibration`](Self::with_calibration).
    /// Everything before is forgotten: the time base, what was learned, the
    /// Earth's field handed in. On an error the pipeline is left idle.
    pub fn init_with_calibration(
        &mut self,
        config: PipelineConfig,
        cal: &Calibration<N>,
    ) -> Result<(), InitError> {
        let started = self.start(config, cal);
        if started.is_err() {
            *self = Self::idle();
        }
        started
    }

    /// Back to a cold start in place, keeping the configuration, the motor
    /// model and the Earth's field: as [`init`](Self::init) with
    /// [`config`](Self::config) and the motor model in use. An idle
    /// pipeline stays idle.
    pub fn reset(&mut self) {
        if !self.started {
            return;
        }
        let (config, motor, earth_field) = (self.config(), self.motor, self.earth_field);
        // Cannot fail: the configuration and the model were accepted before.
        if self.init(config, motor).is_ok() {
            self.set_earth_field(earth_field.as_ref());
        }
    }

    fn start(&mut self, config: PipelineConfig, cal: &Calibration<N>) -> Result<(), InitError> {
        config.validate()?;
        let declination =
            Declination::new(config.declination_rad.unwrap_or(0.0)).ok_or(ConfigError {
                parameter: Parameter::DeclinationRad,
            })?;
        *self = Self::idle();
        self.config = Settings {
            heading: config.heading,
            disturbance: config.disturbance,
            field_filter_tau_s: config.field_filter_tau_s,
            max_dt_s: config.max_dt_s,
            max_time_jump_s: config.max_time_jump_s,
            // Once, here: a float to 64-bit conversion is a software call on
            // a Cortex-M4F.
            max_time_jump_us: (config.max_time_jump_s * 1e6) as u64,
            max_field_g: config.max_field_g,
            learn_min_command: config.learn_min_command,
            motor_shape: config.motor_shape,
        };
        self.declination = declination;
        self.declination_fixed = config.declination_rad.is_some();
        self.motor = cal.motor;
        self.hard_iron = HardIronEstimator::new(config.hard_iron)?;
        self.yaw_bias = YawBiasEstimator::new(config.yaw_bias)?;
        self.inclination_tolerance_cos =
            tolerance_cos(config.disturbance.inclination_tolerance_rad);
        self.started = true;
        Ok(self.restore(cal)?)
    }

    /// `true` once started ([`init`](Self::init),
    /// [`init_with_calibration`](Self::init_with_calibration), or built by
    /// [`new`](Self::new) or [`with_calibration`](Self::with_calibration));
    /// `false` while [`idle`](Self::idle).
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Replaces everything learned with `cal` (the time base is kept).
    ///
    /// A calibration with invalid values is refused and the pipeline is left as it was.
    /// The hard iron is then the prior of the in-flight estimator: kept unless the
    /// flight's data contradict it, and dropped when they do
    /// ([`HardIronStatus::calibration_dropped`] in [`CompassPipeline::diagnostics`]).
    /// Also the reference of [`Status::CALIBRATION_WORTH_SAVING`]: what is
    /// restored counts as saved.
    pub fn restore(&mut self, cal: &Calibration<N>) -> Result<(), CalibrationError> {
        if !self.started {
            return Err(CalibrationError::NotStarted);
        }
        cal.motor.validate().map_err(CalibrationError::Motor)?;
        let value = CalibrationError::Value;
        if !cal.hard_iron_g.norm_squared().is_finite() {
            return Err(value(CalibrationField::HardIron));
        }
        if !cal.motor_collective_g.norm_squared().is_finite() {
            return Err(value(CalibrationField::MotorCollective));
        }
        if let Some(f) = cal.field_strength_g
            && !(f.is_finite() && f > 0.0 && (f * f).is_finite())
        {
            return Err(value(CalibrationField::FieldStrength));
        }
        if !cal.yaw_bias_rad.is_finite() {
            return Err(value(CalibrationField::YawBias));
        }
        if let Some(i) = cal.inclination_rad
            && !(-core::f32::consts::FRAC_PI_2..=core::f32::consts::FRAC_PI_2).contains(&i)
        {
            return Err(value(CalibrationField::Inclination));
        }
        // The values were checked above, and the configurations when the
        // pipeline was started: neither can fail.
        let hard_iron = HardIronEstimator::restore(
            *self.hard_iron.config(),
            cal.hard_iron_g,
            cal.motor_collective_g,
            cal.field_strength_g,
        )
        .map_err(|_| value(CalibrationField::HardIron))?;
        let yaw_bias = YawBiasEstimator::restore(*self.yaw_bias.config(), cal.yaw_bias_rad)
            .map_err(|_| value(CalibrationField::YawBias))?;
        self.motor = cal.motor;
        self.hard_iron = hard_iron;
        self.hard_iron.set_inclination(
            self.earth_field
                .map(|f| (f.inclination_rad, f.inclination_sigma_rad)),
        );
        self.yaw_bias = yaw_bias;
        self.inclination = cal.inclination_rad.map(Inclination::new);
        self.inclination_pending_s = 0.0;
        self.disturbed_s = 0.0;
        // The offsets changed: the next heading is computed whole.
        self.carried = None;
        self.saved = Some(Saved {
            hard_iron_g: cal.hard_iron_g,
            motor_collective_g: cal.motor_collective_g,
            yaw_bias_rad: cal.yaw_bias_rad,
        });
        self.worth_saving = false;
        Ok(())
    }

    /// Records [`calibration`](Self::calibration) as saved: clears
    /// [`Status::CALIBRATION_WORTH_SAVING`] until the calibration moves
    /// again. Call it once the blob is written (or queued for writing).
    pub fn mark_saved(&mut self) {
        self.saved = Some(Saved {
            hard_iron_g: self.hard_iron.offset_g(),
            motor_collective_g: self.hard_iron.motor_collective_g(),
            yaw_bias_rad: self.yaw_bias.bias_rad(),
        });
        self.worth_saving = false;
    }

    /// [`Status::CALIBRATION_WORTH_SAVING`] for the calibration as it is now.
    fn calibration_worth_saving(&self) -> bool {
        if !self.hard_iron.is_converged() {
            return false;
        }
        let Some(saved) = &self.saved else {
            return true;
        };
        let limit = self
            .hard_iron
            .field_strength_g()
            .map_or(0.0, |b| SAVE_FIELD_FRACTION * b);
        let moved = |a: Vec3, b: Vec3| (a - b).norm_squared() > limit * limit;
        moved(self.hard_iron.offset_g(), saved.hard_iron_g)
            || moved(
                self.hard_iron.motor_collective_g(),
                saved.motor_collective_g,
            )
            || (self.yaw_bias.is_converged()
                && crate::frame::wrap_pi(self.yaw_bias.bias_rad() - saved.yaw_bias_rad).abs()
                    > SAVE_YAW_BIAS_RAD)
    }

    /// Hands in the Earth's field where the vehicle flies (from
    /// [`EarthField::at`], evaluated off the IMU path, e.g. in the GNSS task,
    /// when [`EarthField::needs_update`] says so), or `None` to go back to
    /// flying without one. With it the declination follows the model
    /// unless the configuration fixes one.
    /// Cheap: no model evaluation happens here.
    pub fn set_earth_field(&mut self, field: Option<&EarthField>) {
        // The declination may change: the next heading is computed whole.
        self.carried = None;
        // The declination's sine and cosine are computed once, and double
        // as its validity test.
        let usable = field
            .filter(|f| {
                math::is_finite(f.inclination_rad) && math::is_finite(f.inclination_sigma_rad)
            })
            .and_then(|f| Some((*f, Declination::new(f.declination_rad)?)));
        self.earth_field = usable.map(|(f, _)| f);
        // The model's inclination with the check's tolerance widened by three
        // of the model's sigmas and of the local deviation the hard-iron
        // estimator allows (3 deg by default): 15 deg in all, where the
        // recorded flights' compasses sit within 2-8 deg of the model.
        self.model_inclination = usable.map(|(f, _)| {
            let local = self.hard_iron.config().inclination_sigma_rad;
            let sigma =
                math::sqrt(f.inclination_sigma_rad * f.inclination_sigma_rad + local * local);
            (
                Inclination::new(f.inclination_rad),
                tolerance_cos(self.config.disturbance.inclination_tolerance_rad + 3.0 * sigma),
            )
        });
        self.hard_iron
            .set_inclination(usable.map(|(f, _)| (f.inclination_rad, f.inclination_sigma_rad)));
        if !self.declination_fixed
            && let Some(d) = usable.map_or_else(|| Declination::new(0.0), |(_, d)| Some(d))
        {
            self.declination = d;
        }
    }

    /// The Earth's field in use, if one was handed in.
    pub fn earth_field(&self) -> Option<&EarthField> {
        self.earth_field.as_ref()
    }

    /// The declination in use, rad.
    pub fn declination_rad(&self) -> f32 {
        self.declination.rad
    }

    /// Everything learned so far.
    pub fn calibration(&self) -> Calibration<N> {
        Calibration {
            motor: self.motor,
            hard_iron_g: self.hard_iron.offset_g(),
            motor_collective_g: self.hard_iron.motor_collective_g(),
            yaw_bias_rad: self.yaw_bias.bias_rad(),
            field_strength_g: self.hard_iron.field_strength_g(),
            inclination_rad: self.inclination.map(|i| i.rad),
        }
    }

    /// The configuration in force.
    pub fn config(&self) -> PipelineConfig {
        let c = &self.config;
        PipelineConfig {
            declination_rad: self.declination_fixed.then_some(self.declination.rad),
            learn_min_command: c.learn_min_command,
            motor_shape: c.motor_shape,
            heading: c.heading,
            hard_iron: *self.hard_iron.config(),
            yaw_bias: *self.yaw_bias.config(),
            disturbance: c.disturbance,
            field_filter_tau_s: c.field_filter_tau_s,
            max_dt_s: c.max_dt_s,
            max_time_jump_s: c.max_time_jump_s,
            max_field_g: c.max_field_g,
        }
    }

    /// A view of every stage's internal state.
    pub fn diagnostics(&self) -> Diagnostics {
        Diagnostics {
            hard_iron: self.hard_iron.status(),
            yaw_bias: self.yaw_bias.status(),
            inclination_rad: self.inclination.map(|i| i.rad),
            disturbed_s: self.disturbed_s,
            ticks_accepted: self.accepted,
            ticks_rejected: self.rejected,
        }
    }

    /// Processes one IMU tick. See the module docs for the order of operations.
    pub fn step(&mut self, tick: &Tick<N>) -> Output {
        let mut status = Status::default();
        // The attitude is converted here rather than inside `check`, so that
        // its frame does not sit on top of `check`'s (the deepest stack of a
        // tick); `check` still reports its error in the documented order.
        let tilt = tick.attitude.tilt();
        // Matched by reference: moving the checked inputs out of the
        // `Result` would copy them.
        let jump_us = self.config.max_time_jump_us;
        let verdict = self.clock.judge(tick.time_us, jump_us);
        let checked = self.check(tick, tilt, verdict, &mut status);
        let checked = match &checked {
            Ok(c) => c,
            Err(e) => {
                // A rejected time may be the first of a new time base.
                if matches!(verdict, Verdict::Behind | Verdict::Ahead) {
                    self.clock.record(tick.time_us, jump_us, verdict);
                }
                self.rejected = self.rejected.saturating_add(1);
                status.set(Status::REJECTED, true);
                return self.output(Err(NoHeading::Rejected(*e)), status);
            }
        };
        self.accepted = self.accepted.saturating_add(1);
        // The interval since the last accepted tick, s, as elapsed. The u64
        // difference keeps full resolution however long the uptime.
        self.clock.record(tick.time_us, jump_us, verdict);
        let (elapsed_s, resync) = match verdict {
            Verdict::Accept { elapsed_us } => (elapsed_us.map(micros_to_s), false),
            // A new time base: the first tick after a gap of unknown length,
            // and the last compass sample's time is on the old base.
            _ => {
                self.last_field_time_us = None;
                self.field_age_s = None;
                (None, true)
            }
        };
        let gap = resync || elapsed_s.is_some_and(|dt| dt > self.config.max_dt_s);
        status.set(Status::TIME_GAP, gap);
        // What the time-constant learners see: never more than `max_dt_s`.
        let dt_s = elapsed_s.map(|dt| math::min(dt, self.config.max_dt_s));
        // Nothing is learned across a gap: the pairs and intervals the learners
        // rely on do not connect through it.
        // The mean command against the threshold, as sums: no division per
        // tick, and with no motors (N = 0) the learners always run. A NaN
        // cannot reach here (`check` rejected non-finite commands).
        let command_sum: f32 = tick.motors.iter().sum();
        let learn = !gap && command_sum >= self.config.learn_min_command * N as f32;

        // The hard-iron stage's last block solve, spread over the ticks
        // after it: not onto the tick that votes on a GNSS sample (the one
        // after the sample's) nor the one after that, which settles the
        // votes, and not onto a compass sample's tick when the caller has
        // ticks without one, which take it instead.
        let sampled = tick.field_g.is_some();
        let between = !sampled || self.last_tick_sampled;
        if between && !self.yaw_bias.has_deferred_work() {
            self.hard_iron.advance();
        }
        self.last_tick_sampled = sampled;
        // The compass sample, when this tick brings one (eq. 8–9 applied).
        let sample = self.take_sample(tick, checked, &mut status);
        let fresh = sample.is_some();
        let mut spike = false;
        if let Some(FieldSample {
            motor_free,
            motor_term,
            dt_s: field_dt,
            gap: field_gap,
            age_s,
        }) = sample
        {
            status.set(Status::TIME_GAP, gap || field_gap);
            self.motor_term = motor_term;
            let learn = learn && !field_gap;
            // Disturbance check against what was learned before this sample.
            // The same probe feeds the inclination learner below: one
            // hard-iron step later the sample differs by far less than that
            // learner averages.
            let probe = Probe::new(
                self.hard_iron.corrected(motor_free, motor_term),
                &checked.tilt,
            );
            self.degraded = self.disturbed(&probe, motor_free, motor_term);
            if let Some(dt) = field_dt {
                self.disturbed_s = if self.degraded {
                    self.disturbed_s + dt
                } else {
                    0.0
                };
                if self.disturbed_s > self.config.disturbance.recovery_s {
                    // A lasting change is the new normal, not a disturbance:
                    // a local anomaly the model does not know, too, until
                    // the next model field is handed in.
                    self.inclination = None;
                    self.model_inclination = None;
                    self.disturbed_s = 0.0;
                }
            }
            // Eq. 16–19.
            if let Some(dt) = field_dt {
                match self.hard_iron.update(
                    motor_free,
                    motor_term,
                    checked.tilt.down(),
                    checked.gyro,
                    dt,
                    learn && !self.degraded,
                ) {
                    HardIronUpdate::Learned => status.set(Status::HARD_IRON_LEARNED, true),
                    HardIronUpdate::RejectedSpike => spike = true,
                    _ => {}
                }
            }
            if !spike {
                self.last_field = self.hard_iron.corrected(motor_free, motor_term);
                self.field_age_s = Some(age_s);
            }
            if let Some(dt) = field_dt
                && !spike
                && self.hard_iron.is_settled()
                && learn
                && !self.degraded
            {
                // A 20 s moving mean gains nothing from 200 samples a second:
                // it takes one every INCLINATION_STEP_S with their summed
                // weight, and not on a GNSS sample's tick (the dearest).
                self.inclination_pending_s += dt;
                let due =
                    self.inclination_pending_s >= INCLINATION_STEP_S && checked.gnss.is_none();
                if self.inclination.is_none() || due {
                    self.learn_inclination(&probe, self.inclination_pending_s);
                    self.inclination_pending_s = 0.0;
                }
            }
        }
        status.set(Status::SPIKE, spike);
        status.set(Status::DEGRADED, self.degraded);
        status.set(Status::HARD_IRON_CONVERGED, self.hard_iron.is_converged());
        if fresh {
            self.worth_saving = self.calibration_worth_saving();
        }
        if spike {
            self.propagate_field(None, checked.gyro, dt_s, gap);
            self.age_field(elapsed_s);
            return self.output(Err(NoHeading::Spike), status);
        }
        if !fresh {
            self.age_field(elapsed_s);
        }
        status.set(Status::FIELD_FRESH, fresh);
        if self.field_age_s.is_none() {
            return self.output(Err(NoHeading::NoField), status);
        }
        // Between compass samples the heading is carried by the gyro (no
        // trigonometry), and the filtered field turned only when the next
        // sample needs it.
        let carried = match (fresh || gap, self.carried, checked.gyro, dt_s) {
            (false, Some(c), Some(w), Some(dt)) => {
                carry_heading(c, w, checked.tilt.down(), dt, &self.config.heading)
                    .inspect(|_| self.filter_turn += w * dt)
            }
            _ => None,
        };
        let heading = match carried {
            Some(c) => Ok(c),
            None => {
                let smoothed =
                    self.propagate_field(fresh.then_some(self.last_field), checked.gyro, dt_s, gap);
                // Eq. 5 with declination.
                true_heading_sin_cos_per_nose(
                    smoothed,
                    &checked.tilt,
                    &self.declination,
                    &self.config.heading,
                )
            }
        };
        self.carried = heading.ok();
        // Then eq. 27–30.
        let (heading, heading_sin_cos) = match heading {
            Ok(h) => h,
            Err(e) => {
                status.set(Status::YAW_BIAS_CONVERGED, self.yaw_bias.is_converged());
                status.set(Status::YAW_BIAS_BLOCKED, self.yaw_bias.blocked().is_some());
                return self.output(Err(NoHeading::Heading(e)), status);
            }
        };
        // The estimator detects a stalled caller itself, from the real interval.
        if let Some(elapsed) = elapsed_s {
            let input = YawBiasInput {
                dt_s: elapsed,
                heading_rad: heading,
                tilt: checked.tilt,
                gnss: checked.gnss,
                forward_only: tick.forward_only,
                gyro_rad_s: checked.gyro,
                accel_m_s2: checked.accel,
                heading_sin_cos: Some(heading_sin_cos),
            };
            let before = self.yaw_bias.bias_rad();
            // `check` validated every input the estimator would check again;
            // the sine and cosine are per nose length (`per_nose`).
            self.yaw_bias
                .update_valid(&input, learn && !self.degraded, true, true);
            status.set(Status::YAW_BIAS_LEARNED, self.yaw_bias.bias_rad() != before);
        }
        status.set(Status::YAW_BIAS_CONVERGED, self.yaw_bias.is_converged());
        status.set(Status::YAW_BIAS_BLOCKED, self.yaw_bias.blocked().is_some());
        let out = self.yaw_bias.corrected(heading);
        self.output(Ok(out), status)
    }

    /// The gyro-aided field filter (see [`PipelineConfig::field_filter_tau_s`]):
    /// turns the filtered field with the body rate over `dt_s`, then blends in
    /// `measured` with weight `dt / tau`. Restarts from the measurement on the
    /// first tick, after a gap, and whenever there is no gyro reading.
    fn propagate_field(
        &mut self,
        measured: Option<Vec3>,
        gyro: Option<Vec3>,
        dt_s: Option<f32>,
        gap: bool,
    ) -> Vec3 {
        let tau = self.config.field_filter_tau_s;
        // The rotation since the filter was last turned: this tick's and
        // the carried ticks' before it.
        let turn = core::mem::replace(&mut self.filter_turn, Vec3::ZERO);
        let next = match (self.filtered_field, gyro, dt_s) {
            (Some(f), Some(w), Some(dt)) if tau > 0.0 && !gap => {
                let turned = f - (w * dt + turn).cross(f);
                match measured {
                    Some(m) => turned + (m - turned) * math::min(dt / tau, 1.0),
                    None => turned,
                }
            }
            _ => measured.unwrap_or(self.last_field),
        };
        // A non-finite product (an absurd gyro rate) restarts the filter.
        let next = if next.is_finite() {
            next
        } else {
            measured.unwrap_or(self.last_field)
        };
        self.filtered_field = Some(next);
        next
    }

    fn output(&mut self, heading_rad: Result<f32, NoHeading>, mut status: Status) -> Output {
        // A tick without a heading breaks the carried one; a rejected tick
        // changes nothing (time has not moved on for the next to carry).
        if heading_rad.is_err_and(|e| !matches!(e, NoHeading::Rejected(_))) {
            self.carried = None;
        }
        status.set(Status::CALIBRATION_WORTH_SAVING, self.worth_saving);
        Output {
            heading_rad,
            field_g: self.last_field,
            hard_iron_g: self.hard_iron.offset_g(),
            motor_collective_g: self.hard_iron.motor_collective_g() * self.motor_term,
            yaw_bias_rad: self.yaw_bias.bias_rad(),
            field_age_s: self.field_age_s,
            status,
        }
    }

    /// The tick's compass sample with the motor field removed (eq. 8–9),
    /// carried forward to the tick's time by the gyro, and its interval
    /// since the previous sample. `None` without a sample, or when the
    /// sample is not newer than the last one used (then dropped and flagged
    /// [`Status::INPUT_DROPPED`]).
    fn take_sample(
        &mut self,
        tick: &Tick<N>,
        checked: &Checked,
        status: &mut Status,
    ) -> Option<FieldSample> {
        let raw = tick.field_g?;
        let measured_us = tick.time_us.saturating_sub(u64::from(tick.field_age_us));
        let age_s = micros_to_s(tick.time_us - measured_us);
        let prev = self.last_field_time_us;
        // Not newer than the last sample, or older than a tick may be.
        if prev.is_some_and(|p| measured_us <= p) || age_s > self.config.max_dt_s {
            status.set(Status::INPUT_DROPPED, true);
            return None;
        }
        self.last_field_time_us = Some(measured_us);
        let mut motor_free = raw - checked.motor_field_g;
        let motor_term = motor_term(&tick.motors, &self.config.motor_shape);
        if let Some(w) = checked.gyro
            && tick.field_age_us > 0
        {
            // The Earth's part turns with the body (`db/dt = -w x b`); the
            // body-fixed hard iron and motor field do not. A turn beyond
            // AGE_TURN_MAX_RAD (an absurd rate: first order no longer holds,
            // and 3e22 rad/s turned a sample to 1e21 G, whose squared norm
            // made the learned inclination NaN) leaves the sample as it was
            // measured.
            let earth = self.hard_iron.corrected(motor_free, motor_term);
            let turn = w * age_s;
            let turned = motor_free - turn.cross(earth);
            if turn.norm_squared() <= AGE_TURN_MAX_RAD * AGE_TURN_MAX_RAD && turned.is_finite() {
                motor_free = turned;
            }
        }
        let max_dt = self.config.max_dt_s;
        let dt = prev.map(|p| micros_to_s(measured_us - p));
        Some(FieldSample {
            motor_free,
            motor_term,
            dt_s: dt.map(|d| math::min(d, max_dt)),
            gap: dt.is_some_and(|d| d > max_dt),
            age_s,
        })
    }

    /// Ages the field behind the heading by the tick's interval.
    fn age_field(&mut self, elapsed_s: Option<f32>) {
        if let (Some(a), Some(e)) = (self.field_age_s, elapsed_s) {
            self.field_age_s = Some(a + e);
        }
    }

    /// Validates a tick before any state is touched.
    #[inline(never)]
    fn check(
        &self,
        tick: &Tick<N>,
        tilt: Result<Tilt, AttitudeError>,
        time: Verdict,
        status: &mut Status,
    ) -> Result<Checked, TickError> {
        if !self.started {
            return Err(TickError::NotStarted);
        }
        match time {
            Verdict::Behind => return Err(TickError::TimeNotIncreasing),
            Verdict::Ahead => return Err(TickError::TimeJump),
            Verdict::Accept { .. } | Verdict::Resync => {}
        }
        if let Some(field) = tick.field_g {
            let n2 = field.norm_squared();
            let max = self.config.max_field_g;
            // A NaN or infinite component fails the range test too.
            if !(n2 > 0.0 && n2 <= max * max) {
                return Err(if field.is_finite() {
                    TickError::FieldOutOfRange
                } else {
                    TickError::NonFiniteField
                });
            }
        }
        let tilt = tilt.map_err(TickError::Attitude)?;
        let mut dropped = false;
        let supply_v = keep_finite(tick.supply_v, |&v| math::is_finite(v), &mut dropped);
        // The model is evaluated only for a compass sample; the commands are
        // checked on every tick.
        let interference = if tick.field_g.is_some() {
            self.motor.interference(&tick.motors, supply_v)
        } else {
            self.motor.check_commands(&tick.motors, supply_v)
        }
        .map_err(TickError::Motor)?;
        status.set(Status::MOTOR_CLAMPED, interference.clamped);
        status.set(Status::VOLTAGE_SCALED, interference.voltage_scaled);
        let gnss = keep_finite(tick.gnss, GnssVelocity::is_finite, &mut dropped);
        let gyro = keep_finite(tick.gyro_rad_s, |g| g.is_finite(), &mut dropped);
        let accel = keep_finite(tick.accel_m_s2, |a| a.is_finite(), &mut dropped);
        status.set(Status::INPUT_DROPPED, dropped);
        Ok(Checked {
            tilt,
            motor_field_g: interference.field_g,
            gnss,
            gyro,
            accel,
        })
    }

    fn disturbed(&self, probe: &Probe, motor_free: Vec3, motor_term: f32) -> bool {
        // Only once the whole offset is known: while the vertical offset is
        // still being applied, the corrected field's inclination moves with
        // it, and the check would take that for a disturbance and freeze the
        // very learning that settles it.
        if !self.hard_iron.is_settled() {
            return false;
        }
        let cfg = &self.config.disturbance;
        let strength_off = self
            .hard_iron
            .expected_strength_g(motor_free, motor_term)
            .is_some_and(|b| (probe.norm - b).abs() > cfg.field_tolerance * b);
        // |angle| > tolerance as cos(angle) < cos(tolerance), both scaled by |c|.
        let incl_off = self
            .inclination
            .is_some_and(|i| probe.cos_from_below(&i, self.inclination_tolerance_cos * probe.norm));
        // The learned inclination follows a change slower than its time
        // constant; the model's does not.
        // Not once the hard-iron estimator has found the model contradicted
        // by the flight's own data: then the model is wrong (the wrong place
        // or date), not the field disturbed.
        let model_off = self
            .model_inclination
            .filter(|_| !self.hard_iron.has_inclination_conflict())
            .is_some_and(|(i, k)| probe.cos_from_below(&i, k * probe.norm));
        strength_off || incl_off || model_off
    }

    fn learn_inclination(&mut self, probe: &Probe, dt_s: f32) {
        let k = math::min(dt_s / self.config.disturbance.inclination_tau_s, 1.0);
        self.inclination = Some(match self.inclination {
            // Learning runs only while undisturbed, |angle| <= the tolerance,
            // where its sine stands for it (0.2 % short at the 0.1 rad default).
            Some(i) if probe.norm > 0.0 => i.turned(k * probe.sin_from(&i) / probe.norm),
            Some(i) => i,
            None => Inclination::new(math::atan2(probe.vertical, probe.horizontal())),
        });
    }
}

/// The last tick's true heading `psi` and its per-nose `(sin, cos)`,
/// carried over `dt` by the body rates `w` with the body's down vector `d`
/// (unit): `dpsi/dt = (w_y d_y + w_z d_z) / (d_y^2 + d_z^2)`, which is the
/// ZYX yaw rate `(q sin(roll) + r cos(roll)) / cos(pitch)`; the sine and
/// cosine turned to first order. `None` with the nose near vertical, where
/// the full computation gives its error.
fn carry_heading(
    (psi, (s, c)): (f32, (f32, f32)),
    w: Vec3,
    d: Vec3,
    dt: f32,
    config: &crate::HeadingConfig,
) -> Option<(f32, (f32, f32))> {
    let h2 = d.y * d.y + d.z * d.z;
    let min = config.min_nose_horizontal;
    // A NaN fails this too.
    if h2.is_nan() || h2 < min * min {
        return None;
    }
    let dpsi = (w.y * d.y + w.z * d.z) / h2 * dt;
    if !math::is_finite(dpsi) {
        return None;
    }
    Some((
        crate::frame::wrap_pi(psi + dpsi),
        (s + c * dpsi, c - s * dpsi),
    ))
}

/// An optional input kept when `finite` says so, else dropped (treated as
/// absent) with `dropped` set.
#[inline(always)]
fn keep_finite<T>(v: Option<T>, finite: impl Fn(&T) -> bool, dropped: &mut bool) -> Option<T> {
    v.filter(|x| {
        let ok = finite(x);
        *dropped |= !ok;
        ok
    })
}

/// A move of the hard iron or of the collective motor field, as a fraction
/// of the learned field strength, beyond which the calibration is worth
/// saving again ([`Status::CALIBRATION_WORTH_SAVING`]): 0.02, about 1 deg of
/// heading at a 60 deg inclination, and below the hard iron's converged
/// 1-sigma (0.03 by default), so that a converged estimate's wander alone
/// rarely asks for a flash write.
pub const SAVE_FIELD_FRACTION: f32 = 0.02;

/// A move of the heading bias beyond which a converged calibration is worth
/// saving again ([`Status::CALIBRATION_WORTH_SAVING`]), rad: 0.0175 (1 deg).
pub const SAVE_YAW_BIAS_RAD: f32 = 0.0175;

/// What was last saved or restored, for [`Status::CALIBRATION_WORTH_SAVING`].
#[derive(Clone, Copy, Debug, PartialEq)]
struct Saved {
    hard_iron_g: Vec3,
    motor_collective_g: Vec3,
    yaw_bias_rad: f32,
}

/// Largest turn of the body over a compass sample's age that the sample is
/// turned by, rad: first order in the turn, and a bound on what a gyro can
/// report in the few milliseconds a sample waits.
const AGE_TURN_MAX_RAD: f32 = 0.2;

/// Interval of the inclination learner's samples, s.
const INCLINATION_STEP_S: f32 = 0.1;

/// `us` microseconds in seconds. Intervals that fit in 32 bits (71 minutes)
/// take the FPU's own conversion instead of the 64-bit software one.
fn micros_to_s(us: u64) -> f32 {
    // Split by hand: written as a `try_from` match, the compiler folds both
    // arms back into the one 64-bit conversion. Beyond 32 bits the two
    // roundings differ from one by at most an ulp.
    let (hi, lo) = ((us >> 32) as u32, us as u32);
    let s = if hi == 0 {
        lo as f32
    } else {
        hi as f32 * 4_294_967_296.0 + lo as f32
    };
    s * 1e-6
}

/// `cos(tolerance)`, or below -1 (nothing is out of tolerance) from pi on.
fn tolerance_cos(tolerance_rad: f32) -> f32 {
    if tolerance_rad >= core::f32::consts::PI {
        -2.0
    } else {
        math::sin_cos_small(tolerance_rad).1
    }
}

/// A learned inclination (rad, positive down) with its sine and cosine.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Inclination {
    rad: f32,
    cos: f32,
    sin: f32,
}

impl Inclination {
    /// Kept within [-pi/2, pi/2], the range [`CompassPipeline::restore`]
    /// accepts, whatever the rounding of the moving mean.
    fn new(rad: f32) -> Self {
        let rad = rad.clamp(-core::f32::consts::FRAC_PI_2, core::f32::consts::FRAC_PI_2);
        let (sin, cos) = math::sin_cos_small(rad);
        Self { rad, cos, sin }
    }

    /// Turned by a small angle `delta` (rad) without trigonometry: the
    /// first-order rotation, renormalised to first order, errs by about
    /// `delta^3`, far below `f32` rounding for the learner's steps (at most
    /// 5e-4 rad: 0.1 s of a 20 s mean, within the 0.1 rad tolerance).
    /// At the poles the angle is held at pi/2 with its exact sine and cosine.
    fn turned(self, delta: f32) -> Self {
        let rad = self.rad + delta;
        if !(-core::f32::consts::FRAC_PI_2..=core::f32::consts::FRAC_PI_2).contains(&rad) {
            return Self::new(rad);
        }
        let cos = self.cos - delta * self.sin;
        let sin = self.sin + delta * self.cos;
        let k = 1.5 - 0.5 * (cos * cos + sin * sin);
        Self {
            rad,
            cos: cos * k,
            sin: sin * k,
        }
    }
}

/// The corrected field `c` split along and across the body's down vector:
/// the inclination `atan2(vertical, horizontal)` without computing the angle.
struct Probe {
    /// `|c|`, G.
    norm: f32,
    /// `c . down`, G.
    vertical: f32,
    /// `|c - (c . down) down|^2`, G^2: its root is taken only by the learner,
    /// a few times a second; the per-tick test needs none.
    horizontal2: f32,
}

impl Probe {
    fn new(c: Vec3, tilt: &Tilt) -> Self {
        let n2 = c.norm_squared();
        let vertical = c.dot(tilt.down());
        Self {
            norm: math::sqrt(n2),
            vertical,
            horizontal2: math::max(n2 - vertical * vertical, 0.0),
        }
    }

    /// `|c - (c . down) down|`, G.
    fn horizontal(&self) -> f32 {
        math::sqrt(self.horizontal2)
    }

    /// `|c| cos(inclination of c - i) < k`, without a root: with `h >= 0`
    /// and `cos i >= 0` (the inclination is within +-pi/2), `h cos i < k - v
    /// sin i` holds exactly when the right side is positive and exceeds the
    /// left in square.
    fn cos_from_below(&self, i: &Inclination, k: f32) -> bool {
        let r = k - self.vertical * i.sin;
        r > 0.0 && self.horizontal2 * (i.cos * i.cos) < r * r
    }

    /// `|c| sin(inclination of c - i)`.
    fn sin_from(&self, i: &Inclination) -> f32 {
        self.vertical * i.cos - self.horizontal() * i.sin
    }
}

/// The motor term `h = mean_i g(u_i)` of the collective motor field, with
/// `g(u) = c1 u + c2 u^2 + c3 u^3` and each command clamped to [0, 1], as
/// the motor model clamps it; 0 with no motors.
fn motor_term<const N: usize>(commands: &[f32; N], shape: &[f32; 3]) -> f32 {
    if N == 0 {
        return 0.0;
    }
    let [c1, c2, c3] = *shape;
    let sum: f32 = commands
        .iter()
        .map(|&u| {
            let u = math::min(math::max(u, 0.0), 1.0);
            u * (c1 + u * (c2 + u * c3))
        })
        .sum();
    sum * (1.0 / N as f32)
}

/// The part of [`PipelineConfig`] the pipeline itself uses.
#[derive(Clone, Copy, Debug)]
struct Settings {
    learn_min_command: f32,
    motor_shape: [f32; 3],
    heading: HeadingConfig,
    disturbance: DisturbanceConfig,
    field_filter_tau_s: f32,
    max_dt_s: f32,
    max_time_jump_s: f32,
    max_time_jump_us: u64,
    max_field_g: f32,
}

/// A compass sample as the learners see it.
struct FieldSample {
    /// Motor-compensated field at the tick's time, body FRD, G.
    motor_free: Vec3,
    /// The motor term `h` of the collective motor field learned in flight.
    motor_term: f32,
    /// Interval since the previous sample's measurement, at most
    /// [`PipelineConfig::max_dt_s`]; `None` for the first.
    dt_s: Option<f32>,
    /// That interval exceeded [`PipelineConfig::max_dt_s`].
    gap: bool,
    /// Age of the sample at the tick, s.
    age_s: f32,
}

struct Checked {
    tilt: Tilt,
    motor_field_g: Vec3,
    gnss: Option<GnssVelocity>,
    gyro: Option<Vec3>,
    accel: Option<Vec3>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HeadingConfig;

    #[test]
    fn carried_heading_turns_at_the_zyx_yaw_rate() {
        let config = HeadingConfig::default();
        for (roll, pitch) in [(0.0f32, 0.0f32), (0.3, -0.2), (-0.5, 0.4), (0.1, 1.2)] {
            // The down vector of ZYX roll and pitch (as `Tilt::from_euler`
            // gives it), from libm: exact whatever the `fast-math` feature.
            let (sr, cr, k) = (libm::sinf(roll), libm::cosf(roll), libm::cosf(pitch));
            let d = Vec3::new(-libm::sinf(pitch), sr * k, cr * k);
            for w in [
                Vec3::new(0.0, 0.0, 1.0),
                Vec3::new(0.4, -0.7, 0.2),
                Vec3::new(-1.0, 0.3, -0.5),
            ] {
                let want = (w.y * sr + w.z * cr) / k;
                let dt = 1e-3;
                let psi = 3.1f32;
                let (sp, cp) = (libm::sinf(psi), libm::cosf(psi));
                let (next, (s1, c1)) =
                    carry_heading((psi, (sp / k, cp / k)), w, d, dt, &config).unwrap();
                let rate = crate::frame::wrap_pi(next - psi) / dt;
                assert!(
                    (rate - want).abs() <= 1e-3 * (1.0 + want.abs()),
                    "{rate} {want}"
                );
                // The sine and cosine turn with it, per nose length.
                let (sn, cn) = (libm::sinf(next), libm::cosf(next));
                assert!((s1 * k - sn).abs() < 1e-5 && (c1 * k - cn).abs() < 1e-5);
            }
        }
        // Nose near vertical: not carried (the full heading gives its error).
        let d = Vec3::new(-1.0, 0.0, 1e-4);
        assert!(
            carry_heading(
                (0.0, (0.0, 1.0)),
                Vec3::new(0.0, 0.0, 1.0),
                d,
                1e-3,
                &config
            )
            .is_none()
        );
    }
}
