//! The GNSS latency, learnt from the flight, and the delay bank of
//! cumulative rotated specific force that it and the acceleration method
//! read.
//!
//! # Latency (learned, not configured)
//!
//! Real receivers deliver velocity 0.05–0.25 s late, and a wrong latency
//! biases the acceleration method: with 0.1 s assumed and 0.25 s real, the
//! standard flight ended 2.3–2.7 deg off (median; up to 5.2 deg) in open loop.
//! So the latency is learnt from the flight itself. With `C(t)` the
//! cumulative rotated specific force (the integral `F` of the acceleration
//! method, from a fixed origin) and a sample `k` arriving at `t_k` carrying `v(t_k - L)`, a
//! candidate delay `d` gives
//!
//! ```text
//! F_k(d) = C(t_k - d) - C(t_{k-1} - d) = e^{i rho} (v(t_k - d) - v(t_{k-1} - d))
//! dv_k   = v(t_k - L) - v(t_{k-1} - L) + n_k
//! F_k(d) - e^{i rho} dv_k ~ -(d - L) e^{i rho} (a(t_k - L) - a(t_{k-1} - L)) - e^{i rho} n_k
//! ```
//!
//! The mismatch is the latency error times the change of acceleration over
//! the interval: nothing in steady flight, much where a push starts or stops.
//!
//! *What is compared.* The direction of `F` against `dv` is `rho`, unknown
//! and what the votes measure; the length `|F_k(d)|` does not depend on
//! `rho`, nor on any heading error (a rotation keeps lengths), including those
//! that vary over a turn (hard-iron residuals, compass lag). In a push along a
//! line the acceleration changes along `dv`, so the latency error shows
//! almost all in the length. The lengths lose what a curved path would show
//! in direction; a joint fit, `min_rho sum |dv - e^{-i rho} F(d)|^2 =
//! sum |dv|^2 + sum |F|^2 - 2 |sum F conj(dv)|`, would use it, but it ties
//! the latency to one `rho` for the whole flight, and every heading error
//! that changes moves it. The vertical axis (`v_d` against the integral of
//! `f_d + g`) is heading-free too, but the GNSS vertical velocity is about
//! twice as noisy, level flight has little vertical acceleration, and it
//! needs `g` and the accelerometer's vertical bias and scale within a few
//! hundredths of a m/s^2 (a 1 % scale error is 0.1 m/s^2): not used.
//!
//! *Cost.* Squared lengths, with the noise taken out:
//! `m_k(d) = |F_k(d)|^2 - (|dv_k|^2 - 2 s_g^2)`, `s_g = sqrt(2) c` the
//! per-axis noise of a change for the configured noise `c`. Since
//! `E|dv + n|^2 = |dv|^2 + 2 s_g^2`, `E m^2 = (|F(d)|^2 - |dv|^2)^2 + Var`,
//! least at the true latency; without the correction the noise favours the
//! candidates with the longer `F` (shorter latencies at the start of a push),
//! and plain lengths would need the Rice mean of `|dv + n|` instead. Each
//! term is divided by `Var |dv + n|^2 = 4 s^2 (|F(L_hat)|^2 + s^2)`, the
//! interval's variance `s^2` as the vote's weight has it, so the costs are
//! chi-squares; one interval adds at most 9 (3 sigma) to a candidate, and
//! the costs are kept relative to the best, so they stay small.
//!
//! *Bank.* [`DELAYS`] candidates, `0, 0.05, ..., 0.3 s`
//! ([`MAX_LATENCY_S`]). Every tick integrates `C` (as before) and every
//! [`SNAPSHOT_SPACING_S`] stores a snapshot in a ring of [`SNAPSHOTS`] (eight,
//! so it reaches back at least 0.35 s); on each GNSS sample the seven
//! `C(t_k - d_j)` are interpolated from it in one pass and kept for the next
//! interval's start, so the bank costs seven interpolations, seven squared
//! lengths and seven weighted squares per GNSS sample, nothing per tick.
//! Time and `C` are re-based on each sample's arrival, so both stay small
//! and `f32` keeps its precision over a flight of any length.
//!
//! *Estimate.* `J_j = cost_j + ((d_j - L_0) / sigma_0)^2`, with the
//! configured `gnss_latency_s` and `gnss_latency_sigma_s` as the prior; the
//! latency in use `L_hat` is the vertex of the parabola through the best
//! candidate and its neighbours (within one step of the best), its sigma
//! `h sqrt(2 / (J_{c-1} - 2 J_c + J_{c+1}))` ([`YawBiasStatus::gnss_latency_s`],
//! [`YawBiasStatus::gnss_latency_sigma_s`]). Until the pushes separate the
//! candidates the prior holds `L_hat` at `L_0`. The votes use `F(L_hat)`,
//! linear between candidates (off by about `h^2/8` times the change of jerk
//! over the interval, a few mm/s). An interval teaches the latency only if
//! its widest window `[t_{k-1} - 0.3 s, t_k]` had the accelerometer on every
//! tick, learning is not frozen, and `|F(L_hat)|` matches `|dv|` as a vote's
//! must; it is judged, and voted on, with the latency learnt *before* it: on
//! random specific force, free to choose among seven delays, one interval
//! otherwise passed its own gate and steered the heading by 17 deg.
//!
//! *Measured* (`tests/yaw_bias.rs`, `unknown_gnss_latency_is_learned`, and a
//! sweep of the same flights): over 300 standard flights (10 seeds, closed
//! and open loop, 1, 5 and 10 Hz, 0.05–0.25 s, prior 0.1 s) the learned
//! latency is within -0.005..+0.023 s of the simulator's (which delays by up
//! to one 5 ms tick more than asked), and the bias within 0.84 deg, against
//! 1.7 deg (0.05 s) and 5.2 deg (0.25 s) with the latency fixed at 0.1 s.
//! Open loop is where a wrong latency hurts: the recording autopilot's wrong
//! heading bends the path, so the acceleration turns across the velocity
//! and a shifted window turns `F` against `dv`; closed-loop pushes are
//! straight and the error goes into the length, which the vote ignores. On
//! the recorded flights it finds 0.148–0.156 s for three flights of one Erle
//! PXF quad (the same receiver, learnt three times independently), 0.25 s
//! for an ArduCopter 3.3 log and 0.05 s for an ArduCopter 3.4 one.
//!
//! [`YawBiasStatus::gnss_latency_s`]: super::YawBiasStatus::gnss_latency_s
//! [`YawBiasStatus::gnss_latency_sigma_s`]: super::YawBiasStatus::gnss_latency_sigma_s

use super::{NEVER_S, YawBiasEstimator, sq};
use crate::math;

/// Candidate GNSS latencies of the delay bank: `0, DELAY_STEP_S, ...,
/// MAX_LATENCY_S` (see *Latency* in the module docs).
pub const DELAYS: usize = 7;

/// Spacing of the candidate latencies, s.
pub const DELAY_STEP_S: f32 = 0.05;

/// Largest latency the estimator can learn or be configured with, s: real
/// receivers deliver velocity 0.05–0.25 s late.
pub const MAX_LATENCY_S: f32 = DELAY_STEP_S * (DELAYS - 1) as f32;

/// Snapshots of the cumulative rotated specific force kept for the latency
/// shift. Spaced at least [`SNAPSHOT_SPACING_S`] apart, the oldest of eight
/// is at least 0.35 s old, so the ring always reaches back past
/// `t - MAX_LATENCY_S`.
pub const SNAPSHOTS: usize = 8;

/// Smallest spacing of the snapshots, s. The cumulative force is an integral
/// of the acceleration, so linear interpolation between snapshots this far
/// apart errs by at most `h^2/8` times the jerk: 3 mm/s at 10 m/s^3.
pub const SNAPSHOT_SPACING_S: f32 = 0.05;

/// Largest share of one GNSS interval in a candidate's latency cost
/// (chi-square, 3 sigma squared).
const INTERVAL_COST_CAP: f32 = 9.0;

/// A latency cost above this (in units of chi-square) says nothing more: the
/// candidate is out of the question. Keeps the sums finite over any flight.
const MAX_LATENCY_COST: f32 = 1.0e7;

/// The cumulative rotated specific force `C` at a clock time, as the ring
/// keeps it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Snapshot {
    t_s: f32,
    n: f32,
    e: f32,
}

impl Snapshot {
    pub(super) const ZERO: Self = Self {
        t_s: 0.0,
        n: 0.0,
        e: 0.0,
    };
}

impl YawBiasEstimator {
    pub(super) fn push_snapshot(&mut self) {
        // Every tick comes here: one comparison with a stored due time rather
        // than a look into the ring.
        if self.ring_len > 0 && self.clock_s < self.next_snapshot_s {
            return;
        }
        self.next_snapshot_s = self.clock_s + SNAPSHOT_SPACING_S;
        let snap = Snapshot {
            t_s: self.clock_s,
            n: self.g[0],
            e: self.g[1],
        };
        let head = usize::from(self.ring_head) % SNAPSHOTS;
        if let Some(slot) = self.ring.get_mut(head) {
            *slot = snap;
        }
        self.ring_head = ((head + 1) % SNAPSHOTS) as u8;
        self.ring_len = (self.ring_len.saturating_add(1)).min(SNAPSHOTS as u8);
    }

    /// Snapshots oldest first, then the current state.
    fn history(&self) -> impl Iterator<Item = Snapshot> + '_ {
        let len = usize::from(self.ring_len).min(SNAPSHOTS);
        let head = usize::from(self.ring_head);
        (0..len)
            .filter_map(move |j| {
                self.ring
                    .get((head + SNAPSHOTS - len + j) % SNAPSHOTS)
                    .copied()
            })
            .chain(core::iter::once(Snapshot {
                t_s: self.clock_s,
                n: self.g[0],
                e: self.g[1],
            }))
    }

    /// The cumulative rotated specific force at each candidate delay before
    /// now, `C(t - d_j)`, in one pass over the history (the delays' times
    /// ascend as `j` falls); `None` if the history does not reach back to
    /// `t - MAX_LATENCY_S`.
    pub(super) fn bank_now(&self) -> Option<[[f32; 2]; DELAYS]> {
        let mut out = [[0.0f32; 2]; DELAYS];
        let mut points = self.history();
        let mut a = points.next()?;
        let mut b = points.next()?;
        for (j, slot) in out.iter_mut().enumerate().rev() {
            let tau = self.clock_s - delay_of(j);
            if tau < a.t_s {
                return None;
            }
            while tau > b.t_s {
                a = b;
                b = points.next()?;
            }
            let span = b.t_s - a.t_s;
            let u = if span > 0.0 {
                (tau - a.t_s) / span
            } else {
                1.0
            };
            *slot = [a.n + u * (b.n - a.n), a.e + u * (b.e - a.e)];
        }
        Some(out)
    }

    /// Makes `now` (from [`Self::bank_now`]) the reference sample's bank.
    pub(super) fn set_bank(&mut self, now: Option<[[f32; 2]; DELAYS]>) {
        if let Some(b) = now {
            self.bank = b;
        }
        self.bank_valid = now.is_some();
    }

    /// Re-bases time and the cumulative force on the arrival of the sample
    /// just handled, so that both stay small and `f32` keeps its precision
    /// over a flight of any length.
    pub(super) fn rebase(&mut self) {
        let (t0, g0) = (self.clock_s, self.g);
        self.clock_s = 0.0;
        self.g = [0.0; 2];
        self.next_snapshot_s -= t0;
        for s in self.ring.iter_mut() {
            s.t_s -= t0;
            s.n -= g0[0];
            s.e -= g0[1];
        }
        for b in self.bank.iter_mut() {
            b[0] -= g0[0];
            b[1] -= g0[1];
        }
        // Clamped, so that an event long past never drifts toward -inf.
        self.no_accel_s = math::max(self.no_accel_s - t0, NEVER_S);
        self.yaw_s = math::max(self.yaw_s - t0, NEVER_S);
        self.stick_s = math::max(self.stick_s - t0, NEVER_S);
    }

    /// Adds one interval's mismatch to every candidate delay's cost and moves
    /// the latency to the best (see *Latency* in the module docs). `bank` is
    /// `F_j`, `var` the per-axis variance of `dv` and of `F` for the weights.
    pub(super) fn learn_latency(&mut self, bank: &[[f32; 2]; DELAYS], dv_norm: f32, var: f32) {
        // |dv + n|^2 has the mean |dv|^2 + 2 sigma_dv^2 (two axes): compare
        // |F_j|^2 with it less that, so the noise does not favour the
        // candidates with the longer |F| (the configured noise is the real
        // one; the reported accuracy only weighs).
        let target = sq(dv_norm) - 2.0 * sq(self.gate_sigma_dv());
        // The gate is the vote's, at the latency in use: an interval that it
        // does not explain is a glitch or garbage (specific force unrelated
        // to the velocity), not evidence. Seven candidates to choose from
        // would explain too much.
        let f_in_use = at_delay(bank, self.latency_s);
        let f2_in_use = sq(f_in_use[0]) + sq(f_in_use[1]);
        if !self.magnitudes_agree(math::sqrt(f2_in_use), dv_norm) {
            return;
        }
        // Var |dv + n|^2 = 4 s^2 (|dv|^2 + s^2) for a per-axis variance s^2;
        // |F|^2 at the latency in use stands for |dv|^2 (the same for every
        // candidate, and free of the GNSS noise).
        let w = 1.0 / (4.0 * var * (f2_in_use + var));
        let mut m2 = [0.0f32; DELAYS];
        for (m, f) in m2.iter_mut().zip(bank.iter()) {
            *m = sq(f[0]) + sq(f[1]) - target;
        }
        let mut low = f32::MAX;
        for (c, m) in self.latency_cost.iter_mut().zip(m2.iter()) {
            // Truncated at 3 sigma: one interval, a glitch or a gust the
            // accelerometer saw differently, cannot outvote many.
            let chi2 = math::min(w * sq(*m), INTERVAL_COST_CAP);
            *c = math::min(*c + chi2, MAX_LATENCY_COST);
            low = math::min(low, *c);
        }
        // Only the differences count: keeping the best at zero keeps the sums
        // small whatever the length of the flight.
        for c in self.latency_cost.iter_mut() {
            *c -= low;
        }
        self.latency_intervals = self.latency_intervals.saturating_add(1);
        self.latency_s = self.best_latency().0;
        // (The sigma, a root, is left to `status`.)
    }

    /// Each candidate's cost plus the prior's, `((d_j - L_0) / sigma_0)^2`.
    fn latency_totals(&self) -> [f32; DELAYS] {
        let cfg = &self.config;
        // Capped, so that a prior sigma of a few picoseconds (valid, if odd)
        // gives finite totals rather than infinities whose difference is NaN.
        let inv = math::min(1.0 / sq(cfg.gnss_latency_sigma_s), 1.0e12);
        let mut out = self.latency_cost;
        for (j, t) in out.iter_mut().enumerate() {
            *t += sq(delay_of(j) - cfg.gnss_latency_s) * inv;
        }
        out
    }

    /// The latency of least total cost, refined by the parabola through the
    /// best candidate and its neighbours, s, and that parabola's second
    /// difference (0 when it has no minimum).
    fn best_latency(&self) -> (f32, f32) {
        let cfg = &self.config;
        if cfg.gnss_latency_sigma_s <= 0.0 {
            return (cfg.gnss_latency_s, 0.0);
        }
        let totals = self.latency_totals();
        let mut j_best = 0;
        let mut lowest = f32::MAX;
        for (j, &t) in totals.iter().enumerate() {
            if t < lowest {
                lowest = t;
                j_best = j;
            }
        }
        // The three points around the best, the end ones at the ends.
        let c = j_best.clamp(1, DELAYS - 2);
        let at = |j: usize| totals.get(j).copied().unwrap_or(0.0);
        let (a, b, d) = (at(c - 1), at(c), at(c + 1));
        let curvature = a - 2.0 * b + d;
        let best = delay_of(j_best);
        // The totals are finite (capped costs, a finite prior): no NaN here.
        if curvature <= 0.0 {
            return (best, 0.0);
        }
        let vertex = delay_of(c) + 0.5 * DELAY_STEP_S * (a - d) / curvature;
        // Never further than one step from the best grid point, nor outside
        // the bank.
        let lo = math::max(best - DELAY_STEP_S, 0.0);
        let hi = math::min(best + DELAY_STEP_S, MAX_LATENCY_S);
        (math::min(math::max(vertex, lo), hi), curvature)
    }

    /// The latency's 1-sigma uncertainty from the parabola's curvature (the
    /// cost is a chi-square: one sigma is one unit above the minimum), s; the
    /// prior's when the costs have no minimum, 0 when the latency is fixed.
    pub(super) fn latency_sigma(&self) -> f32 {
        let prior = self.config.gnss_latency_sigma_s;
        match self.best_latency() {
            _ if prior <= 0.0 => 0.0,
            (_, c) if c > 0.0 => math::min(DELAY_STEP_S * math::sqrt(2.0 / c), prior),
            _ => prior,
        }
    }
}

/// The `j`-th candidate delay, s.
fn delay_of(j: usize) -> f32 {
    j as f32 * DELAY_STEP_S
}

/// The bank's `F` at a latency in [0, [`MAX_LATENCY_S`]], linear between
/// the candidates.
pub(super) fn at_delay(bank: &[[f32; 2]; DELAYS], latency_s: f32) -> [f32; 2] {
    let x = latency_s * (1.0 / DELAY_STEP_S);
    // `as` saturates (a NaN gives 0): no panic, and the index stays in range.
    let j = (x as usize).min(DELAYS - 2);
    let u = x - j as f32;
    match (bank.get(j), bank.get(j + 1)) {
        (Some(a), Some(b)) => [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])],
        _ => [0.0; 2],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{Tilt, Vec3};
    use crate::yaw_bias::testing::{DEG, DT, fly};
    use crate::yaw_bias::{YawBiasConfig, YawBiasInput};

    #[test]
    fn delay_interpolation_is_linear_and_bounded() {
        let bank: [[f32; 2]; DELAYS] = core::array::from_fn(|j| [j as f32, -2.0 * j as f32]);
        let f = at_delay(&bank, 2.5 * DELAY_STEP_S);
        assert!(
            (f[0] - 2.5).abs() < 1e-5 && (f[1] + 5.0).abs() < 1e-5,
            "{f:?}"
        );
        assert_eq!(at_delay(&bank, 0.0), [0.0, 0.0]);
        let end = at_delay(&bank, MAX_LATENCY_S);
        assert!((end[0] - 6.0).abs() < 1e-5 && (end[1] + 12.0).abs() < 1e-5);
        // Outside the range (never passed in): finite, no panic.
        for x in [f32::NAN, -1.0, 10.0] {
            let f = at_delay(&bank, x);
            assert!(f[0].is_finite() || x.is_nan(), "{x}: {f:?}");
        }
    }

    #[test]
    fn a_tiny_latency_prior_stays_finite() {
        for sigma in [1e-30, 1e-6, 1e-3] {
            let cfg = YawBiasConfig {
                gnss_latency_sigma_s: sigma,
                ..YawBiasConfig::default()
            };
            let mut est = YawBiasEstimator::new(cfg).unwrap();
            fly(&mut est, 0.4, 20.0 * DEG, 16.0, true, None, 12);
            let st = est.status();
            assert!(st.latency_intervals > 10, "{st:?}");
            assert!((st.gnss_latency_s - 0.1).abs() < 1e-3, "{sigma}: {st:?}");
            assert!(st.gnss_latency_sigma_s.is_finite() && st.bias_rad.is_finite());
        }
    }

    #[test]
    fn the_bank_reads_the_integral_at_each_delay() {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        // 1 m/s^2 north, level, nose north, for 1 s at 200 Hz: C(t) = t.
        let input = YawBiasInput {
            dt_s: DT,
            heading_rad: 0.0,
            tilt: Tilt::LEVEL,
            gnss: None,
            forward_only: None,
            gyro_rad_s: None,
            accel_m_s2: Some(Vec3::new(1.0, 0.0, -9.81)),
            heading_sin_cos: None,
        };
        assert!(est.bank_now().is_none(), "no history yet");
        for _ in 0..200 {
            est.update(&input, true);
        }
        let bank = est.bank_now().unwrap();
        for (j, b) in bank.iter().enumerate() {
            let want = est.clock_s - delay_of(j);
            assert!(
                (b[0] - want).abs() < 1e-4 && b[1].abs() < 1e-5,
                "{j}: {b:?}, want {want}"
            );
        }
    }
}
