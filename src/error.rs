//! The error shared by every configuration check.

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
