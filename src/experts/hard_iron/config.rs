//! The estimator's tuning: [`HardIronConfig`], its documented defaults and
//! the ranges [`HardIronConfig::validate`] checks.

use crate::error::{ConfigError, Parameter, check_range};

/// Tuning of the [`HardIronEstimator`]. Relative figures are fractions of
/// the field strength `|B'|`, so nothing depends on the field's unit.
///
/// [`HardIronEstimator`]: super::HardIronEstimator
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HardIronConfig {
    /// 1-sigma of the hard iron before any data, relative to `|B'|`, in
    /// [0.01, 10]. Default 0.5: magnetised parts near a compass reach half
    /// the Earth's field (0.27 G in 0.58 G on one shared flight).
    pub prior_sigma: f32,
    /// 1-sigma of a restored (saved) hard iron, relative to `|B'|`, in
    /// [0.001, 10]. Default 0.03: a calibration from an earlier flight is
    /// trusted to 3 % unless this flight's data say otherwise.
    pub restored_sigma: f32,
    /// Floor of the unexplained scatter of `|b - s|`, relative to `|B'|`,
    /// in [0.001, 0.5]. Default 0.01: a few mG of noise plus a per cent of
    /// soft iron; the data raise it where they are worse.
    pub norm_sigma: f32,
    /// Floor of the AHRS tilt error, rad, in [0.001, 0.5]. Default 0.017
    /// (1 deg): it turns the horizontal field into the vertical row.
    pub tilt_sigma_rad: f32,
    /// Deviation of the local inclination from the World Magnetic Model,
    /// rad, in [0.001, 0.5], added to the model's own uncertainty. Default
    /// 0.052 (3 deg): local anomaly and a sensor z gain unlike x and y (see
    /// the module docs).
    pub inclination_sigma_rad: f32,
    /// Time over which what the model does not explain stays correlated, s,
    /// in [0, 60]. Default 1.0. Each block counts `block_s / correlation_s`
    /// of an independent sample.
    pub correlation_s: f32,
    /// The same for the vertical row, s, in [0, 600]. Default 10: an AHRS's
    /// tilt error is not white but follows its accelerometer correction
    /// (time constants of seconds to tens of seconds), and in hover it is as
    /// large as the tilts themselves. At the norm rows' 1 s, ten minutes of
    /// simulated hover with sub-degree tilts moved the offset by 0.2 |B|.
    pub vertical_correlation_s: f32,
    /// Time constant of the learned measurement noise, s, in [1, 3600].
    /// Default 30: a few manoeuvres.
    pub residual_tau_s: f32,
    /// Time over which old information fades back to the prior, s, in
    /// [10, 1e6]. Default 36000 (ten hours): the hard iron is static, so a
    /// flight's data are kept for the flight; shorter memories let an hour
    /// of hover fade the turns' information and pull the estimate back
    /// towards the prior (1800 s: up to 11 % of |B| in the hour-long test).
    pub memory_s: f32,
    /// Innovation beyond which a row is left out, in sigmas, in [2, 100].
    /// Default 5.
    pub gate_sigmas: f32,
    /// How many of its own sigmas a change must exceed before any of it is
    /// applied, in [0, 10]. Default 2.
    pub apply_sigmas: f32,
    /// Length of the blocks samples are averaged over before a solve, s, in
    /// [0, 1]. Default 0.1: twenty samples at 200 Hz, every sample of a
    /// 10 Hz log.
    pub block_s: f32,
    /// Slowest turn of the field in the body frame from which the norm row
    /// learns, rad/s, in [0, 1], judged from consecutive blocks. Default
    /// 0.087 (5 deg/s). In hover the samples differ by noise alone, and a
    /// sphere fitted to noise walks: ten minutes of hover moved the
    /// unshrunk estimate by a whole |B| without this gate. The vertical
    /// row learns at any rate.
    pub min_rotation_rate_rad_s: f32,
    /// Largest jump of `|b - s|` between accepted samples, relative to
    /// `|B'|`, in [0.01, 10]. Default 0.2.
    pub spike_threshold: f32,
    /// How long spikes must persist before their level is accepted, s, in
    /// [0, 60]. Default 1.0.
    pub spike_recovery_s: f32,
    /// Largest 1-sigma on every axis for the offset to count as converged,
    /// relative to `|B'|`, in [0.001, 1]. Default 0.03.
    pub converged_sigma: f32,
    /// 1-sigma of the collective motor field `m` before any data (the field
    /// at motor term `h = 1`, see the module docs), relative to `|B'|`, in
    /// [0, 10]. Default 0.2: the motor field of the shared recorded flights
    /// and of the simulated vehicles without a ground ramp is 5-17 % of
    /// `|B'|` at full command. 0 turns the in-flight motor learner off.
    pub motor_prior_sigma: f32,
}

impl HardIronConfig {
    /// The documented defaults, as a constant (for `const`s and `static`s).
    /// Build a configuration from it by struct update, `Self { field: value,
    /// ..Self::DEFAULT }`: configurations are not `#[non_exhaustive]` so that
    /// this works outside the crate, and a field added later comes with its
    /// default (only code that names every field breaks).
    pub const DEFAULT: Self = Self {
        prior_sigma: 0.5,
        restored_sigma: 0.03,
        norm_sigma: 0.01,
        tilt_sigma_rad: 0.017,
        inclination_sigma_rad: 0.052,
        correlation_s: 1.0,
        vertical_correlation_s: 10.0,
        residual_tau_s: 30.0,
        memory_s: 36000.0,
        gate_sigmas: 5.0,
        apply_sigmas: 2.0,
        block_s: 0.1,
        min_rotation_rate_rad_s: 0.087,
        spike_threshold: 0.2,
        spike_recovery_s: 1.0,
        converged_sigma: 0.03,
        motor_prior_sigma: 0.2,
    };
}

impl Default for HardIronConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl HardIronConfig {
    /// `Ok` when every field is finite and in its documented range, else the
    /// error naming the first one that is not.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(Parameter::PriorSigma, self.prior_sigma, 0.01, 10.0)?;
        check_range(Parameter::RestoredSigma, self.restored_sigma, 0.001, 10.0)?;
        check_range(Parameter::NormSigma, self.norm_sigma, 0.001, 0.5)?;
        check_range(Parameter::TiltSigmaRad, self.tilt_sigma_rad, 0.001, 0.5)?;
        check_range(
            Parameter::InclinationSigmaRad,
            self.inclination_sigma_rad,
            0.001,
            0.5,
        )?;
        check_range(Parameter::CorrelationS, self.correlation_s, 0.0, 60.0)?;
        check_range(
            Parameter::VerticalCorrelationS,
            self.vertical_correlation_s,
            0.0,
            600.0,
        )?;
        check_range(Parameter::ResidualTauS, self.residual_tau_s, 1.0, 3600.0)?;
        check_range(Parameter::MemoryS, self.memory_s, 10.0, 1e6)?;
        check_range(Parameter::GateSigmas, self.gate_sigmas, 2.0, 100.0)?;
        check_range(Parameter::ApplySigmas, self.apply_sigmas, 0.0, 10.0)?;
        check_range(Parameter::BlockS, self.block_s, 0.0, 1.0)?;
        check_range(
            Parameter::MinRotationRateRadS,
            self.min_rotation_rate_rad_s,
            0.0,
            1.0,
        )?;
        check_range(Parameter::SpikeThreshold, self.spike_threshold, 0.01, 10.0)?;
        check_range(Parameter::SpikeRecoveryS, self.spike_recovery_s, 0.0, 60.0)?;
        check_range(Parameter::ConvergedSigma, self.converged_sigma, 0.001, 1.0)?;
        check_range(
            Parameter::MotorPriorSigma,
            self.motor_prior_sigma,
            0.0,
            10.0,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hard_iron::HardIronEstimator;

    #[test]
    fn config_is_validated() {
        assert!(HardIronConfig::default().validate().is_ok());
        let bad = HardIronConfig {
            prior_sigma: 0.0,
            ..HardIronConfig::default()
        };
        assert_eq!(
            HardIronEstimator::new(bad).err().map(|e| e.parameter),
            Some(Parameter::PriorSigma)
        );
        let bad = HardIronConfig {
            gate_sigmas: f32::NAN,
            ..HardIronConfig::default()
        };
        assert_eq!(
            bad.validate().err().map(|e| e.parameter),
            Some(Parameter::GateSigmas)
        );
    }
}
