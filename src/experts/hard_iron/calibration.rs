//! The test of a restored calibration against the flight.
//!
//! # A restored calibration: kept, or dropped
//!
//! A saved offset ([`HardIronEstimator::restore`]) is the prior, 1-sigma
//! [`HardIronConfig::restored_sigma`] (3 % of `|B'|`): the flight's data
//! must make a case before it moves. The prior is stated about the centre
//! of the unknowns and stays so when they are re-centred on the flight's
//! collective (`recentre`), so it holds the offset at the collective the
//! vehicle flies at. Carried along with the unknowns instead, it held the
//! offset at the first sample's collective, a take-off's, and left the one
//! in flight free to move with the motor field's broad prior.
//!
//! A calibration can be wrong, too: a new payload, a moved GNSS mast,
//! another vehicle's file. Every [`RESTORED_TEST_BLOCKS`] solves the flight
//! is tested against it: where the offset would sit with a cold start's
//! prior instead (`u = (I - delta C3)^-1 d` by Woodbury, from the current
//! solution and the offset's 3x3 block `C3` of its covariance: no second
//! solve), against the calibration, with both uncertainties. Chi-square
//! with three degrees of freedom where the calibration is right; beyond
//! [`RESTORED_GATE_CHI2`] (20, one in 5000) the calibration is **dropped**
//! and the offset learned as from a cold start: prior zero at zero command
//! with [`HardIronConfig::prior_sigma`], the norm and vertical rows'
//! learned scatter back at its floor, and
//! [`HardIronStatus::calibration_dropped`] set. Within the gate, and once
//! the flight knows the horizontal offset at least as well as the
//! calibration does, it is **confirmed**
//! ([`HardIronStatus::calibration_confirmed`]); testing goes on.
//!
//! - All three axes go together. On recorded flight 118, started from the
//!   autopilot's ground calibration, the data put the vertical offset about
//!   0.09 G from it (a vertical motor field that a calibration with the
//!   motors stopped cannot see); kept, that vertical pulled the lateral
//!   offset 0.03-0.05 G through the covariance of a flight at one heading,
//!   and the heading ended 7.2 deg against the calibration's 5.1. Dropping
//!   only the axes that fail the test, each with the others held, dropped
//!   the lateral one, the victim, and left the vertical.
//! - The scatter starts again because it was learned against the wrong
//!   offset: a calibration a fifth of `|B|` off on the simulator's standard
//!   flight raised it to 4 % of `|B|` (against 0.5 % from cold), the
//!   statistic stayed under 30 and the estimate ended 0.11 of `|B|` off
//!   (cold start 0.03). As done, the four standard flights end 0.004-0.051
//!   off (cold 0.004-0.031) and the four hostile ones 0.03-0.08 (cold
//!   0.05-0.09): `a_stale_restored_calibration_is_dropped_and_relearned`.
//! - Until it is confirmed, a restored calibration does not make the
//!   estimator [settled](HardIronEstimator::is_settled), so the pipeline's
//!   disturbance checks, which take the corrected field for the truth, do
//!   not freeze the learning on its word. Another vehicle's calibration,
//!   38-64 % of `|B|` off, used to stay (33-64 % off at the end, the heading
//!   13-82 deg RMS: every turn of the worst looked like a disturbance); it
//!   is now dropped and the flights end within 0.4 % of `|B|` and 0.1 deg of
//!   a cold start (`another_vehicles_calibration_is_dropped`). Restored at
//!   the truth on eight hostile flights (soft iron, misalignment, a late
//!   compass, tilt errors), it is never dropped.
//! - On the recorded flights started from the autopilot's calibration, the
//!   statistic peaks at 5-12 on 16, 181, 218 and log171, which keep it, and
//!   passes the gate on 118, 112 and log0036 (kept, it went on to 52 on
//!   118 and 42 on log0036), which drop it and end at 3.56, 8.55 and 1.43
//!   deg against the calibration's 5.08, 9.36 and 1.42.
//!
//! The test costs a 3x3 block of the covariance and two 3x3 inverses, once
//! every eight solves and only while a restored calibration is in force.

use super::*;

/// Chi-square (three degrees of freedom) of the flight against a restored
/// calibration beyond which the calibration is dropped: one in 5000 where
/// it is right.
pub const RESTORED_GATE_CHI2: f32 = 20.0;

/// Solves between two tests of a restored calibration against the flight.
pub const RESTORED_TEST_BLOCKS: u32 = 8;

impl HardIronEstimator {
    /// What the flight says of a restored calibration (see the module
    /// docs), tested once every [`RESTORED_TEST_BLOCKS`] solves with the
    /// last solve's estimate and covariance: `Some(false)` when it
    /// contradicts it, `Some(true)` when it agrees and knows the horizontal
    /// offset at least as well as the calibration does, `None` otherwise
    /// (not restored, dropped already, not a testing solve, too little
    /// evidence). A confirmed calibration is tested on: more of the flight
    /// may contradict it.
    #[inline(never)]
    pub(super) fn test_calibration(&self) -> Option<bool> {
        if !self.is_restored()
            || self.calibration_dropped
            || self.prior_sigma_g <= 0.0
            || !self.updates.is_multiple_of(RESTORED_TEST_BLOCKS)
        {
            return None;
        }
        let cfg = &self.config;
        let restored = 1.0 / (self.prior_sigma_g * self.prior_sigma_g);
        let ratio = cfg.restored_sigma / cfg.prior_sigma;
        let delta = restored * (1.0 - ratio * ratio);
        // With `delta` of precision taken off the three axes (Woodbury on
        // the offset's block `C3` of the covariance): the offset would sit
        // `u = M^-1 d` from the calibration, `M = I - delta C3`, with
        // covariance `C3 M^-1`; against the calibration's own `1 / p`, the
        // statistic `u^T (C3 M^-1 + I / p)^-1 u` is chi-square with three
        // degrees of freedom where the calibration is right.
        let c3: [[f32; 3]; 3] =
            core::array::from_fn(|i| core::array::from_fn(|j| self.cov_at(i, j)));
        let m: [[f32; 3]; 3] = core::array::from_fn(|i| {
            core::array::from_fn(|j| f32::from(u8::from(i == j)) - delta * c3[i][j])
        });
        let m_inv = inverse3(&m)?;
        let d: [f32; 3] = core::array::from_fn(|i| self.x[i] - self.prior_mean[i]);
        let u = mul3(&m_inv, &d);
        let v: [[f32; 3]; 3] = core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                (0..3).map(|k| c3[i][k] * m_inv[k][j]).sum::<f32>()
                    + f32::from(u8::from(i == j)) / restored
            })
        });
        let v_inv = inverse3(&v)?;
        let w = mul3(&v_inv, &u);
        let chi2 = u[0] * w[0] + u[1] * w[1] + u[2] * w[2];
        if chi2.is_nan() {
            return None;
        }
        if chi2 > RESTORED_GATE_CHI2 {
            return Some(false);
        }
        // `v - I / p` is the offset's covariance without the calibration.
        let known = math::max(v[0][0], v[1][1]) <= 2.0 / restored;
        known.then_some(true)
    }

    /// Drops the restored calibration: the offset gets a cold start's
    /// prior, zero at zero command with [`HardIronConfig::prior_sigma`], and
    /// the norm and vertical rows' learned scatter starts again from its
    /// floor (see the module docs). The information the flight has given
    /// stays. Returns what the change adds to `e - L x_free` on each axis,
    /// for the caller to add once `solve` is set.
    pub(super) fn drop_calibration(&mut self) -> [f32; 3] {
        self.calibration_dropped = true;
        self.prior_offset = Vec3::ZERO;
        self.field_restored = None;
        self.r_norm = 0.0;
        self.r_vert = 0.0;
        let cfg = &self.config;
        let ratio = cfg.restored_sigma / cfg.prior_sigma;
        // With prior `(p, x0)` becoming `(p', x0')`, `e - L x` at `x_free`
        // gains `(p - p') (x_free - x0) + p' (x0' - x0)`. The prior is
        // diagonal about the centre (`reexpress_prior`), so this is exact.
        core::array::from_fn(|i| {
            let (p, x0) = (self.prior_info[i], self.prior_mean[i]);
            let p_cold = p * ratio * ratio;
            let x0_cold = self.h0 * self.prior_mean[M + i];
            self.prior_info[i] = p_cold;
            self.prior_mean[i] = x0_cold;
            self.info[i][i] -= p - p_cold;
            (p - p_cold) * (self.x_free[i] - x0) + p_cold * (x0_cold - x0)
        })
    }
}

/// `a^-1` of a 3x3 matrix by its adjugate; `None` when singular or not
/// finite.
#[inline(never)]
fn inverse3(a: &[[f32; 3]; 3]) -> Option<[[f32; 3]; 3]> {
    let cof = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        a[r0][c0] * a[r1][c1] - a[r0][c1] * a[r1][c0]
    };
    let det = a[0][0] * cof(0, 0) + a[0][1] * cof(0, 1) + a[0][2] * cof(0, 2);
    if !(det.abs() > 0.0 && math::is_finite(det)) {
        return None;
    }
    let k = 1.0 / det;
    let inv: [[f32; 3]; 3] = core::array::from_fn(|i| core::array::from_fn(|j| cof(j, i) * k));
    inv.iter()
        .flatten()
        .all(|v| math::is_finite(*v))
        .then_some(inv)
}

fn mul3(a: &[[f32; 3]; 3], v: &[f32; 3]) -> [f32; 3] {
    core::array::from_fn(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hard_iron::solve::tests::{run_solve, spd_matrix};

    #[test]
    fn a_dropped_calibration_solves_as_a_cold_prior_would() {
        // The same information from data, `D` and `d`, under the restored
        // prior then dropped, and under the cold prior from the start.
        let mut est = HardIronEstimator::restore(
            HardIronConfig::default(),
            Vec3::new(0.05, -0.02, 0.08),
            Vec3::new(0.01, 0.03, -0.02),
            None,
        )
        .unwrap();
        est.update(
            Vec3::new(0.2, 0.0, 0.4),
            0.3,
            Vec3::new(0.0, 0.0, 1.0),
            None,
            0.01,
            true,
        );
        let data = spd_matrix(200.0);
        let d: [f32; DIM] = core::array::from_fn(|i| (i as f32 - 4.0) * 3.0);
        let with_prior = |est: &HardIronEstimator| -> HardIronEstimator {
            let mut e = *est;
            e.info = core::array::from_fn(|i| {
                core::array::from_fn(|j| data[i][j] + if i == j { e.prior_info[i] } else { 0.0 })
            });
            e.solve = core::array::from_fn(|i| d[i] + e.prior_info[i] * e.prior_mean[i]);
            e.x_free = [0.0; DIM];
            run_solve(&mut e);
            e
        };
        let mut restored = with_prior(&est);
        let added = restored.drop_calibration();
        restored.solve = core::array::from_fn(|i| added.get(i).copied().unwrap_or(0.0));
        run_solve(&mut restored);

        let cfg = HardIronConfig::default();
        let ratio = cfg.restored_sigma / cfg.prior_sigma;
        let mut cold = est;
        for i in 0..3 {
            cold.prior_info[i] *= ratio * ratio;
            cold.prior_mean[i] = cold.h0 * cold.prior_mean[M + i];
        }
        let cold = with_prior(&cold);
        for i in 0..DIM {
            let (a, b) = (restored.x_free[i], cold.x_free[i]);
            assert!(
                (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                "{i}: {a} against {b}"
            );
        }
        assert!(restored.calibration_dropped && !restored.is_restored());
    }
}
