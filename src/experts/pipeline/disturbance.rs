//! The disturbance check (step 4 of the order of operations, in the module
//! docs of the pipeline): the corrected field's strength and inclination
//! against what was learned and the World Magnetic Model's, and the learned
//! inclination it compares with.

use super::*;
use crate::frame::Tilt;

impl<const N: usize> CompassPipeline<N> {
    pub(super) fn disturbed(&self, probe: &Probe, motor_free: Vec3, motor_term: f32) -> bool {
        // Only once the whole offset is known: while the vertical offset is
        // still being applied, the corrected field's inclination moves with
        // it, and the check would take that for a disturbance and freeze the
        // very learning that settles it.
        if !self.hard_iron.is_settled() {
            return false;
        }
        let cfg = &self.config.disturbance;
        let strength_off = self
            .hard_iron
            .expected_strength_g(motor_free, motor_term)
            .is_some_and(|b| (probe.norm - b).abs() > cfg.field_tolerance * b);
        // |angle| > tolerance as cos(angle) < cos(tolerance), both scaled by |c|.
        let incl_off = self
            .inclination
            .is_some_and(|i| probe.cos_from_below(&i, self.inclination_tolerance_cos * probe.norm));
        // The learned inclination follows a change slower than its time
        // constant; the model's does not.
        // Not once the hard-iron estimator has found the model contradicted
        // by the flight's own data: then the model is wrong (the wrong place
        // or date), not the field disturbed.
        let model_off = self
            .model_inclination
            .filter(|_| !self.hard_iron.has_inclination_conflict())
            .is_some_and(|(i, k)| probe.cos_from_below(&i, k * probe.norm));
        strength_off || incl_off || model_off
    }

    pub(super) fn learn_inclination(&mut self, probe: &Probe, dt_s: f32) {
        let k = math::min(dt_s / self.config.disturbance.inclination_tau_s, 1.0);
        self.inclination = Some(match self.inclination {
            // Learning runs only while undisturbed, |angle| <= the tolerance,
            // where its sine stands for it (0.2 % short at the 0.1 rad default).
            Some(i) if probe.norm > 0.0 => i.turned(k * probe.sin_from(&i) / probe.norm),
            Some(i) => i,
            None => Inclination::new(math::atan2(probe.vertical, probe.horizontal())),
        });
    }
}

/// Interval of the inclination learner's samples, s.
pub(super) const INCLINATION_STEP_S: f32 = 0.1;

/// `cos(tolerance)`, or below -1 (nothing is out of tolerance) from pi on.
pub(super) fn tolerance_cos(tolerance_rad: f32) -> f32 {
    if tolerance_rad >= core::f32::consts::PI {
        -2.0
    } else {
        math::sin_cos_small(tolerance_rad).1
    }
}

/// A learned inclination (rad, positive down) with its sine and cosine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Inclination {
    pub(super) rad: f32,
    cos: f32,
    sin: f32,
}

impl Inclination {
    /// Kept within [-pi/2, pi/2], the range [`CompassPipeline::restore`]
    /// accepts, whatever the rounding of the moving mean.
    pub(super) fn new(rad: f32) -> Self {
        let rad = rad.clamp(-core::f32::consts::FRAC_PI_2, core::f32::consts::FRAC_PI_2);
        let (sin, cos) = math::sin_cos_small(rad);
        Self { rad, cos, sin }
    }

    /// Turned by a small angle `delta` (rad) without trigonometry: the
    /// first-order rotation, renormalised to first order, errs by about
    /// `delta^3`, far below `f32` rounding for the learner's steps (at most
    /// 5e-4 rad: 0.1 s of a 20 s mean, within the 0.1 rad tolerance).
    /// At the poles the angle is held at pi/2 with its exact sine and cosine.
    fn turned(self, delta: f32) -> Self {
        let rad = self.rad + delta;
        if !(-core::f32::consts::FRAC_PI_2..=core::f32::consts::FRAC_PI_2).contains(&rad) {
            return Self::new(rad);
        }
        let cos = self.cos - delta * self.sin;
        let sin = self.sin + delta * self.cos;
        let k = 1.5 - 0.5 * (cos * cos + sin * sin);
        Self {
            rad,
            cos: cos * k,
            sin: sin * k,
        }
    }
}

/// The corrected field `c` split along and across the body's down vector:
/// the inclination `atan2(vertical, horizontal)` without computing the angle.
pub(super) struct Probe {
    /// `|c|`, G.
    norm: f32,
    /// `c . down`, G.
    vertical: f32,
    /// `|c - (c . down) down|^2`, G^2: its root is taken only by the learner,
    /// a few times a second; the per-tick test needs none.
    horizontal2: f32,
}

impl Probe {
    pub(super) fn new(c: Vec3, tilt: &Tilt) -> Self {
        let n2 = c.norm_squared();
        let vertical = c.dot(tilt.down());
        Self {
            norm: math::sqrt(n2),
            vertical,
            horizontal2: math::max(n2 - vertical * vertical, 0.0),
        }
    }

    /// `|c - (c . down) down|`, G.
    fn horizontal(&self) -> f32 {
        math::sqrt(self.horizontal2)
    }

    /// `|c| cos(inclination of c - i) < k`, without a root: with `h >= 0`
    /// and `cos i >= 0` (the inclination is within +-pi/2), `h cos i < k - v
    /// sin i` holds exactly when the right side is positive and exceeds the
    /// left in square.
    fn cos_from_below(&self, i: &Inclination, k: f32) -> bool {
        let r = k - self.vertical * i.sin;
        r > 0.0 && self.horizontal2 * (i.cos * i.cos) < r * r
    }

    /// `|c| sin(inclination of c - i)`.
    fn sin_from(&self, i: &Inclination) -> f32 {
        self.vertical * i.cos - self.horizontal() * i.sin
    }
}
