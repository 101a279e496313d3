//! The acceleration method: the specific force, rotated with the measured
//! heading and integrated over a GNSS interval, against the GNSS velocity
//! change over the same interval.
//!
//! Frames, sign conventions and `rho` are those of *What is estimated* in
//! the overview (`mod.rs`); the integral over the delayed window comes from
//! the delay bank of `latency.rs`.
//!
//! # Acceleration method (not in the paper)
//!
//! The accelerometer measures the specific force `f`, and the horizontal
//! acceleration is exactly `a_h = (R f)_h`, drag and wind included. Levelled
//! with roll and pitch, `f_l = Rz(psi)^T a_h`. Rotated with the *measured*
//! heading instead of the true one and integrated over an interval,
//!
//! ```text
//! F = integral of e^{i psi_m(t)} f_l(t) dt = e^{i rho} integral of e^{i psi} f_l dt = e^{i rho} dv
//! ```
//!
//! where `dv` is the GNSS velocity change over the same interval. So
//! `z_F conj(z_v) = e^{i rho} |dv|^2` and `rho = arg(sum z_F conj(z_v))`. Neither
//! the velocity loop nor a steady wind bends this relation, so the method is
//! unbiased in closed and open loop alike, and needs no pilot input: it is
//! allowed when `forward_only` is `Some(true)` or `None` (a source that does not
//! report the stick, such as a recorded log), never when `Some(false)`.
//!
//! * Latency: a GNSS velocity is `L` old when it arrives, so `dv` between two
//!   samples is compared with `F` between the two arrival times *minus* `L`,
//!   which the estimator learns (see *Latency*, `latency.rs`).
//! * Real acceleration: `|dv| >= accel_snr * sigma_dv`, and `|F|` must match
//!   `|dv|` within `accel_magnitude_tolerance` (plus the noise): a GNSS glitch, a
//!   lost tick or an accelerometer fault shows up as a mismatch.
//! * An interval whose delayed window `[t_{k-1} - L, t_k]` holds a tick
//!   without a usable accelerometer, with a yaw rate above the gate, or with
//!   `forward_only == Some(false)` is skipped (the window reaches into the sample
//!   period before, so one bad tick costs one or two intervals). Only bad ticks
//!   store anything: the time of the last of each kind.
//!
//! Each accepted interval adds `z_F conj(z_v) / sigma^2` to the information
//! sum (*Estimate*, `estimate.rs`), with
//! `sigma^2 = sigma_dv^2 + (accel_error_m_s2 T)^2`: its length is about
//! `|dv|^2 / sigma^2`, the inverse square of the interval's angle noise
//! `sigma / |dv|`. Summed as they are (not as angles), the intervals of a
//! push telescope: `sum F_k conj(N_k - N_{k-1}) = sum (F_k - F_{k+1}) conj(N_k)`
//! for the velocity noise `N_k`, which nearly vanishes while the acceleration
//! is steady, so the noise comes mostly from the end points of each push and
//! the formal `1/sqrt(I)` is conservative. An interval over `m` sample periods
//! (after a rejected outlier or a dropout) would weigh `m^2` single ones while
//! replacing only `m`, so its vote is divided by `m` (the period is learnt from
//! the samples): a lost sample then moves the estimate by hundredths of a degree.

use super::gnss::Interval;
use super::latency::{DELAYS, MAX_LATENCY_S, at_delay};
use super::{YawBiasEstimator, YawBiasSkip, YawBiasVerdict, speed_of};
use crate::frame::wrap_pi;
use crate::math;

impl YawBiasEstimator {
    pub(super) fn acceleration_vote(
        &mut self,
        now: Option<[[f32; 2]; DELAYS]>,
        interval: &Interval,
        learn: bool,
        forward_only: Option<bool>,
        settle_later: bool,
    ) -> YawBiasVerdict {
        let cfg = self.config;
        let prev_valid = self.bank_valid;
        let prev = self.bank;
        self.set_bank(now);
        let (Some(cur), true) = (now, prev_valid) else {
            return YawBiasVerdict::Skipped(YawBiasSkip::Discontinuity);
        };
        // F_j = C(t_k - d_j) - C(t_{k-1} - d_j) for every candidate.
        let mut bank = [[0.0f32; 2]; DELAYS];
        for ((f, c), p) in bank.iter_mut().zip(cur.iter()).zip(prev.iter()) {
            *f = [c[0] - p[0], c[1] - p[1]];
        }
        let Interval {
            dv,
            dv_norm,
            var_dv,
            dt_s,
        } = *interval;
        // The reference sample arrived at `t_ref`; its window for delay `d`
        // starts at `t_ref - d`.
        let t_ref = self.clock_s - dt_s;
        let sf = cfg.accel_error_m_s2 * dt_s;
        let var = var_dv + sf * sf;
        // The vote uses the latency learnt before this interval, which then
        // teaches the latency: an interval is never judged by a latency
        // fitted to itself.
        let latency = self.latency_s;
        if learn && cfg.gnss_latency_sigma_s > 0.0 && self.no_accel_s <= t_ref - MAX_LATENCY_S {
            self.learn_latency(&bank, dv_norm, var);
        }
        let start = t_ref - latency;
        if self.no_accel_s > start {
            return YawBiasVerdict::Skipped(if forward_only == Some(false) {
                YawBiasSkip::NotForwardOnly
            } else {
                YawBiasSkip::NoAccelerometer
            });
        }
        if forward_only == Some(false) || self.stick_s > start {
            return YawBiasVerdict::Skipped(YawBiasSkip::NotForwardOnly);
        }
        if self.yaw_s > start {
            return YawBiasVerdict::Skipped(YawBiasSkip::YawRate);
        }
        if !learn {
            return YawBiasVerdict::Skipped(YawBiasSkip::Frozen);
        }
        let sigma_dv = self.gate_sigma_dv();
        if dv_norm < cfg.accel_snr * sigma_dv {
            return YawBiasVerdict::Skipped(YawBiasSkip::WeakAcceleration);
        }
        let f = at_delay(&bank, latency);
        let f_norm = speed_of(f);
        if !self.magnitudes_agree(f_norm, dv_norm) {
            return YawBiasVerdict::Skipped(YawBiasSkip::MagnitudeMismatch);
        }
        // z_F conj(z_v) / sigma^2: summed as they are, the intervals of a push
        // telescope (see the module docs).
        // An interval over `m` sample periods (after a rejected sample or a
        // dropout) has m^2 times the weight of one, but only the information of
        // the m it replaces: scaled by 1/m, a lost sample leaves the sum as it
        // would have been.
        let periods = self.sample_periods(dt_s);
        let inv = 1.0 / (var * periods);
        let re = (f[0] * dv[0] + f[1] * dv[1]) * inv;
        let im = (f[1] * dv[0] - f[0] * dv[1]) * inv;
        let (innovation, step) = self.vote([re, im], 0.0, settle_later);
        self.acceleration_votes = self.acceleration_votes.saturating_add(1);
        YawBiasVerdict::Used {
            innovation_rad: innovation,
            step_rad: step,
        }
    }

    /// `|F|` and `|dv|` agree within `accel_magnitude_tolerance` plus the
    /// noise: a GNSS glitch, a lost tick or an accelerometer fault does not.
    pub(super) fn magnitudes_agree(&self, f_norm: f32, dv_norm: f32) -> bool {
        let big = math::max(dv_norm, f_norm);
        (f_norm - dv_norm).abs()
            <= self.config.accel_magnitude_tolerance * big + 3.0 * self.gate_sigma_dv()
    }

    /// How many GNSS periods `dt_s` spans (at least 1), learning the period
    /// from the intervals that span about one.
    fn sample_periods(&mut self, dt_s: f32) -> f32 {
        if self.period_s <= 0.0 || dt_s < 0.75 * self.period_s {
            self.period_s = dt_s;
        } else if dt_s < 1.5 * self.period_s {
            self.period_s += 0.1 * (dt_s - self.period_s);
        }
        // `round_small` saturates beyond 2^31 periods, far past any gap gate.
        math::max(math::round_small(dt_s / self.period_s), 1.0)
    }
}

/// The bias one interval measures, `arg(z_F conj(z_v))`, rad: `f` is the
/// integral of the specific force rotated with the measured heading, `dv` the
/// GNSS velocity change over the same (delayed) interval, both `[north, east]`.
pub fn acceleration_bias(f: [f32; 2], dv: [f32; 2]) -> f32 {
    let re = f[0] * dv[0] + f[1] * dv[1];
    let im = f[1] * dv[0] - f[0] * dv[1];
    wrap_pi(math::atan2(im, re))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yaw_bias::YawBiasConfig;
    use crate::yaw_bias::testing::{DEG, Rng, fly};

    #[test]
    fn acceleration_bias_inverts_the_rotation() {
        let mut rng = Rng(7);
        for _ in 0..200 {
            let rho = (rng.uniform() * 2.0 - 1.0) * 3.1;
            let dv = [rng.gauss(), rng.gauss()];
            let (s, c) = libm::sincosf(rho);
            // F = e^{i rho} dv.
            let f = [dv[0] * c - dv[1] * s, dv[0] * s + dv[1] * c];
            let got = acceleration_bias(f, dv);
            // micromath's atan2 errs by up to about 3e-3 rad.
            let tol = if cfg!(feature = "fast-math") {
                5e-3
            } else {
                1e-4
            };
            assert!(wrap_pi(got - rho).abs() < tol, "{rho} -> {got}");
        }
    }

    #[test]
    fn acceleration_method_recovers_the_bias() {
        for (i, &(psi, rho)) in [(0.0, 30.0 * DEG), (2.0, -20.0 * DEG), (-2.5, 35.0 * DEG)]
            .iter()
            .enumerate()
        {
            let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
            fly(&mut est, psi, rho, 64.0, true, None, 11 + i as u64);
            let err = wrap_pi(est.bias_rad() - rho);
            let st = est.status();
            assert!(
                err.abs() < 1.0 * DEG,
                "psi {psi} rho {rho}: err {} deg",
                err / DEG
            );
            assert!(
                st.acceleration_votes >= 20 && st.acceleration_votes <= 200,
                "{st:?}"
            );
            assert_eq!(st.course_votes, 0);
            assert!(st.converged, "{st:?}");
        }
    }
}
