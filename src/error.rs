//! The errors of configuring and of restoring a calibration.

/// A configuration parameter, as [`ConfigError`] names it: one variant per
/// checked field of [`PipelineConfig`](crate::PipelineConfig) (with its
/// stage configurations) and of [`MotorFitConfig`](crate::MotorFitConfig),
/// and the values a stage estimator's `restore` checks. [`name`](Self::name)
/// is the field as spelled in its struct.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Parameter {
    /// `PipelineConfig::declination_rad`.
    DeclinationRad,
    /// `PipelineConfig::learn_min_command`.
    LearnMinCommand,
    /// `PipelineConfig::motor_shape`.
    MotorShape,
    /// `PipelineConfig::heading.min_horizontal_ratio`.
    HeadingMinHorizontalRatio,
    /// `PipelineConfig::heading.min_nose_horizontal`.
    HeadingMinNoseHorizontal,
    /// `PipelineConfig::disturbance.field_tolerance`.
    DisturbanceFieldTolerance,
    /// `PipelineConfig::disturbance.inclination_tolerance_rad`.
    DisturbanceInclinationToleranceRad,
    /// `PipelineConfig::disturbance.inclination_tau_s`.
    DisturbanceInclinationTauS,
    /// `PipelineConfig::disturbance.recovery_s`.
    DisturbanceRecoveryS,
    /// `PipelineConfig::disturbance.gyro_gate_floor_rad`.
    DisturbanceGyroGateFloorRad,
    /// `PipelineConfig::disturbance.gyro_gate_sigmas`.
    DisturbanceGyroGateSigmas,
    /// `PipelineConfig::disturbance.gyro_hold_max_s`.
    DisturbanceGyroHoldMaxS,
    /// `PipelineConfig::field_filter_tau_s`.
    FieldFilterTauS,
    /// `PipelineConfig::max_dt_s`.
    MaxDtS,
    /// `PipelineConfig::max_time_jump_s`.
    MaxTimeJumpS,
    /// `PipelineConfig::max_field_g`.
    MaxFieldG,
    /// `HardIronConfig::prior_sigma`.
    PriorSigma,
    /// `HardIronConfig::restored_sigma`.
    RestoredSigma,
    /// `HardIronConfig::norm_sigma`.
    NormSigma,
    /// `HardIronConfig::tilt_sigma_rad`.
    TiltSigmaRad,
    /// `HardIronConfig::inclination_sigma_rad`.
    InclinationSigmaRad,
    /// `HardIronConfig::correlation_s`.
    CorrelationS,
    /// `HardIronConfig::vertical_correlation_s`.
    VerticalCorrelationS,
    /// `HardIronConfig::residual_tau_s`.
    ResidualTauS,
    /// `HardIronConfig::memory_s`.
    MemoryS,
    /// `HardIronConfig::gate_sigmas`.
    GateSigmas,
    /// `HardIronConfig::apply_sigmas`.
    ApplySigmas,
    /// `HardIronConfig::block_s`.
    BlockS,
    /// `HardIronConfig::min_rotation_rate_rad_s`.
    MinRotationRateRadS,
    /// `HardIronConfig::spike_threshold`.
    SpikeThreshold,
    /// `HardIronConfig::spike_recovery_s`.
    SpikeRecoveryS,
    /// `HardIronConfig::converged_sigma`.
    ConvergedSigma,
    /// `HardIronConfig::motor_prior_sigma`.
    MotorPriorSigma,
    /// `SoftIronConfig::prior_sigma`.
    SoftIronPriorSigma,
    /// `SoftIronConfig::min_turn_rad`.
    SoftIronMinTurnRad,
    /// `SoftIronConfig::max_rate_rad_s`.
    SoftIronMaxRateRadS,
    /// `SoftIronConfig::max_motor_change`.
    SoftIronMaxMotorChange,
    /// `SoftIronConfig::correlation_s`.
    SoftIronCorrelationS,
    /// `SoftIronConfig::gate_sigmas`.
    SoftIronGateSigmas,
    /// `SoftIronConfig::apply_sigmas`.
    SoftIronApplySigmas,
    /// A restored soft-iron matrix `W` (`SoftIronEstimator::restore`): not
    /// finite, or more than `soft_iron::MAX_ENTRY` from the identity.
    SoftIron,
    /// The offset given to [`HardIronEstimator::restore`](crate::hard_iron::HardIronEstimator::restore).
    OffsetG,
    /// The motor field given to [`HardIronEstimator::restore`](crate::hard_iron::HardIronEstimator::restore).
    MotorFieldG,
    /// The field strength given to [`HardIronEstimator::restore`](crate::hard_iron::HardIronEstimator::restore).
    FieldStrengthG,
    /// `YawBiasConfig::gnss_latency_s`.
    GnssLatencyS,
    /// `YawBiasConfig::gnss_latency_sigma_s`.
    GnssLatencySigmaS,
    /// `YawBiasConfig::gnss_velocity_noise_m_s`.
    GnssVelocityNoiseMS,
    /// `YawBiasConfig::max_speed_accuracy_m_s`.
    MaxSpeedAccuracyMS,
    /// `YawBiasConfig::max_gnss_gap_s`.
    MaxGnssGapS,
    /// `YawBiasConfig::max_accel_m_s2`.
    MaxAccelMS2,
    /// `YawBiasConfig::max_yaw_rate_rad_s`.
    MaxYawRateRadS,
    /// `YawBiasConfig::accel_snr`.
    AccelSnr,
    /// `YawBiasConfig::accel_magnitude_tolerance`.
    AccelMagnitudeTolerance,
    /// `YawBiasConfig::accel_error_m_s2`.
    AccelErrorMS2,
    /// `YawBiasConfig::course_gain`.
    CourseGain,
    /// `YawBiasConfig::course_noise_max_rad`.
    CourseNoiseMaxRad,
    /// `YawBiasConfig::rest_speed_m_s`.
    RestSpeedMS,
    /// `YawBiasConfig::min_push_accel_m_s2`.
    MinPushAccelMS2,
    /// `YawBiasConfig::course_sigma_floor_rad`.
    CourseSigmaFloorRad,
    /// `YawBiasConfig::course_window_s`.
    CourseWindowS,
    /// `YawBiasConfig::max_slew_rad_s`.
    MaxSlewRadS,
    /// `YawBiasConfig::min_sigma_rad`.
    MinSigmaRad,
    /// `YawBiasConfig::initial_sigma_rad`.
    InitialSigmaRad,
    /// `YawBiasConfig::restore_sigma_rad`.
    RestoreSigmaRad,
    /// `YawBiasConfig::converged_sigma_rad`.
    ConvergedSigmaRad,
    /// `YawBiasConfig::min_consistency`.
    MinConsistency,
    /// `YawBiasConfig::prior_conflict_sigmas`.
    PriorConflictSigmas,
    /// The bias given to [`YawBiasEstimator::restore`](crate::yaw_bias::YawBiasEstimator::restore).
    BiasRad,
    /// `MotorFitConfig::idle_command`.
    IdleCommand,
    /// `MotorFitConfig::step_command`.
    StepCommand,
    /// `MotorFitConfig::settle_s`.
    SettleS,
    /// `MotorFitConfig::min_span`.
    MinSpan,
    /// `MotorFitConfig::min_samples`.
    MinSamples,
    /// `MotorFitConfig::min_baseline_samples`.
    MinBaselineSamples,
    /// `MotorFitConfig::max_condition`.
    MaxCondition,
    /// `GnssYawConfig::velocity_sigma_m_s`.
    GnssYawVelocitySigmaMS,
    /// `GnssYawConfig::max_speed_accuracy_m_s`.
    GnssYawMaxSpeedAccuracyMS,
    /// `GnssYawConfig::gnss_latency_s`.
    GnssYawGnssLatencyS,
    /// `GnssYawConfig::velocity_random_walk_m_s_per_sqrt_s`.
    GnssYawVelocityRandomWalk,
    /// `GnssYawConfig::yaw_random_walk_rad_per_sqrt_s`.
    GnssYawYawRandomWalk,
    /// `GnssYawConfig::gate_sigmas`.
    GnssYawGateSigmas,
    /// `GnssYawConfig::trust_sigma_rad`.
    GnssYawTrustSigmaRad,
    /// `GnssYawConfig::settle_s`.
    GnssYawSettleS,
    /// `GnssYawConfig::max_gnss_gap_s`.
    GnssYawMaxGnssGapS,
    /// `GnssYawConfig::max_imu_dt_s`.
    GnssYawMaxImuDtS,
    /// `CompassCheckConfig::compass_sigma_rad`.
    CheckCompassSigmaRad,
    /// `CompassCheckConfig::raise_sigmas`.
    CheckRaiseSigmas,
    /// `CompassCheckConfig::clear_sigmas`.
    CheckClearSigmas,
    /// `CompassCheckConfig::raise_after_s`.
    CheckRaiseAfterS,
    /// `CompassCheckConfig::clear_after_s`.
    CheckClearAfterS,
}

impl Parameter {
    /// The field's name as spelled in its config struct (a nested
    /// configuration's with its field's prefix, e.g. `heading.min_nose_horizontal`).
    pub const fn name(self) -> &'static str {
        match self {
            Self::DeclinationRad => "declination_rad",
            Self::LearnMinCommand => "learn_min_command",
            Self::MotorShape => "motor_shape",
            Self::HeadingMinHorizontalRatio => "heading.min_horizontal_ratio",
            Self::HeadingMinNoseHorizontal => "heading.min_nose_horizontal",
            Self::DisturbanceFieldTolerance => "disturbance.field_tolerance",
            Self::DisturbanceInclinationToleranceRad => "disturbance.inclination_tolerance_rad",
            Self::DisturbanceInclinationTauS => "disturbance.inclination_tau_s",
            Self::DisturbanceRecoveryS => "disturbance.recovery_s",
            Self::DisturbanceGyroGateFloorRad => "disturbance.gyro_gate_floor_rad",
            Self::DisturbanceGyroGateSigmas => "disturbance.gyro_gate_sigmas",
            Self::DisturbanceGyroHoldMaxS => "disturbance.gyro_hold_max_s",
            Self::FieldFilterTauS => "field_filter_tau_s",
            Self::MaxDtS => "max_dt_s",
            Self::MaxTimeJumpS => "max_time_jump_s",
            Self::MaxFieldG => "max_field_g",
            Self::PriorSigma => "prior_sigma",
            Self::RestoredSigma => "restored_sigma",
            Self::NormSigma => "norm_sigma",
            Self::TiltSigmaRad => "tilt_sigma_rad",
            Self::InclinationSigmaRad => "inclination_sigma_rad",
            Self::CorrelationS => "correlation_s",
            Self::VerticalCorrelationS => "vertical_correlation_s",
            Self::ResidualTauS => "residual_tau_s",
            Self::MemoryS => "memory_s",
            Self::GateSigmas => "gate_sigmas",
            Self::ApplySigmas => "apply_sigmas",
            Self::BlockS => "block_s",
            Self::MinRotationRateRadS => "min_rotation_rate_rad_s",
            Self::SpikeThreshold => "spike_threshold",
            Self::SpikeRecoveryS => "spike_recovery_s",
            Self::ConvergedSigma => "converged_sigma",
            Self::MotorPriorSigma => "motor_prior_sigma",
            Self::SoftIronPriorSigma => "soft_iron.prior_sigma",
            Self::SoftIronMinTurnRad => "soft_iron.min_turn_rad",
            Self::SoftIronMaxRateRadS => "soft_iron.max_rate_rad_s",
            Self::SoftIronMaxMotorChange => "soft_iron.max_motor_change",
            Self::SoftIronCorrelationS => "soft_iron.correlation_s",
            Self::SoftIronGateSigmas => "soft_iron.gate_sigmas",
            Self::SoftIronApplySigmas => "soft_iron.apply_sigmas",
            Self::SoftIron => "soft_iron",
            Self::OffsetG => "offset_g",
            Self::MotorFieldG => "motor_field_g",
            Self::FieldStrengthG => "field_strength_g",
            Self::GnssLatencyS => "gnss_latency_s",
            Self::GnssLatencySigmaS => "gnss_latency_sigma_s",
            Self::GnssVelocityNoiseMS => "gnss_velocity_noise_m_s",
            Self::MaxSpeedAccuracyMS => "max_speed_accuracy_m_s",
            Self::MaxGnssGapS => "max_gnss_gap_s",
            Self::MaxAccelMS2 => "max_accel_m_s2",
            Self::MaxYawRateRadS => "max_yaw_rate_rad_s",
            Self::AccelSnr => "accel_snr",
            Self::AccelMagnitudeTolerance => "accel_magnitude_tolerance",
            Self::AccelErrorMS2 => "accel_error_m_s2",
            Self::CourseGain => "course_gain",
            Self::CourseNoiseMaxRad => "course_noise_max_rad",
            Self::RestSpeedMS => "rest_speed_m_s",
            Self::MinPushAccelMS2 => "min_push_accel_m_s2",
            Self::CourseSigmaFloorRad => "course_sigma_floor_rad",
            Self::CourseWindowS => "course_window_s",
            Self::MaxSlewRadS => "max_slew_rad_s",
            Self::MinSigmaRad => "min_sigma_rad",
            Self::InitialSigmaRad => "initial_sigma_rad",
            Self::RestoreSigmaRad => "restore_sigma_rad",
            Self::ConvergedSigmaRad => "converged_sigma_rad",
            Self::MinConsistency => "min_consistency",
            Self::PriorConflictSigmas => "prior_conflict_sigmas",
            Self::BiasRad => "bias_rad",
            Self::IdleCommand => "idle_command",
            Self::StepCommand => "step_command",
            Self::SettleS => "settle_s",
            Self::MinSpan => "min_span",
            Self::MinSamples => "min_samples",
            Self::MinBaselineSamples => "min_baseline_samples",
            Self::MaxCondition => "max_condition",
            Self::GnssYawVelocitySigmaMS => "gnss_yaw.velocity_sigma_m_s",
            Self::GnssYawMaxSpeedAccuracyMS => "gnss_yaw.max_speed_accuracy_m_s",
            Self::GnssYawGnssLatencyS => "gnss_yaw.gnss_latency_s",
            Self::GnssYawVelocityRandomWalk => "gnss_yaw.velocity_random_walk_m_s_per_sqrt_s",
            Self::GnssYawYawRandomWalk => "gnss_yaw.yaw_random_walk_rad_per_sqrt_s",
            Self::GnssYawGateSigmas => "gnss_yaw.gate_sigmas",
            Self::GnssYawTrustSigmaRad => "gnss_yaw.trust_sigma_rad",
            Self::GnssYawSettleS => "gnss_yaw.settle_s",
            Self::GnssYawMaxGnssGapS => "gnss_yaw.max_gnss_gap_s",
            Self::GnssYawMaxImuDtS => "gnss_yaw.max_imu_dt_s",
            Self::CheckCompassSigmaRad => "gnss_yaw.check.compass_sigma_rad",
            Self::CheckRaiseSigmas => "gnss_yaw.check.raise_sigmas",
            Self::CheckClearSigmas => "gnss_yaw.check.clear_sigmas",
            Self::CheckRaiseAfterS => "gnss_yaw.check.raise_after_s",
            Self::CheckClearAfterS => "gnss_yaw.check.clear_after_s",
        }
    }
}

impl core::fmt::Display for Parameter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A configuration parameter is out of its documented range (or not finite).
///
/// Returned once, when a config is applied; the update paths never fail on config.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct ConfigError {
    /// The offending field.
    pub parameter: Parameter,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "configuration parameter `{}` is out of range",
            self.parameter.name()
        )
    }
}

impl core::error::Error for ConfigError {}

/// A value of a [`Calibration`](crate::Calibration), as named by
/// [`CalibrationError::Value`] and [`PersistError::Value`](crate::persist::PersistError::Value).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum CalibrationField {
    /// `motor`, the motor interference model.
    Motor,
    /// `hard_iron_g`.
    HardIron,
    /// `motor_collective_g`.
    MotorCollective,
    /// `soft_iron`.
    SoftIron,
    /// `yaw_bias_rad`.
    YawBias,
    /// `field_strength_g`.
    FieldStrength,
    /// `inclination_rad`.
    Inclination,
}

impl CalibrationField {
    /// The field's name in [`Calibration`](crate::Calibration).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Motor => "motor",
            Self::HardIron => "hard_iron_g",
            Self::MotorCollective => "motor_collective_g",
            Self::SoftIron => "soft_iron",
            Self::YawBias => "yaw_bias_rad",
            Self::FieldStrength => "field_strength_g",
            Self::Inclination => "inclination_rad",
        }
    }
}

impl core::fmt::Display for CalibrationField {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why [`CompassPipeline::restore`](crate::CompassPipeline::restore) refused
/// a calibration (the pipeline is then left as it was).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum CalibrationError {
    /// The pipeline is idle: start it first (the calibration then comes with
    /// [`init_with_calibration`](crate::CompassPipeline::init_with_calibration)).
    NotStarted,
    /// The motor model is invalid.
    Motor(crate::motor::MotorError),
    /// A value is NaN, infinite or out of range.
    Value(CalibrationField),
}

impl core::fmt::Display for CalibrationError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NotStarted => f.write_str("the compass pipeline is not started"),
            Self::Motor(e) => write!(f, "calibration motor model: {e}"),
            Self::Value(field) => write!(f, "calibration value `{field}` is invalid"),
        }
    }
}

impl core::error::Error for CalibrationError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            Self::Motor(e) => Some(e),
            _ => None,
        }
    }
}

/// Why a pipeline could not be started: a bad configuration or a bad
/// calibration (motor model included).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum InitError {
    /// The configuration is out of range.
    Config(ConfigError),
    /// The calibration (or the motor model) is invalid.
    Calibration(CalibrationError),
}

impl From<ConfigError> for InitError {
    fn from(e: ConfigError) -> Self {
        Self::Config(e)
    }
}

impl From<CalibrationError> for InitError {
    fn from(e: CalibrationError) -> Self {
        Self::Calibration(e)
    }
}

impl core::fmt::Display for InitError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Config(e) => e.fmt(f),
            Self::Calibration(e) => e.fmt(f),
        }
    }
}

impl core::error::Error for InitError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            Self::Config(e) => Some(e),
            Self::Calibration(e) => Some(e),
        }
    }
}

/// `Ok(())` when `value` is finite and inside `[lo, hi]`, else the error naming `parameter`.
#[inline(never)]
pub(crate) fn check_range(
    parameter: Parameter,
    value: f32,
    lo: f32,
    hi: f32,
) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError { parameter })
    }
}
