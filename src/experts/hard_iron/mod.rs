//! In-flight hard-iron estimator (paper eq. 14–19), as a Bayesian linear
//! least-squares problem that moves only as far as its evidence supports.
//!
//! # Model
//!
//! After the motor interference has been removed ([`crate::motor`]) the
//! compass reads, in body FRD and gauss,
//!
//! ```text
//! b = R^T B' + s + n
//! ```
//!
//! with `R` the body-to-NED rotation ([`crate::frame`]), `B'` the constant
//! navigation-frame field *as this sensor sees it* (Earth, any constant NED
//! disturbance, and the sensor's own gain error), `s` the body-frame static
//! interference (hard iron plus the sensor's offset) and `n` what the model
//! does not explain: noise, soft iron, residual motor field, compass lag.
//!
//! # Where the parts are
//!
//! This file holds the estimator's state, its public interface and the
//! per-sample path (the input checks, the spike check, the block sums, the
//! solve's parts in turn). The rest sits with its own notes, in the source
//! (`cargo doc --document-private-items` renders them):
//!
//! - `config.rs`: [`HardIronConfig`], the tuning, its defaults and ranges;
//! - `rows.rs`: the two linear measurements per sample (the norm and the
//!   vertical row), the collective motor field in them, the kinematic rows
//!   from the gyro, and the honest noise that weighs every row;
//! - `solve.rs`: the prior, the information form and its fading, the
//!   re-centring on the flight's collective, the Cholesky solve in parts,
//!   the inclination constraint, and the shrunk correction that is applied;
//! - `calibration.rs`: a restored calibration, tested against the flight and
//!   kept or dropped.
//!
//! # What is observable
//!
//! - Yaw turns make `b` sweep a circle: the norm row gives `s_x`, `s_y`.
//! - Tilts change `d`: both rows give `s_z` (and `v`).
//! - In level flight `d . b = s_z + v`: only the sum is known. The World
//!   Magnetic Model ([`crate::earth_field`]) anchors it: the inclination `I`
//!   of `B'` is known (a ratio, so the sensor's gain does not matter),
//!   `v = |B'| sin I` with `|B'| = sqrt(k + |s|^2)`. That constraint is not
//!   linear, so it is added at solve time, linearised at the current
//!   estimate (two Gauss–Newton iterations), with the uncertainty
//!   `|B'| cos I * sigma_I`, `sigma_I` the model's own uncertainty and
//!   [`HardIronConfig::inclination_sigma_rad`] in quadrature.
//!
//! # Converged and settled
//!
//! `converged` means the horizontal offset is known
//! ([`HardIronConfig::converged_sigma`]): what the heading needs. The
//! vertical offset can stay unknown for a whole level flight without the
//! field model, and reaches the heading only through the tilt; with it the
//! field strength is unknown too (at a fixed vertical reading their errors
//! trade one for the other). [`HardIronEstimator::is_settled`] says that the
//! vertical offset is known as well: only then is the whole offset applied
//! and the corrected field's inclination a reference a disturbance check can
//! use. [`HardIronEstimator::expected_strength_g`] is the strength the
//! corrected field should have, with whatever part of the offset is still
//! held back.
//!
//! # Measured
//!
//! On the ten shared recorded flights, replayed with no ground calibration
//! (`cargo test --release --test real_logs -- --nocapture`), the figures are
//! in `docs/real-flights.md`; on the simulator, `cargo test --release --test hard_iron
//! -- --nocapture`.
//!
//! # Cost and size
//!
//! Per sample: the spike check (one square root) and the block sums; the
//! sample that ends a block ([`HardIronConfig::block_s`], 0.1 s) only
//! queues it. Its work then takes one part on each of the next
//! [`SOLVE_CALLS`] calls of [`HardIronEstimator::advance`] (the pipeline
//! calls it on the ticks between compass samples, or on every tick when
//! each brings one): the fading, the norm row (its weight, then its
//! entries) and the vertical row (rank-one updates of the lower triangle
//! of a 9x9 matrix), the kinematic row (its rotation and entries, its
//! innovations and weights, then its entries into the offset's and motor
//! field's 6x6 block: three parts), a Cholesky factorisation in four parts, the
//! solution's step, the factor's inverse in two parts, the constraint's two
//! steps and the shrinkage. On a Cortex-M4F no part costs more than about
//! 1300 instructions, so that none of them and a tick's other work cost
//! more than 1.5 compass samples (`docs/cost.md`). Plain `Copy` data, 1.4 KiB.
//!
//! # Robustness
//!
//! - Invalid input (a non-finite or zero field, a bad down vector, `dt_s`
//!   not in (0, [`MAX_DT_S`]]) is rejected before any state changes.
//! - A sample whose `|b - s|` jumps by more than
//!   [`HardIronConfig::spike_threshold`] of `|B'|` from the previous accepted
//!   one, both under the correction applied now, is rejected as a spike; a
//!   level that lasts [`HardIronConfig::spike_recovery_s`] is accepted as
//!   real. (Compared with the previous sample's norm as it was corrected
//!   then, the estimator's own steps counted: on recorded flight 112 the
//!   first turns moved the vertical offset by 0.05 G in a solve, a fifth of
//!   that compass's weak field, and 27 samples of a smooth field, 2.7 s, were
//!   rejected, the heading with them.)
//! - A solve whose result is not finite (it cannot be, with a positive
//!   prior, but the check is cheap) leaves the previous solution in place,
//!   with the prior's covariance (the factor is built over the old one):
//!   an estimate that claims too little rather than too much.

pub mod calibration;
mod config;
pub mod rows;
pub mod solve;

use crate::error::{ConfigError, Parameter};
use crate::frame::Vec3;
use crate::math;

pub use calibration::{RESTORED_GATE_CHI2, RESTORED_TEST_BLOCKS};
pub use config::HardIronConfig;
pub use rows::{
    COMPASS_DELAY_S, GYRO_BIAS_RAD_S, KINEMATIC_MIN_TURN_RAD, KINEMATIC_ROW_MAX_TURN_RAD,
    KINEMATIC_ROW_S, KinematicPair, MOTOR_SHAPE_ERROR, SCATTER_ATTACK, TILT_TURN_ERROR, TURN_ERROR,
};
pub use solve::{CONSTRAINT_GATE_SIGMAS, RECENTRE_STEP, REFERENCE_TAU_S};

use rows::{Anchor, Kinematic};
use solve::{FACTOR_PARTS, INVERT_PARTS};

/// Largest accepted tick interval, s. Anything longer is a gap, not a tick.
pub const MAX_DT_S: f32 = 1.0;

/// Largest accepted motor term `|h|` (a cubic of commands in [0, 1]).
pub const MAX_MOTOR_TERM: f32 = 10.0;

/// Number of unknowns: `s` (3), `m` (3), `k0`, `k1`, `v`.
const DIM: usize = 9;
/// Index of `m_x` in the solution.
const M: usize = 3;
/// Index of `k0`.
const K0: usize = 6;
/// Index of `k1`.
const K1: usize = 7;
/// Index of `v`.
const V: usize = 8;

/// What one [`HardIronEstimator::update`] did with its sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum HardIronUpdate {
    /// A block ended and the estimate was solved again.
    Learned,
    /// Accepted into the block being averaged (or the first sample).
    Idle,
    /// Accepted, learning held by the caller (`learn = false`).
    Frozen,
    /// `|b - s|` jumped by more than [`HardIronConfig::spike_threshold`]: ignored.
    RejectedSpike,
    /// Non-finite or zero field, bad down vector or bad `dt_s`: ignored,
    /// state unchanged.
    RejectedInvalid,
}

/// Flags and internal figures of the [`HardIronEstimator`], for logs and for
/// the caller's decisions.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct HardIronStatus {
    /// The horizontal axes of the estimate and the field strength are known
    /// to [`HardIronConfig::converged_sigma`] or better.
    pub converged: bool,
    /// 1-sigma of the offset on each body axis at the reference motor term
    /// (the flight's typical collective), gauss.
    pub sigma_g: Vec3,
    /// The estimated change of the offset at zero motor command from the
    /// prior before shrinking, gauss (the applied offset is
    /// [`HardIronEstimator::offset_g`]).
    pub estimate_g: Vec3,
    /// The collective motor field at motor term `h = 1` as applied, gauss
    /// ([`HardIronEstimator::motor_collective_g`]).
    pub motor_collective_g: Vec3,
    /// Its estimate before shrinking, gauss.
    pub motor_estimate_g: Vec3,
    /// 1-sigma of the motor field on each body axis, gauss.
    pub motor_sigma_g: Vec3,
    /// The reference motor term `h_ref` (see the module docs); `None`
    /// before the first block with motors running.
    pub motor_reference: Option<f32>,
    /// Kinematic rows learned from (saturating).
    pub kinematic_rows: u32,
    /// Learned scatter of a kinematic row's axis against its noise floor
    /// (1 where the floor explains it).
    pub kinematic_spread: Option<f32>,
    /// Learned scatter of `|b - s|` that the model does not explain,
    /// relative to `|B'|`; `None` before the first block.
    pub spread: Option<f32>,
    /// Learned 1-sigma of the vertical row, relative to `|B'|`.
    pub vertical_spread: Option<f32>,
    /// Solves done (saturating).
    pub updates: u32,
    /// Samples rejected as spikes (saturating).
    pub rejected_spikes: u32,
    /// Rows left out by the innovation gate (saturating).
    pub gated_rows: u32,
    /// The inclination prior of the World Magnetic Model is in use.
    pub inclination_prior: bool,
    /// The inclination prior was dropped: this flight's data contradict it
    /// by more than [`CONSTRAINT_GATE_SIGMAS`] (a model for the wrong place
    /// or date, or a local anomaly beyond its allowance).
    pub inclination_conflict: bool,
    /// The restored calibration was dropped: this flight's data contradict
    /// it beyond [`RESTORED_GATE_CHI2`] (a new payload, a moved mast, a
    /// calibration from another vehicle), and the offset is learned as from
    /// a cold start. Worth saving anew once converged.
    pub calibration_dropped: bool,
    /// The restored calibration was confirmed: this flight's data agree with
    /// it and know the horizontal offset at least as well as it does. Until
    /// then (or until it is dropped) [`HardIronEstimator::is_settled`] is
    /// `false`.
    pub calibration_confirmed: bool,
}

/// A block's solve still to do (see [`HardIronEstimator::advance`]). Its
/// data are in the estimator's fields (`block`, `solve`, `norm_weight`),
/// not here: a payload in the enum was copied out, unaligned and byte by
/// byte, on every call.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Pending {
    Idle,
    /// A block is in (`block`): part `n` of fading the information and
    /// adding its rows.
    Rows(u8),
    /// The rows are in: rows `from..` of the factor, `solve` the forward
    /// substitution so far.
    Factor(u8),
    /// Factorised (`cov_a` holds `L`): step `x_free`.
    Step,
    /// Rows `from..` of `cov_a = L^-1`.
    Invert(u8),
    /// The constraint's first step (`false`) or its second, from the first's
    /// solution in `solve` (`true`).
    Constrain(bool),
    /// Apply the solution: the last constraint step's in `solve` (`true`),
    /// or `x_free` (`false`).
    Apply(bool),
}

/// A block's means, waiting for its rows.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Block {
    /// Field, body FRD, gauss.
    b: Vec3,
    /// Motor term.
    h: f32,
    /// Down, body FRD, unit.
    down: Vec3,
    span_s: f32,
    /// The body's rotation over the block, rad (`None` without a gyro).
    turn: Option<Vec3>,
    samples: u32,
    /// The field moved since the last block: the norm row has a turn to
    /// learn from.
    turning: bool,
    /// Means rather than the sums the sample that ended it left
    /// ([`HardIronEstimator::open_block`]).
    open: bool,
}

/// Calls of [`HardIronEstimator::advance`] that a block's solve takes: seven
/// for the fading and the rows (the norm row in two, the kinematic row in
/// three), the factor's parts,
/// the step, the inverse's parts, two constraint steps and the applied
/// offset.
pub const SOLVE_CALLS: usize = 7 + FACTOR_PARTS.len() + 1 + INVERT_PARTS.len() + 2 + 1;

/// The inclination prior: `sin I`, `cos I` and the 1-sigma, rad.
#[derive(Clone, Copy, Debug, PartialEq)]
struct InclinationPrior {
    sin: f32,
    cos: f32,
    sigma_rad: f32,
}

/// The in-flight hard-iron estimator (see the module docs).
///
/// Plain `Copy` data: it can be saved, compared or swapped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HardIronEstimator {
    config: HardIronConfig,
    /// Prior offset `s_0`, body FRD, gauss.
    prior_offset: Vec3,
    /// Prior motor field `m_0`, body FRD, gauss at `h = 1`.
    prior_motor: Vec3,
    /// 1-sigma of the prior offset, gauss; 0 until the scale is known.
    prior_sigma_g: f32,
    /// The prior's information (diagonal) and mean, set at the first sample.
    prior_info: [f32; DIM],
    prior_mean: [f32; DIM],
    /// Information matrix, prior included.
    info: [[f32; DIM]; DIM],
    /// Solution of the rows and the prior alone, without the inclination
    /// constraint.
    x_free: [f32; DIM],
    /// Current solution `x`, the constraint included.
    x: [f32; DIM],
    /// 1-sigma per axis of the offset at `h0`, `o = s + h0 m`, gauss.
    sigma: Vec3,
    /// 1-sigma of `m` per axis, gauss.
    motor_sigma: Vec3,
    /// The covariance of the current solution `x` as `C = A^T A - c c^T /
    /// d`: `A` the inverse of the information's Cholesky factor, lower
    /// triangular (the re-centring adds a column to one to its left, which
    /// keeps it so; the factor itself while a solve is pending), `(c, 1 /
    /// d)` the inclination constraint's rank-one step. Entries are formed where needed; the full inverse cost
    /// a 9x9 product on every block.
    cov_a: [[f32; DIM]; DIM],
    cov_c: [f32; DIM],
    cov_inv_d: f32,
    /// Offset applied to the field at `h0`, gauss.
    applied: Vec3,
    /// Motor field applied per unit of `h`, gauss.
    applied_motor: Vec3,
    /// Reference motor term: a moving mean of `h` over the learned blocks;
    /// 0 until the first, which sets it.
    h_ref: f32,
    /// Learned time behind `h_ref`, s; 0 before the first block.
    h_ref_s: f32,
    /// The motor term the unknowns are centred on: `x` holds `o = s + h0 m`,
    /// and `k0`, `k1` about it (see [`HardIronEstimator::recentre`]).
    h0: f32,
    /// `|B'|` of the current solution at `h_ref`, gauss (kept: the
    /// disturbance check asks for it on every sample).
    strength_g: f32,
    /// Learned noise variances of the norm row (on `|b|^2`) and the
    /// vertical row; negative before the first block.
    r_norm: f32,
    r_vert: f32,
    inclination: Option<InclinationPrior>,
    /// The data contradicted the inclination prior; it stays out until the
    /// next [`HardIronEstimator::set_inclination`].
    inclination_conflict: bool,
    /// Block being averaged: dt-weighted sums of `b` and `d`, and weight.
    block_b: Vec3,
    block_d: Vec3,
    block_h: f32,
    block_w: f32,
    /// Mean of the previous block, to tell turns from hover; zero before
    /// the first.
    last_block: Vec3,
    /// Rotation of the body over the block, from the gyro, rad; `None`
    /// when a sample of the block had no gyro reading.
    block_turn: Option<Vec3>,
    /// Samples in the block.
    block_n: u32,
    /// The block a kinematic row compares with (see the module docs).
    anchor: Option<Anchor>,
    /// The kinematic row waiting to be added, or added and waiting for
    /// the soft-iron stage to read its pair.
    kinematic: Kinematic,
    /// Learned ratio of a kinematic row's scatter to its noise floor;
    /// negative before the first.
    r_kin: f32,
    /// Kinematic rows used (saturating).
    kinematic_rows: u32,
    /// The previous sample's body rates, for the trapezoid rule.
    last_gyro: Option<Vec3>,
    pending: Pending,
    /// The block waiting for its rows ([`Pending::Rows`]).
    block: Block,
    /// A pending solve's vector: the right-hand side while the rows go in,
    /// the forward substitution while it factorises, the last constraint
    /// step's solution after.
    solve: [f32; DIM],
    /// The norm row's weight and innovation, between its two calls.
    norm_weight: Option<(f32, f32)>,
    /// The last accepted sample's field and motor term, and `|b - s|` of it
    /// under the correction applied now, for the spike check (zero before
    /// the first).
    last_sample: (Vec3, f32),
    last_norm: f32,
    spike_s: f32,
    updates: u32,
    rejected_spikes: u32,
    gated_rows: u32,
    started: bool,
    converged: bool,
    /// [`HardIronEstimator::is_settled`], as of the last solve.
    settled: bool,
    field_restored: Option<f32>,
    /// The restored offset was contradicted by the flight and dropped.
    calibration_dropped: bool,
    /// The restored offset was confirmed by the flight.
    calibration_confirmed: bool,
}

impl HardIronEstimator {
    /// A fresh estimator: prior offset zero, field strength unknown.
    pub fn new(config: HardIronConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        // The idle state, all zeros, less what a started estimator must not
        // start from zero: the learned scatters are "not yet learned"
        // (negative), the first block's rotation is an empty one (not
        // "no gyro"), and the queued block has nothing to open.
        let mut est = Self::idle();
        est.config = config;
        est.r_norm = -1.0;
        est.r_vert = -1.0;
        est.r_kin = -1.0;
        est.block_turn = Some(Vec3::ZERO);
        est.block.open = true;
        Ok(est)
    }

    /// Warm start from a saved offset `s_0` (body FRD, gauss), collective
    /// motor field `m_0` (gauss at `h = 1`, zero if none was learned) and
    /// field strength (gauss, `None` if unknown). The saved offset is the
    /// prior, with 1-sigma [`HardIronConfig::restored_sigma`], the motor
    /// field keeps [`HardIronConfig::motor_prior_sigma`], and both are
    /// applied from the first sample. A non-finite offset or motor field, or
    /// a field strength that is not finite and positive, is refused with
    /// `parameter` `"offset_g"`, `"motor_field_g"` or `"field_strength_g"`.
    pub fn restore(
        config: HardIronConfig,
        offset_g: Vec3,
        motor_field_g: Vec3,
        field_strength_g: Option<f32>,
    ) -> Result<Self, ConfigError> {
        let mut est = Self::new(config)?;
        if !offset_g.norm_squared().is_finite() {
            return Err(ConfigError {
                parameter: Parameter::OffsetG,
            });
        }
        if !motor_field_g.norm_squared().is_finite() {
            return Err(ConfigError {
                parameter: Parameter::MotorFieldG,
            });
        }
        if let Some(f) = field_strength_g
            && !(f.is_finite() && f > 0.0 && (f * f).is_finite())
        {
            return Err(ConfigError {
                parameter: Parameter::FieldStrengthG,
            });
        }
        est.prior_offset = offset_g;
        est.prior_motor = motor_field_g;
        est.applied = offset_g;
        est.applied_motor = motor_field_g;
        let (s, m) = (offset_g, motor_field_g);
        est.x = [s.x, s.y, s.z, m.x, m.y, m.z, 0.0, 0.0, 0.0];
        est.field_restored = field_strength_g;
        Ok(est)
    }

    /// Sets (or with `None` clears) the inclination prior from the World
    /// Magnetic Model: inclination and its 1-sigma, rad. The configured
    /// [`HardIronConfig::inclination_sigma_rad`] is added in quadrature. A
    /// non-finite value clears it. Takes effect at the next solve.
    pub fn set_inclination(&mut self, inclination: Option<(f32, f32)>) {
        self.inclination_conflict = false;
        self.inclination = inclination.and_then(|(i, sigma)| {
            let extra = self.config.inclination_sigma_rad;
            let s = math::sqrt(sigma * sigma + extra * extra);
            (math::is_finite(i) && math::is_finite(s) && i.abs() < 1.5).then(|| {
                let (sin, cos) = math::sin_cos(i);
                InclinationPrior {
                    sin,
                    cos,
                    sigma_rad: s,
                }
            })
        });
    }

    /// The configuration in use.
    pub fn config(&self) -> &HardIronConfig {
        &self.config
    }

    /// The static offset applied to the field, body FRD, gauss: the hard
    /// iron at zero motor command, the prior plus the part of the estimated
    /// change its evidence supports.
    pub fn offset_g(&self) -> Vec3 {
        self.applied - self.applied_motor * self.h0
    }

    /// The collective motor field applied per unit of the motor term `h`,
    /// body FRD, gauss: zero until the flight's data support it.
    pub fn motor_collective_g(&self) -> Vec3 {
        self.applied_motor
    }

    /// The whole offset applied at motor term `h`: `offset_g() + h
    /// motor_collective_g()`, gauss.
    pub fn correction_at(&self, motor_term: f32) -> Vec3 {
        self.applied + self.applied_motor * (motor_term - self.h0)
    }

    /// `field_g - correction_at(motor_term)`. Plain arithmetic: validate
    /// the input first if it may be non-finite.
    pub fn corrected(&self, field_g: Vec3, motor_term: f32) -> Vec3 {
        field_g - self.correction_at(motor_term)
    }

    /// `|corrected(field_g, motor_term)|`, what the spike check compares.
    fn corrected_norm(&self, field_g: Vec3, motor_term: f32) -> f32 {
        math::sqrt(self.corrected(field_g, motor_term).norm_squared())
    }

    /// The learned field strength `|B'|` as this sensor sees it, gauss:
    /// `Some` once converged (or when restored with a value).
    pub fn field_strength_g(&self) -> Option<f32> {
        if self.converged {
            let f = self.strength();
            (f > 0.0).then_some(f)
        } else {
            self.field_restored
        }
    }

    /// The strength the corrected field `field_g - offset_g()` should have
    /// for the motor-compensated sample `field_g`, gauss, once converged.
    ///
    /// It is the field strength when the whole estimate is applied. When
    /// part of it is not (a vertical offset still too unsure, see the module
    /// docs), the corrected field is longer or shorter than `|B'|` by an
    /// amount that depends on the attitude; this is the norm row's own
    /// prediction, `|b - a|^2 = 2 b . (s - a) + k + |a|^2`, which allows for
    /// it.
    ///
    /// With the motor term the offset is `o = s + h m` and `|B'|^2 - |o|^2
    /// = k0 + h k1 - h^2 |m|^2`, the same prediction at `h`.
    pub fn expected_strength_g(&self, field_g: Vec3, motor_term: f32) -> Option<f32> {
        let a = self.correction_at(motor_term);
        let dh = motor_term - self.h0;
        let m = self.m();
        let o = self.o() + m * dh;
        let k = self.x[K0] + dh * self.x[K1] - dh * dh * m.norm_squared();
        let e2 = 2.0 * field_g.dot(o - a) + k + a.norm_squared();
        (self.converged && e2 > 0.0).then(|| math::sqrt(e2))
    }

    /// The learned inclination of `B'`, rad, once converged.
    pub fn inclination_rad(&self) -> Option<f32> {
        let f = self.strength();
        (self.converged && f > 0.0).then(|| {
            math::atan2(
                self.x[V],
                math::sqrt(math::max(f * f - self.x[V] * self.x[V], 0.0)),
            )
        })
    }

    /// Converged, and the vertical offset known as well as the horizontal
    /// one: the whole offset is applied, nothing of it is still arriving.
    /// A restored calibration counts only once this flight's data have
    /// confirmed it (see the module docs): checks that take the corrected
    /// field for the truth must not freeze learning on the word of a
    /// calibration that may be another vehicle's.
    pub fn is_settled(&self) -> bool {
        // Kept with the solve, which alone moves the sigmas and the
        // calibration's verdict: every compass sample asks.
        self.settled
    }

    /// `status().inclination_conflict`, without building the rest of the
    /// status.
    pub fn has_inclination_conflict(&self) -> bool {
        self.inclination_conflict
    }

    /// `status().converged`, without building the rest of the status.
    pub fn is_converged(&self) -> bool {
        self.converged
    }

    /// Flags and internal figures.
    pub fn status(&self) -> HardIronStatus {
        let f = self.strength();
        let rel = |r: f32, scale: f32| (r >= 0.0 && f > 0.0).then(|| math::sqrt(r) / scale);
        HardIronStatus {
            converged: self.converged,
            sigma_g: self.sigma,
            estimate_g: self.s() - self.prior_offset,
            motor_collective_g: self.applied_motor,
            motor_estimate_g: self.m(),
            motor_sigma_g: self.motor_sigma,
            motor_reference: (self.h_ref_s > 0.0).then_some(self.h_ref),
            kinematic_rows: self.kinematic_rows,
            kinematic_spread: (self.r_kin >= 0.0).then(|| math::sqrt(self.r_kin)),
            spread: rel(self.r_norm, 2.0 * f * f),
            vertical_spread: rel(self.r_vert, f),
            updates: self.updates,
            rejected_spikes: self.rejected_spikes,
            gated_rows: self.gated_rows,
            inclination_prior: self.inclination.is_some() && !self.inclination_conflict,
            inclination_conflict: self.inclination_conflict,
            calibration_dropped: self.calibration_dropped,
            calibration_confirmed: self.calibration_confirmed,
        }
    }

    /// Entry `(i, j)` of the covariance of `x`.
    fn cov_at(&self, i: usize, j: usize) -> f32 {
        // `A` is lower triangular.
        let a = &self.cov_a;
        (i.max(j)..DIM).map(|k| a[k][i] * a[k][j]).sum::<f32>()
            - self.cov_c[i] * self.cov_c[j] * self.cov_inv_d
    }

    /// `v^T C v`: `|A v|^2 - (c . v)^2 / d`.
    fn quadratic(&self, v: &[f32; DIM]) -> f32 {
        // Whole rows (the zeros above the diagonal add nothing): loops of a
        // fixed length, which the optimiser unrolls.
        let av2: f32 = self
            .cov_a
            .iter()
            .map(|row| {
                let t = dot(row, v);
                t * t
            })
            .sum();
        let cv = dot(&self.cov_c, v);
        av2 - cv * cv * self.cov_inv_d
    }

    /// The offset at `h0`.
    fn o(&self) -> Vec3 {
        Vec3::new(self.x[0], self.x[1], self.x[2])
    }

    /// The offset at zero command, `s = o - h0 m`.
    fn s(&self) -> Vec3 {
        self.o() - self.m() * self.h0
    }

    fn m(&self) -> Vec3 {
        Vec3::new(self.x[M], self.x[M + 1], self.x[M + 2])
    }

    /// The 1-sigma at or below which an axis of the offset counts as known,
    /// gauss: [`HardIronConfig::converged_sigma`] of the field, or a
    /// restored offset's own prior sigma if larger (what it was restored
    /// with is known to that, and the motor field's share of it must not
    /// push it over a limit it was restored at).
    fn known_limit(&self) -> f32 {
        let own = if self.is_restored() {
            self.prior_sigma_g
        } else {
            0.0
        };
        math::max(self.config.converged_sigma * self.strength(), own)
    }

    /// Started from a saved calibration ([`HardIronEstimator::restore`]
    /// with an offset or a field strength).
    fn is_restored(&self) -> bool {
        self.prior_offset != Vec3::ZERO || self.field_restored.is_some()
    }

    /// `|B'|`, gauss, at the reference motor term; 0 before the first
    /// sample.
    fn strength(&self) -> f32 {
        self.strength_g
    }

    fn update_strength(&mut self) {
        self.strength_g = strength_of(&self.x, self.h_ref - self.h0);
    }

    /// One motor-compensated sample `field_g` (body FRD, gauss) with its
    /// motor term `motor_term` (`h`, see the module docs; 0 when the motor
    /// field is not learned), the body-frame down vector `down` (unit, from
    /// the attitude), the body rates `gyro_rad_s` (rad/s, FRD; `None` when
    /// there is no reading: the kinematic rows then wait for the next block with
    /// one), `dt_s` (s) after the previous one. `learn = false`
    /// holds learning (the caller's disturbance detector, a vehicle on the
    /// ground) while spike tracking goes on.
    pub fn update(
        &mut self,
        field_g: Vec3,
        motor_term: f32,
        down: Vec3,
        gyro_rad_s: Option<Vec3>,
        dt_s: f32,
        learn: bool,
    ) -> HardIronUpdate {
        let b2 = field_g.norm_squared();
        let d2 = down.norm_squared();
        let positive_finite = |x: f32| x > 0.0 && x <= f32::MAX;
        let h = motor_term;
        let norm = self.corrected_norm(field_g, h);
        if !(positive_finite(b2)
            && (0.9..=1.1).contains(&d2)
            && dt_s > 0.0
            && dt_s <= MAX_DT_S
            && h.abs() <= MAX_MOTOR_TERM
            && positive_finite(norm))
        {
            return HardIronUpdate::RejectedInvalid;
        }
        if !self.started {
            self.start(field_g, h, down);
            self.last_sample = (field_g, h);
            self.last_norm = norm;
            return HardIronUpdate::Idle;
        }
        let cfg = self.config;
        let f = self.strength();
        // Both samples under the correction applied now (`apply` re-takes
        // the last one's norm): a solve between them may move it by more
        // than the threshold (a recorded flight's first turns moved the
        // vertical offset 0.05 G in a solve, a fifth of its weak field, and
        // two seconds of a smooth field were rejected as spikes).
        if (norm - self.last_norm).abs() > cfg.spike_threshold * f {
            self.spike_s += dt_s;
            if self.spike_s < cfg.spike_recovery_s {
                self.rejected_spikes = self.rejected_spikes.saturating_add(1);
                return HardIronUpdate::RejectedSpike;
            }
            self.break_blocks();
        }
        self.spike_s = 0.0;
        self.last_sample = (field_g, h);
        self.last_norm = norm;
        if !learn {
            self.break_blocks();
            return HardIronUpdate::Frozen;
        }
        // A long interval (a gap, a slow log) counts as one sample.
        let w = math::min(dt_s, math::max(cfg.block_s, 0.1));
        self.block_b += field_g * w;
        self.block_d += down * w;
        self.block_h += h * w;
        self.block_w += w;
        self.block_n = self.block_n.saturating_add(1);
        // The rotation over the whole interval, not the capped weight, by
        // the trapezoid rule: a 10 Hz log's rates are samples, and the
        // kinematic rows compare the field's turn with it to a per cent.
        let gyro = gyro_rad_s.filter(|g| g.is_finite());
        let rate = match (gyro, self.last_gyro) {
            (Some(g), Some(l)) => Some((g + l) * 0.5),
            (g, _) => g,
        };
        self.last_gyro = gyro;
        self.block_turn = match (self.block_turn, rate) {
            (Some(t), Some(g)) => Some(t + g * dt_s),
            _ => None,
        };
        if self.block_w + 0.5 * w < cfg.block_s {
            return HardIronUpdate::Idle;
        }
        // The sums as they are: the means, and whether the field turned,
        // wait for the block's first part (the sample's tick is the
        // dearer one).
        let block = Block {
            b: self.block_b,
            h: self.block_h,
            down: self.block_d,
            span_s: self.block_w,
            turn: self.block_turn,
            samples: self.block_n,
            turning: false,
            open: false,
        };
        self.clear_block();
        // The previous block's solve first: this block's rows start from it.
        self.finish_pending();
        // The mean down vector `d / w` shorter than 0.7 (a flip within the
        // block), as sums.
        let (dn, w2) = (block.down.norm_squared(), block.span_s * block.span_s);
        let f = self.strength();
        if !(dn > 0.5 * w2 && f > 0.0) {
            return HardIronUpdate::Idle;
        }
        // Its rows and solve wait for the next calls of `advance`.
        self.block = block;
        self.pending = Pending::Rows(0);
        HardIronUpdate::Learned
    }

    /// A break in the stream (a freeze, a change of level): the next block
    /// is not compared with one from before it.
    fn break_blocks(&mut self) {
        // A block queued but not opened yet would set `last_block` after
        // the break.
        self.open_block();
        self.clear_block();
        self.last_block = Vec3::ZERO;
        self.anchor = None;
        self.last_gyro = None;
    }

    fn clear_block(&mut self) {
        self.block_b = Vec3::ZERO;
        self.block_d = Vec3::ZERO;
        self.block_h = 0.0;
        self.block_w = 0.0;
        self.block_turn = Some(Vec3::ZERO);
        self.block_n = 0;
    }

    /// Does the next part of a block's solve, if one is waiting. Call it on
    /// every tick, or on those between compass samples as the pipeline
    /// does: the fading
    /// and the block's three kinds of row (the norm row in two parts, the
    /// kinematic row in three), its
    /// factorisation (in four), the step, the inverse factor (in two), the
    /// two constraint steps and the applied offset then take one call each,
    /// [`SOLVE_CALLS`] in all, instead of all
    /// falling on the sample that ends the block. A block that ends with
    /// work still waiting finishes it first, so a caller that calls this
    /// less often than that a block pays the rest on that sample, and one
    /// that never calls it gets each solve one block late. Returns `true`
    /// when a solve completed.
    pub fn advance(&mut self) -> bool {
        match self.pending {
            Pending::Idle => false,
            Pending::Rows(part) => {
                self.learn_rows(part);
                false
            }
            Pending::Factor(from) => {
                self.factor_rows(usize::from(from));
                false
            }
            Pending::Step => {
                self.step_free();
                false
            }
            Pending::Invert(from) => {
                self.invert_rows(usize::from(from));
                false
            }
            Pending::Constrain(second) => {
                let stepped = self.gauss_newton(second);
                self.pending = match (second, stepped) {
                    (false, true) => Pending::Constrain(true),
                    (false, false) => Pending::Apply(false),
                    // A failed second step leaves the first's standing.
                    (true, _) => Pending::Apply(true),
                };
                false
            }
            Pending::Apply(constrained) => {
                self.pending = Pending::Idle;
                self.apply(constrained);
                true
            }
        }
    }

    /// A block's solve is under way: the next [`advance`](Self::advance)
    /// has work to do.
    pub fn is_busy(&self) -> bool {
        self.pending != Pending::Idle
    }

    /// The last kinematic row's pair, once (see [`KinematicPair`]): what
    /// the soft-iron stage learns from, under the solution its row went
    /// into. `None` while that solve is still under way (the pair waits);
    /// a pair not taken before the next block's rows start is dropped.
    pub fn take_kinematic_pair(&mut self) -> Option<KinematicPair> {
        // Solved: nothing pending, or the next block queued, which finished
        // this one's solve first.
        if matches!(self.pending, Pending::Idle | Pending::Rows(0)) {
            self.spent_pair()
        } else {
            None
        }
    }

    /// Finishes any waiting solve.
    fn finish_pending(&mut self) {
        while self.pending != Pending::Idle {
            self.advance();
        }
    }
}

/// `|B'|` of a solution `x` at motor term `h`, gauss: `|B'|^2 = k0 + h k1
/// + |s|^2 + 2 h s . m`, which is `|b - s - h m|^2` by the norm row.
fn strength_of(x: &[f32; DIM], h: f32) -> f32 {
    let s2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
    let sm = x[0] * x[M] + x[1] * x[M + 1] + x[2] * x[M + 2];
    math::sqrt(math::max(x[K0] + h * x[K1] + s2 + 2.0 * h * sm, 0.0))
}

/// `v[i] += k`, without a panic path.
fn axpy_at(v: &mut [f32; DIM], i: usize, k: f32) {
    if let Some(x) = v.get_mut(i) {
        *x += k;
    }
}

fn dot(a: &[f32; DIM], b: &[f32; DIM]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The state before [`HardIronEstimator::new`], every byte zero (so that a
/// `static` holding it lands in `.bss`): the idle pipeline's, not an
/// estimator to update (its configuration is zero).
impl HardIronEstimator {
    pub(crate) const fn idle() -> Self {
        const Z: [f32; DIM] = [0.0; DIM];
        Self {
            config: HardIronConfig {
                prior_sigma: 0.0,
                restored_sigma: 0.0,
                norm_sigma: 0.0,
                tilt_sigma_rad: 0.0,
                inclination_sigma_rad: 0.0,
                correlation_s: 0.0,
                vertical_correlation_s: 0.0,
                residual_tau_s: 0.0,
                memory_s: 0.0,
                gate_sigmas: 0.0,
                apply_sigmas: 0.0,
                block_s: 0.0,
                min_rotation_rate_rad_s: 0.0,
                spike_threshold: 0.0,
                spike_recovery_s: 0.0,
                converged_sigma: 0.0,
                motor_prior_sigma: 0.0,
            },
            prior_offset: Vec3::ZERO,
            prior_motor: Vec3::ZERO,
            prior_sigma_g: 0.0,
            prior_info: Z,
            prior_mean: Z,
            info: [Z; DIM],
            x_free: Z,
            x: Z,
            sigma: Vec3::ZERO,
            motor_sigma: Vec3::ZERO,
            cov_a: [Z; DIM],
            cov_c: Z,
            cov_inv_d: 0.0,
            applied: Vec3::ZERO,
            applied_motor: Vec3::ZERO,
            h_ref: 0.0,
            h_ref_s: 0.0,
            h0: 0.0,
            strength_g: 0.0,
            r_norm: 0.0,
            r_vert: 0.0,
            inclination: None,
            inclination_conflict: false,
            block_b: Vec3::ZERO,
            block_d: Vec3::ZERO,
            block_h: 0.0,
            block_w: 0.0,
            last_block: Vec3::ZERO,
            block_turn: None,
            block_n: 0,
            anchor: None,
            kinematic: Kinematic::None,
            r_kin: 0.0,
            kinematic_rows: 0,
            last_gyro: None,
            pending: Pending::Idle,
            block: Block {
                b: Vec3::ZERO,
                h: 0.0,
                down: Vec3::ZERO,
                span_s: 0.0,
                turn: None,
                samples: 0,
                turning: false,
                open: false,
            },
            solve: Z,
            norm_weight: None,
            last_sample: (Vec3::ZERO, 0.0),
            last_norm: 0.0,
            spike_s: 0.0,
            updates: 0,
            rejected_spikes: 0,
            gated_rows: 0,
            started: false,
            converged: false,
            settled: false,
            field_restored: None,
            calibration_dropped: false,
            calibration_confirmed: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_is_small() {
        // The 9x9 information matrix and the covariance's factor (kept for
        // the noise estimate), the prior and the configuration: about
        // 1.4 KiB. Guard against it growing (1284 since the spike check
        // keeps the last sample and its norm under the applied correction,
        // 1460 since the kinematic rows keep the older block's rotation and
        // a row between its three calls).
        // 1472 since the kinematic row keeps, for the soft-iron stage, its
        // pair's noise, rate and motor change (the pair itself is derived
        // from the spent row).
        let size = core::mem::size_of::<HardIronEstimator>();
        assert!(size <= 1472, "{size} bytes");
    }
}
