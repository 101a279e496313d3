//! What goes in and out of [`CompassPipeline::step`]: the [`Tick`] and its
//! validation, the [`Output`] with its [`Status`] flags, and why a tick has no
//! heading ([`NoHeading`]) or was rejected ([`TickError`]).

use super::*;
use crate::frame::{Attitude, AttitudeError, Tilt};
use crate::heading::HeadingError;
use crate::motor::MotorError;
use crate::yaw_bias::GnssVelocity;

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
        /// The compass sample turned against the gyro by more than the gyro
        /// gate and was held out: the heading is carried by the gyro and the
        /// learners skipped the sample (see [`DisturbanceConfig::gyro_gate_floor_rad`]).
        const COMPASS_HELD = 1 << 14;
        /// The output heading and the GNSS yaw ([`Output::gnss_yaw_rad`])
        /// have disagreed by more than
        /// [`CompassCheckConfig::raise_sigmas`](crate::gnss_yaw::CompassCheckConfig::raise_sigmas)
        /// combined standard deviations for
        /// [`raise_after_s`](crate::gnss_yaw::CompassCheckConfig::raise_after_s);
        /// lowered after `clear_after_s` within `clear_sigmas`, or without a
        /// trustworthy GNSS yaw to judge by ([`crate::gnss_yaw::CompassCheck`]).
        /// Never raised without the feature `gnss-yaw`.
        const COMPASS_INCONSISTENT = 1 << 15;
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
    /// The yaw from GNSS velocity and the IMU alone, rad, clockwise from
    /// true north, (-pi, pi] ([`crate::gnss_yaw`]): `None` until it is
    /// trustworthy, and whenever it is not; always `None` without the
    /// feature `gnss-yaw`.
    pub gnss_yaw_rad: Option<f32>,
    /// Its standard deviation, rad, when it is given.
    pub gnss_yaw_sigma_rad: Option<f32>,
    /// Flags.
    pub status: Status,
}

impl<const N: usize> CompassPipeline<N> {
    /// Validates a tick before any state is touched.
    #[inline(never)]
    pub(super) fn check(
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

pub(super) struct Checked {
    pub(super) tilt: Tilt,
    pub(super) motor_field_g: Vec3,
    pub(super) gnss: Option<GnssVelocity>,
    pub(super) gyro: Option<Vec3>,
    pub(super) accel: Option<Vec3>,
}
