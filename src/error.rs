//! The errors of configuring and of restoring a calibration.

/// A configuration parameter is out of its documented range (or not finite).
///
/// Returned once, when a config is applied; the update paths never fail on config.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConfigError {
    /// Name of the offending field, as spelled in its config struct.
    pub parameter: &'static str,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "configuration parameter `{}` is out of range",
            self.parameter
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
    parameter: &'static str,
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
