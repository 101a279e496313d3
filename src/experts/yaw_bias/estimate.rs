//! The estimate: the information sum both methods vote into, its
//! consistency, the prior, and the applied bias that follows the estimate
//! at a bounded rate.
//!
//! # Estimate
//!
//! Both methods vote into one information vector `S` (a complex number): its
//! length is the information `I` (rad^-2) and its argument the estimate. A vote
//! measuring `m` with weight `w` adds `w e^{i m}`, so for small disagreements
//!
//! ```text
//! arg(S + w e^{i m}) ~ arg S + w / (I + w) wrap(m - arg S)
//! ```
//!
//! — a scalar Kalman update of the angle, exact for the acceleration method's
//! `arg(sum z_F conj(z_v))`. Votes that disagree shorten `S`, so conflicting
//! data lower the confidence. `S` starts at `e^{i rho_0} / sigma_0^2` (the prior
//! of [`YawBiasEstimator::new`] or [`YawBiasEstimator::restore`]) and is capped at
//! `1 / min_sigma_rad^2`, so the gain never vanishes and a changed bias is
//! still followed. The applied `rho_hat` ([`YawBiasEstimator::bias_rad`])
//! follows `arg S` at no more than `max_slew_rad_s` (the bounded step), and
//! only on ticks where learning is allowed: a correction never reaches the
//! autopilot as a jump, and a mixed-stick or frozen tick changes it by exactly
//! nothing.
//!
//! Votes that disagree shorten `S` only slowly (like `sqrt(n)` for votes that
//! point anywhere), so the formal `1 / sqrt(I)` keeps shrinking even when the
//! data are noise. The estimator therefore also keeps the total weight `W`
//! behind `S` and its mean resultant length `R = |S| / W` (circular
//! statistics: 1 when all votes agree, near 0 when they point anywhere).
//! Below `min_consistency` the estimate is not called converged and the
//! applied bias goes back (at the same bounded rate) to the prior's centre:
//! on data where the method does not hold, such as recorded logs with the
//! accelerometer averaged over 10 Hz rows, the estimator does not steer the
//! heading with noise. It first held still instead, keeping whatever a
//! moment of chance agreement had applied: on the recorded flights started
//! from the autopilot's own calibration (`tests/real_logs.rs`), flights 16
//! and 181 ended with -4.6 and -5.7 deg applied from votes that scattered by
//! 60 and 93 deg (consistency 0.79 and 0.31), and the heading 5.3 and 5.8 deg
//! RMS off where the calibration alone gives 2.4 and 1.9; going back, they
//! end at 2.5 and 1.9. The price is on flights where such votes happened to
//! offset a wrong hard iron: flight 16 from cold, 6.0 -> 8.0 deg (the raw
//! compass 10.0), and flight 118 from the calibration, 5.9 -> 7.3.
//!
//! By default the course method votes only on GNSS ticks that carry no
//! accelerometer; `course_with_accel` lets both vote (in closed loop that is
//! safe, in a replayed log the course votes pull toward zero bias).
//!
//! # Prior
//!
//! The prior `P = e^{i rho_0} / sigma_0^2` stays in `S` as one more vote, and
//! a stale one never leaves: a bias restored from another site (or a
//! calibration's zero) 20 deg off with `restore_sigma_rad` = 5 deg adds
//! 132 rad^-2 to the roughly 8000 of a standard flight's votes and holds the
//! estimate back by `|P| sin(20 deg) / |S|`, about 0.35 deg, to the end. In the
//! pipeline's acceptance flights (which start from a calibration whose bias
//! is 0, with `rho` 15–32 deg) that pull was 0.3–0.6 deg (median 0.4 deg over
//! 40 standard flights, true heading fed in, averaged over the scored last
//! 40 %): the largest part of the heading-bias error, and the part that made
//! seed 11 (closed loop) miss 1.0 deg RMS.
//!
//! So the prior's share of `S` is kept (discounted and capped with it), and
//! on every vote the votes alone, `D = S - P`, judge it once they are
//! trustworthy on their own (`1/sqrt|D| <= converged_sigma_rad` and
//! `|D| / W_D >= min_consistency`; the formal sigma of one vote, or of votes
//! that scatter, says nothing about a conflict). If the angle between them
//! exceeds `prior_conflict_sigmas` combined standard deviations,
//!
//! ```text
//! arg(D conj(P))^2 > k^2 (1/|P| + 1/|D|)
//! ```
//!
//! the prior is dropped (`S <- D`, `W <- W - |P|`, [`YawBiasStatus::prior_dropped`])
//! and the estimate rests on this flight alone; a consistent prior stays and
//! keeps its (small) information. With the 5 deg restore prior the test
//! reaches a conflict of about 15 deg; a smaller one stays in and pulls by
//! less than `|P| sin(15 deg) / |S|`, 0.25 deg. The zero prior of
//! [`YawBiasEstimator::new`] (30 deg, 3.7 rad^-2) is dropped only by a
//! conflict beyond 90 deg, and pulls by at most `|P| / |S|`, 0.03 deg at the
//! end of a standard flight.
//!
//! [`YawBiasStatus::prior_dropped`]: super::YawBiasStatus::prior_dropped

use super::{Deferred, YawBiasEstimator, sq};
use crate::frame::wrap_pi;
use crate::math;

impl YawBiasEstimator {
    /// Recomputes [`Self::is_converged`], the consistency flag and the
    /// output's goal from the sum and weight, which change only here and in
    /// [`Self::vote`]: the every-tick callers then read two flags and a
    /// number.
    pub(super) fn refresh_flags(&mut self) {
        // sigma = 1 / sqrt(I) <= converged_sigma, squared twice; consistency
        // >= min_consistency, squared (`min_consistency` is at most 1, so
        // the cap of the consistency at 1 does not matter). No root, no
        // division.
        let info2 = self.information2();
        self.consistent =
            self.weight <= 0.0 || info2 >= sq(self.config.min_consistency * self.weight);
        self.converged = info2 * sq(sq(self.config.converged_sigma_rad)) >= 1.0 && self.consistent;
        // Votes that disagree support no correction: the output goes back
        // to the prior's centre rather than holding what a moment of chance
        // agreement applied.
        self.goal = if self.consistent {
            self.shrunk_target()
        } else {
            self.base()
        };
    }

    pub(super) fn sigma(&self) -> f32 {
        let info = self.information();
        if info > 0.0 {
            1.0 / math::sqrt(info)
        } else {
            f32::INFINITY
        }
    }

    fn max_info(&self) -> f32 {
        1.0 / (self.config.min_sigma_rad * self.config.min_sigma_rad)
    }

    /// `|sum|`, rad^-2.
    fn information(&self) -> f32 {
        math::sqrt(self.information2())
    }

    fn information2(&self) -> f32 {
        sq(self.sum[0]) + sq(self.sum[1])
    }

    /// Adds a vote, an information vector `w e^{i m}` for a measurement `m` of
    /// `rho` with weight `w`, to the sum: the gain is `w / (I + w)`, raised to
    /// `min_gain` by discounting the past, and the information is capped.
    /// Returns the innovation `m - rho_hat` and the change of the estimate
    /// (0 when `settle_later`: the estimate then follows on the next
    /// [`Self::update_valid`]).
    pub(super) fn vote(&mut self, vote: [f32; 2], min_gain: f32, settle_later: bool) -> (f32, f32) {
        // The innovation is against the estimate of every earlier vote.
        if self.deferred == Deferred::Votes {
            self.settle_votes();
        }
        let w = math::sqrt(sq(vote[0]) + sq(vote[1]));
        let e = wrap_pi(math::atan2(vote[1], vote[0]) - self.target);
        // `w <= MAX` is finiteness for a positive `w`, as a comparison.
        if !(w > 0.0 && w <= f32::MAX) {
            return (e, 0.0);
        }
        // Roots only where a ratio of informations needs one; the tests
        // compare squares.
        if min_gain > 0.0 {
            let info = self.information();
            if info > 0.0 && w < min_gain * (info + w) {
                let keep = w * (1.0 - min_gain) / (min_gain * info);
                self.sum = [self.sum[0] * keep, self.sum[1] * keep];
                self.prior = [self.prior[0] * keep, self.prior[1] * keep];
                self.weight *= keep;
            }
        }
        self.sum = [self.sum[0] + vote[0], self.sum[1] + vote[1]];
        self.weight += w;
        let info2 = self.information2();
        let max_info = self.max_info();
        if info2 > max_info * max_info {
            let k = max_info / math::sqrt(info2);
            self.sum = [self.sum[0] * k, self.sum[1] * k];
            self.prior = [self.prior[0] * k, self.prior[1] * k];
            self.weight *= k;
        }
        self.test_prior();
        self.spread2 += 0.1 * (e * e - self.spread2);
        if settle_later {
            // The step is not known yet; nothing reads it on this path.
            self.deferred = Deferred::Votes;
            return (e, 0.0);
        }
        let before = self.target;
        self.settle_votes();
        (e, wrap_pi(self.target - before))
    }

    /// The estimate `arg(sum)`, the flags and the goal after votes.
    pub(super) fn settle_votes(&mut self) {
        // Votes that cancel leave no direction to speak of (information at
        // most 1e-6): keep the estimate. The accurate arctangent in both
        // builds: the estimate is taken a few times a second, and
        // `fast-math`'s 0.003 rad would be a bias on every heading (an
        // hour-long flight's ended 0.24 deg off with it, 0.02 at ten
        // minutes).
        if self.information2() > 1e-12 {
            self.target = wrap_pi(math::atan2_poly(self.sum[1], self.sum[0]));
        }
        self.refresh_flags();
        if self.deferred == Deferred::Votes {
            self.deferred = Deferred::Nothing;
        }
    }

    /// Drops the prior when this flight's votes, on their own, would count as
    /// converged and disagree with it by more than `prior_conflict_sigmas`
    /// combined standard deviations (see *Prior* in the module docs). Runs on
    /// votes only, never on a tick without GNSS.
    fn test_prior(&mut self) {
        // Dropped already (or never there): nothing to test.
        if self.prior == [0.0; 2] {
            return;
        }
        let cfg = &self.config;
        let p = self.prior;
        let d = [self.sum[0] - p[0], self.sum[1] - p[1]];
        let info_p = math::sqrt(sq(p[0]) + sq(p[1]));
        let info_d = math::sqrt(sq(d[0]) + sq(d[1]));
        let weight_d = self.weight - info_p;
        // Only data that are trustworthy on their own judge the prior: the
        // formal sigma of a single vote, or of votes that scatter, says
        // nothing about a conflict.
        let trusted =
            info_d * sq(cfg.converged_sigma_rad) >= 1.0 && info_d >= cfg.min_consistency * weight_d;
        if !(info_p > 0.0 && trusted) {
            return;
        }
        // The angle between the two is gap = arg(d conj(p)); the prior goes
        // when gap^2 > k^2 (sigma_p^2 + sigma_d^2), sigma^2 = 1 / information.
        let (cross, dot) = (d[1] * p[0] - d[0] * p[1], d[0] * p[0] + d[1] * p[1]);
        let k = cfg.prior_conflict_sigmas;
        let limit2 = k * k * (info_p + info_d) / (info_p * info_d);
        // Within a quarter turn |gap| <= |tan gap|: a tangent inside the limit
        // keeps the prior without computing the angle (the usual case).
        if dot > 0.0 && sq(cross) <= limit2 * sq(dot) {
            return;
        }
        let gap = math::atan2(cross, dot);
        if gap * gap > limit2 {
            self.sum = d;
            self.weight = math::max(self.weight - info_p, info_d);
            self.prior = [0.0; 2];
        }
    }

    /// Mean resultant length of the votes (prior included), in [0, 1]: near 1
    /// when they agree, near 0 when they point anywhere. The formal sigma
    /// shrinks with every vote whatever the votes say; this does not.
    pub(super) fn consistency(&self) -> f32 {
        if self.weight > 0.0 {
            math::min(self.information() / self.weight, 1.0)
        } else {
            1.0
        }
    }

    /// The prior's centre: the correction to stay at without evidence. A
    /// dropped prior (it conflicted with this flight) leaves none.
    fn base(&self) -> f32 {
        if self.prior == [0.0; 2] {
            0.0
        } else {
            self.prior_rad
        }
    }

    /// The prior's centre plus the estimate's change from it shrunk by its
    /// sigma: a correction it is unsure of stays out, a change smaller than
    /// its own uncertainty is not applied (on a recorded
    /// flight, five scattered votes at take-off gave -4 deg +- 4 deg,
    /// applied whole the heading was 3 deg worse for the whole flight).
    fn shrunk_target(&self) -> f32 {
        let base = self.base();
        let change = wrap_pi(self.target - base);
        // A change of `r` sigmas is applied as `1 - 1/r^2` of itself, and
        // not at all below one sigma. A NaN or infinite sigma keeps the
        // correction out too.
        let (c2, s2) = (change * change, self.sigma() * self.sigma());
        if c2 > s2 {
            wrap_pi(base + change * (1.0 - s2 / c2))
        } else {
            base
        }
    }

    /// Moves the output toward its goal by at most `max_slew_rad_s * dt`:
    /// the shrunk estimate while the votes agree, the prior's centre while
    /// they do not (see [`YawBiasConfig::min_consistency`]).
    ///
    /// [`YawBiasConfig::min_consistency`]: super::YawBiasConfig::min_consistency
    pub(super) fn slew(&mut self, dt: f32) {
        // Most ticks: the output has reached its goal and stays there
        // (exactly what the full step below would leave).
        let goal = self.goal;
        if self.bias == goal {
            return;
        }
        let limit = self.config.max_slew_rad_s * dt;
        let gap = wrap_pi(goal - self.bias);
        // Within reach: land on the goal exactly.
        if gap.abs() <= limit {
            self.bias = goal;
            return;
        }
        // Comparisons, not `clamp` (a panic path for a NaN limit) nor
        // `f32::min`/`max` (calls on a Cortex-M4F).
        let d = math::min(math::max(gap, -limit), limit);
        self.bias = wrap_pi(self.bias + d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yaw_bias::YawBiasConfig;
    use crate::yaw_bias::testing::{DEG, fly};

    #[test]
    fn a_stale_restored_bias_is_dropped_a_good_one_kept() {
        let rho = 25.0 * DEG;
        let cfg = YawBiasConfig::default();
        let fly_from = |saved: f32, cfg: YawBiasConfig| {
            let mut est = YawBiasEstimator::restore(cfg, saved).unwrap();
            fly(&mut est, 0.7, rho, 64.0, true, None, 31);
            (wrap_pi(est.bias_rad() - rho) / DEG, est.status())
        };
        let (fresh, _) = {
            let mut est = YawBiasEstimator::new(cfg).unwrap();
            fly(&mut est, 0.7, rho, 64.0, true, None, 31);
            (wrap_pi(est.bias_rad() - rho) / DEG, est.status())
        };
        // Saved 25 deg off (another site): dropped, as if never restored.
        let (stale, st) = fly_from(0.0, cfg);
        // The same, with the conflict test disabled in effect.
        let kept_cfg = YawBiasConfig {
            prior_conflict_sigmas: 100.0,
            ..cfg
        };
        let (pulled, kept) = fly_from(0.0, kept_cfg);
        // Saved 1 deg off: consistent with the votes, kept.
        let (good, good_st) = fly_from(rho + 1.0 * DEG, cfg);
        assert!(st.prior_dropped && st.converged, "{st:?}");
        assert!(
            (stale - fresh).abs() < 0.03,
            "dropped: {stale:.3} deg, fresh: {fresh:.3} deg"
        );
        // Kept, the stale prior's 132 rad^-2 against about 12000 of votes
        // pulls by about 132 sin(25 deg) / 12000 rad, 0.27 deg.
        assert!(!kept.prior_dropped, "{kept:?}");
        let pull = fresh - pulled;
        assert!((0.15..0.4).contains(&pull), "pull {pull:.3} deg");
        assert!(!good_st.prior_dropped, "{good_st:?}");
        assert!(good.abs() < 0.5, "{good:.3} deg");
    }
}
