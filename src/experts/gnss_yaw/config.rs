//! [`GnssYawConfig`] and [`CompassCheckConfig`]: the settings of the
//! Gaussian-sum yaw estimator and of the compass check built on it, their
//! defaults and validation.

use crate::error::{ConfigError, Parameter, check_range};

/// Settings of [`GnssYawEstimator`](super::GnssYawEstimator).
///
/// Built by struct update from [`GnssYawConfig::DEFAULT`], e.g.
/// `GnssYawConfig { trust_sigma_rad: 0.1, ..GnssYawConfig::DEFAULT }`, and
/// checked by [`validate`](Self::validate) when an estimator is built.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GnssYawConfig {
    /// GNSS velocity noise (1 sigma per axis), m/s: used as is when the
    /// receiver reports no speed accuracy, and as the floor under the one it
    /// reports. Default 0.5 m/s, as the original design's floor: a receiver's
    /// velocity is also late by 0.05-0.25 s, which during a push of
    /// 2-3 m/s^2 is worth a few tenths of a m/s that no accuracy figure
    /// counts.
    pub velocity_sigma_m_s: f32,
    /// A sample whose reported speed accuracy is above this (m/s), or
    /// negative, is skipped ([`GnssYawReject::Accuracy`](super::GnssYawReject::Accuracy)).
    /// Default 5 m/s: no fix that bad says anything about a few m/s of
    /// acceleration.
    pub max_speed_accuracy_m_s: f32,
    /// How late a GNSS velocity arrives, s, in [0, [`MAX_LATENCY_S`](super::MAX_LATENCY_S)]:
    /// the models run that far behind the IMU ([`super::CHUNK_S`] is the
    /// resolution). Default 0.15 s.
    pub gnss_latency_s: f32,
    /// Velocity random walk of each model's prediction, m/s per sqrt(s):
    /// the integrated specific force's error (noise, the AHRS tilt error's
    /// leak of gravity, vibration) as white noise. Default 0.2, what the
    /// original's 2 m/s^2 per delta velocity gives at its 100 Hz filter rate.
    pub velocity_random_walk_m_s_per_sqrt_s: f32,
    /// Yaw random walk of each model's prediction, rad per sqrt(s). Default
    /// 0.01, what the original's 0.1 rad/s per delta angle gives at 100 Hz.
    pub yaw_random_walk_rad_per_sqrt_s: f32,
    /// Innovation gate, standard deviations: a GNSS sample whose normalised
    /// innovation is beyond `gate_sigmas^2` in *every* model is rejected
    /// whole; a model beyond it in an accepted sample is corrected with its
    /// innovation clipped to the gate. Default 5, the original's clip.
    pub gate_sigmas: f32,
    /// The composite yaw is trustworthy while its standard deviation is
    /// below this, rad. Default 0.15 rad (8.6 deg): ArduPilot resets its
    /// yaw from the estimator under 15 deg, and aligns the compass offsets
    /// from it under 5 deg.
    pub trust_sigma_rad: f32,
    /// The composite must have been confident, and steady (each within
    /// three `trust_sigma_rad` of the last one carried by the gyro), for this
    /// long, s, before it is trustworthy. Default 2 s (ten samples at 5 Hz).
    pub settle_s: f32,
    /// With no GNSS sample fused for longer than this, s, the bank starts
    /// over from the next one. Default 5 s: a gyro carries a yaw well for
    /// that long, the models' velocities not much longer.
    pub max_gnss_gap_s: f32,
    /// Largest IMU interval integrated, s; a longer one (or an unknown one)
    /// starts the bank over. Default 1 s: covers a log with one row per
    /// slow compass sample.
    pub max_imu_dt_s: f32,
    /// The compass check's settings.
    pub check: CompassCheckConfig,
}

impl GnssYawConfig {
    /// The documented defaults, as a constant.
    pub const DEFAULT: Self = Self {
        velocity_sigma_m_s: 0.5,
        max_speed_accuracy_m_s: 5.0,
        gnss_latency_s: 0.15,
        velocity_random_walk_m_s_per_sqrt_s: 0.2,
        yaw_random_walk_rad_per_sqrt_s: 0.03,
        gate_sigmas: 5.0,
        trust_sigma_rad: 0.15,
        settle_s: 2.0,
        max_gnss_gap_s: 5.0,
        max_imu_dt_s: 1.0,
        check: CompassCheckConfig::DEFAULT,
    };

    /// `Ok` when every field is finite and in range, else the first that
    /// is not.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(
            Parameter::GnssYawVelocitySigmaMS,
            self.velocity_sigma_m_s,
            1e-3,
            10.0,
        )?;
        check_range(
            Parameter::GnssYawMaxSpeedAccuracyMS,
            self.max_speed_accuracy_m_s,
            1e-3,
            100.0,
        )?;
        check_range(
            Parameter::GnssYawGnssLatencyS,
            self.gnss_latency_s,
            0.0,
            super::MAX_LATENCY_S,
        )?;
        check_range(
            Parameter::GnssYawVelocityRandomWalk,
            self.velocity_random_walk_m_s_per_sqrt_s,
            0.0,
            10.0,
        )?;
        check_range(
            Parameter::GnssYawYawRandomWalk,
            self.yaw_random_walk_rad_per_sqrt_s,
            0.0,
            1.0,
        )?;
        check_range(Parameter::GnssYawGateSigmas, self.gate_sigmas, 1.0, 100.0)?;
        check_range(
            Parameter::GnssYawTrustSigmaRad,
            self.trust_sigma_rad,
            1e-3,
            core::f32::consts::PI,
        )?;
        check_range(Parameter::GnssYawSettleS, self.settle_s, 0.0, 600.0)?;
        check_range(
            Parameter::GnssYawMaxGnssGapS,
            self.max_gnss_gap_s,
            0.05,
            3600.0,
        )?;
        check_range(Parameter::GnssYawMaxImuDtS, self.max_imu_dt_s, 1e-4, 10.0)?;
        self.check.validate()
    }
}

impl Default for GnssYawConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Settings of [`CompassCheck`](super::CompassCheck): when the compass and
/// the GNSS yaw are said to disagree.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct CompassCheckConfig {
    /// The corrected compass heading's own standard deviation, rad, combined
    /// with the GNSS yaw's. Default 0.05 rad (about 3 deg): what the
    /// simulated flights and the better recorded ones leave.
    pub compass_sigma_rad: f32,
    /// Disagreement beyond this many combined standard deviations counts
    /// against the compass. Default 3.
    pub raise_sigmas: f32,
    /// Agreement within this many counts for it (between the two, neither
    /// clock runs): the hysteresis. Default 2, at most `raise_sigmas`.
    pub clear_sigmas: f32,
    /// The flag is raised after this long of disagreement without a break, s.
    /// Default 3 s: longer than a turn's lag or a gust, shorter than the
    /// 15-40 s stretches of a bad compass in the recorded flights.
    pub raise_after_s: f32,
    /// ...and lowered after this long without disagreement (agreement, or
    /// no trustworthy GNSS yaw to judge by), s. Default 3 s.
    pub clear_after_s: f32,
}

impl CompassCheckConfig {
    /// All zeros, for an idle estimator.
    pub(crate) const ZERO: Self = Self {
        compass_sigma_rad: 0.0,
        raise_sigmas: 0.0,
        clear_sigmas: 0.0,
        raise_after_s: 0.0,
        clear_after_s: 0.0,
    };

    /// The documented defaults, as a constant.
    pub const DEFAULT: Self = Self {
        compass_sigma_rad: 0.05,
        raise_sigmas: 3.0,
        clear_sigmas: 2.0,
        raise_after_s: 3.0,
        clear_after_s: 3.0,
    };

    /// `Ok` when every field is finite and in range, else the first that
    /// is not.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(
            Parameter::CheckCompassSigmaRad,
            self.compass_sigma_rad,
            0.0,
            core::f32::consts::PI,
        )?;
        check_range(Parameter::CheckRaiseSigmas, self.raise_sigmas, 0.1, 100.0)?;
        check_range(
            Parameter::CheckClearSigmas,
            self.clear_sigmas,
            0.0,
            self.raise_sigmas,
        )?;
        check_range(Parameter::CheckRaiseAfterS, self.raise_after_s, 0.0, 3600.0)?;
        check_range(Parameter::CheckClearAfterS, self.clear_after_s, 0.0, 3600.0)
    }
}

impl Default for CompassCheckConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_each_bad_field_is_named() {
        assert_eq!(GnssYawConfig::DEFAULT.validate(), Ok(()));
        let d = GnssYawConfig::DEFAULT;
        let cases: [(GnssYawConfig, Parameter); 10] = [
            (
                GnssYawConfig {
                    velocity_sigma_m_s: 0.0,
                    ..d
                },
                Parameter::GnssYawVelocitySigmaMS,
            ),
            (
                GnssYawConfig {
                    max_speed_accuracy_m_s: f32::NAN,
                    ..d
                },
                Parameter::GnssYawMaxSpeedAccuracyMS,
            ),
            (
                GnssYawConfig {
                    velocity_random_walk_m_s_per_sqrt_s: -1.0,
                    ..d
                },
                Parameter::GnssYawVelocityRandomWalk,
            ),
            (
                GnssYawConfig {
                    yaw_random_walk_rad_per_sqrt_s: f32::INFINITY,
                    ..d
                },
                Parameter::GnssYawYawRandomWalk,
            ),
            (
                GnssYawConfig {
                    gate_sigmas: 0.5,
                    ..d
                },
                Parameter::GnssYawGateSigmas,
            ),
            (
                GnssYawConfig {
                    trust_sigma_rad: 4.0,
                    ..d
                },
                Parameter::GnssYawTrustSigmaRad,
            ),
            (
                GnssYawConfig {
                    max_gnss_gap_s: 0.0,
                    ..d
                },
                Parameter::GnssYawMaxGnssGapS,
            ),
            (
                GnssYawConfig {
                    max_imu_dt_s: 0.0,
                    ..d
                },
                Parameter::GnssYawMaxImuDtS,
            ),
            (
                GnssYawConfig {
                    check: CompassCheckConfig {
                        clear_sigmas: 4.0,
                        ..CompassCheckConfig::DEFAULT
                    },
                    ..d
                },
                Parameter::CheckClearSigmas,
            ),
            (
                GnssYawConfig {
                    check: CompassCheckConfig {
                        raise_after_s: -1.0,
                        ..CompassCheckConfig::DEFAULT
                    },
                    ..d
                },
                Parameter::CheckRaiseAfterS,
            ),
        ];
        for (c, p) in cases {
            assert_eq!(c.validate(), Err(ConfigError { parameter: p }), "{p:?}");
        }
    }
}
