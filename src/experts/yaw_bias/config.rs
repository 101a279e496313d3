//! The estimator's tuning, [`YawBiasConfig`]: every field with its
//! default, range and reason, and the check of all of them.

use super::MAX_LATENCY_S;
use crate::error::{ConfigError, Parameter, check_range};

/// Tuning of [`YawBiasEstimator`]. Validated once by [`YawBiasConfig::validate`]
/// (called by the constructors).
///
/// [`YawBiasEstimator`]: super::YawBiasEstimator
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct YawBiasConfig {
    /// Age of a GNSS velocity when it arrives, s: the prior of the learned
    /// latency (see *Latency* in the module docs), and the latency used until
    /// the data say otherwise. Default 0.1: typical of u-blox receivers at
    /// 5 Hz. Range [0, [`MAX_LATENCY_S`]].
    pub gnss_latency_s: f32,
    /// Prior uncertainty (1 sigma) of `gnss_latency_s`, s; 0 takes the
    /// configured latency as exact and learns none. Default 0.1: real
    /// receivers deliver 0.05–0.25 s late, and the flight's own pushes
    /// overrule this prior within a minute. Range [0, 1].
    pub gnss_latency_sigma_s: f32,
    /// Per-axis GNSS velocity noise (1 sigma), m/s: what the receiver really
    /// delivers. Every gate uses it; the weights use it alone when the
    /// receiver reports no accuracy, and blended with the reported accuracy
    /// when it does. Default 0.05: a good single-band receiver in open sky.
    /// Range [0.005, 2].
    pub gnss_velocity_noise_m_s: f32,
    /// Samples whose reported speed accuracy (1 sigma) is worse than this, or
    /// negative, are absurd and skipped, m/s; better ones are all used, with
    /// a weight from their accuracy (see *GNSS samples* in the module docs).
    /// Default 5: a receiver that reports this has no velocity solution to
    /// speak of, while 0.1–0.5 is what M8-class receivers report in normal
    /// flight. Range (0, 100].
    pub max_speed_accuracy_m_s: f32,
    /// A longer gap between GNSS samples breaks continuity, s. Default 1.0:
    /// five missed samples at 5 Hz. Range [0.05, 10].
    pub max_gnss_gap_s: f32,
    /// Largest horizontal acceleration a real velocity change can show, m/s^2;
    /// a larger jump is an outlier. Default 15: a 57 deg tilt, beyond what a
    /// velocity-mode multirotor pulls. Range [1, 100].
    pub max_accel_m_s2: f32,
    /// Largest yaw rate (about the vertical) at which samples are used, rad/s.
    /// Default 0.35 (20 deg/s): the GNSS course and the heading are taken at
    /// slightly different times, and this keeps that error below 2 deg.
    /// Range (0, 10].
    pub max_yaw_rate_rad_s: f32,
    /// Acceleration method: smallest `|dv| / sigma_dv` of an interval,
    /// dimensionless. Default 3: the interval's angle noise stays below 20 deg,
    /// where the linearised update is still accurate. Range [1, 100].
    pub accel_snr: f32,
    /// Acceleration method: largest relative mismatch between `|F|` and `|dv|`,
    /// dimensionless. Default 0.3: drag and wind are already in `F`, so a
    /// larger mismatch is a glitch, a lost tick or a wrong latency. Range (0, 1].
    pub accel_magnitude_tolerance: f32,
    /// Acceleration method: error of the levelled horizontal specific force
    /// (attitude error times g, accelerometer bias), m/s^2, used in the
    /// interval weights. Default 0.05: 0.3 deg of attitude error. Range [0, 2].
    pub accel_error_m_s2: f32,
    /// Course method: floor on the gain `k_psi` of eq. 30 per accepted sample,
    /// dimensionless (the gain is otherwise `w / (I + w)`, see the module docs).
    /// Default 0.05: a changed bias is still followed within a few dozen
    /// samples, while one sample's 3 deg noise moves the estimate 0.15 deg.
    /// Range [0, 1].
    pub course_gain: f32,
    /// Course method: largest course noise of a usable sample, rad; sets the
    /// ground-speed floor `sigma_dv / course_noise_max_rad`. Default 0.1
    /// (5.7 deg): a 0.7 m/s floor with a 0.05 m/s receiver. Range [0.01, 1].
    pub course_noise_max_rad: f32,
    /// Course method: speed below which (while also steady, see
    /// `min_push_accel_m_s2`) the vehicle counts as at rest, so the next rise
    /// starts a run, m/s. Default 1.0: above the drift of a velocity hold in
    /// 1.5 m/s gusts, a fifth of a typical run speed. Range (0, 5].
    pub rest_speed_m_s: f32,
    /// Course method: smallest mean acceleration since the sample at rest,
    /// m/s^2, for a sample to count as part of a push; a sample whose velocity
    /// changed faster than this since the previous one is not at rest. Default
    /// 1.0: a velocity-mode push reaches 2–5 m/s^2, gust drift stays well
    /// below 1. Range [0, 20].
    pub min_push_accel_m_s2: f32,
    /// Course method: floor on one sample's angle noise, rad, used in its
    /// weight. Default 0.05 (3 deg): the velocity loop bends even the early
    /// course by a few degrees. Range (0, 1].
    pub course_sigma_floor_rad: f32,
    /// Course method: how long after the last sample at rest a run's samples
    /// are used, s. Default 0.6: the first two or three samples of a push at
    /// 5 Hz; later ones are bent further toward the believed heading by the
    /// velocity loop (a 0.8 s window doubles the open-loop shortfall in the
    /// tests, a 0.4 s one leaves too few samples). Range (0, 10].
    pub course_window_s: f32,
    /// Let the course method vote on ticks that carry an accelerometer, too.
    /// Default false: in a replayed log the course is bent toward the recording
    /// autopilot's wrong heading and would pull the unbiased acceleration
    /// method toward zero bias.
    pub course_with_accel: bool,
    /// Largest rate at which the applied bias follows the estimate, rad/s.
    /// Default 0.5 (29 deg/s, 0.14 deg per 200 Hz tick): the autopilot's yaw
    /// loop never sees a heading jump, and a 35 deg correction still lands
    /// within 1.2 s, before the next run. Range (0, 100].
    pub max_slew_rad_s: f32,
    /// Floor on the estimate's formal uncertainty, rad: caps the information so
    /// the gain never vanishes and a changed bias is still followed. Default
    /// 0.0087 (0.5 deg). Range (0, 1].
    pub min_sigma_rad: f32,
    /// Prior uncertainty of a new estimator (bias 0), rad. Default 0.52 (30 deg):
    /// biases of tens of degrees are common and the first votes must win.
    /// Range (0, 10].
    pub initial_sigma_rad: f32,
    /// Prior uncertainty of a restored bias, rad. Default 0.087 (5 deg): the
    /// vehicle may fly somewhere else today, so a few runs can overrule it.
    /// Range (0, 10].
    pub restore_sigma_rad: f32,
    /// The estimate counts as converged below this formal uncertainty, rad.
    /// Default 0.026 (1.5 deg). Range (0, 1].
    pub converged_sigma_rad: f32,
    /// Smallest mean resultant length of the (weighted) votes for the
    /// estimate to be applied or called converged, dimensionless in (0, 1].
    /// Default 0.9, a weighted circular spread of about 26 deg: simulated
    /// flights stay above 0.96 in every scenario, while recorded logs whose
    /// votes scatter (accelerometer averaged over 10 Hz rows, an unknown GNSS
    /// latency) fall to 0.7–0.9 and then leave the applied bias where it is,
    /// rather than steering the heading with noise.
    pub min_consistency: f32,
    /// The prior (the saved bias of [`YawBiasEstimator::restore`], or the
    /// zero of [`YawBiasEstimator::new`]) is dropped from the estimate once
    /// this flight's votes alone carry at least its information and disagree
    /// with it by more than this many combined standard deviations,
    /// dimensionless (see *Prior* in the module docs). Default 3: the usual
    /// outlier threshold; a prior that is right is dropped by mistake about
    /// once in 400 tests, and then only costs at most half the information
    /// at that moment. Range [1, 100].
    ///
    /// [`YawBiasEstimator::restore`]: super::YawBiasEstimator::restore
    /// [`YawBiasEstimator::new`]: super::YawBiasEstimator::new
    pub prior_conflict_sigmas: f32,
}

impl YawBiasConfig {
    /// The documented defaults, as a constant (for `const`s and `static`s).
    /// Build a configuration from it by struct update, `Self { field: value,
    /// ..Self::DEFAULT }`: configurations are not `#[non_exhaustive]` so that
    /// this works outside the crate, and a field added later comes with its
    /// default (only code that names every field breaks).
    pub const DEFAULT: Self = Self {
        gnss_latency_s: 0.1,
        gnss_latency_sigma_s: 0.1,
        gnss_velocity_noise_m_s: 0.05,
        max_speed_accuracy_m_s: 5.0,
        max_gnss_gap_s: 1.0,
        max_accel_m_s2: 15.0,
        max_yaw_rate_rad_s: 0.35,
        accel_snr: 3.0,
        accel_magnitude_tolerance: 0.3,
        accel_error_m_s2: 0.05,
        course_gain: 0.05,
        course_noise_max_rad: 0.1,
        rest_speed_m_s: 1.0,
        min_push_accel_m_s2: 1.0,
        course_sigma_floor_rad: 0.05,
        course_window_s: 0.6,
        course_with_accel: false,
        max_slew_rad_s: 0.5,
        min_sigma_rad: 0.0087,
        initial_sigma_rad: 0.52,
        restore_sigma_rad: 0.087,
        converged_sigma_rad: 0.026,
        min_consistency: 0.9,
        prior_conflict_sigmas: 3.0,
    };
}

impl Default for YawBiasConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl YawBiasConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(
            Parameter::GnssLatencyS,
            self.gnss_latency_s,
            0.0,
            MAX_LATENCY_S,
        )?;
        check_range(
            Parameter::GnssLatencySigmaS,
            self.gnss_latency_sigma_s,
            0.0,
            1.0,
        )?;
        check_range(
            Parameter::GnssVelocityNoiseMS,
            self.gnss_velocity_noise_m_s,
            0.005,
            2.0,
        )?;
        check_positive(
            Parameter::MaxSpeedAccuracyMS,
            self.max_speed_accuracy_m_s,
            100.0,
        )?;
        check_range(Parameter::MaxGnssGapS, self.max_gnss_gap_s, 0.05, 10.0)?;
        check_range(Parameter::MaxAccelMS2, self.max_accel_m_s2, 1.0, 100.0)?;
        check_positive(Parameter::MaxYawRateRadS, self.max_yaw_rate_rad_s, 10.0)?;
        check_range(Parameter::AccelSnr, self.accel_snr, 1.0, 100.0)?;
        check_positive(
            Parameter::AccelMagnitudeTolerance,
            self.accel_magnitude_tolerance,
            1.0,
        )?;
        check_range(Parameter::AccelErrorMS2, self.accel_error_m_s2, 0.0, 2.0)?;
        check_range(Parameter::CourseGain, self.course_gain, 0.0, 1.0)?;
        check_range(
            Parameter::CourseNoiseMaxRad,
            self.course_noise_max_rad,
            0.01,
            1.0,
        )?;
        check_positive(Parameter::RestSpeedMS, self.rest_speed_m_s, 5.0)?;
        check_range(
            Parameter::MinPushAccelMS2,
            self.min_push_accel_m_s2,
            0.0,
            20.0,
        )?;
        check_positive(
            Parameter::CourseSigmaFloorRad,
            self.course_sigma_floor_rad,
            1.0,
        )?;
        check_positive(Parameter::CourseWindowS, self.course_window_s, 10.0)?;
        check_positive(Parameter::MaxSlewRadS, self.max_slew_rad_s, 100.0)?;
        check_positive(Parameter::MinSigmaRad, self.min_sigma_rad, 1.0)?;
        check_positive(Parameter::InitialSigmaRad, self.initial_sigma_rad, 10.0)?;
        check_positive(Parameter::RestoreSigmaRad, self.restore_sigma_rad, 10.0)?;
        check_positive(Parameter::ConvergedSigmaRad, self.converged_sigma_rad, 1.0)?;
        check_positive(Parameter::MinConsistency, self.min_consistency, 1.0)?;
        check_range(
            Parameter::PriorConflictSigmas,
            self.prior_conflict_sigmas,
            1.0,
            100.0,
        )?;
        Ok(())
    }
}

fn check_positive(parameter: Parameter, value: f32, hi: f32) -> Result<(), ConfigError> {
    check_range(parameter, value, 0.0, hi)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError { parameter })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yaw_bias::YawBiasEstimator;

    #[test]
    fn every_config_field_is_checked() {
        assert!(YawBiasConfig::default().validate().is_ok());
        let d = YawBiasConfig::default();
        let cases: [(&str, YawBiasConfig); 24] = [
            (
                "gnss_latency_s",
                YawBiasConfig {
                    gnss_latency_s: -0.1,
                    ..d
                },
            ),
            (
                "gnss_latency_s",
                YawBiasConfig {
                    // Beyond the bank.
                    gnss_latency_s: 0.35,
                    ..d
                },
            ),
            (
                "gnss_latency_sigma_s",
                YawBiasConfig {
                    gnss_latency_sigma_s: f32::NAN,
                    ..d
                },
            ),
            (
                "gnss_velocity_noise_m_s",
                YawBiasConfig {
                    gnss_velocity_noise_m_s: 0.0,
                    ..d
                },
            ),
            (
                "max_speed_accuracy_m_s",
                YawBiasConfig {
                    max_speed_accuracy_m_s: 0.0,
                    ..d
                },
            ),
            (
                "max_gnss_gap_s",
                YawBiasConfig {
                    max_gnss_gap_s: f32::NAN,
                    ..d
                },
            ),
            (
                "max_accel_m_s2",
                YawBiasConfig {
                    max_accel_m_s2: 0.5,
                    ..d
                },
            ),
            (
                "max_yaw_rate_rad_s",
                YawBiasConfig {
                    max_yaw_rate_rad_s: 0.0,
                    ..d
                },
            ),
            (
                "accel_snr",
                YawBiasConfig {
                    accel_snr: 0.0,
                    ..d
                },
            ),
            (
                "accel_magnitude_tolerance",
                YawBiasConfig {
                    accel_magnitude_tolerance: 2.0,
                    ..d
                },
            ),
            (
                "accel_error_m_s2",
                YawBiasConfig {
                    accel_error_m_s2: -1.0,
                    ..d
                },
            ),
            (
                "course_gain",
                YawBiasConfig {
                    course_gain: 1.5,
                    ..d
                },
            ),
            (
                "course_noise_max_rad",
                YawBiasConfig {
                    course_noise_max_rad: 0.0,
                    ..d
                },
            ),
            (
                "rest_speed_m_s",
                YawBiasConfig {
                    rest_speed_m_s: f32::INFINITY,
                    ..d
                },
            ),
            (
                "min_push_accel_m_s2",
                YawBiasConfig {
                    min_push_accel_m_s2: -1.0,
                    ..d
                },
            ),
            (
                "course_sigma_floor_rad",
                YawBiasConfig {
                    course_sigma_floor_rad: 0.0,
                    ..d
                },
            ),
            (
                "course_window_s",
                YawBiasConfig {
                    course_window_s: 0.0,
                    ..d
                },
            ),
            (
                "max_slew_rad_s",
                YawBiasConfig {
                    max_slew_rad_s: 0.0,
                    ..d
                },
            ),
            (
                "min_sigma_rad",
                YawBiasConfig {
                    min_sigma_rad: 0.0,
                    ..d
                },
            ),
            (
                "initial_sigma_rad",
                YawBiasConfig {
                    initial_sigma_rad: 0.0,
                    ..d
                },
            ),
            (
                "restore_sigma_rad",
                YawBiasConfig {
                    restore_sigma_rad: -1.0,
                    ..d
                },
            ),
            (
                "converged_sigma_rad",
                YawBiasConfig {
                    converged_sigma_rad: 0.0,
                    ..d
                },
            ),
            (
                "min_consistency",
                YawBiasConfig {
                    min_consistency: 1.5,
                    ..d
                },
            ),
            (
                "prior_conflict_sigmas",
                YawBiasConfig {
                    prior_conflict_sigmas: 0.5,
                    ..d
                },
            ),
        ];
        for (name, cfg) in cases {
            assert_eq!(
                YawBiasEstimator::new(cfg).err().map(|e| e.parameter.name()),
                Some(name)
            );
        }
        assert_eq!(
            YawBiasEstimator::restore(d, f32::NAN).err(),
            Some(ConfigError {
                parameter: Parameter::BiasRad
            })
        );
    }
}
