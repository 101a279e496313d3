//! The gyro gate: a compass sample that turned against the gyro is held out
//! of the heading and of the learners.
//!
//! # Why
//!
//! A field the body does not carry bends the heading for as long as it
//! lasts: a steel structure or a vehicle flown past, a power line, a
//! magnetised tool near the compass on the ground. So does a compass driver
//! that keeps returning its last reading while the body turns. The field
//! strength and inclination checks (step 4 of the pipeline's order) see a
//! disturbance only when it changes those; one that mostly turns the
//! horizontal field passes them. The gyro does not see any of it. The Earth's
//! field is fixed in the navigation frame, so between two samples it turns
//! in the body exactly against the body. A sample whose heading departs
//! from that prediction by more than the compass's own scatter is not the
//! Earth's field.
//!
//! On the simulator, before this gate, a 0.14 G field added for 1 s in
//! steady flight turned the heading 33 deg for the whole second, and a
//! compass stuck for 2 s in a turn put the heading 160 deg off. The learners
//! took both in, and the heading stayed more than 2 deg off for 5 s after the
//! stuck compass recovered. The figures with the gate are in `tests/gyro_gate.rs`.
//!
//! # The test
//!
//! The gate keeps its own reference of the corrected field, body FRD: turned
//! by the body's rotation `theta` over each tick, `r' = r - theta x r` (the
//! first-order form the heading's filter uses), and pulled toward each
//! accepted sample with time constant [`REFERENCE_TAU_S`] (2 s). It is slow
//! on purpose: the heading's own filter
//! ([`PipelineConfig::field_filter_tau_s`], 0.1 s) follows a field that
//! comes on over a second, and a test against it would pass it. The sample
//! is the corrected field `c`. Both are levelled with the tick's tilt
//! ([`Tilt::level_scaled`]; its common factor `cos(pitch)` changes no
//! direction), and the innovation is the angle between their horizontal
//! parts, clockwise positive as the heading is (the heading is
//! `atan2(-y_l, x_l)`):
//!
//! `nu = atan2(y_r x_c - x_r y_c, x_r x_c + y_r y_c)`, taken as its tangent
//! (the ratio of the two), which is 2 % more at the default floor and
//! spares an arc tangent on every sample; a quarter turn or more is outside
//! any gate.
//!
//! Both use the same tilt, so an error in the tilt moves both alike and
//! leaves `nu` nearly alone: the gate tests the compass against the gyro,
//! not the attitude.
//!
//! When the learned correction changes (a hard-iron solve), the reference
//! and the heading's filter are moved by the change first (see
//! `rebase_filter`): the old samples in them were corrected by the old
//! correction. A learned correction therefore reaches the heading at once,
//! as before, and is never mistaken for an inconsistent compass.
//!
//! # The gate
//!
//! `s^2` is the moving mean of `nu^2` over the accepted samples (time constant
//! [`GATE_TAU_S`], each sample's share clipped at the gate so that an outlier
//! cannot open it), and the gate is
//! `g = max(gyro_gate_floor_rad, gyro_gate_sigmas * s)`. A sample with
//! `|nu| > g` is **held out**: the heading is carried by the gyro, the
//! hard-iron and inclination learners skip it, and the output says so
//! ([`Status::COMPASS_HELD`]). The floor (default 15 deg) sits far above the
//! innovation of a working compass with a working gyro; a noisy compass in a
//! weak horizontal field raises `s`, and with it the gate.
//!
//! A hold ends, and the compass is believed again (both filters restart from
//! the sample), after [`DisturbanceConfig::gyro_hold_max_s`] in a row
//! (default 5 s: a gyro coasting longer drifts, and a change that lasts is
//! more likely the new normal than a passing field), or after the body has
//! turned by more than the gyro can be trusted to carry the heading through.
//! That turn is half the gate over the gyro's learned scale error `e`,
//! within [`HOLD_TURN_MIN_RAD`] and [`HOLD_TURN_MAX_RAD`]. The scale error
//! comes from the reference's lag in turns: with the compass turning
//! `1 + e` times what the gyro says, the reference lags by
//! `nu = e x`, `x = tau_r * (the yaw rate through the reference's low-pass)`,
//! so `e = sum(nu x) / (sum(x^2) + prior)` over a fading minute
//! ([`SCALE_TAU_S`], [`SCALE_PRIOR_RAD2_S`]). Two of the eight shared
//! recorded flights log rates that turn 0.6–0.8 of the compass's turn; there
//! the heading is carried through 20 deg of turn at most, against 150 deg
//! on a gyro that agrees. After a hold that ended outside the gate nothing
//! is held for `gyro_hold_max_s`: the reference is then that sample, and
//! holding the compass that follows would hold a recovered compass against
//! a stuck one.
//!
//! No sample is tested before the hard iron has converged: until then the
//! corrected field turns unevenly with the heading by the offset still
//! unknown (on the simulator, 30 deg against the gyro in the first turn with
//! 40 % of |B| unlearned), and those are the very samples the hard-iron
//! estimator learns from. Nor without a gyro reading, on the first sample,
//! after a gap, beyond [`UPRIGHT_MIN_COS`] of tilt, or over a rotation too
//! large to predict ([`PREDICT_TURN_MAX_RAD`]).
//!
//! On the shared recorded flights the gate holds 0–4 samples a flight and
//! changes no flight's heading RMS by 0.1 deg.

use super::*;
use crate::frame::Tilt;

/// Shortest interval between two tests, s: a compass faster than 20 Hz has
/// its samples in between share the last test's verdict. A field flown past
/// or a stuck driver lasts tenths of a second at least, and the test is the
/// gate's whole cost on a compass sample's tick.
pub const TEST_INTERVAL_S: f32 = 0.05;

/// Time constant of the learned innovation scatter, s.
pub const GATE_TAU_S: f32 = 10.0;

/// Time constant of the gate's reference, s: long enough that a field
/// flown past over a second or two moves it little (a 30 deg change over 1 s
/// leaves it 24 deg behind, outside the default gate), short enough that a
/// gyro bias of 0.3 deg/s moves it by under a degree.
pub const REFERENCE_TAU_S: f32 = 2.0;

/// Largest rotation between two samples for which the prediction is tested,
/// rad. The first-order turn `f - theta x f` turns `f` by `atan(theta)`,
/// short by about `theta^3 / 3`: 2.4 deg at 0.5 rad, 12 deg at 1 rad. Beyond
/// it (a 10 Hz compass in a 300 deg/s spin, a crash) the sample is believed.
pub const PREDICT_TURN_MAX_RAD: f32 = 0.5;

/// Smallest `cos(tilt)` at which the gate tests a sample (60 deg of tilt).
/// Beyond it the vehicle is in acrobatics or a crash: on a recorded flight
/// that ended upside down, a filter turned through the tumble held the
/// compass out for the 5 s after it, with the body at rest.
pub const UPRIGHT_MIN_COS: f32 = 0.5;

/// A reading bit for bit the same as the last, when the body has turned by
/// more than this since it first came, rad, is stale and held out as if outside the gate: a
/// turn of 0.01 rad moves a 0.5 G field by 5 mG, tens of counts of any
/// compass. A driver that repeats its last reading passes the innovation
/// test in a slow turn: the reference follows it, lagging the gyro by the
/// rate times its time constant, 16 deg at 8 deg/s.
pub const STALE_TURN_RAD: f32 = 0.01;

/// Largest learned gyro scale error at which a hold starts from the
/// reference (see `Gate::snap_to`): the reference lags a turn by the scale
/// error times its time constant's worth of turn.
pub const SNAP_SCALE_ERROR_MAX: f32 = 0.1;

/// Time constant of the learned gyro scale error, s.
pub const SCALE_TAU_S: f32 = 60.0;

/// The prior of the learned gyro scale error, rad^2 s: as 10 s of the
/// reference lagging 0.3 rad. Until the flight has turned that much the
/// error is taken as near zero.
pub const SCALE_PRIOR_RAD2_S: f32 = 0.9;

/// The smallest gyro scale error assumed, whatever was learned.
pub const SCALE_ERROR_FLOOR: f32 = 0.05;

/// Bounds of the rotation the heading is carried through on the gyro alone,
/// rad: half the gate over the learned scale error, within these. The
/// recorded flights' logged rates turn 0.6 to 1.0 of the compass's turn on
/// two of eight: coasting a whole turn on such a gyro would put the heading
/// tens of degrees off, while a field flown past in straight flight is
/// coasted through with a few degrees of turn.
pub const HOLD_TURN_MIN_RAD: f32 = 0.2;
/// See [`HOLD_TURN_MIN_RAD`].
pub const HOLD_TURN_MAX_RAD: f32 = 3.0;

/// What the gate makes of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Verdict {
    /// Not tested (nothing to test it against, or no test applies):
    /// blended in as usual, and the reference restarts from it. First, so
    /// that the idle gate is all zeros (a static pipeline stays in `.bss`).
    Untested,
    /// Consistent with the gyro: blended in as usual.
    Accept,
    /// Held out: the heading is carried by the gyro, the learners skip it.
    Hold,
    /// Believed, the filters restarting from it: outside the gate after the
    /// longest hold (blended in, it would leave the filter still outside
    /// for the next sample), or after a rotation too large to predict.
    Restart,
}

/// The gate's state: its own slow gyro-aided reference of the corrected
/// field, the learned scatter of the innovation against it and how long the
/// compass has been held out in a row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Gate {
    /// The corrected field, body FRD, G, turned by the gyro and pulled toward
    /// the accepted samples with time constant [`REFERENCE_TAU_S`].
    reference: Option<Vec3>,
    /// The body's rotation since `reference` was last turned, rad.
    pending_turn: Vec3,
    /// Moving mean of `nu^2` over the accepted samples, rad^2.
    scatter2: f32,
    /// Time held out in a row, s.
    held_s: f32,
    /// The body's rotation over that time, rad (a sum of magnitudes).
    held_turn: f32,
    /// Samples held out since start, for diagnostics.
    held: u32,
    /// The last sample started a hold.
    starting: bool,
    /// The last test's verdict, and the time since it, s.
    last_verdict: Verdict,
    untested_s: f32,
    /// The last sample as read, and the body's turn since it first came.
    last_raw: Vec3,
    repeat_turn: f32,
    /// Time left in which nothing is held, s: after a restart onto a sample
    /// outside the gate, the reference is that sample, and holding what
    /// follows would hold a recovered compass against it.
    grace_s: f32,
    /// The body's yaw rate through the reference's low-pass, rad/s: what the
    /// reference lags by in a turn, over its time constant.
    lag_rate: f32,
    /// Fading sums over time of `nu x` and `x^2` with `x = REFERENCE_TAU_S
    /// lag_rate`, rad^2 s: their ratio is the gyro's scale error against the
    /// compass's turn.
    sum_nu_x: f32,
    sum_x2: f32,
}

impl Gate {
    pub(super) const IDLE: Self = Self {
        reference: None,
        pending_turn: Vec3::ZERO,
        scatter2: 0.0,
        held_s: 0.0,
        held_turn: 0.0,
        held: 0,
        starting: false,
        last_verdict: Verdict::Untested,
        untested_s: 0.0,
        last_raw: Vec3::ZERO,
        repeat_turn: 0.0,
        grace_s: 0.0,
        lag_rate: 0.0,
        sum_nu_x: 0.0,
        sum_x2: 0.0,
    };

    /// Adds the body's rotation over one tick, rad; `None` (no gyro, a gap)
    /// breaks the reference, which restarts from the next sample.
    pub(super) fn turn(&mut self, theta: Option<Vec3>) {
        match theta {
            Some(t) => self.pending_turn += t,
            None => self.reference = None,
        }
    }

    /// Moves the reference by `-shift`, G: a change of the learned correction.
    pub(super) fn rebase(&mut self, shift: Vec3) {
        if let Some(r) = &mut self.reference {
            *r -= shift;
        }
    }

    /// The verdict on the corrected sample `c` (G) at the tick's `tilt`, with
    /// `dt` (s) since the previous sample; `raw` is the sample as read, for
    /// the stale-reading test; `gated` is `false` where no test applies
    /// (then the sample is believed).
    pub(super) fn judge(
        &mut self,
        c: Vec3,
        raw: Vec3,
        tilt: &Tilt,
        dt: f32,
        gated: bool,
        cfg: &DisturbanceConfig,
    ) -> Verdict {
        // A compass faster than the gate's rate shares the last verdict
        // until the next test is due, when that verdict was a test's.
        self.untested_s += dt;
        if self.untested_s < TEST_INTERVAL_S
            && gated
            && matches!(self.last_verdict, Verdict::Accept | Verdict::Hold)
        {
            self.starting = false;
            if self.last_verdict == Verdict::Hold {
                self.held = self.held.saturating_add(1);
            }
            return self.last_verdict;
        }
        let dt = core::mem::replace(&mut self.untested_s, 0.0);
        let verdict = self.test(c, raw, tilt, dt, gated, cfg);
        self.last_verdict = verdict;
        verdict
    }

    fn test(
        &mut self,
        c: Vec3,
        raw: Vec3,
        tilt: &Tilt,
        dt: f32,
        gated: bool,
        cfg: &DisturbanceConfig,
    ) -> Verdict {
        let theta = core::mem::replace(&mut self.pending_turn, Vec3::ZERO);
        // Squares and tangents, no root or arc on the common path: this runs
        // on every compass sample.
        let turn2 = theta.norm_squared();
        if turn2 > PREDICT_TURN_MAX_RAD * PREDICT_TURN_MAX_RAD {
            return self.restart(c, Verdict::Restart);
        }
        self.repeat_turn = if raw == core::mem::replace(&mut self.last_raw, raw) {
            self.repeat_turn + math::sqrt(turn2)
        } else {
            0.0
        };
        let stale = self.repeat_turn > STALE_TURN_RAD;
        let predicted = self.reference.map(|r| r - theta.cross(r));
        let nu = predicted
            .filter(|_| gated)
            .and_then(|p| innovation(p, c, tilt));
        let (Some(p), Some(nu)) = (predicted, nu) else {
            return self.restart(c, Verdict::Untested);
        };
        let floor = cfg.gyro_gate_floor_rad;
        let sigmas = cfg.gyro_gate_sigmas;
        let gate2 = math::min(
            math::max(floor * floor, sigmas * sigmas * self.scatter2),
            GATE_MAX * GATE_MAX,
        );
        let nu2 = nu * nu;
        let outside = nu2 > gate2 || stale;
        self.starting = false;
        self.grace_s = math::max(self.grace_s - dt, 0.0);
        if outside {
            let turn = math::sqrt(turn2);
            if self.grace_s <= 0.0
                && self.held_s + dt <= cfg.gyro_hold_max_s
                && self.held_turn + turn <= self.hold_turn_max(math::sqrt(gate2))
            {
                self.reference = Some(p);
                self.starting = self.held_s == 0.0;
                self.held_s += dt;
                self.held_turn += turn;
                self.held = self.held.saturating_add(1);
                return Verdict::Hold;
            }
            if self.held_s > 0.0 {
                self.grace_s = cfg.gyro_hold_max_s;
            }
            return self.restart(c, Verdict::Restart);
        }
        self.held_s = 0.0;
        self.held_turn = 0.0;
        self.scatter2 += (nu2 - self.scatter2) * math::min(dt * (1.0 / GATE_TAU_S), 1.0);
        // The gyro's scale against the compass's turn, from the lag it
        // leaves the reference with (`nu = e x` for a scale error `e`). The
        // low-pass of the yaw rate `theta . down / dt` over REFERENCE_TAU_S,
        // written without the division by `dt`.
        let k_ref = math::min(dt * (1.0 / REFERENCE_TAU_S), 1.0);
        let yaw_turn = theta.dot(tilt.down());
        self.lag_rate = if dt < REFERENCE_TAU_S {
            self.lag_rate + (yaw_turn - self.lag_rate * dt) * (1.0 / REFERENCE_TAU_S)
        } else {
            yaw_turn / dt
        };
        let x = REFERENCE_TAU_S * self.lag_rate;
        let fade = 1.0 - math::min(dt * (1.0 / SCALE_TAU_S), 1.0);
        self.sum_nu_x = self.sum_nu_x * fade + nu * x * dt;
        self.sum_x2 = self.sum_x2 * fade + x * x * dt;
        let next = p + (c - p) * k_ref;
        self.reference = next.is_finite().then_some(next);
        Verdict::Accept
    }

    /// The gyro's scale error against the compass's turn, as learned:
    /// `(compass turn - gyro turn) / gyro turn`, shrunk to 0 until the
    /// flight has turned ([`SCALE_PRIOR_RAD2_S`]).
    pub(super) fn scale_error(&self) -> f32 {
        self.sum_nu_x / (self.sum_x2 + SCALE_PRIOR_RAD2_S)
    }

    /// The largest turn the heading is carried through on the gyro: the
    /// turn over which the learned scale error reaches half the gate.
    fn hold_turn_max(&self, gate: f32) -> f32 {
        let e = math::max(self.scale_error().abs(), SCALE_ERROR_FLOOR);
        math::min(
            math::max(0.5 * gate / e, HOLD_TURN_MIN_RAD),
            HOLD_TURN_MAX_RAD,
        )
    }

    fn restart(&mut self, c: Vec3, verdict: Verdict) -> Verdict {
        self.starting = false;
        self.held_s = 0.0;
        self.held_turn = 0.0;
        self.reference = c.is_finite().then_some(c);
        verdict
    }

    /// The reference, on the first sample of a hold when the gyro has been
    /// seen to turn with the compass (scale error under
    /// [`SNAP_SCALE_ERROR_MAX`]): the heading then coasts from it rather than
    /// from its own filter, which has followed the first part of the
    /// departure ten times as fast.
    pub(super) fn snap_to(&self) -> Option<Vec3> {
        (self.starting && self.scale_error().abs() < SNAP_SCALE_ERROR_MAX)
            .then_some(self.reference)
            .flatten()
    }

    /// Samples held out since start.
    pub(super) fn held(&self) -> u32 {
        self.held
    }
}

/// The angle from the horizontal part of `predicted` to that of `measured`,
/// rad, clockwise positive, as its tangent (see the module docs), both
/// levelled with `tilt`; `None` when either has no horizontal part to speak
/// of (then nothing can be said).
pub(super) fn innovation(predicted: Vec3, measured: Vec3, tilt: &Tilt) -> Option<f32> {
    // The heading is `atan2(-y_l, x_l)` of the levelled field: the cross
    // product of the heading vectors `(x_l, -y_l)` is minus that of the
    // levelled pairs.
    let (xp, yp, _) = tilt.level_scaled(predicted);
    let (xm, ym, _) = tilt.level_scaled(measured);
    let cross = yp * xm - xp * ym;
    let dot = xp * xm + yp * ym;
    let tiny = 1e-6 * (predicted.norm_squared() + measured.norm_squared());
    if !(cross.is_finite() && dot.is_finite()) || cross * cross + dot * dot <= tiny * tiny {
        return None;
    }
    // The tangent stands for the angle: 2 % more at the 15 deg floor, and
    // beyond a quarter turn, where it fails, the sample is far outside any
    // gate anyway.
    Some(if dot > 0.0 {
        cross / dot
    } else {
        QUARTER_TURN_OR_MORE
    })
}

/// The innovation given to a sample a quarter turn or more from the
/// reference: beyond [`GATE_MAX`].
const QUARTER_TURN_OR_MORE: f32 = 4.0;

/// The widest the learned gate grows, as the innovation's tangent: 60 deg.
/// However noisy the compass, a sample that far from the gyro's reference
/// is not the Earth's field.
pub const GATE_MAX: f32 = 1.732;

impl<const N: usize> CompassPipeline<N> {
    /// Moves the filtered field and the gate's reference by the change of
    /// the learned correction since the filter last took a sample, evaluated
    /// at that sample's motor term.
    pub(super) fn rebase_filter(&mut self) {
        let now = self.hard_iron.correction_at(self.filter_motor_term);
        let shift = now - self.filter_correction;
        if let Some(f) = &mut self.filtered_field {
            *f -= shift;
        }
        self.gate.rebase(shift);
        self.filter_correction = now;
    }

    /// Records the correction the sample just blended into the filter was
    /// corrected with.
    pub(super) fn note_filter_correction(&mut self, motor_term: f32) {
        self.filter_motor_term = motor_term;
        self.filter_correction = self.hard_iron.correction_at(motor_term);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level() -> Tilt {
        Tilt::from_euler(0.0, 0.0).expect("level")
    }

    #[test]
    fn the_innovation_is_the_heading_change_clockwise() {
        // Body FRD, level: heading = atan2(-y, x) of the field, so a field
        // turned counter-clockwise in the body is the body turned clockwise.
        let b = Vec3::new(0.2, 0.0, 0.4);
        for deg in [-80.0f32, -20.0, 5.0, 60.0] {
            let a = deg.to_radians();
            let turned = Vec3::new(0.2 * a.cos(), -0.2 * a.sin(), 0.4);
            let nu = innovation(b, turned, &level()).expect("horizontal");
            assert!((nu - a.tan()).abs() < 1e-4, "{deg}: {}", nu);
            let h = |f: Vec3| crate::heading::magnetic_heading(f, &level(), &Default::default());
            let dh = crate::frame::wrap_pi(h(turned).unwrap() - h(b).unwrap());
            // The heading's own arc tangent is a polynomial good to 1e-4
            // rad or so (micromath's, under fast-math, to about 5e-3, and
            // the change is the difference of two): compare angles, not the
            // steep tangent.
            let tol = if cfg!(feature = "fast-math") {
                1e-2
            } else {
                2e-4
            };
            assert!(
                (nu.atan() - dh).abs() < tol,
                "{deg}: {} against {}",
                nu.atan(),
                dh
            );
        }
        // A quarter turn and more: outside any gate.
        for deg in [-170.0f32, -95.0, 100.0] {
            let a = deg.to_radians();
            let turned = Vec3::new(0.2 * a.cos(), -0.2 * a.sin(), 0.4);
            let nu = innovation(b, turned, &level()).expect("horizontal");
            assert!(nu >= core::f32::consts::PI, "{deg}: {nu}");
        }
        assert!(innovation(Vec3::new(0.0, 0.0, 0.4), b, &level()).is_none());
    }

    #[test]
    fn a_tilt_error_moves_the_innovation_little() {
        // The same field predicted and measured, levelled with a tilt 5 deg
        // wrong: both move alike.
        let b = Vec3::new(0.15, 0.05, 0.45);
        let wrong = Tilt::from_euler(0.087, -0.05).expect("tilt");
        let nu = innovation(b, b, &wrong).expect("horizontal");
        assert!(nu.abs() < 1e-6);
    }

    /// The field seen by a level body at heading `psi`.
    fn seen(psi: f32) -> Vec3 {
        Vec3::new(0.2 * psi.cos(), -0.2 * psi.sin(), 0.4)
    }

    #[test]
    fn the_gate_holds_an_outlier_and_lets_a_lasting_change_through() {
        let cfg = DisturbanceConfig::DEFAULT;
        let mut g = Gate::IDLE;
        let tilt = level();
        // A steady turn seen alike by gyro and compass, with 1 deg of noise
        // at 10 Hz: all accepted after the first sample.
        let rate = 0.3;
        let mut psi = 0.0f32;
        assert_eq!(
            g.judge(seen(psi), seen(psi), &tilt, 0.1, true, &cfg),
            Verdict::Untested
        );
        for i in 0..200 {
            g.turn(Some(Vec3::new(0.0, 0.0, rate * 0.1)));
            psi += rate * 0.1;
            let noise = if i % 2 == 0 { 0.017 } else { -0.017 };
            assert_eq!(
                g.judge(seen(psi + noise), seen(psi + noise), &tilt, 0.1, true, &cfg),
                Verdict::Accept
            );
        }
        // Hovering, a 30 deg departure is held for up to the hold limit,
        // then believed.
        let mut held = 0;
        let mut last = Verdict::Hold;
        for _ in 0..100 {
            g.turn(Some(Vec3::ZERO));
            last = g.judge(seen(psi + 0.52), seen(psi + 0.52), &tilt, 0.1, true, &cfg);
            if last == Verdict::Hold {
                held += 1;
            } else {
                break;
            }
        }
        assert_eq!(last, Verdict::Restart);
        let expected = (cfg.gyro_hold_max_s / 0.1).round() as i32;
        assert!((held - expected).abs() <= 1, "held {held} samples");
        // The scatter it learned is still the working compass's.
        assert!(math::sqrt(g.scatter2) < 0.05, "{}", g.scatter2);
        assert_eq!(g.held(), held as u32);
        // After a restart onto a sample outside the gate nothing is held for
        // the longest hold, lest the recovered compass be held against it.
        psi += 0.52;
        g.turn(Some(Vec3::ZERO));
        assert_eq!(
            g.judge(seen(psi - 0.52), seen(psi - 0.52), &tilt, 0.1, true, &cfg),
            Verdict::Restart
        );
        for _ in 0..60 {
            g.turn(Some(Vec3::ZERO));
            g.judge(seen(psi), seen(psi), &tilt, 0.1, true, &cfg);
        }
        // Nor is the heading carried through a turn beyond what the
        // learned gyro scale allows, or on a prediction turned too far to
        // test.
        let gate = cfg
            .gyro_gate_floor_rad
            .max(cfg.gyro_gate_sigmas * g.scatter2.sqrt());
        let expected = (g.hold_turn_max(gate) / 0.1) as i32;
        assert!(expected < 49, "{expected}");
        let mut turned = 0;
        loop {
            g.turn(Some(Vec3::new(0.0, 0.0, 0.1)));
            psi += 0.1;
            if g.judge(seen(psi - 0.52), seen(psi - 0.52), &tilt, 0.1, true, &cfg) != Verdict::Hold
            {
                break;
            }
            turned += 1;
        }
        assert!(
            (turned - expected).abs() <= 1,
            "{turned} against {expected}"
        );
        g.turn(Some(Vec3::new(0.0, 0.0, 0.6)));
        assert_eq!(
            g.judge(seen(psi), seen(psi), &tilt, 0.1, true, &cfg),
            Verdict::Restart
        );
        // Untested, a sample is believed.
        g.turn(None);
        assert_eq!(
            g.judge(seen(psi + 1.0), seen(psi + 1.0), &tilt, 0.1, true, &cfg),
            Verdict::Untested
        );
        g.turn(Some(Vec3::ZERO));
        assert_eq!(
            g.judge(seen(psi), seen(psi), &tilt, 0.1, false, &cfg),
            Verdict::Untested
        );
    }

    #[test]
    fn a_gyro_that_under_reads_the_turn_is_learned_and_trusted_less() {
        // The compass turns 1.4 times what the gyro says (a logged rate
        // that lost samples), in a steady 0.2 rad/s turn.
        let cfg = DisturbanceConfig::DEFAULT;
        let mut g = Gate::IDLE;
        let tilt = level();
        let mut psi = 0.0f32;
        g.judge(seen(psi), seen(psi), &tilt, 0.1, true, &cfg);
        for _ in 0..1200 {
            g.turn(Some(Vec3::new(0.0, 0.0, 0.02)));
            psi += 0.028;
            assert_ne!(
                g.judge(seen(psi), seen(psi), &tilt, 0.1, true, &cfg),
                Verdict::Hold
            );
        }
        // The prior shrinks it by 9 % at this rate.
        let e = g.scale_error();
        assert!((e - 0.4).abs() < 0.06, "{e}");
        // Half the floor's 15 deg over that error: about 20 deg of turn,
        // against 150 deg with a gyro that agrees.
        let limit = g.hold_turn_max(cfg.gyro_gate_floor_rad);
        assert!(limit < 0.4, "{limit}");
        assert!(Gate::IDLE.hold_turn_max(cfg.gyro_gate_floor_rad) > 2.5);
    }

    #[test]
    fn a_fast_compass_is_tested_at_the_gate_rate() {
        // 200 Hz: one test in ten samples, the others share its verdict.
        let cfg = DisturbanceConfig::DEFAULT;
        let mut g = Gate::IDLE;
        let tilt = level();
        g.judge(seen(0.0), seen(0.0), &tilt, 0.005, true, &cfg);
        for i in 0..400 {
            g.turn(Some(Vec3::ZERO));
            let noise = if i % 2 == 0 { 1e-3 } else { -1e-3 };
            let v = g.judge(seen(noise), seen(noise), &tilt, 0.005, true, &cfg);
            assert_eq!(v, Verdict::Accept);
        }
        let mut verdicts = [0; 2];
        for _ in 0..100 {
            g.turn(Some(Vec3::ZERO));
            match g.judge(seen(0.6), seen(0.6), &tilt, 0.005, true, &cfg) {
                Verdict::Hold => verdicts[0] += 1,
                _ => verdicts[1] += 1,
            }
        }
        // Held from the first test on, after at most one test interval.
        assert!(verdicts[0] >= 90, "{verdicts:?}");
        assert_eq!(g.held(), verdicts[0]);
    }

    #[test]
    fn a_reading_repeated_while_the_body_turns_is_stale() {
        let cfg = DisturbanceConfig::DEFAULT;
        let mut g = Gate::IDLE;
        let tilt = level();
        g.judge(seen(0.0), seen(0.0), &tilt, 0.1, true, &cfg);
        // At rest a repeated reading is no news.
        for _ in 0..20 {
            g.turn(Some(Vec3::ZERO));
            let v = g.judge(seen(0.0), seen(0.0), &tilt, 0.1, true, &cfg);
            assert_eq!(v, Verdict::Accept);
        }
        // Turning at 3 deg/s, the same reading again is held from the
        // sample that takes the turn since it came past STALE_TURN_RAD,
        // well inside the innovation gate.
        let mut first = None;
        for i in 1..10 {
            g.turn(Some(Vec3::new(0.0, 0.0, 0.005)));
            let v = g.judge(seen(0.0), seen(0.0), &tilt, 0.1, true, &cfg);
            if v == Verdict::Hold && first.is_none() {
                first = Some(i);
            }
        }
        assert_eq!(first, Some(3));
    }

    #[test]
    fn a_slow_departure_is_held_before_it_is_followed() {
        // A 30 deg change over 1 s at 10 Hz, the body at rest: the reference
        // follows slowly, so the gate closes partway through the ramp.
        let cfg = DisturbanceConfig::DEFAULT;
        let mut g = Gate::IDLE;
        let tilt = level();
        for _ in 0..50 {
            g.turn(Some(Vec3::ZERO));
            g.judge(seen(0.0), seen(0.0), &tilt, 0.1, true, &cfg);
        }
        let mut first_held = None;
        for i in 1..=10 {
            g.turn(Some(Vec3::ZERO));
            let v = g.judge(
                seen(0.052 * i as f32),
                seen(0.052 * i as f32),
                &tilt,
                0.1,
                true,
                &cfg,
            );
            if v == Verdict::Hold && first_held.is_none() {
                first_held = Some(i);
            }
        }
        let at = first_held.expect("held");
        assert!(at <= 7, "held from sample {at}");
    }
}
