//! The course method: the course of the first GNSS samples of a forward
//! run from rest, against the corrected heading.
//!
//! Frames, sign conventions and `rho` are those of *What is estimated* in
//! the overview (`mod.rs`).
//!
//! # Course method (paper eq. 23–30)
//!
//! In a velocity-controlled mode the autopilot turns the pilot's forward
//! command into NED along its *believed* heading `psi_b` (eq. 23, which in NED
//! with a clockwise heading reads `r_n = r cos psi_b`, `r_e = + r sin psi_b`;
//! the paper's minus sign belongs to a counter-clockwise convention), and
//! rotates the NED control back into the body with the same `psi_b` (eq. 25,
//! `u_fwd = u_n cos psi_b + u_e sin psi_b`, `u_right = -u_n sin psi_b + u_e cos psi_b`;
//! the printed signs are mixed). Whatever `psi_b` is, the first control is a
//! pure pitch (eq. 26), so the vehicle first accelerates where its nose really
//! points, `psi`. The GNSS course in the crate's convention is
//!
//! ```text
//! psi_v = atan2(v_e, v_n)                      (eq. 28, printed as -atan(v_e / v_n))
//! ```
//!
//! and early in a forward run `psi_v ~ psi`. With `psi_hat = psi_m - rho_hat`
//! the error and the integrator are
//!
//! ```text
//! e = wrap(psi_hat - psi_v) = wrap(rho - rho_hat)       (eq. 29, sign reversed)
//! rho_hat <- rho_hat + k_psi e                          (eq. 30)
//! ```
//!
//! The paper leaves `k_psi` a constant. Here each sample is a vote in the
//! information sum described under *Estimate* (`estimate.rs`), which makes
//! `k_psi = max(w / (I + w), course_gain)` with `w = 1 / sigma^2`,
//! `sigma = max(sigma_dv / |dv|, course_sigma_floor_rad)`: the first, nearly
//! unbent sample of the first run takes most of a large bias out at once (a
//! constant 0.25 wasted it, and noise then dominated), later samples average,
//! and the floor keeps a changed bias reachable.
//!
//! The paper prints `e = psi_v - psi_hat`, which is `rho_hat - rho`: with eq. 30
//! the error then grows by `(1 + k_psi)` per sample. Its eq. 28 also uses the
//! opposite heading convention to eq. 22 and 27, so no single consistent reading
//! of eq. 28–30 converges; the form above does (the unit tests show both).
//! A backward run is used with its course turned by `pi`: whether a run goes
//! backward is read from the sign of its velocity along the corrected heading,
//! which assumes `|rho - rho_hat| < 90 deg`.
//!
//! ## Gating (why each gate exists)
//!
//! * `forward_only == Some(true)` on every tick of the run: a multirotor can fly
//!   sideways, so the course says nothing about the nose unless the pilot
//!   commands forward/backward velocity alone.
//! * Early phase only. The velocity loop soon pulls the course toward the
//!   believed heading (the course then converges to `psi_b`, not `psi`, and the
//!   information is gone). A run starts at the last GNSS sample *at rest*:
//!   speed below `rest_speed_m_s` and velocity changed by less than
//!   `min_push_accel_m_s2 * dt` (plus 3 sigma of noise) since the sample
//!   before (so in gusty hover,
//!   which never gets near zero, the drift still counts as rest, while the first
//!   sample of a push does not). Samples are used for `course_window_s` after
//!   it, while the speed keeps rising and the mean acceleration since the start
//!   stays above `min_push_accel_m_s2` (gust drift is no push). The course of
//!   the velocity *change* since the sample at rest is used, so the drift at
//!   the start does not bias it.
//! * A ground-speed floor from the GNSS noise: the course of a velocity change
//!   with per-axis noise `sigma_dv` has noise about `sigma_dv / |dv|`, so samples
//!   below `sigma_dv / course_noise_max_rad` are skipped (a 0.05 m/s receiver
//!   gives about 0.7 m/s instead of a fixed 5 m/s floor that small copters
//!   rarely reach in the early phase).
//! * Small yaw rate (`|omega . d| <= max_yaw_rate_rad_s`), the receiver's speed
//!   accuracy when it reports one, outliers and gaps (see *GNSS samples*, `gnss.rs`).
//!
//! In firmware the autopilot steers with `psi_hat`, so each run starts closer to
//! the truth and the course method converges (closed loop). In a replayed log
//! the recording autopilot believed its own wrong heading all flight and its
//! velocity loop bends the course toward it within a few tenths of a second:
//! the course samples are then biased toward zero bias and the course method
//! alone recovers only part of `rho` (the tests measure how much).

use core::f32::consts::PI;

use super::{YawBiasEstimator, YawBiasSkip, YawBiasVerdict, speed_of, sq};
use crate::frame::wrap_pi;
use crate::math;

/// Where the course method is in a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Phase {
    /// Waiting for a sample at rest.
    Idle,
    /// At rest; the next faster sample starts a run.
    Armed,
    /// Early in a run.
    Rising,
}

impl YawBiasEstimator {
    /// Course-method state machine and vote for one continuous sample that
    /// arrived `spacing_s` after the previous good one.
    pub(super) fn course_vote(
        &mut self,
        v: [f32; 2],
        spacing_s: f32,
        heading: f32,
        learn: bool,
        active: bool,
        settle_later: bool,
    ) -> YawBiasVerdict {
        let cfg = self.config;
        let broken = self.course_broken;
        let speed = speed_of(v);
        let last_speed = self.last_speed;
        if broken {
            self.end_run();
            self.phase = Phase::Idle;
        }
        self.course_step(v, speed, spacing_s);
        if broken {
            return YawBiasVerdict::Skipped(YawBiasSkip::NotForwardOnly);
        }
        if self.phase != Phase::Rising {
            return YawBiasVerdict::Skipped(YawBiasSkip::NotEarlyPhase);
        }
        // Gates on the configured noise, the weight on the reported one too.
        let sigma_dv = self.gate_sigma_dv();
        if self.run_s > cfg.course_window_s || speed < last_speed - 3.0 * sigma_dv {
            self.end_run();
            self.phase = Phase::Idle;
            return YawBiasVerdict::Skipped(YawBiasSkip::NotEarlyPhase);
        }
        if !active {
            return YawBiasVerdict::Skipped(YawBiasSkip::NoAccelerometer);
        }
        if self.course_yaw {
            return YawBiasVerdict::Skipped(YawBiasSkip::YawRate);
        }
        if !learn {
            return YawBiasVerdict::Skipped(YawBiasSkip::Frozen);
        }
        let dv = [v[0] - self.start_v[0], v[1] - self.start_v[1]];
        let dv_norm = speed_of(dv);
        if dv_norm * cfg.course_noise_max_rad < sigma_dv {
            return YawBiasVerdict::Skipped(YawBiasSkip::BelowSpeedFloor);
        }
        let Some(course) = course_rad(dv[0], dv[1]) else {
            return YawBiasVerdict::Skipped(YawBiasSkip::BelowSpeedFloor);
        };
        if dv_norm < cfg.min_push_accel_m_s2 * self.run_s {
            // Too slow a change for a push from rest: gust drift, not the pilot.
            return YawBiasVerdict::Skipped(YawBiasSkip::WeakAcceleration);
        }
        let psi_hat = self.corrected(heading);
        let (s, c) = math::sin_cos(psi_hat);
        let backward = dv[0] * c + dv[1] * s < 0.0;
        // `psi_hat` is what the autopilot steered with; `bias + e` = `psi_m - psi_v`
        // is the sample's absolute measurement of `rho`.
        let e = course_error(psi_hat, course, backward);
        let sigma_w = math::sqrt(2.0 * self.ref_var);
        let sigma = math::max(sigma_w / dv_norm, cfg.course_sigma_floor_rad);
        let (sm, cm) = math::sin_cos(wrap_pi(self.bias + e));
        let w = 1.0 / (sigma * sigma);
        let (innovation, step) = self.vote([w * cm, w * sm], cfg.course_gain, settle_later);
        self.course_votes = self.course_votes.saturating_add(1);
        self.run_voted = true;
        YawBiasVerdict::Used {
            innovation_rad: innovation,
            step_rad: step,
        }
    }

    /// Phase transitions on a sample's speed: a sample at rest arms, the next
    /// faster one starts a run whose clock counts from the sample at rest.
    /// `speed` is `|v|`, which the caller has at hand.
    pub(super) fn course_step(&mut self, v: [f32; 2], speed: f32, spacing_s: f32) {
        // At rest: slow, and not already accelerating (so the first sample of
        // a push never becomes its own reference).
        // |change| <= limit, compared in square (the limit is not negative).
        let change2 = sq(v[0] - self.last_v[0]) + sq(v[1] - self.last_v[1]);
        let noise = 3.0 * self.gate_sigma_dv();
        let at_rest = speed <= self.config.rest_speed_m_s
            && change2 <= sq(self.config.min_push_accel_m_s2 * spacing_s + noise);
        self.last_v = v;
        match self.phase {
            Phase::Armed if at_rest => {
                // Average consecutive samples at rest: the reference's noise is
                // common to every sample of the run.
                self.start_v[0] += 0.5 * (v[0] - self.start_v[0]);
                self.start_v[1] += 0.5 * (v[1] - self.start_v[1]);
            }
            Phase::Idle if at_rest => {
                self.phase = Phase::Armed;
                self.start_v = v;
            }
            Phase::Armed => {
                self.phase = Phase::Rising;
                self.run_voted = false;
                self.run_s = spacing_s;
            }
            Phase::Rising if at_rest => {
                self.end_run();
                self.phase = Phase::Armed;
                self.start_v = v;
            }
            _ => {}
        }
        self.last_speed = speed;
    }

    pub(super) fn end_run(&mut self) {
        if self.phase == Phase::Rising && self.run_voted {
            self.course_runs = self.course_runs.saturating_add(1);
        }
        self.run_voted = false;
    }
}

/// GNSS course `psi_v = atan2(v_e, v_n)` (eq. 28 in this crate's convention),
/// rad, in (-pi, pi]; `None` for a zero velocity.
pub fn course_rad(north_m_s: f32, east_m_s: f32) -> Option<f32> {
    if north_m_s == 0.0 && east_m_s == 0.0 {
        return None;
    }
    Some(wrap_pi(math::atan2(east_m_s, north_m_s)))
}

/// Course-method error `e = wrap(psi_hat - psi_v)` (eq. 29 with the sign that
/// converges), with the course of a backward run turned by `pi`. Feeding it to
/// `rho_hat += k e` drives `rho_hat` toward `rho`.
pub fn course_error(corrected_heading_rad: f32, course_rad: f32, backward: bool) -> f32 {
    let course = if backward {
        course_rad + PI
    } else {
        course_rad
    };
    wrap_pi(corrected_heading_rad - course)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yaw_bias::YawBiasConfig;
    use crate::yaw_bias::testing::{DEG, fly};

    #[test]
    fn course_sign_converges_and_paper_sign_diverges() {
        for &rho in &[30.0 * DEG, -25.0 * DEG, 170.0 * DEG] {
            for &psi in &[0.0, 2.0, -2.9] {
                for &backward in &[false, true] {
                    let course = if backward { wrap_pi(psi + PI) } else { psi };
                    let psi_m = wrap_pi(psi + rho);
                    let (mut ours, mut paper) = (0.0f32, 0.0f32);
                    let mut paper_closest = PI;
                    for n in 0..60 {
                        ours += 0.25 * course_error(wrap_pi(psi_m - ours), course, backward);
                        // Eq. 29 as printed: e = psi_v - psi_hat.
                        paper -= 0.25 * course_error(wrap_pi(psi_m - paper), course, backward);
                        ours = wrap_pi(ours);
                        paper = wrap_pi(paper);
                        if n == 0 {
                            // One step of the printed sign grows the error by 1 + k.
                            let grown = wrap_pi(paper - rho).abs() / rho.abs();
                            assert!((grown - 1.25).abs() < 1e-3 || rho.abs() * 1.25 > PI);
                        }
                        if n >= 10 {
                            paper_closest = paper_closest.min(wrap_pi(paper - rho).abs());
                        }
                    }
                    let err = wrap_pi(ours - rho).abs();
                    assert!(err < 1e-3, "rho {rho} psi {psi} back {backward}: {ours}");
                    // The printed sign never comes back within 90 deg of rho.
                    assert!(paper_closest > PI / 2.0, "rho {rho} psi {psi}: {paper}");
                }
            }
        }
    }

    #[test]
    fn course_follows_crate_convention() {
        let cases = [
            ((1.0, 0.0), 0.0),
            ((0.0, 1.0), PI / 2.0),
            ((-1.0, 0.0), PI),
            ((0.0, -1.0), -PI / 2.0),
            ((1.0, 1.0), PI / 4.0),
        ];
        for ((n, e), want) in cases {
            let got = course_rad(n, e).unwrap();
            assert!((got - want).abs() < 1e-6, "({n}, {e}) -> {got}");
        }
        assert_eq!(course_rad(0.0, 0.0), None);
    }

    #[test]
    fn course_method_alone_recovers_the_bias() {
        for (i, &(psi, rho)) in [(0.0, 30.0 * DEG), (1.0, -25.0 * DEG)].iter().enumerate() {
            let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
            // Eight runs each way; the course of their first two samples has
            // about 3 deg of noise per run.
            fly(&mut est, psi, rho, 128.0, false, Some(true), 21 + i as u64);
            let err = wrap_pi(est.bias_rad() - rho);
            let st = est.status();
            assert!(
                err.abs() < 2.0 * DEG,
                "psi {psi} rho {rho}: err {} deg",
                err / DEG
            );
            assert_eq!(st.acceleration_votes, 0);
            assert!(st.course_runs >= 14 && st.course_runs <= 16, "{st:?}");
        }
    }

    #[test]
    fn no_pilot_report_means_no_course_votes() {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        fly(&mut est, 0.5, 20.0 * DEG, 32.0, false, None, 5);
        assert_eq!(est.bias_rad(), 0.0);
        assert_eq!(est.status().course_votes, 0);
    }
}
