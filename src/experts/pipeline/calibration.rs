//! What the pipeline has learned, as a [`Calibration`] to save and restore,
//! and when it is worth saving again ([`Status::CALIBRATION_WORTH_SAVING`]).

use super::*;
use crate::error::{CalibrationError, CalibrationField};
use crate::soft_iron::SoftIron;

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
    /// Soft-iron correction `W` learned in flight ([`crate::soft_iron`]):
    /// the identity until a flight's data support more.
    pub soft_iron: SoftIron,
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
            soft_iron: SoftIron::IDENTITY,
            yaw_bias_rad: 0.0,
            field_strength_g: None,
            inclination_rad: None,
        }
    }
}

impl<const N: usize> CompassPipeline<N> {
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
        if !cal.soft_iron.is_valid() {
            return Err(value(CalibrationField::SoftIron));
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
        let soft_iron = SoftIronEstimator::restore(*self.soft_iron.config(), cal.soft_iron)
            .map_err(|_| value(CalibrationField::SoftIron))?;
        let yaw_bias = YawBiasEstimator::restore(*self.yaw_bias.config(), cal.yaw_bias_rad)
            .map_err(|_| value(CalibrationField::YawBias))?;
        self.motor = cal.motor;
        self.hard_iron = hard_iron;
        self.soft_iron = soft_iron;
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
            soft_iron: self.soft_iron.horizontal(),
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
            soft_iron: self.soft_iron.horizontal(),
            yaw_bias_rad: self.yaw_bias.bias_rad(),
        });
        self.worth_saving = false;
    }

    /// [`Status::CALIBRATION_WORTH_SAVING`] for the calibration as it is now.
    pub(super) fn calibration_worth_saving(&self) -> bool {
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
            || soft_iron_moved(self.soft_iron.horizontal(), saved.soft_iron)
            || (self.yaw_bias.is_converged()
                && crate::frame::wrap_pi(self.yaw_bias.bias_rad() - saved.yaw_bias_rad).abs()
                    > SAVE_YAW_BIAS_RAD)
    }

    /// Everything learned so far.
    pub fn calibration(&self) -> Calibration<N> {
        Calibration {
            motor: self.motor,
            hard_iron_g: self.hard_iron.offset_g(),
            motor_collective_g: self.hard_iron.motor_collective_g(),
            soft_iron: self.soft_iron.soft_iron(),
            yaw_bias_rad: self.yaw_bias.bias_rad(),
            field_strength_g: self.hard_iron.field_strength_g(),
            inclination_rad: self.inclination.map(|i| i.rad),
        }
    }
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

/// A move of any entry of the soft-iron matrix beyond which the
/// calibration is worth saving again ([`Status::CALIBRATION_WORTH_SAVING`]):
/// 0.01, about half a degree of heading at most.
pub const SAVE_SOFT_IRON: f32 = 0.01;

/// Only `a = (xx - yy) / 2` and `xy` move in flight; `xx` and `yy` each move
/// by `a`'s change.
fn soft_iron_moved(a: [f32; 2], b: [f32; 2]) -> bool {
    a.iter().zip(b).any(|(x, y)| (x - y).abs() > SAVE_SOFT_IRON)
}

/// What was last saved or restored, for [`Status::CALIBRATION_WORTH_SAVING`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Saved {
    hard_iron_g: Vec3,
    motor_collective_g: Vec3,
    /// The soft-iron stage's `a` and `xy` (the rest does not move in
    /// flight).
    soft_iron: [f32; 2],
    yaw_bias_rad: f32,
}
