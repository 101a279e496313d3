//! Soft iron learned in flight, as far as the flight shows it.
//!
//! # Model
//!
//! Iron near the compass that is magnetised by the Earth's field itself
//! (soft iron), and a sensor whose axes differ in gain, read the body-frame
//! field `h` (body FRD, gauss) through a matrix: `b = A h + o` with `o` the
//! hard iron ([`crate::hard_iron`]). The correction is
//!
//! ```text
//! h = W (b - o),      W = I + E,      E symmetric, small, trace(E) = 0
//! ```
//!
//! `W` is symmetric because any rotation in `A` is a misalignment, which a
//! body-fixed rotation of the compass cannot be told from by the field
//! alone; and its overall scale does not matter to a heading and cannot be
//! seen from rotations (scaling `h` keeps `h_k = T h_a`), so it is fixed by
//! `trace(E) = 0`. That leaves five unknowns,
//!
//! ```text
//! E = [ a - z/2    xy       xz  ]
//!     [ xy      -a - z/2    yz  ]      p = (a, xy, xz, yz, z)
//!     [ xz        yz        z   ]
//! ```
//!
//! with `a = (E_xx - E_yy) / 2` the horizontal axes' difference of gain and
//! `z` the vertical axis's against them. A compass whose axes read ±5 % apart
//! with ±3 % cross-coupling leaves up to about 3 deg of heading error that
//! turns with the heading; no offset removes it.
//!
//! # Where it is applied
//!
//! The pipeline corrects the motor-compensated sample `b` about the offset
//! `s` the hard-iron stage applies now: `b' = b + E (b - s)`, so that `b' - s
//! = W (b - s)`. The hard-iron stage then learns from `b'`, whose Earth part
//! turns as the gyro says and keeps its length once `W` is right, and its
//! offset stays the raw one (the one a ground calibration reports). Where
//! `s` is still off by `e`, `b'` carries `E e` more of offset, a few per cent
//! of the error, which the hard-iron stage learns away with the rest.
//!
//! # The rows: the gyro as evidence
//!
//! The Earth's field is fixed in the navigation frame (NED), so in the body
//! it turns exactly against the body: with `T` the rotation the gyro
//! measured from an earlier block `a` to a later one `k` (a navigation-fixed
//! vector's body axes at `a` to those at `k`), `h_k = T h_a`. The hard-iron
//! stage's kinematic rows ([`crate::hard_iron::KinematicPair`]) hand over
//! each pair: `c_k`, `c_a`, the fields corrected by the applied `W_0` and
//! less the estimated offset and motor field. The truth is
//! `h = W W_0^-1 (c - e)` with `e` what is left of the offset; to first
//! order in `dE = E - E_0` and `e`,
//!
//! ```text
//! dE c_k - T dE c_a - (I - T) e = T c_a - c_k          (three rows)
//! ```
//!
//! linear in `p` (through `dE = sum_j (p_j - p0_j) B_j`, `B_j` the
//! basis matrices above) and in `e`. The horizontal part of `e` is a second
//! set of unknowns, a nuisance learned here and never applied (its memory
//! is [`OFFSET_MEMORY_S`], as the hard-iron stage moves it): without it a
//! part-turn's offset error, which the rows show as `(I - T) e`, would be
//! read as soft iron. The vertical part is not an unknown: a yaw turn does
//! not show it (`(I - T) e_z = 0`).
//!
//! # What is learned, what is observable
//!
//! - **Yaw turns** show the horizontal anisotropy, `a` and `xy`: they turn
//!   the horizontal field through the body's axes and compare its lengths
//!   on them. Only these two are learned.
//! - **The vertical entries** `xz`, `yz`, `z` are applied as restored (the
//!   identity's without a calibration) and never learned. `E` commutes with
//!   a yaw when it is isotropic in the horizontal plane, so `z` stays
//!   unseen; a level yaw turn shows `xz` and `yz` only exactly as a compass
//!   tilted on its mount or an AHRS tilt error does; and near level `xz
//!   B_z`, `yz B_z` turn with the body like an offset, which the hard-iron
//!   stage takes up. Rolls and pitches would show them, but a multirotor
//!   rolls and pitches by thrusting its motors unevenly, and their
//!   differential field changes with exactly those rotations. Measured
//!   (`tests/soft_iron.rs`): with the three vertical unknowns learned after
//!   tilted pairs (seven unknowns in all), the soft-iron-only set's median
//!   was 1.34 deg and the rich flights' median error ratio 0.34; learning
//!   `a` and `xy` alone, 1.33 deg and 0.33, for 84 bytes less covariance and
//!   no factorisation.
//! - **The nuisance offset** (the horizontal part of `e`) is kept: without
//!   it the rich flights' median error ratio is 0.48 instead of 0.33 (the
//!   soft-iron-only median 1.32 instead of 1.33), for 32 bytes.
//! - **No turn, no rows**: pairs that turned less than
//!   [`SoftIronConfig::min_turn_rad`] are skipped (their rows are all noise
//!   and the gyro's errors), so a take-off and a hover at one heading move
//!   nothing. So are pairs with a rate above
//!   [`SoftIronConfig::max_rate_rad_s`] (a compass's lag and the motors'
//!   yaw torque) and with a change of the collective motor field above
//!   [`SoftIronConfig::max_motor_change`] of `|B|`. The rows carry the
//!   hard-iron stage's allowance for a roll or a pitch
//!   ([`crate::hard_iron::TILT_TURN_ERROR`], 30 % of the field per radian).
//!
//! # The estimate, and what is applied
//!
//! A Bayesian least squares in covariance form (four unknowns, the
//! covariance's lower triangle packed, 40 bytes; a Kalman update per row,
//! so no factorisation and no information matrix are kept): the prior is
//! `E = 0` (or the restored calibration's) with 1-sigma
//! [`SoftIronConfig::prior_sigma`] per entry, and the nuisance offset 0
//! with 1-sigma 0.1 `|B|`. Each row's noise is the pair's own (sensor,
//! motor misfit, gyro bias, delay, roll and pitch) times a learned multiple
//! of at least one (Mehra's estimate from the innovations, time constant
//! [`RESIDUAL_TAU_S`]), and counts for at most
//! [`SoftIronConfig::correlation_s`] of independent evidence; an axis whose
//! innovation exceeds [`SoftIronConfig::gate_sigmas`] is left out (its
//! share still widens the learned scatter). Old information fades back to
//! the prior over [`MEMORY_S`], as in information form.
//!
//! Applied is the prior plus the estimated change, per entry, shrunk
//! by the evidence twice: multiplied by the share of its variance the data
//! have removed (`1 - var / prior_var`: a direction the flight has not shown
//! gets nothing), and, as the hard-iron offset, a change of `r` of its own
//! sigmas applied as `1 - (n / r)^2` of itself and not at all below `n =`
//! [`SoftIronConfig::apply_sigmas`].
//!
//! # Sign conventions
//!
//! `W` multiplies the field minus the offset (some references write the
//! raw reading as `A h + o` and estimate `A`; `W` is `A^-1` up to scale).
//! [`SoftIron`] holds `W`, not `E`, as ArduPilot's `COMPASS_DIA`/`ODI` and
//! PX4's `CAL_MAGn_XSCALE`.. and off-diagonals do: diagonal near 1.
//!
//! # Cost and size
//!
//! Per compass sample, `b + E (b - s)`: nine multiply-adds. Per pair (once a
//! second in turns), one call of [`SoftIronEstimator::learn`] on a tick
//! where the hard-iron stage has nothing to do: the pair read from the
//! hard-iron stage's spent kinematic row (which is not copied: it is 124
//! bytes), the fading, three Kalman updates on four unknowns and the
//! shrinkage (`docs/cost.md`). 128 bytes of plain `Copy` data.
//!
//! # Robustness
//!
//! A pair with a non-finite or zero value is ignored; a solve whose result is
//! not finite leaves the previous estimate and what is applied unchanged.
//! What is applied is held within [`MAX_ENTRY`] of the identity.

use crate::error::{ConfigError, Parameter, check_range};
use crate::frame::Vec3;
use crate::hard_iron::KinematicPair;
use crate::math;

/// Unknowns: `a` and `xy` of `p`, then the nuisance offset's x and y.
const DIM: usize = 4;
/// Unknowns of `E` learned.
const E_DIM: usize = 2;
/// Entries of the packed lower triangle.
const TRI: usize = DIM * (DIM + 1) / 2;

/// Time over which the nuisance offset's information fades, s: the
/// hard-iron stage moves the offset error it stands for.
pub const OFFSET_MEMORY_S: f32 = 20.0;

/// Time over which `E`'s information fades back to the prior, s: soft
/// iron is as static as hard iron (the hard-iron stage's default memory).
pub const MEMORY_S: f32 = 36000.0;

/// Time constant of the learned scatter, s.
pub const RESIDUAL_TAU_S: f32 = 60.0;

/// 1-sigma of the nuisance offset before any data, relative to `|B|`.
const OFFSET_PRIOR_SIGMA: f32 = 0.1;

/// All entries zero.
const ZERO: SoftIron = SoftIron {
    xx: 0.0,
    yy: 0.0,
    zz: 0.0,
    xy: 0.0,
    xz: 0.0,
    yz: 0.0,
};

/// Largest entry of `E` applied: a correction beyond 30 % is not soft
/// iron but a fault, and is not followed.
pub const MAX_ENTRY: f32 = 0.3;

/// A symmetric 3x3 matrix, body FRD: the soft-iron correction `W`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SoftIron {
    /// Diagonal, x.
    pub xx: f32,
    /// Diagonal, y.
    pub yy: f32,
    /// Diagonal, z.
    pub zz: f32,
    /// Off-diagonal, x-y.
    pub xy: f32,
    /// Off-diagonal, x-z.
    pub xz: f32,
    /// Off-diagonal, y-z.
    pub yz: f32,
}

impl SoftIron {
    /// No correction.
    pub const IDENTITY: Self = Self {
        xx: 1.0,
        yy: 1.0,
        zz: 1.0,
        xy: 0.0,
        xz: 0.0,
        yz: 0.0,
    };

    /// `W v`.
    pub fn apply(&self, v: Vec3) -> Vec3 {
        Vec3::new(
            self.xx * v.x + self.xy * v.y + self.xz * v.z,
            self.xy * v.x + self.yy * v.y + self.yz * v.z,
            self.xz * v.x + self.yz * v.y + self.zz * v.z,
        )
    }

    /// The entries as `[xx, yy, zz, xy, xz, yz]`.
    pub fn to_array(&self) -> [f32; 6] {
        [self.xx, self.yy, self.zz, self.xy, self.xz, self.yz]
    }

    /// From `[xx, yy, zz, xy, xz, yz]`.
    pub fn from_array(a: [f32; 6]) -> Self {
        let [xx, yy, zz, xy, xz, yz] = a;
        Self {
            xx,
            yy,
            zz,
            xy,
            xz,
            yz,
        }
    }

    /// Every entry finite and within [`MAX_ENTRY`] of the identity's: what
    /// [`SoftIronEstimator::restore`] and a saved calibration accept.
    pub fn is_valid(&self) -> bool {
        let e = self.to_array();
        e.iter()
            .zip([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
            .all(|(v, i)| (v - i).abs() <= MAX_ENTRY)
    }
}

impl Default for SoftIron {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Tuning of the [`SoftIronEstimator`].
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SoftIronConfig {
    /// 1-sigma of each entry of `E` before any data, in [0, 0.3]. Default
    /// 0.03: ground calibrations of the shared recorded flights put the
    /// diagonal at 0.95–1.03 and the off-diagonals within 0.03. 0 turns the
    /// learner off (a restored `W` is still applied).
    pub prior_sigma: f32,
    /// Smallest turn of a pair that is learned from, rad, in [0.05, 3].
    /// Default 0.2 (11 deg): below it the rows are the sensor's noise and
    /// the gyro's errors.
    pub min_turn_rad: f32,
    /// Largest body rate of a pair that is learned from, rad/s, in [0.1,
    /// 10]. Default 1.5: faster, a compass's lag and the motors' yaw torque
    /// dominate.
    pub max_rate_rad_s: f32,
    /// Largest change of the collective motor field between a pair's
    /// blocks, relative to `|B|`, in [0, 1]. Default 0.02.
    pub max_motor_change: f32,
    /// Time over which what the model does not explain stays correlated, s,
    /// in [0, 600]. Default 2: a turn's errors (the motors' yaw torque, the
    /// compass's lag) last a good part of it. At 5 s the rich simulated
    /// flights of `tests/soft_iron.rs` kept 53 % of the horizontal
    /// anisotropy's error (median of five), at 2 s 34 %.
    pub correlation_s: f32,
    /// Innovation beyond which an axis is left out, in sigmas, in [2, 100].
    /// Default 4.
    pub gate_sigmas: f32,
    /// How many of its own sigmas a change must exceed before any of it is
    /// applied, in [0, 10]. Default 2.
    pub apply_sigmas: f32,
}

impl SoftIronConfig {
    /// The documented defaults, as a constant. Build a configuration from
    /// it by struct update, `Self { field: value, ..Self::DEFAULT }`.
    pub const DEFAULT: Self = Self {
        prior_sigma: 0.03,
        min_turn_rad: 0.2,
        max_rate_rad_s: 1.5,
        max_motor_change: 0.02,
        correlation_s: 2.0,
        gate_sigmas: 4.0,
        apply_sigmas: 2.0,
    };

    /// `Ok` when every field is finite and in its documented range, else the
    /// error naming the first one that is not.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(Parameter::SoftIronPriorSigma, self.prior_sigma, 0.0, 0.3)?;
        check_range(Parameter::SoftIronMinTurnRad, self.min_turn_rad, 0.05, 3.0)?;
        check_range(
            Parameter::SoftIronMaxRateRadS,
            self.max_rate_rad_s,
            0.1,
            10.0,
        )?;
        check_range(
            Parameter::SoftIronMaxMotorChange,
            self.max_motor_change,
            0.0,
            1.0,
        )?;
        check_range(
            Parameter::SoftIronCorrelationS,
            self.correlation_s,
            0.0,
            600.0,
        )?;
        check_range(Parameter::SoftIronGateSigmas, self.gate_sigmas, 2.0, 100.0)?;
        check_range(Parameter::SoftIronApplySigmas, self.apply_sigmas, 0.0, 10.0)?;
        Ok(())
    }
}

impl Default for SoftIronConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Flags and internal figures of the [`SoftIronEstimator`], for logs.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct SoftIronStatus {
    /// The correction applied.
    pub applied: SoftIron,
    /// The estimate before shrinking.
    pub estimate: SoftIron,
    /// Pairs learned from (saturating).
    pub rows: u32,
    /// Pairs skipped: too small a turn, too fast, or the motor field
    /// changing (saturating).
    pub skipped: u32,
    /// Axes left out by the gate (saturating).
    pub gated: u32,
    /// Learned scatter of the rows against their noise floor (1 where the
    /// floor explains it); `None` before the first row.
    pub scatter: Option<f32>,
}

/// The in-flight soft-iron estimator (see the module docs).
///
/// Plain `Copy` data: it can be saved, compared or swapped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftIronEstimator {
    config: SoftIronConfig,
    /// The restored calibration's `W` less the identity (zero without
    /// one, so that the idle state is all zeros): its `a` and `xy` are the
    /// prior mean of the learned ones, the rest is applied as it is.
    restored_e: SoftIron,
    /// `a` and `xy` applied.
    applied: [f32; E_DIM],
    /// Estimate: `a`, `xy`, then the nuisance offset, gauss.
    x: [f32; DIM],
    /// Covariance of `x`, lower triangle packed by rows; all zeros until
    /// the first pair (which sets the prior).
    cov: [f32; TRI],
    /// Learned multiple of the noise floor; set by the first row.
    scatter: f32,
    /// Pairs learned from, skipped and axes gated (saturating; 16 bits
    /// each: 18 hours of pairs once a second).
    rows: u16,
    skipped: u16,
    gated: u16,
}

impl SoftIronEstimator {
    /// The state before [`Self::new`], every byte zero.
    pub(crate) const fn idle() -> Self {
        Self {
            config: SoftIronConfig {
                prior_sigma: 0.0,
                min_turn_rad: 0.0,
                max_rate_rad_s: 0.0,
                max_motor_change: 0.0,
                correlation_s: 0.0,
                gate_sigmas: 0.0,
                apply_sigmas: 0.0,
            },
            restored_e: ZERO,
            applied: [0.0; E_DIM],
            x: [0.0; DIM],
            cov: [0.0; TRI],
            scatter: 0.0,
            rows: 0,
            skipped: 0,
            gated: 0,
        }
    }

    /// A fresh estimator: `W` the identity.
    pub fn new(config: SoftIronConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let mut est = Self::idle();
        est.config = config;
        Ok(est)
    }

    /// Warm start from a saved `W`, applied as it is from the first sample:
    /// its `a` and `xy` are the prior of the learned ones, the rest (the
    /// vertical entries, the scale) is kept. A `W` that is not
    /// [`SoftIron::is_valid`] is refused with [`Parameter::SoftIron`].
    pub fn restore(config: SoftIronConfig, w: SoftIron) -> Result<Self, ConfigError> {
        let mut est = Self::new(config)?;
        if !w.is_valid() {
            return Err(ConfigError {
                parameter: Parameter::SoftIron,
            });
        }
        // Exact: `v - 1` and back for diagonal entries in [0.5, 2].
        est.restored_e = SoftIron {
            xx: w.xx - 1.0,
            yy: w.yy - 1.0,
            zz: w.zz - 1.0,
            ..w
        };
        let p = est.prior();
        est.applied = p;
        est.x[0] = p[0];
        est.x[1] = p[1];
        Ok(est)
    }

    /// The configuration in use.
    pub fn config(&self) -> &SoftIronConfig {
        &self.config
    }

    /// The prior mean of `a` and `xy`: the restored calibration's.
    fn prior(&self) -> [f32; E_DIM] {
        let e = &self.restored_e;
        [0.5 * (e.xx - e.yy), e.xy]
    }

    /// The restored `W` with `a` and `xy` moved to `h`.
    fn with(&self, h: [f32; E_DIM]) -> SoftIron {
        let p = self.prior();
        let (da, dxy) = (h[0] - p[0], h[1] - p[1]);
        let e = self.restored_e;
        SoftIron {
            xx: 1.0 + e.xx + da,
            yy: 1.0 + e.yy - da,
            zz: 1.0 + e.zz,
            xy: e.xy + dxy,
            ..e
        }
    }

    /// The correction `W` applied.
    pub fn soft_iron(&self) -> SoftIron {
        self.with(self.applied)
    }

    /// `b + E (b - offset_g)`: the motor-compensated sample `b` corrected
    /// about the hard-iron offset applied now (see the module docs), body
    /// FRD, gauss. Plain arithmetic: validate the input first.
    pub fn corrected(&self, b: Vec3, offset_g: Vec3) -> Vec3 {
        let w = self.soft_iron();
        let d = b - offset_g;
        b + Vec3::new(
            (w.xx - 1.0) * d.x + w.xy * d.y + w.xz * d.z,
            w.xy * d.x + (w.yy - 1.0) * d.y + w.yz * d.z,
            w.xz * d.x + w.yz * d.y + (w.zz - 1.0) * d.z,
        )
    }

    /// The horizontal entries `(a, xy)` applied: all that moves in flight
    /// (what the pipeline compares with the saved calibration's).
    pub(crate) fn horizontal(&self) -> [f32; E_DIM] {
        self.applied
    }

    /// Flags and internal figures.
    pub fn status(&self) -> SoftIronStatus {
        SoftIronStatus {
            applied: self.soft_iron(),
            estimate: self.with([self.x[0], self.x[1]]),
            rows: self.rows.into(),
            skipped: self.skipped.into(),
            gated: self.gated.into(),
            scatter: (self.rows > 0).then_some(self.scatter),
        }
    }

    /// Learns from one kinematic pair (see the module docs): the fading,
    /// its three rows one after the other (a Kalman update each) and the
    /// shrunk correction, all at once (a few hundred instructions).
    /// Returns `false` when the pair was skipped (or the learner is off).
    pub fn learn(&mut self, pair: &KinematicPair) -> bool {
        let cfg = self.config;
        let f = pair.strength_g;
        let turn = &pair.turn;
        let finite = pair.field_g.is_finite()
            && pair.earlier_g.is_finite()
            && turn.iter().flatten().all(|v| math::is_finite(*v))
            && [
                pair.noise_var_g2,
                pair.angle2,
                pair.span_s,
                pair.rate_rad_s,
                pair.motor_change_g,
            ]
            .iter()
            .all(|v| math::is_finite(*v));
        if cfg.prior_sigma <= 0.0 || !(finite && f > 0.0 && math::is_finite(f)) {
            return false;
        }
        if pair.angle2 < cfg.min_turn_rad * cfg.min_turn_rad
            || pair.rate_rad_s > cfg.max_rate_rad_s
            || pair.motor_change_g > cfg.max_motor_change * f
            || pair.span_s.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater)
        {
            self.skipped = self.skipped.saturating_add(1);
            return false;
        }
        let before = *self;
        if self.cov[0] == 0.0 {
            self.start(f);
        }
        self.fade(f, pair.span_s);
        let (ck, ca) = (pair.field_g, pair.earlier_g);
        let t = |v: Vec3| {
            let r = |i: usize| {
                let row = turn.get(i).copied().unwrap_or([0.0; 3]);
                row[0] * v.x + row[1] * v.y + row[2] * v.z
            };
            Vec3::new(r(0), r(1), r(2))
        };
        // Column j on p_j: B_j c_k - T B_j c_a, with B_a = diag(1, -1, 0)
        // and B_xy the x-y swap; then the nuisance offset's, -(I - T) e_x
        // and -(I - T) e_y.
        let ex = Vec3::new(1.0, 0.0, 0.0);
        let ey = Vec3::new(0.0, 1.0, 0.0);
        let cols = [
            Vec3::new(ck.x, -ck.y, 0.0) - t(Vec3::new(ca.x, -ca.y, 0.0)),
            Vec3::new(ck.y, ck.x, 0.0) - t(Vec3::new(ca.y, ca.x, 0.0)),
            t(ex) - ex,
            t(ey) - ey,
        ];
        let y = t(ca) - ck;
        let floor = math::max(pair.noise_var_g2, 1e-12 * f * f);
        let var = floor * math::max(self.scatter, 1.0);
        let gate = cfg.gate_sigmas * cfg.gate_sigmas * var;
        let share = if cfg.correlation_s > 0.0 {
            math::min(pair.span_s / cfg.correlation_s, 1.0)
        } else {
            1.0
        };
        // A row counting for `share` of independent evidence: its noise
        // variance over the share.
        let r = var / share;
        let mut sample = 0.0;
        let axis = |v: Vec3, i: usize| match i {
            0 => v.x,
            1 => v.y,
            _ => v.z,
        };
        for i in 0..3 {
            let a: [f32; DIM] = core::array::from_fn(|j| axis(cols[j], i));
            // The rows were taken under the applied `p`: they measure the
            // change from it.
            let mut dx = self.x;
            for (d, p) in dx.iter_mut().zip(&self.applied) {
                *d -= p;
            }
            let nu = axis(y, i) - dot(&a, &dx);
            let nu2 = nu * nu;
            sample += math::min(nu2, gate) / (3.0 * floor);
            if nu2 > gate {
                self.gated = self.gated.saturating_add(1);
                continue;
            }
            self.update(&a, r, nu);
        }
        self.scatter = if self.rows == 0 {
            1.0
        } else {
            let rate = if sample > self.scatter { 10.0 } else { 1.0 };
            let k = math::min(rate * pair.span_s / RESIDUAL_TAU_S, 1.0);
            self.scatter + k * (sample - self.scatter)
        };
        if !(self.x.iter().chain(&self.cov).all(|v| math::is_finite(*v))) {
            *self = before;
            return false;
        }
        self.rows = self.rows.saturating_add(1);
        self.apply();
        true
    }

    /// The prior's variance on unknown `i` (the nuisance's scale is the
    /// field's).
    fn prior_var(&self, i: usize, f: f32) -> f32 {
        let sigma = if i < E_DIM {
            self.config.prior_sigma
        } else {
            OFFSET_PRIOR_SIGMA * f
        };
        sigma * sigma
    }

    /// The prior's covariance, at the first pair.
    fn start(&mut self, f: f32) {
        for i in 0..DIM {
            let v = self.prior_var(i, f);
            if let Some(c) = self.cov.get_mut(tri(i, i)) {
                *c = v;
            }
        }
    }

    /// Old information fades back to the prior, `E`'s over
    /// [`MEMORY_S`], the nuisance offset's over [`OFFSET_MEMORY_S`], as in
    /// information form (`I <- k I + (1 - k) I0`, `k` the share kept): each
    /// variance is divided by `g = k + (1 - k) var / var0`, the covariances
    /// by the root of both `g`s (which keeps it positive definite), and the
    /// estimate moves `(1 - k) var / var0` of the way to the prior mean.
    fn fade(&mut self, f: f32, span_s: f32) {
        let keep_e = 1.0 - math::min(span_s / MEMORY_S, 1.0);
        let keep_o = 1.0 - math::min(span_s / OFFSET_MEMORY_S, 1.0);
        let mut root = [1.0; DIM];
        for (i, r) in root.iter_mut().enumerate() {
            let k = if i < E_DIM { keep_e } else { keep_o };
            let p = self.prior_var(i, f);
            let Some(v) = self.cov.get_mut(tri(i, i)) else {
                continue;
            };
            let pull = (1.0 - k) * math::min(*v / p, 1.0);
            let g = k + pull;
            *v /= g;
            *r = math::sqrt(1.0 / g);
            let mean = self.prior().get(i).copied();
            if let Some(x) = self.x.get_mut(i) {
                *x += pull * (mean.unwrap_or(0.0) - *x);
            }
        }
        for i in 1..DIM {
            for j in 0..i {
                if let Some(v) = self.cov.get_mut(tri(i, j)) {
                    *v *= root[i] * root[j];
                }
            }
        }
    }

    /// The Kalman update by row `a` with noise variance `r` and innovation
    /// `nu`.
    fn update(&mut self, a: &[f32; DIM], r: f32, nu: f32) {
        let at = |c: &[f32; TRI], i: usize, j: usize| {
            let (i, j) = if j <= i { (i, j) } else { (j, i) };
            c.get(tri(i, j)).copied().unwrap_or(0.0)
        };
        let ca: [f32; DIM] =
            core::array::from_fn(|i| (0..DIM).map(|j| at(&self.cov, i, j) * a[j]).sum());
        let s = dot(a, &ca) + r;
        if s.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
            return;
        }
        let inv = 1.0 / s;
        for (i, &ci) in ca.iter().enumerate() {
            let ki = ci * inv;
            for (j, &cj) in ca.iter().enumerate().take(i + 1) {
                if let Some(v) = self.cov.get_mut(tri(i, j)) {
                    *v -= ki * cj;
                }
            }
            if let Some(x) = self.x.get_mut(i) {
                *x += ki * nu;
            }
        }
    }

    /// The applied correction: the prior plus the estimated change, per
    /// entry shrunk by the evidence.
    fn apply(&mut self) {
        let n = self.config.apply_sigmas;
        let prior_var = self.config.prior_sigma * self.config.prior_sigma;
        let mut applied = self.prior();
        for (j, a) in applied.iter_mut().enumerate() {
            let (Some(&xj), Some(&vj)) = (self.x.get(j), self.cov.get(tri(j, j))) else {
                continue;
            };
            let change = xj - *a;
            let v2 = change * change;
            let ns2 = n * n * vj;
            // The share of the prior's variance the data removed, and the
            // n-sigma rule of the hard-iron offset.
            let shown = math::max(1.0 - vj / prior_var, 0.0);
            let kept = if v2 > ns2 { 1.0 - ns2 / v2 } else { 0.0 };
            *a += change * shown * kept;
        }
        if self.with(applied).is_valid() {
            self.applied = applied;
        }
    }
}

/// Index of entry `(i, j)`, `j <= i`, of a packed lower triangle.
const fn tri(i: usize, j: usize) -> usize {
    i * (i + 1) / 2 + j
}

fn dot(a: &[f32; DIM], b: &[f32; DIM]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A yaw by `psi` as the pair's `T` (a navigation-fixed vector's body
    /// axes before the turn to those after it).
    fn yaw(psi: f32) -> [[f32; 3]; 3] {
        let (s, c) = (libm::sinf(psi), libm::cosf(psi));
        [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]
    }

    fn mat_vec(t: &[[f32; 3]; 3], v: Vec3) -> Vec3 {
        let r = |i: usize| t[i][0] * v.x + t[i][1] * v.y + t[i][2] * v.z;
        Vec3::new(r(0), r(1), r(2))
    }

    /// A pair of the field `h_a` yawed by `psi`, read through `w_true^-1`
    /// and corrected by `applied`, as the pipeline hands it over.
    fn pair(h_a: Vec3, psi: f32, w_true: &SoftIron, applied: &SoftIron) -> KinematicPair {
        let t = yaw(psi);
        let h_k = mat_vec(&t, h_a);
        // The compass reads `A h` with `A = W^-1`; to first order `(2I - W)`.
        let read = |h: Vec3| applied.apply(h * 2.0 - w_true.apply(h));
        KinematicPair {
            field_g: read(h_k),
            earlier_g: read(h_a),
            turn: t,
            noise_var_g2: 1e-6,
            angle2: psi * psi,
            span_s: 1.0,
            rate_rad_s: psi.abs(),
            motor_change_g: 0.0,
            strength_g: 0.5,
        }
    }

    #[test]
    fn config_is_validated() {
        assert!(SoftIronConfig::DEFAULT.validate().is_ok());
        let bad = SoftIronConfig {
            gate_sigmas: f32::NAN,
            ..SoftIronConfig::DEFAULT
        };
        assert_eq!(
            SoftIronEstimator::new(bad).err().map(|e| e.parameter),
            Some(Parameter::SoftIronGateSigmas)
        );
    }

    #[test]
    fn level_yaw_turns_learn_the_horizontal_block_alone() {
        let truth = SoftIron {
            xx: 1.04,
            yy: 0.96,
            zz: 1.0,
            xy: 0.02,
            xz: 0.03,
            yz: -0.03,
        };
        let mut est = SoftIronEstimator::new(SoftIronConfig::DEFAULT).unwrap();
        for k in 0..600 {
            let psi0 = k as f32 * 0.5;
            let h_a = Vec3::new(0.25 * libm::cosf(psi0), -0.25 * libm::sinf(psi0), 0.43);
            est.learn(&pair(h_a, 0.5, &truth, &est.soft_iron()));
        }
        let w = est.soft_iron();
        // The horizontal anisotropy `a` and `xy` to a fifth of the truth.
        let a = 0.5 * (w.xx - w.yy);
        assert!((a - 0.04).abs() < 0.008, "{w:?}");
        assert!((w.xy - 0.02).abs() < 0.004, "{w:?}");
        // The vertical entries stay at the prior without a roll or pitch.
        assert_eq!((w.xz, w.yz), (0.0, 0.0), "{w:?}");
        assert!((w.zz - 1.0).abs() < 1e-6, "{w:?}");
    }

    #[test]
    fn small_turns_and_bad_pairs_move_nothing() {
        let truth = SoftIron {
            xx: 1.05,
            yy: 0.95,
            ..SoftIron::IDENTITY
        };
        let mut est = SoftIronEstimator::new(SoftIronConfig::DEFAULT).unwrap();
        let before = est;
        let h_a = Vec3::new(0.25, 0.0, 0.43);
        for _ in 0..100 {
            assert!(!est.learn(&pair(h_a, 0.1, &truth, &SoftIron::IDENTITY)));
        }
        let mut bad = pair(h_a, 0.5, &truth, &SoftIron::IDENTITY);
        bad.field_g.x = f32::NAN;
        assert!(!est.learn(&bad));
        bad = pair(h_a, 0.5, &truth, &SoftIron::IDENTITY);
        bad.strength_g = 0.0;
        assert!(!est.learn(&bad));
        assert_eq!(est.soft_iron(), before.soft_iron());
        assert_eq!(est.x, before.x);
        assert_eq!(est.cov, before.cov);
    }

    #[test]
    fn restore_refuses_what_is_not_soft_iron() {
        let cfg = SoftIronConfig::DEFAULT;
        let nan = SoftIron {
            xy: f32::NAN,
            ..SoftIron::IDENTITY
        };
        assert_eq!(
            SoftIronEstimator::restore(cfg, nan)
                .err()
                .map(|e| e.parameter),
            Some(Parameter::SoftIron)
        );
        let big = SoftIron {
            xx: 1.5,
            ..SoftIron::IDENTITY
        };
        assert!(SoftIronEstimator::restore(cfg, big).is_err());
        let ok = SoftIron {
            xx: 1.02,
            yy: 0.98,
            ..SoftIron::IDENTITY
        };
        let est = SoftIronEstimator::restore(cfg, ok).unwrap();
        assert!((est.soft_iron().xx - 1.02).abs() < 1e-6);
    }

    #[test]
    fn state_is_small() {
        let size = core::mem::size_of::<SoftIronEstimator>();
        // The configuration (28), the restored `W` (24), what is applied
        // (8), the estimate (16), the packed 4x4 covariance (40), the
        // scatter (4) and three 16-bit counters (8 with padding).
        assert!(size <= 128, "{size} bytes");
    }
}
