//! GNSS samples: the velocity sample, and the accuracy weights, outlier and
//! gap checks both methods share.
//!
//! # GNSS samples
//!
//! Shared by both methods. A receiver's speed accuracy `a` is a 1-sigma
//! figure, and pessimistic by a factor of its own (an M8-class receiver
//! reports 0.1–0.5 m/s in normal flight): it informs, never silences. The
//! configured noise `c` is what the receiver really delivers and sets the
//! scale (every gate, the latency's noise correction); `a` ranks the samples
//! against the flight's typical figure `abar` (a running mean of `a^2` over
//! about 20 samples), with the per-axis variance `c^2 (c^2 + a^2) / (c^2 +
//! abar^2)` in the weights: proportional to `1 / (c^2 + a^2)`, so a sample
//! worse than usual counts less, while a steady figure leaves the weights as
//! `c` sets them, and a sample that claims far better than usual gains at
//! most a factor 2. Weighted by `1 / (c^2 + a^2)` alone, a steady 0.3 m/s
//! cut the information 18 times, and the restore prior (132 rad^-2) then held
//! a 25 deg bias 4.5 deg short through the pipeline; gated on `a` as before,
//! 0.3 m/s stopped every vote. Only a negative accuracy, or one above
//! `max_speed_accuracy_m_s`, is skipped as absurd, and
//! [`YawBiasStatus::blocked`] says so (as it does when a sample arrives with
//! no usable accelerometer and no forward-only stick report: neither method
//! can learn), and the pipeline's `Status::YAW_BIAS_BLOCKED` with it. A
//! sample whose velocity jumps from the last
//! good one by more than `max_accel_m_s2 * dt + 6 sigma_dv` (a 20 m/s glitch) is an
//! outlier and leaves no trace; after [`OUTLIER_RECOVERY`] outliers in a row the
//! new velocity is taken as the reference, without a vote, so a rejection cannot
//! starve the estimator. A gap longer than `max_gnss_gap_s` (a dropout) breaks
//! continuity: the next sample only re-anchors.
//!
//! [`YawBiasStatus::blocked`]: super::YawBiasStatus::blocked

use super::{YawBiasEstimator, YawBiasSkip, speed_of, sq};
use crate::frame::Vec3;
use crate::math;

/// Consecutive GNSS outliers after which the new velocity is accepted as the
/// reference (without a vote): a receiver that really jumped is followed
/// within a second at 5 Hz, a single glitch never is.
pub const OUTLIER_RECOVERY: u8 = 3;

/// A GNSS speed above this (m/s) is treated as an outlier: no multirotor flies
/// at 720 km/h, and squaring larger values risks overflow.
pub const MAX_SPEED_M_S: f32 = 200.0;

/// Weight of a new reported accuracy in the flight's typical one: about the
/// last 20 samples (4 s at 5 Hz), long enough to be typical, short enough to
/// follow a sky that changes.
const ACCURACY_SMOOTHING: f32 = 0.05;

/// One GNSS velocity sample, NED.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GnssVelocity {
    /// North velocity, m/s.
    pub north_m_s: f32,
    /// East velocity, m/s.
    pub east_m_s: f32,
    /// Down velocity, m/s, when given: not used by the estimator, checked
    /// (a non-finite one drops the sample) and carried for logs.
    pub down_m_s: Option<f32>,
    /// The receiver's speed accuracy estimate (1 sigma), m/s, if it reports one.
    pub speed_accuracy_m_s: Option<f32>,
}

impl GnssVelocity {
    /// A sample of the north and east velocity, m/s, with no down velocity
    /// and no reported accuracy (add them with the `with_*` methods).
    pub const fn new(north_m_s: f32, east_m_s: f32) -> Self {
        Self {
            north_m_s,
            east_m_s,
            down_m_s: None,
            speed_accuracy_m_s: None,
        }
    }

    /// With the down velocity, m/s.
    #[must_use]
    pub const fn with_down_m_s(mut self, down_m_s: f32) -> Self {
        self.down_m_s = Some(down_m_s);
        self
    }

    /// With the receiver's speed accuracy (1 sigma), m/s.
    #[must_use]
    pub const fn with_speed_accuracy_m_s(mut self, accuracy_m_s: f32) -> Self {
        self.speed_accuracy_m_s = Some(accuracy_m_s);
        self
    }

    /// `true` when every value present is finite.
    #[inline]
    pub fn is_finite(&self) -> bool {
        let down = self.down_m_s.unwrap_or(0.0);
        Vec3::new(self.north_m_s, self.east_m_s, down).is_finite()
            && self.speed_accuracy_m_s.is_none_or(math::is_finite)
    }
}

/// A GNSS sample continuous with the last one: the velocity change, its
/// length, its per-axis variance for the weights and the time since.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Interval {
    pub(super) dv: [f32; 2],
    pub(super) dv_norm: f32,
    pub(super) var_dv: f32,
    pub(super) dt_s: f32,
}

/// What a GNSS sample did to the shared reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Sample {
    /// Continuous with the last one.
    Continuous(Interval),
    /// Skipped for the given reason; nothing re-anchored.
    Skipped(YawBiasSkip),
    /// The sample became the new reference without a vote.
    Reanchored,
}

impl YawBiasEstimator {
    /// Per-axis variance of a sample for the weights, m^2/s^2: the configured
    /// noise `c`, scaled by `(c^2 + a^2) / (c^2 + abar^2)` for a reported
    /// accuracy `a` against the flight's typical one `abar` (see *GNSS
    /// samples* in the module docs), and learns `abar`.
    fn sample_var(&mut self, gnss: &GnssVelocity) -> f32 {
        let c2 = sq(self.config.gnss_velocity_noise_m_s);
        let Some(a) = gnss.speed_accuracy_m_s else {
            return c2;
        };
        let a2 = a * a;
        if self.typical_acc2 > 0.0 {
            self.typical_acc2 += ACCURACY_SMOOTHING * (a2 - self.typical_acc2);
        } else {
            self.typical_acc2 = a2;
        }
        // A sample that claims far better than usual gains at most a factor 2.
        math::max(c2 * (c2 + a2) / (c2 + self.typical_acc2), 0.5 * c2)
    }

    /// Per-axis noise of a velocity change for the gates, m/s: the
    /// configured noise of two samples.
    pub(super) fn gate_sigma_dv(&self) -> f32 {
        core::f32::consts::SQRT_2 * self.config.gnss_velocity_noise_m_s
    }

    /// Outlier, accuracy and gap checks shared by both methods; moves the reference.
    pub(super) fn take_sample(&mut self, gnss: &GnssVelocity) -> Sample {
        let cfg = self.config;
        let v = [gnss.north_m_s, gnss.east_m_s];
        if gnss
            .speed_accuracy_m_s
            .is_some_and(|a| !(a >= 0.0 && a <= cfg.max_speed_accuracy_m_s))
        {
            // Not an outlier, just absurd: keep continuity with the last good one.
            return Sample::Skipped(YawBiasSkip::SpeedAccuracy);
        }
        let var = self.sample_var(gnss);
        if v[0].abs() > MAX_SPEED_M_S || v[1].abs() > MAX_SPEED_M_S {
            self.outliers = self.outliers.saturating_add(1);
            return Sample::Skipped(YawBiasSkip::Outlier);
        }
        if !self.have_ref || self.since_ref_s > cfg.max_gnss_gap_s {
            self.set_ref(v, var);
            return Sample::Reanchored;
        }
        let dv = [v[0] - self.ref_v[0], v[1] - self.ref_v[1]];
        let jump = speed_of(dv);
        if jump > cfg.max_accel_m_s2 * self.since_ref_s + 6.0 * self.gate_sigma_dv() {
            self.outliers = self.outliers.saturating_add(1);
            self.outlier_streak = self.outlier_streak.saturating_add(1);
            if self.outlier_streak >= OUTLIER_RECOVERY {
                self.set_ref(v, var);
                return Sample::Reanchored;
            }
            return Sample::Skipped(YawBiasSkip::Outlier);
        }
        let dt_s = self.since_ref_s;
        let var_dv = var + self.ref_var;
        self.set_ref(v, var);
        Sample::Continuous(Interval {
            dv,
            dv_norm: jump,
            var_dv,
            dt_s,
        })
    }

    fn set_ref(&mut self, v: [f32; 2], var: f32) {
        self.have_ref = true;
        self.ref_v = v;
        self.ref_var = var;
        self.since_ref_s = 0.0;
        self.outlier_streak = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Tilt;
    use crate::yaw_bias::testing::{DEG, DT, fly};
    use crate::yaw_bias::{YawBiasConfig, YawBiasInput};

    #[test]
    fn a_gnss_glitch_and_a_dropout_barely_move_it() {
        let rho = 30.0 * DEG;
        let cfg = YawBiasConfig::default();
        let mut clean = YawBiasEstimator::new(cfg).unwrap();
        fly(&mut clean, 0.4, rho, 16.0, true, None, 8);
        for glitch in [Vec3::new(20.0, 0.0, 0.0), Vec3::new(0.0, -20.0, 0.0)] {
            let mut est = clean;
            // The vehicle is at rest: a 20 m/s jump on one sample.
            let mut input = YawBiasInput {
                dt_s: DT,
                heading_rad: 0.4 + rho,
                tilt: Tilt::LEVEL,
                gnss: None,
                forward_only: None,
                gyro_rad_s: Some(Vec3::ZERO),
                accel_m_s2: Some(Vec3::new(0.0, 0.0, -9.81)),
                heading_sin_cos: None,
            };
            let before = est.bias_rad();
            for k in 0..400 {
                let v = if k == 199 { glitch } else { Vec3::ZERO };
                input.gnss = (k % 40 == 39).then_some(GnssVelocity {
                    north_m_s: v.x,
                    east_m_s: v.y,
                    down_m_s: None,
                    speed_accuracy_m_s: None,
                });
                // A 200 ms dropout right after the glitch.
                if (200..240).contains(&k) {
                    input.gnss = None;
                }
                est.update(&input, true);
            }
            let moved = (est.bias_rad() - before).abs();
            assert!(moved < 0.2 * DEG, "moved {} deg", moved / DEG);
            assert_eq!(est.status().outliers, clean.status().outliers + 1);
        }
    }
}
