//! The information-form solve: the prior, the fading, the re-centring, the
//! Cholesky factorisation and inversion in parts, the step, the inclination
//! constraint and the correction applied.
//!
//! # The information form
//!
//! The estimator keeps the information form
//! `L x = e` (`L` = prior information plus `sum w a a^T` over the rows `a`,
//! `e` = prior plus `sum w a y`) and solves it by Cholesky once per block.
//! It never holds `e` itself: after an hour its entries are sums of a
//! million and more, and in `f32` their rounding alone walked the vertical
//! offset by 3-4 % of |B| in a simulated hour of hover. Each block adds to
//! `e - L x` instead, which is zero at the previous solution, and steps `x`
//! by `L^-1` of it: the same solution, from small numbers.
//!
//! # The inclination constraint
//!
//! A model that the flight contradicts is dropped rather than forced on
//! it: when the constraint's innovation against the unconstrained solution
//! exceeds [`CONSTRAINT_GATE_SIGMAS`] of its own and that solution's
//! uncertainty, it stays out until the next
//! [`HardIronEstimator::set_inclination`] and
//! [`HardIronStatus::inclination_conflict`] says so. Handed the model of the
//! wrong site (17 deg up for 63 deg down), the simulated flight would have
//! moved its vertical offset 1.2 |B| and its heading 26 deg; with the check
//! it is 0.03 deg from the flight with the right model.
//!
//! The model's **strength** is deliberately not used as a constraint. On
//! the shared recorded flights the magnitude of the autopilot-calibrated
//! field differs from the WMM strength by -41 % to +7 % (the Erle PXF's
//! internal compass reads 18–41 % weak, a CubeOrange 11–13 % weak): sensor
//! gains are that far off, and pulling `|B'|` to the model would pull the
//! hard iron with it. Inclinations agree far better: within 2–3 deg on most
//! flights and 5–8 deg on the worst (a z gain that differs from x and y),
//! hence the default of 3 deg.
//!
//! # Corrections it is unsure of stay out
//!
//! The solution `x` comes with its covariance `C = L^-1`. The offset applied
//! to the field is the prior plus the estimated change, *shrunk* per body
//! axis: a change of `r` of its own standard deviations is applied as
//! `1 - (n / r)^2` of itself, and not at all below `n` sigmas
//! (`n` = [`HardIronConfig::apply_sigmas`], default 2). A well-determined
//! change (`r` of 10 or more) is applied almost whole; one within twice its
//! uncertainty stays out. The prior `s_0` is zero (1-sigma
//! [`HardIronConfig::prior_sigma`] of `|B'|`) or a restored calibration
//! (1-sigma [`HardIronConfig::restored_sigma`]), which is therefore kept
//! unless the flight's data contradict it.
//!
//! Why 2 and this shape, measured on the shared recorded flights (heading
//! RMS against the autopilot's yaw, `replay none`): subtracting one sigma
//! (`|ds| - sigma`) left every well-learned offset a sigma short (on the
//! simulator 1.9 % of |B| at the end, against 0.6 % for the old estimator);
//! applying `r^2 / (1 + r^2)` of the change let the first half-turn of one
//! flight pull the offset 0.25 G the wrong way (the heading 60 deg off for
//! 20 s); `n = 1.5` still let it 27 deg off for 10 s. With `n = 2` no flight
//! ends worse than the raw compass and the already calibrated PX4 flight
//! stays at zero. The price is on the simulator: the offset is applied
//! later (within 11 % of |B| at 60 s, 5 % at 120 s on the worst of ten
//! random vehicles, against 4 % at 60 s when every block was trusted).
//!
//! **Applied about the flight's typical collective.** The data determine
//! the offset best at the motor term they were taken at, `h_ref` (the mean
//! over the learned blocks, then a moving mean over [`REFERENCE_TAU_S`]).
//! The estimator applies `o = s + h_ref m` and `m` each shrunk by its own
//! evidence, as the offset above, and corrects a sample at motor term `h`
//! by `o + m (h - h_ref)`. A motor field the data do not support thus stays
//! out without taking the hover part of it, which `o` holds, along: the
//! estimator then behaves as without the term. [`HardIronEstimator::offset_g`]
//! is the offset at zero command, `s`: the hard iron proper, what a ground
//! calibration with the motors stopped measures.

use super::*;

/// Horizontal 1-sigma, relative to `|B'|`, below which the inclination
/// constraint is applied.
const CONSTRAINT_AFTER_SIGMA: f32 = 0.1;

/// Innovation of the inclination constraint, in its sigmas, beyond which
/// the model is taken to contradict the flight and is dropped.
pub const CONSTRAINT_GATE_SIGMAS: f32 = 4.0;

/// How far the moving mean of the motor term may leave the centre of the
/// unknowns before they are centred on it again.
pub const RECENTRE_STEP: f32 = 0.02;

/// Time constant of the reference motor term `h_ref`, s: the flight's
/// typical collective, about which the offset is applied.
pub const REFERENCE_TAU_S: f32 = 60.0;

/// Below this prior (relative to `|B'|`) the motor term counts as off; its
/// prior information is capped there so the solve stays well conditioned.
const MOTOR_SIGMA_MIN: f32 = 1e-4;

/// Where the factorisation's and the inversion's parts end, rows: 600 to
/// 1300 instructions each on a Cortex-M4F, so that no part and a tick's
/// other work cost more than 1.5 compass samples (a row's fixed part, its
/// root or division and its zeros, is a few hundred; its products grow as
/// `i^2 / 2`).
pub(super) const FACTOR_PARTS: [usize; 4] = [5, 7, 8, DIM];
pub(super) const INVERT_PARTS: [usize; 2] = [7, DIM];

/// The first part end after `from`.
fn next_part(parts: &[usize], from: usize) -> usize {
    parts.iter().copied().find(|&p| p > from).unwrap_or(DIM)
}

impl HardIronEstimator {
    /// The prior, scaled by the first sample's field strength.
    pub(super) fn start(&mut self, b: Vec3, h: f32, d: Vec3) {
        self.h0 = h;
        let c = b - self.prior_offset - self.prior_motor * h;
        let f = math::max(math::sqrt(c.norm_squared()), 1e-6);
        let f = self.field_restored.unwrap_or(f);
        let cfg = &self.config;
        let sig_s = f * if self.is_restored() {
            cfg.restored_sigma
        } else {
            cfg.prior_sigma
        };
        self.prior_sigma_g = sig_s;
        // The unknowns are centred on this sample's motor term: the offset
        // there, `o0 = s0 + h m0`, and k0, k1 about it.
        let s0 = self.prior_offset + self.prior_motor * h;
        // The strength and vertical component are only loosely known (a
        // sensor's gain can be tens of per cent off): half the field.
        let sig_k = 2.0 * f * (0.5 * f);
        let sig_v = 0.5 * f;
        let m0 = self.prior_motor;
        let sig_m = f * math::max(cfg.motor_prior_sigma, MOTOR_SIGMA_MIN);
        // k1 = -2 s . m: as unsure as the product of the two.
        let sig_k1 = 2.0 * (sig_s + math::sqrt(s0.norm_squared())) * sig_m;
        let info = |sig: f32| 1.0 / (sig * sig);
        self.prior_mean = [
            s0.x,
            s0.y,
            s0.z,
            m0.x,
            m0.y,
            m0.z,
            f * f - s0.norm_squared(),
            -2.0 * s0.dot(m0),
            d.dot(c),
        ];
        self.prior_info = [
            info(sig_s),
            info(sig_s),
            info(sig_s),
            info(sig_m),
            info(sig_m),
            info(sig_m),
            info(sig_k),
            info(sig_k1),
            info(sig_v),
        ];
        // The information and the covariance's factor are all zeros until
        // the first sample (nothing writes them before it): only their
        // diagonals are set, the prior's, not the whole matrices again (the
        // second compass sample after boot, which starts the estimator, was
        // the dearest tick of a flight).
        for (i, (row, a)) in self.info.iter_mut().zip(&mut self.cov_a).enumerate() {
            if let (Some(v), Some(&p), Some(c)) =
                (row.get_mut(i), self.prior_info.get(i), a.get_mut(i))
            {
                *v = p;
                *c = 1.0 / math::sqrt(p);
            }
        }
        self.x_free = self.prior_mean;
        self.x = self.prior_mean;
        self.sigma = Vec3::new(sig_s, sig_s, sig_s);
        self.motor_sigma = Vec3::new(sig_m, sig_m, sig_m);
        self.applied = s0;
        self.applied_motor = m0;
        self.started = true;
        self.update_strength();
    }

    /// Moves the centre of the unknowns to `h0 + dh`: `o' = o + dh m`,
    /// `k0' = k0 + dh k1 - dh^2 |m|^2`, `k1' = k1 - 2 dh |m|^2` (the
    /// quadratic parts from the estimate), and the information, covariance
    /// and prior with them (`L' = T^-T L T^-1`, `C' = T C T^T`).
    ///
    /// The rows hold `h - h0`; with `h0` far from where the flight's data
    /// lie, the offset and the motor field enter every row nearly in the
    /// same proportion, and in `f32` the information matrix lost the
    /// difference: an hour of simulated hover with `h0 = 0` ended in a
    /// failed factorisation and a frozen estimate 38 % of |B| off.
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    fn recentre(&mut self, dh: f32) {
        let shift = |x: &mut [f32; DIM]| {
            let m2 = x[M] * x[M] + x[M + 1] * x[M + 1] + x[M + 2] * x[M + 2];
            for i in 0..3 {
                x[i] += dh * x[M + i];
            }
            x[K0] += dh * x[K1] - dh * dh * m2;
            x[K1] -= 2.0 * dh * m2;
        };
        shift(&mut self.x);
        shift(&mut self.x_free);
        shift(&mut self.prior_mean);
        // The rows update the lower triangle only; the transform needs both.
        for i in 0..DIM {
            for j in 0..i {
                self.info[j][i] = self.info[i][j];
            }
        }
        // T = I + dh E with E taking m to o and k1 to k0 (E^2 = 0), so
        // T^-1 = I - dh E: columns then rows of L, rows then columns of C.
        // Checked access: the pairs are constants, but the loop over them is
        // not unrolled and indexing would keep its panics.
        let pairs = [(0, M), (1, M + 1), (2, M + 2), (K0, K1)];
        for &(to, from) in &pairs {
            // `v[dst] += k v[src]`, without a panic path.
            let axpy = |v: &mut [f32; DIM], dst: usize, src: usize, k: f32| {
                if let Some(&x) = v.get(src)
                    && let Some(y) = v.get_mut(dst)
                {
                    *y += k * x;
                }
            };
            for (l, a) in self.info.iter_mut().zip(self.cov_a.iter_mut()) {
                axpy(l, from, to, -dh);
                // C = A^T A: A' = A T^T, column `to` gains `dh` column `from`.
                axpy(a, to, from, dh);
            }
            axpy(&mut self.cov_c, to, from, dh);
            // The right-hand side is a covector: `T^-T` of it, as the rows
            // of `L` below.
            axpy(&mut self.solve, from, to, -dh);
        }
        for &(to, from) in &pairs {
            if let Some(src) = self.info.get(to).copied()
                && let Some(dst) = self.info.get_mut(from)
            {
                for (d, s) in dst.iter_mut().zip(src) {
                    *d -= dh * s;
                }
            }
        }
        self.reexpress_prior(dh, &pairs);
        self.applied += self.applied_motor * dh;
        self.h0 += dh;
        self.update_strength();
    }

    /// The prior about the new centre after [`Self::recentre`]'s transform,
    /// which turned it into `T^-T P T^-1`: stated about the centre, the prior
    /// stays diagonal there with the same precisions, so that a restored
    /// offset is kept at the collective the vehicle flies at (carried along,
    /// it would pin the offset at the first sample's collective, a
    /// take-off's, and leave the one at the flight's own free to move with
    /// the motor field's broad prior) and so that
    /// [`Self::test_calibration`] can take its part out. With a
    /// cold start's broad prior the two differ by `dh^2` of it.
    ///
    /// For `P` diagonal, `Q = P - T^-T P T^-1` is `dh P_to` at (from, to)
    /// and `-dh^2 P_to` at (from, from); the information gains `Q` and the
    /// right-hand side `Q (x0 - x_free)`.
    fn reexpress_prior(&mut self, dh: f32, pairs: &[(usize, usize)]) {
        for &(to, from) in pairs {
            let (Some(&p), Some(&x0_to), Some(&x0_from), Some(&x_to), Some(&x_from)) = (
                self.prior_info.get(to),
                self.prior_mean.get(to),
                self.prior_mean.get(from),
                self.x_free.get(to),
                self.x_free.get(from),
            ) else {
                continue;
            };
            let (q_cross, q_diag) = (dh * p, -dh * dh * p);
            if let Some(row) = self.info.get_mut(from) {
                axpy_at(row, to, q_cross);
                axpy_at(row, from, q_diag);
            }
            axpy_at(
                &mut self.solve,
                from,
                q_cross * (x0_to - x_to) + q_diag * (x0_from - x_from),
            );
            axpy_at(&mut self.solve, to, q_cross * (x0_from - x_from));
        }
    }

    /// Old information fades back to the prior (precision and mean).
    /// Fading about the current estimate instead (the prior following the
    /// estimate) left the unobserved directions with nothing to hold them:
    /// ten minutes of hover random-walked the estimate a whole |B|.
    ///
    /// The information vector is never held: its entries grow with the
    /// flight (sums of 1e6 and more after an hour) and in f32 their
    /// rounding alone moved the vertical offset by several per cent of |B|
    /// in an hour of hover. The right-hand side (`solve`) is what the
    /// fading and the rows add to `e - L x_free`, which is zero at the
    /// previous solution, so only small numbers are summed.
    ///
    /// Then the block's motor term `h` moves the reference, and the
    /// unknowns are re-centred when it has left their centre.
    pub(super) fn fade(&mut self, h: f32, span_s: f32) {
        let dropped = match self.test_calibration() {
            Some(false) => self.drop_calibration(),
            Some(true) => {
                self.calibration_confirmed = true;
                [0.0; 3]
            }
            None => [0.0; 3],
        };
        let keep = 1.0 - math::min(span_s / self.config.memory_s, 1.0);
        for i in 0..DIM {
            for v in &mut self.info[i][..i] {
                *v *= keep;
            }
            let p = self.prior_info[i];
            self.info[i][i] = p + (self.info[i][i] - p) * keep;
            self.solve[i] = (1.0 - keep) * p * (self.prior_mean[i] - self.x_free[i]);
        }
        // A dropped calibration's share, faded with the rest of the data.
        for (s, d) in self.solve.iter_mut().zip(dropped) {
            *s += keep * d;
        }
        // The mean of every block so far, becoming a moving mean over
        // REFERENCE_TAU_S: the first blocks (a take-off) do not set it.
        self.h_ref_s += span_s;
        let k_ref = math::min(span_s / math::min(self.h_ref_s, REFERENCE_TAU_S), 1.0);
        self.h_ref += k_ref * (h - self.h_ref);
        if (self.h_ref - self.h0).abs() > RECENTRE_STEP {
            self.recentre(self.h_ref - self.h0);
        }
    }

    /// The inclination constraint linearised at `x`: the row `g`, its
    /// value and its variance; `None` while it does not apply.
    fn constraint(&self, x: &[f32; DIM]) -> Option<([f32; DIM], f32, f32)> {
        let p = self.inclination.filter(|_| !self.inclination_conflict)?;
        let h = self.h_ref - self.h0;
        let f = strength_of(x, h);
        // Only once the horizontal offset is known (from turns): before
        // that the constraint, linearised about an estimate that may be
        // half a field off, has nothing to pivot on, and in a long hover
        // its re-linearised steps walked the estimate a whole |B| away.
        let known = CONSTRAINT_AFTER_SIGMA * f;
        if !(f > 0.0 && self.sigma.x <= known && self.sigma.y <= known) {
            return None;
        }
        // v - sin I |B'| = 0 with |B'|^2 = k0 + h k1 + |s|^2 + 2 h s . m
        // at h = h_ref (the same at every h in the model; at h_ref the data
        // determine it, at zero command it would rest on the motor field's
        // extrapolation), linearised at x: g . x = sin I (k0 + h k1) /
        // (2 |B'|), g = -sin I / |B'| times (s + h m) on s, h s on m, 1/2 on
        // k0 and h/2 on k1, and 1 on v.
        let k = p.sin / f;
        let mut g = [0.0; DIM];
        for i in 0..3 {
            g[i] = -k * (x[i] + h * x[M + i]);
            g[M + i] = -k * h * x[i];
        }
        g[K0] = -0.5 * k;
        g[K1] = -0.5 * k * h;
        g[V] = 1.0;
        let sc = f * p.cos * p.sigma_rad;
        Some((g, 0.5 * k * (x[K0] + h * x[K1]), sc * sc))
    }

    /// Rows `from..` of the block's solve's first part, up to the next of
    /// [`FACTOR_PARTS`]: the Cholesky factor `L` of the information, written
    /// over `cov_a` (which nothing reads while a solve is pending), with
    /// the forward substitution `L y = rhs` alongside (`y` holds `rhs` in
    /// the rows not reached yet). An information that is not positive
    /// definite (it cannot be, with a positive prior, but the check is
    /// cheap) ends the solve with the estimate as it was and the prior's
    /// covariance, an estimate that claims too little rather than too much.
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    pub(super) fn factor_rows(&mut self, from: usize) {
        let to = next_part(&FACTOR_PARTS, from);
        let (m, l, y) = (&self.info, &mut self.cov_a, &mut self.solve);
        // Over all rows, the others skipped: a range the optimiser can see
        // is within `DIM` leaves no index check, and no panic path.
        for i in 0..DIM {
            if i < from || i >= to {
                continue;
            }
            for j in 0..=i {
                let mut sum = m[i][j];
                for k in 0..j {
                    sum -= l[i][k] * l[j][k];
                }
                if i == j {
                    if !(sum > 0.0 && sum <= f32::MAX) {
                        self.cov_a = self.prior_cov_a();
                        self.pending = Pending::Idle;
                        return;
                    }
                    l[i][i] = math::sqrt(sum);
                } else {
                    l[i][j] = sum / l[j][j];
                }
            }
            // Above the diagonal `cov_a` is zero already: every writer keeps
            // it lower triangular.
            let mut s = y[i];
            for k in 0..i {
                s -= l[i][k] * y[k];
            }
            y[i] = s / l[i][i];
        }
        self.pending = if to < DIM {
            Pending::Factor(to as u8)
        } else {
            Pending::Step
        };
    }

    /// The back substitution `L^T dx = y`, and `x_free` stepped by `dx`. A
    /// step that is not finite ends the solve as a failed factorisation
    /// does.
    pub(super) fn step_free(&mut self) {
        let (l, y) = (&self.cov_a, &self.solve);
        let mut dx = [0.0f32; DIM];
        for i in (0..DIM).rev() {
            let mut s = y[i];
            for k in i + 1..DIM {
                s -= l[k][i] * dx[k];
            }
            dx[i] = s / l[i][i];
        }
        let x_free: [f32; DIM] = core::array::from_fn(|i| self.x_free[i] + dx[i]);
        if !x_free.iter().all(|v| math::is_finite(*v)) {
            self.cov_a = self.prior_cov_a();
            self.pending = Pending::Idle;
            return;
        }
        self.x_free = x_free;
        self.pending = Pending::Invert(0);
    }

    /// Rows `from..` of `A = L^-1`, up to the next of [`INVERT_PARTS`],
    /// each written over the row of `L` it no longer needs (row `i` of `A`
    /// takes row `i` of `L` and the rows of `A` above it). Should `A` not
    /// be finite (pivots near the limits of `f32`), the prior's covariance
    /// stands in for it.
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    pub(super) fn invert_rows(&mut self, from: usize) {
        let to = next_part(&INVERT_PARTS, from);
        let a = &mut self.cov_a;
        // Over all rows, as in `factor_rows`.
        for i in 0..DIM {
            if i < from || i >= to {
                continue;
            }
            // In place, left to right: entry `j` of the row reads `L`'s
            // entries `j..i` of it, none of them written yet, and the rows
            // of `A` above.
            let inv_d = 1.0 / a[i][i];
            for j in 0..i {
                let mut s = 0.0;
                for k in j..i {
                    s -= a[i][k] * a[k][j];
                }
                a[i][j] = s * inv_d;
            }
            a[i][i] = inv_d;
        }
        if to < DIM {
            self.pending = Pending::Invert(to as u8);
            return;
        }
        if !a.iter().all(|row| row.iter().all(|v| math::is_finite(*v))) {
            self.cov_a = self.prior_cov_a();
        }
        self.cov_c = [0.0; DIM];
        self.cov_inv_d = 0.0;
        self.pending = Pending::Constrain(false);
    }

    /// The diagonal `A` of the prior's covariance.
    pub(super) fn prior_cov_a(&self) -> [[f32; DIM]; DIM] {
        core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                if i == j {
                    1.0 / math::sqrt(self.prior_info[i])
                } else {
                    0.0
                }
            })
        })
    }

    /// One Gauss-Newton step of the inclination constraint on top of
    /// `x_free`, linearised at `x_free` itself for the first and at the
    /// first's solution for the `second` (the first only moves the
    /// linearisation point, the second's rank-one step is kept beside `A`),
    /// into `solve` and the rank-one term (`cov_c`, `cov_inv_d`, which
    /// nothing reads while a solve is pending). `false` when there is no
    /// constraint to add or the step fails (all is then as it was). The
    /// first step's innovation against everything else known also gates the
    /// constraint: a model that the data contradict is dropped, not forced
    /// on them.
    pub(super) fn gauss_newton(&mut self, second: bool) -> bool {
        let x_free = &self.x_free;
        let at = if second { &self.solve } else { x_free };
        let Some((g, y, var)) = self.constraint(at) else {
            return false;
        };
        let a = &self.cov_a;
        // C g = A^T (A g), with `A` lower triangular (whole rows for `A g`,
        // as in `quadratic`).
        let ag: [f32; DIM] = core::array::from_fn(|k| dot(&a[k], &g));
        let cg: [f32; DIM] = core::array::from_fn(|i| (i..DIM).map(|k| a[k][i] * ag[k]).sum());
        let denom = var + dot(&g, &cg);
        if denom.is_nan() || denom <= 0.0 {
            return false;
        }
        let nu = y - dot(&g, x_free);
        if !second && nu * nu > CONSTRAINT_GATE_SIGMAS * CONSTRAINT_GATE_SIGMAS * denom {
            self.inclination_conflict = true;
            return false;
        }
        let gain = nu / denom;
        self.solve = core::array::from_fn(|i| x_free[i] + cg[i] * gain);
        self.cov_c = cg;
        self.cov_inv_d = 1.0 / denom;
        true
    }

    /// The block's solve's end: the solution of the last constraint step
    /// (`constrained`) or `x_free`, its covariance, and what the evidence
    /// supports of it applied.
    pub(super) fn apply(&mut self, constrained: bool) {
        // Without a constraint step, the rank-one term is still the zero
        // the inversion left.
        // A reference, copied once below: a copy to a local here became a
        // call to `memmove` (1.5 KiB of code linked for it alone).
        let x = if constrained {
            &self.solve
        } else {
            &self.x_free
        };
        let cov = |i: usize| self.cov_at(i, i);
        // The offset is applied at the centre `h0`, the flight's typical
        // collective, where it is known best. A motor field the data do not
        // support then stays out without taking the hover part of it, which
        // the offset there holds, out with it.
        let sd = |v: f32| math::sqrt(math::max(v, 0.0));
        let sigma = Vec3::new(sd(cov(0)), sd(cov(1)), sd(cov(2)));
        let motor_sigma = Vec3::new(sd(cov(M)), sd(cov(M + 1)), sd(cov(M + 2)));
        if !(sigma.is_finite() && motor_sigma.is_finite() && x.iter().all(|v| math::is_finite(*v)))
        {
            return;
        }
        self.x.copy_from_slice(x);
        self.sigma = sigma;
        self.motor_sigma = motor_sigma;
        self.update_strength();
        self.updates = self.updates.saturating_add(1);
        let n = self.config.apply_sigmas;
        let pm = &self.prior_mean;
        let dm = self.m() - Vec3::new(pm[M], pm[M + 1], pm[M + 2]);
        let prior_o = Vec3::new(pm[0], pm[1], pm[2]);
        let ds = self.o() - prior_o;
        // A change of `r` sigmas is applied as `1 - (n / r)^2` of itself,
        // and not at all below `n` sigmas.
        let shrink = |v: f32, s: f32| {
            let v2 = v * v;
            let ns2 = n * n * s * s;
            if v2 > ns2 { v * (1.0 - ns2 / v2) } else { 0.0 }
        };
        self.applied = prior_o
            + Vec3::new(
                shrink(ds.x, sigma.x),
                shrink(ds.y, sigma.y),
                shrink(ds.z, sigma.z),
            );
        self.applied_motor = self.prior_motor
            + Vec3::new(
                shrink(dm.x, motor_sigma.x),
                shrink(dm.y, motor_sigma.y),
                shrink(dm.z, motor_sigma.z),
            );
        let (last_b, last_h) = self.last_sample;
        self.last_norm = self.corrected_norm(last_b, last_h);
        // Converged is what the heading needs: the horizontal offset. The
        // vertical offset can stay unknown for a whole level flight without
        // a field model, and reaches the heading only through the tilt; the
        // field strength is then as unsure as the vertical offset (their
        // errors trade one for the other at a fixed vertical reading).
        let limit = self.known_limit();
        self.converged = sigma.x <= limit && sigma.y <= limit;
        self.settled = self.converged
            && sigma.z <= limit
            && (self.calibration_confirmed || !self.is_restored());
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    #[test]
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    fn spread_solve_solves_and_inverts() {
        let m = spd_matrix(1.0);
        let e: [f32; DIM] = core::array::from_fn(|i| i as f32 - 3.0);
        let solve = |info: [[f32; DIM]; DIM]| {
            let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
            est.prior_info = [4.0; DIM];
            est.info = info;
            est.solve = e;
            est.pending = Pending::Factor(0);
            let mut calls = 0;
            // No inclination prior: the constraint steps add nothing.
            while !matches!(est.pending, Pending::Idle | Pending::Constrain(_)) {
                est.advance();
                calls += 1;
            }
            (est, calls)
        };
        let (est, calls) = solve(m);
        assert_eq!(calls, FACTOR_PARTS.len() + 1 + INVERT_PARTS.len());
        assert_eq!(est.pending, Pending::Constrain(false));
        for i in 0..DIM {
            assert!((dot(&m[i], &est.x_free) - e[i]).abs() < 1e-5);
        }
        // A^T A with A = L^-1 is the inverse.
        for i in 0..DIM {
            for j in 0..DIM {
                let p: f32 = (0..DIM).map(|k| m[i][k] * est.cov_at(k, j)).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((p - want).abs() < 1e-5, "{i},{j}: {p}");
                // Lower triangular, as `cov_at` and `quadratic` assume.
                if j > i {
                    assert_eq!(est.cov_a[i][j], 0.0, "{i},{j}");
                }
            }
        }
        // Not positive definite, or not finite: nothing moves, and the
        // covariance is the prior's.
        for bad_value in [-1.0, f32::NAN] {
            let mut bad = m;
            bad[2][2] = bad_value;
            let (est, _) = solve(bad);
            assert_eq!(est.pending, Pending::Idle);
            assert_eq!(
                est.x_free,
                HardIronEstimator::new(HardIronConfig::default())
                    .unwrap()
                    .x_free
            );
            for i in 0..DIM {
                for j in 0..DIM {
                    let want = if i == j { 0.5 } else { 0.0 };
                    assert_eq!(est.cov_a[i][j], want, "{i},{j}");
                }
            }
        }
    }

    /// Runs a spread solve from `solve` to the solution's step (no
    /// inclination prior: the constraint steps add nothing).
    pub(in crate::experts::hard_iron) fn run_solve(est: &mut HardIronEstimator) {
        est.pending = Pending::Factor(0);
        while !matches!(est.pending, Pending::Idle | Pending::Constrain(_)) {
            est.advance();
        }
    }

    /// A symmetric positive definite matrix: `scale (A A^T + I)`.
    pub(in crate::experts::hard_iron) fn spd_matrix(scale: f32) -> [[f32; DIM]; DIM] {
        let a: [[f32; DIM]; DIM] = core::array::from_fn(|i| {
            core::array::from_fn(|j| ((i * 7 + j * 3) % 5) as f32 * 0.3 - 0.5)
        });
        core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                scale
                    * ((0..DIM).map(|k| a[i][k] * a[j][k]).sum::<f32>()
                        + f32::from(u8::from(i == j)))
            })
        })
    }

    #[test]
    fn recentring_keeps_the_prior_about_the_centre() {
        // A restored offset and motor field, no data: after the centre
        // moves by `dh` the posterior is the prior about the new centre, its
        // offset as sure as it was restored.
        let s0 = Vec3::new(0.05, -0.02, 0.08);
        let m0 = Vec3::new(0.01, 0.03, -0.02);
        let mut est = HardIronEstimator::restore(HardIronConfig::default(), s0, m0, None).unwrap();
        let d = Vec3::new(0.0, 0.0, 1.0);
        est.update(Vec3::new(0.2, 0.0, 0.4), 0.1, d, None, 0.01, true);
        let sigma_s = est.prior_sigma_g;
        let dh = 0.4;
        est.recentre(dh);
        run_solve(&mut est);
        for i in 0..3 {
            let var = est.cov_at(i, i);
            assert!(
                (var.sqrt() - sigma_s).abs() < 1e-3 * sigma_s,
                "axis {i}: sigma {} against {sigma_s}",
                var.sqrt()
            );
            assert!((est.x_free[i] - est.prior_mean[i]).abs() < 1e-6);
        }
        let o = Vec3::new(est.x_free[0], est.x_free[1], est.x_free[2]);
        assert!((o - (s0 + m0 * (0.1 + dh))).norm() < 1e-6, "{o:?}");
    }
}
