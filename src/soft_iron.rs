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
//! linear in `p` (through `dE = sum_j (p_j - p0_j) B_j`, `B_j` the five
//! basis matrices above) and in `e`. The horizontal part of `e` is a second
//! set of unknowns, a nuisance learned here and never applied (its memory
//! is [`OFFSET_MEMORY_S`], as the hard-iron stage moves it): without it a
//! part-turn's offset error, which the rows show as `(I - T) e`, would be
//! read as soft iron. The vertical part is not an unknown: a yaw turn does
//! not show it (`(I - T) e_z = 0`), and a roll or pitch shows it together
//! with the vertical entries, which such rows weigh down (below).
//!
//! # What is observable
//!
//! - **Yaw turns** show the horizontal anisotropy, `a` and `xy`: they turn
//!   the horizontal field through the body's axes and compare its lengths
//!   on them. `E` commutes with a yaw when it is isotropic in the
//!   horizontal plane, so `z` stays unseen. A level yaw turn also shows `xz`
//!   and `yz` on the z axis (the vertical reading following the horizontal
//!   field), but exactly as a compass tilted on its mount or an AHRS tilt
//!   error does: rows without a roll or a pitch of [`SoftIronConfig::min_tilt_rad`]
//!   leave the vertical entries `xz`, `yz`, `z` out, and they stay at their
//!   prior.
//! - **Rolls and pitches** show the vertical entries, but a multirotor
//!   rolls and pitches by thrusting its motors unevenly, and their
//!   differential field changes with exactly those rotations: the rows carry
//!   the hard-iron stage's allowance for it
//!   ([`crate::hard_iron::TILT_TURN_ERROR`], 30 % of the field per radian),
//!   so the vertical entries move only after many of them.
//! - **No turn, no rows**: pairs that turned less than
//!   [`SoftIronConfig::min_turn_rad`] are skipped (their rows are all noise
//!   and the gyro's errors), so a take-off and a hover at one heading move
//!   nothing. So are pairs with a rate above
//!   [`SoftIronConfig::max_rate_rad_s`] (a compass's lag and the motors'
//!   yaw torque) and with a change of the collective motor field above
//!   [`SoftIronConfig::max_motor_change`] of `|B|`.
//!
//! # The estimate, and what is applied
//!
//! A Bayesian least squares in information form (seven unknowns, the lower
//! triangle packed): the prior is `E = 0` (or the restored calibration's)
//! with 1-sigma [`SoftIronConfig::prior_sigma`] per entry of `p`, and the
//! nuisance offset 0 with 1-sigma 0.1 `|B|`. Each row's noise is the pair's
//! own (sensor, motor misfit, gyro bias, delay, roll and pitch) times a
//! learned multiple of at least one (Mehra's estimate from the innovations),
//! and counts for at most [`SoftIronConfig::correlation_s`] of independent
//! evidence; an axis whose innovation exceeds
//! [`SoftIronConfig::gate_sigmas`] is left out (its share still widens the
//! learned scatter). Old information fades back to the prior over
//! [`SoftIronConfig::memory_s`].
//!
//! Applied is the prior plus the estimated change, per entry of `p`, shrunk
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
//! second in turns), two calls of [`SoftIronEstimator::advance`] on ticks
//! where the hard-iron stage has nothing to do: the fading and the row, then
//! the factorisation, the step, the covariance's diagonal and the shrinkage
//! (`docs/cost.md`). Plain `Copy` data.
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

/// Unknowns: the five of `p`, then the nuisance offset's x and y.
const DIM: usize = 7;
/// Unknowns of `E`.
const E_DIM: usize = 5;
/// Entries of the packed lower triangle.
const TRI: usize = DIM * (DIM + 1) / 2;

/// Time over which the nuisance offset's information fades, s: the
/// hard-iron stage moves the offset error it stands for.
pub const OFFSET_MEMORY_S: f32 = 20.0;

/// 1-sigma of the nuisance offset before any data, relative to `|B|`.
const OFFSET_PRIOR_SIGMA: f32 = 0.1;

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

    /// `p = (a, xy, xz, yz, z)` of `W`'s trace-free part (its scale, the
    /// mean of the diagonal, is taken out: it does not matter to a heading).
    fn params(&self) -> [f32; E_DIM] {
        let mean = (self.xx + self.yy + self.zz) * (1.0 / 3.0);
        let z = self.zz - mean;
        [0.5 * (self.xx - self.yy), self.xy, self.xz, self.yz, z]
    }

    /// `I + E(p)`.
    fn from_params(p: &[f32; E_DIM]) -> Self {
        let [a, xy, xz, yz, z] = *p;
        Self {
            xx: 1.0 + a - 0.5 * z,
            yy: 1.0 - a - 0.5 * z,
            zz: 1.0 + z,
            xy,
            xz,
            yz,
        }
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
    /// Roll-and-pitch turn a pair needs before it learns the vertical
    /// entries `xz`, `yz`, `z`, rad, in [0, 3]. Default 0.1.
    pub min_tilt_rad: f32,
    /// Time over which what the model does not explain stays correlated, s,
    /// in [0, 600]. Default 2: a turn's errors (the motors' yaw torque, the
    /// compass's lag) last a good part of it. At 5 s the rich simulated
    /// flights of `tests/soft_iron.rs` kept 53 % of the horizontal
    /// anisotropy's error (median of five), at 2 s 34 %.
    pub correlation_s: f32,
    /// Time constant of the learned scatter, s, in [1, 3600]. Default 60.
    pub residual_tau_s: f32,
    /// Time over which old information fades back to the prior, s, in
    /// [10, 1e6]. Default 36000: soft iron is as static as hard iron.
    pub memory_s: f32,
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
        min_tilt_rad: 0.1,
        correlation_s: 2.0,
        residual_tau_s: 60.0,
        memory_s: 36000.0,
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
        check_range(Parameter::SoftIronMinTiltRad, self.min_tilt_rad, 0.0, 3.0)?;
        check_range(
            Parameter::SoftIronCorrelationS,
            self.correlation_s,
            0.0,
            600.0,
        )?;
        check_range(
            Parameter::SoftIronResidualTauS,
            self.residual_tau_s,
            1.0,
            3600.0,
        )?;
        check_range(Parameter::SoftIronMemoryS, self.memory_s, 10.0, 1e6)?;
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

/// What the next [`SoftIronEstimator::advance`] does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pending {
    Idle,
    /// Rows are in: factorise.
    Factor,
    /// Factorised (`factor`): the step.
    Step,
    /// Stepped: the covariance's diagonal, and apply.
    Solve,
}

/// The in-flight soft-iron estimator (see the module docs).
///
/// Plain `Copy` data: it can be saved, compared or swapped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftIronEstimator {
    config: SoftIronConfig,
    /// Prior mean of `p` (the restored calibration's, or zero).
    prior: [f32; E_DIM],
    /// Information, prior included, lower triangle packed by rows; all
    /// zeros until the first pair (which sets the prior).
    info: [f32; TRI],
    /// Estimate: `p`, then the nuisance offset, gauss.
    x: [f32; DIM],
    /// What the rows since the last solve add to `e - L x` (zero at the
    /// solution; see [`crate::hard_iron`]'s solve for why not `e` itself).
    rhs: [f32; DIM],
    /// The information's Cholesky factor between the solve's two calls.
    factor: [f32; TRI],
    /// `p` applied.
    applied: [f32; E_DIM],
    /// `W` applied.
    w: SoftIron,
    /// Learned multiple of the noise floor; negative before the first row.
    scatter: f32,
    rows: u32,
    skipped: u32,
    gated: u32,
    pending: Pending,
}

impl SoftIronEstimator {
    /// The state before [`Self::new`], every byte zero but the identity.
    pub(crate) const fn idle() -> Self {
        Self {
            config: SoftIronConfig {
                prior_sigma: 0.0,
                min_turn_rad: 0.0,
                max_rate_rad_s: 0.0,
                max_motor_change: 0.0,
                min_tilt_rad: 0.0,
                correlation_s: 0.0,
                residual_tau_s: 0.0,
                memory_s: 0.0,
                gate_sigmas: 0.0,
                apply_sigmas: 0.0,
            },
            prior: [0.0; E_DIM],
            info: [0.0; TRI],
            x: [0.0; DIM],
            rhs: [0.0; DIM],
            factor: [0.0; TRI],
            applied: [0.0; E_DIM],
            w: SoftIron::IDENTITY,
            scatter: -1.0,
            rows: 0,
            skipped: 0,
            gated: 0,
            pending: Pending::Idle,
        }
    }

    /// A fresh estimator: `W` the identity.
    pub fn new(config: SoftIronConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let mut est = Self::idle();
        est.config = config;
        Ok(est)
    }

    /// Warm start from a saved `W`, applied as it is from the first sample;
    /// its trace-free part is the prior (the scale does not matter to a
    /// heading, and the first solve drops it; `W`s this estimator saves
    /// have none). A `W` that is not [`SoftIron::is_valid`] is refused with
    /// [`Parameter::SoftIron`].
    pub fn restore(config: SoftIronConfig, w: SoftIron) -> Result<Self, ConfigError> {
        let mut est = Self::new(config)?;
        if !w.is_valid() {
            return Err(ConfigError {
                parameter: Parameter::SoftIron,
            });
        }
        let p = w.params();
        est.prior = p;
        est.applied = p;
        est.x[..E_DIM].copy_from_slice(&p);
        est.w = w;
        Ok(est)
    }

    /// The configuration in use.
    pub fn config(&self) -> &SoftIronConfig {
        &self.config
    }

    /// The correction `W` applied.
    pub fn soft_iron(&self) -> SoftIron {
        self.w
    }

    /// `b + E (b - offset_g)`: the motor-compensated sample `b` corrected
    /// about the hard-iron offset applied now (see the module docs), body
    /// FRD, gauss. Plain arithmetic: validate the input first.
    pub fn corrected(&self, b: Vec3, offset_g: Vec3) -> Vec3 {
        let w = &self.w;
        let d = b - offset_g;
        b + Vec3::new(
            (w.xx - 1.0) * d.x + w.xy * d.y + w.xz * d.z,
            w.xy * d.x + (w.yy - 1.0) * d.y + w.yz * d.z,
            w.xz * d.x + w.yz * d.y + (w.zz - 1.0) * d.z,
        )
    }

    /// A solve is waiting for [`Self::advance`].
    pub fn is_busy(&self) -> bool {
        self.pending != Pending::Idle
    }

    /// Flags and internal figures.
    pub fn status(&self) -> SoftIronStatus {
        let mut p = [0.0; E_DIM];
        p.copy_from_slice(&self.x[..E_DIM]);
        SoftIronStatus {
            applied: self.w,
            estimate: SoftIron::from_params(&p),
            rows: self.rows,
            skipped: self.skipped,
            gated: self.gated,
            scatter: (self.scatter >= 0.0).then_some(self.scatter),
        }
    }

    /// Learns from one kinematic pair (see the module docs): the fading and
    /// its three rows; the solve waits for the next [`Self::advance`].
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
                pair.tilt2,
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
        if self.info[0] == 0.0 {
            self.start(f);
        }
        self.fade(f, pair.span_s);
        let vertical = pair.tilt2 >= cfg.min_tilt_rad * cfg.min_tilt_rad;
        let (ck, ca) = (pair.field_g, pair.earlier_g);
        let t = |v: Vec3| {
            let r = |i: usize| {
                let row = turn.get(i).copied().unwrap_or([0.0; 3]);
                row[0] * v.x + row[1] * v.y + row[2] * v.z
            };
            Vec3::new(r(0), r(1), r(2))
        };
        // Column j on p_j: B_j c_k - T B_j c_a; then the nuisance offset's,
        // -(I - T) e_x and -(I - T) e_y.
        let basis = |j: usize, c: Vec3| match j {
            0 => Vec3::new(c.x, -c.y, 0.0),
            1 => Vec3::new(c.y, c.x, 0.0),
            2 => Vec3::new(c.z, 0.0, c.x),
            3 => Vec3::new(0.0, c.z, c.y),
            _ => Vec3::new(-0.5 * c.x, -0.5 * c.y, c.z),
        };
        let mut cols = [Vec3::ZERO; DIM];
        for (j, col) in cols.iter_mut().enumerate().take(E_DIM) {
            if j < 2 || vertical {
                *col = basis(j, ck) - t(basis(j, ca));
            }
        }
        let ex = Vec3::new(1.0, 0.0, 0.0);
        let ey = Vec3::new(0.0, 1.0, 0.0);
        cols[E_DIM] = t(ex) - ex;
        cols[E_DIM + 1] = t(ey) - ey;
        let y = t(ca) - ck;
        // The rows were taken under the applied `p`: they measure the change
        // from it.
        let mut dx = self.x;
        for (d, a) in dx.iter_mut().zip(&self.applied) {
            *d -= a;
        }
        let floor = math::max(pair.noise_var_g2, 1e-12 * f * f);
        let var = floor * math::max(self.scatter, 1.0);
        let gate = cfg.gate_sigmas * cfg.gate_sigmas * var;
        let share = if cfg.correlation_s > 0.0 {
            math::min(pair.span_s / cfg.correlation_s, 1.0)
        } else {
            1.0
        };
        let w = share / var;
        let mut sample = 0.0;
        let axis = |v: Vec3, i: usize| match i {
            0 => v.x,
            1 => v.y,
            _ => v.z,
        };
        for i in 0..3 {
            let a: [f32; DIM] = core::array::from_fn(|j| axis(cols[j], i));
            let nu = axis(y, i) - dot(&a, &dx);
            let nu2 = nu * nu;
            sample += math::min(nu2, gate) / (3.0 * floor);
            if nu2 > gate {
                self.gated = self.gated.saturating_add(1);
                continue;
            }
            self.add_row(&a, w, nu);
        }
        self.scatter = if self.scatter < 0.0 {
            1.0
        } else {
            let rate = if sample > self.scatter { 10.0 } else { 1.0 };
            let k = math::min(rate * pair.span_s / cfg.residual_tau_s, 1.0);
            self.scatter + k * (sample - self.scatter)
        };
        self.rows = self.rows.saturating_add(1);
        self.pending = Pending::Factor;
        true
    }

    /// Does the next part of the waiting solve, if any: the factorisation,
    /// then the step, the covariance's diagonal and the shrunk correction.
    /// Returns `true` when a solve completed.
    pub fn advance(&mut self) -> bool {
        match self.pending {
            Pending::Idle => false,
            Pending::Factor => {
                match cholesky(&self.info) {
                    Some(l) => {
                        self.factor = l;
                        self.pending = Pending::Step;
                    }
                    // Not positive definite (it cannot be, with a positive
                    // prior): the rows since the last solve are dropped.
                    None => {
                        self.rhs = [0.0; DIM];
                        self.pending = Pending::Idle;
                    }
                }
                false
            }
            Pending::Step => {
                let step = solve_factored(&self.factor, &self.rhs);
                self.rhs = step;
                self.pending = Pending::Solve;
                false
            }
            Pending::Solve => {
                self.pending = Pending::Idle;
                self.solve();
                true
            }
        }
    }

    /// The prior's information, at the first pair (the nuisance's scale is
    /// the field's).
    fn start(&mut self, f: f32) {
        let s = self.config.prior_sigma;
        let so = OFFSET_PRIOR_SIGMA * f;
        for i in 0..DIM {
            let sigma = if i < E_DIM { s } else { so };
            if let Some(v) = self.info.get_mut(tri(i, i)) {
                *v = 1.0 / (sigma * sigma);
            }
        }
    }

    /// The prior's information on unknown `i`.
    fn prior_info(&self, i: usize, f: f32) -> f32 {
        let sigma = if i < E_DIM {
            self.config.prior_sigma
        } else {
            OFFSET_PRIOR_SIGMA * f
        };
        1.0 / (sigma * sigma)
    }

    /// Old information fades back to the prior: `E`'s over
    /// [`SoftIronConfig::memory_s`], the nuisance offset's over
    /// [`OFFSET_MEMORY_S`].
    fn fade(&mut self, f: f32, span_s: f32) {
        let keep_e = 1.0 - math::min(span_s / self.config.memory_s, 1.0);
        let keep_o = 1.0 - math::min(span_s / OFFSET_MEMORY_S, 1.0);
        // One root for the entries between `E` and the nuisance.
        let keep_eo = math::sqrt(keep_e * keep_o);
        let keep = |i: usize| if i < E_DIM { keep_e } else { keep_o };
        for i in 0..DIM {
            for j in 0..=i {
                let k = match (i < E_DIM, j < E_DIM) {
                    (true, true) => keep_e,
                    (false, false) => keep_o,
                    _ => keep_eo,
                };
                let k = if i == j { keep(i) } else { k };
                let p = self.prior_info(i, f);
                let Some(v) = self.info.get_mut(tri(i, j)) else {
                    continue;
                };
                if i == j {
                    *v = p + (*v - p) * k;
                    let mean = self.prior.get(i).copied().unwrap_or(0.0);
                    let x = self.x.get(i).copied().unwrap_or(0.0);
                    if let Some(r) = self.rhs.get_mut(i) {
                        *r += (1.0 - k) * p * (mean - x);
                    }
                } else {
                    *v *= k;
                }
            }
        }
    }

    /// Adds row `a` with weight `w` and innovation `nu`.
    fn add_row(&mut self, a: &[f32; DIM], w: f32, nu: f32) {
        for (i, &ai) in a.iter().enumerate() {
            if ai == 0.0 {
                continue;
            }
            let wa = w * ai;
            for (j, &aj) in a.iter().enumerate().take(i + 1) {
                if let Some(v) = self.info.get_mut(tri(i, j)) {
                    *v += wa * aj;
                }
            }
            if let Some(r) = self.rhs.get_mut(i) {
                *r += wa * nu;
            }
        }
    }

    /// The step from the information's Cholesky factor, the diagonal of its
    /// inverse, then the applied correction.
    fn solve(&mut self) {
        // `rhs` holds the step ([`Pending::Step`]).
        let step = self.rhs;
        let var = inverse_diagonal(&self.factor);
        let mut x = self.x;
        for (v, s) in x.iter_mut().zip(&step) {
            *v += s;
        }
        if !(x.iter().chain(&var).all(|v| math::is_finite(*v))) {
            self.rhs = [0.0; DIM];
            return;
        }
        self.x = x;
        self.rhs = [0.0; DIM];
        let n = self.config.apply_sigmas;
        let prior_var = self.config.prior_sigma * self.config.prior_sigma;
        let mut applied = self.prior;
        for (j, a) in applied.iter_mut().enumerate() {
            let (Some(&xj), Some(&vj)) = (self.x.get(j), var.get(j)) else {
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
        let w = SoftIron::from_params(&applied);
        if w.is_valid() {
            self.applied = applied;
            self.w = w;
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

/// The lower Cholesky factor of the packed symmetric `a`; `None` when it is
/// not positive definite.
fn cholesky(a: &[f32; TRI]) -> Option<[f32; TRI]> {
    let mut l = [0.0; TRI];
    for i in 0..DIM {
        for j in 0..=i {
            let mut s = a.get(tri(i, j)).copied().unwrap_or(0.0);
            for k in 0..j {
                s -= l.get(tri(i, k)).copied().unwrap_or(0.0)
                    * l.get(tri(j, k)).copied().unwrap_or(0.0);
            }
            let v = if i == j {
                if s.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
                    return None;
                }
                math::sqrt(s)
            } else {
                s / l.get(tri(j, j)).copied().unwrap_or(1.0)
            };
            if let Some(e) = l.get_mut(tri(i, j)) {
                *e = v;
            }
        }
    }
    Some(l)
}

/// `x` with `L L^T x = b`.
fn solve_factored(l: &[f32; TRI], b: &[f32; DIM]) -> [f32; DIM] {
    let at = |i: usize, j: usize| l.get(tri(i, j)).copied().unwrap_or(1.0);
    let mut y = *b;
    for i in 0..DIM {
        let mut s = y.get(i).copied().unwrap_or(0.0);
        for k in 0..i {
            s -= at(i, k) * y.get(k).copied().unwrap_or(0.0);
        }
        if let Some(v) = y.get_mut(i) {
            *v = s / at(i, i);
        }
    }
    for i in (0..DIM).rev() {
        let mut s = y.get(i).copied().unwrap_or(0.0);
        for k in i + 1..DIM {
            s -= at(k, i) * y.get(k).copied().unwrap_or(0.0);
        }
        if let Some(v) = y.get_mut(i) {
            *v = s / at(i, i);
        }
    }
    y
}

/// The diagonal of `(L L^T)^-1`, from the columns of `L^-1`: entry `i` is
/// `sum_k (L^-1)_{k,i}^2`.
fn inverse_diagonal(l: &[f32; TRI]) -> [f32; DIM] {
    let at = |i: usize, j: usize| l.get(tri(i, j)).copied().unwrap_or(1.0);
    // `L^-1`, lower triangular, packed.
    let mut inv = [0.0; TRI];
    for j in 0..DIM {
        for i in j..DIM {
            let mut s = if i == j { 1.0 } else { 0.0 };
            for k in j..i {
                s -= at(i, k) * inv.get(tri(k, j)).copied().unwrap_or(0.0);
            }
            if let Some(v) = inv.get_mut(tri(i, j)) {
                *v = s / at(i, i);
            }
        }
    }
    core::array::from_fn(|i| {
        (i..DIM)
            .map(|k| {
                let v = inv.get(tri(k, i)).copied().unwrap_or(0.0);
                v * v
            })
            .sum()
    })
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
            tilt2: 0.0,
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
    fn params_round_trip_without_the_scale() {
        let w = SoftIron {
            xx: 1.04,
            yy: 0.97,
            zz: 1.01,
            xy: 0.02,
            xz: -0.01,
            yz: 0.03,
        };
        let back = SoftIron::from_params(&w.params());
        let mean = (w.xx + w.yy + w.zz) / 3.0;
        assert!((back.xx - (w.xx - mean + 1.0)).abs() < 1e-6);
        assert!((back.yy - (w.yy - mean + 1.0)).abs() < 1e-6);
        assert!((back.zz - (w.zz - mean + 1.0)).abs() < 1e-6);
        assert_eq!((back.xy, back.xz, back.yz), (w.xy, w.xz, w.yz));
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
            while est.is_busy() {
                est.advance();
            }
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
        assert_eq!(est.info, before.info);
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
        // The packed 7x7 information and its factor, the estimate, the step
        // waiting for the solve, the prior and what is applied, and the
        // configuration.
        assert!(size <= 404, "{size} bytes");
    }
}
