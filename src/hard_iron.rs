//! In-flight hard-iron estimator (paper eq. 14–19, normalised).
//!
//! # Model
//!
//! After the motor interference has been removed ([`crate::motor`]) the
//! compass reads, in body FRD and gauss,
//!
//! ```text
//! b = R^T B' + s
//! ```
//!
//! with `R` the body-to-NED rotation ([`crate::frame`]), `B'` the constant
//! navigation-frame field (Earth plus any constant NED disturbance, which
//! later shows up as the heading bias of [`crate::yaw_bias`]) and `s` the
//! body-frame static interference: hard iron plus the sensor's own offset.
//! A rotation keeps lengths, so with `s` removed the magnitude is the same
//! whatever the attitude (eq. 14):
//!
//! ```text
//! |b - s|^2 = |B'|^2                                    (14)
//! |b|^2 + |s|^2 - 2 b . s = |B'|^2                      (15)
//! ```
//!
//! # The difference identity
//!
//! Write `s_hat` for the estimate, `e = s - s_hat` for its error and
//! `c = b - s_hat = R^T B' + e` for a corrected sample. For two samples
//! `c1`, `c2` (eq. 16 minus eq. 17, with the unknown `|B'|` and `|e|^2`
//! cancelling):
//!
//! ```text
//! |c2|^2 - |c1|^2 = 2 (c2 - c1) . e                     (18)
//! ```
//!
//! exactly, for any estimate. So one pair of samples measures the projection
//! of the error on the direction `u = (c2 - c1) / |c2 - c1|`:
//!
//! ```text
//! e . u = (|c2|^2 - |c1|^2) / (2 |c2 - c1|)
//! ```
//!
//! # The update (eq. 19, normalised)
//!
//! The basic step moves the estimate by a fraction `k` of that projection, a
//! relaxed Kaczmarz step on the linear equation (18):
//!
//! ```text
//! s_hat += k u (e . u) = k (c2 - c1) (|c2|^2 - |c1|^2) / (2 |c2 - c1|^2)
//! ```
//!
//! which needs no square root. It is eq. 19 with the paper's gain replaced by
//! `k_s = k (|c1| + |c2|) / (2 |c2 - c1|)`. The paper's own gain makes the
//! fraction of the error removed per step depend on the unit of the field
//! and on how far apart the two samples happen to be — close pairs, whose
//! difference is mostly noise, get the largest effective gain, which is why
//! ArduPilot's version of this algorithm needed a 50 mG minimum difference,
//! a 10 mG step clamp and a 0.01 gain, and then about five minutes at 10 Hz.
//! Here `k` is dimensionless and set from a time constant, `k = dt / tau`,
//! so the convergence time depends neither on the tick rate (200–1000 Hz
//! firmware, 10 Hz logs) nor on the unit of the field.
//!
//! Where the paper's printed equations are wrong:
//!
//! - eq. 19 is printed with the raw samples `b_B1`, `b_B2`. Raw samples do
//!   not depend on the estimate, so the step never shrinks and cannot
//!   converge; the magnitudes must be those of the corrected samples
//!   `c = b - s_hat` (the paper's text, "when the estimate is stable the two
//!   magnitudes are equal", only holds for corrected samples). Eq. 18 is
//!   right as printed for raw samples and the true `s`, and for corrected
//!   samples and the error `e` as above.
//! - The estimate is written `b_Bk` in eq. 19 and `b_Bs` in eq. 14–18 (the
//!   same quantity), and the gain `k_s` in the equation but `k` in the text.
//!
//! Three refinements of the basic step, each measured to matter on the
//! simulator:
//!
//! 1. **Several pairs, weighted by their information.** The current sample
//!    is paired with every stored anchor (below) that is far enough away.
//!    The noise of a pair's projection, and of its direction, goes as
//!    `1 / |c2 - c1|`, so pairs are weighted by `|c2 - c1|^2`:
//!    `g = sum (c2 - c1)(|c2|^2 - |c1|^2) / 2 / sum |c2 - c1|^2`, the
//!    weighted mean of the single-pair steps.
//! 2. **Preconditioned by the excitation seen.** A plain Kaczmarz step only
//!    corrects along the direction just measured and forgets the earlier
//!    ones, so a yaw turn spirals in (about 9 s for the paper's case on
//!    synthetic data) and a vertical axis excited by 15 deg tilts converges
//!    several times slower than the horizontal ones. `M`, the moving mean (time constant
//!    [`HardIronConfig::excitation_tau_s`]) of `u u^T` over the pairs used,
//!    normalised by its trace (so it is the excitation seen so far, not
//!    diluted by the zero it starts from), records which directions were
//!    measured. The step is
//!
//!    ```text
//!    s_hat += k W g,   W = M (M + eps I)^-2,   eps = excitation_floor
//!    ```
//!
//!    Along an eigenvector of `M` with share `lambda` the error then decays
//!    with time constant `tau ((lambda + eps) / lambda)^2`: about `tau` for
//!    every excited direction, like recursive least squares, while a
//!    direction excited only at the noise level (`lambda` much below `eps`)
//!    gets a gain of `lambda / eps^2`, close to nothing, rather than the
//!    `1 / lambda` of a plain inverse. That is the observability hole
//!    handled without a special case. `k` is further limited so that no
//!    pair's projection, in the preconditioned metric, is removed by more
//!    than half per tick.
//! 3. **Direction and magnitudes from independent noise.** With the same
//!    sample in `c2 - c1` and in `|c2|^2`, its noise correlates with the
//!    direction it is applied along: a bias that pulls the estimate towards
//!    the data and, in an unexcited direction, accumulates without bound
//!    (measured: 3 mG a minute on the vertical axis in yaw-only flight). The
//!    direction is therefore taken from the *previous* block mean (below),
//!    `d = b_prev - b1`, and only the magnitude from the current one:
//!    `s_hat += k W sum d (|c2|^2 - |c1|^2) / 2 / sum |d|^2`. One block of
//!    a 30 deg/s turn changes the direction by 3 deg; at the fixed point
//!    (`|c2| = |c1|`) the step is zero whatever its direction, so this only
//!    perturbs the path, never the answer.
//!
//! # Anchors
//!
//! The first sample of each pair is an *anchor*: the time-weighted mean of the
//! raw samples over [`HardIronConfig::anchor_average_s`] (which divides its
//! noise by the square root of the number of samples averaged), kept as a
//! **raw** body sample `b`, not a corrected one, so that `c1 = b1 - s_hat` is
//! recomputed with the current estimate and identity (18) stays exact as the
//! estimate moves. A new anchor is stored, replacing the oldest of
//! [`ANCHORS`], when the mean has moved at least
//! [`HardIronConfig::anchor_spacing`] (relative to `|B'|`) from the last one.
//!
//! A pair is used only when both the current and the previous block mean are at
//! least [`HardIronConfig::min_pair_separation`] from the anchor: below that
//! the difference is mostly noise and the projection poorly conditioned.
//!
//! # One step per block
//!
//! The samples are averaged over blocks of [`HardIronConfig::anchor_average_s`]
//! (0.1 s: twenty ticks at 200 Hz), and the step above runs once per block, on
//! the block mean as `b` with the previous block mean as `b_prev` and the time
//! its accepted samples cover as the step's `dt`. Consecutive ticks at
//! 200–1000 Hz are nearly the same sample, so stepping on each of them bought nothing
//! but cost: the mean has a fifth of one sample's noise, and the step's
//! preconditioner and pairs (about 900 instructions on a Cortex-M4F) now run on
//! one tick in twenty instead of every tick. The time constants are in seconds,
//! so convergence is the same at any tick rate (checked down to 10 Hz logs,
//! where every sample is its own block). Per tick there is only the validation,
//! the spike and disturbance checks and the running sum. A spike-rejected tick
//! still counts toward the block's span (but not its weight), so a lost sample
//! does not shift every later block; a freeze, a change of level or a caller's
//! `learn = false` drops the block being averaged and starts the next one
//! without a direction from before the break.
//!
//! Learning runs only while the field turns in the body frame at
//! [`HardIronConfig::min_rotation_rate_rad_s`] or more (judged from
//! consecutive anchor-averaging blocks). In hover the same few pairs would
//! otherwise be applied again and again, and the estimate would settle on
//! whatever those pairs' share of the residual motor field says; without
//! this gate the worst of the 20 standard-script vehicles was at 2.6 % of
//! `|B'|` at 60 s and 1.5 % at the end, instead of 1.7 % and 1.1 %.
//!
//! # Observability: what the pilot must fly
//!
//! A step moves the estimate only along `c2 - c1 = (R2^T - R1^T) B'`, a
//! direction the rotation actually excited. In practice:
//!
//! - **yaw turns** (the nose swept through at least 90 deg; the paper's
//!   30 deg/s turn gets within 5 % of `|B'|` after about 100 deg of yaw)
//!   excite the two horizontal body axes, x and y. In level yaw-only flight
//!   the vertical (body z) component is unobservable and is left where it
//!   was (measured: it moves by at most 0.3 % of `|B'|` over the
//!   simulator's 90 s yaw-only script);
//! - **tilts**: roll and pitch of 15 deg or more (attitude manoeuvres, or
//!   the pitch of accelerating forward and back) excite body z. A few
//!   seconds of them are enough once the horizontal axes are known.
//!
//! [`HardIronStatus::excitation`] shows which body axes have been excited.
//!
//! # Field strength and convergence
//!
//! While learning, `|B'|` is learned as an exponential moving average of `|c|`
//! (time constant [`HardIronConfig::monitor_tau_s`]), together with the mean
//! square deviation of `|c|` from it (the *spread*). Every threshold is
//! relative to that learned strength. The estimator is *converged* once
//! every direction has carried at least
//! [`HardIronConfig::excitation_floor`] of the excitation (smallest
//! eigenvalue of `M`, checked by Sylvester's criterion on `M - eps I`) at some
//! time, and it has then been learning for
//! [`HardIronConfig::converged_hold_s`] with the RMS spread continuously at
//! most [`HardIronConfig::converged_spread`] of `|B'|`. A horizontal error
//! `e_h` makes `|c|` swing by about `e_h H / |B'|` over a yaw turn (`H` the
//! horizontal field), so the default 1.5 % RMS spread stands for an error of
//! a few per cent of `|B'|` at mid latitudes, above the 3 mG noise floor
//! (0.6 % in a 0.5 G field). Requiring all three axes matters: a
//! vertical error is invisible in the spread while the vehicle is level and
//! shows up at the first tilt, which a "converged" estimator (and the
//! disturbance detectors that trust it) would take for a disturbance.
//! After convergence the slower [`HardIronConfig::tau_converged_s`] applies,
//! growing toward [`HardIronConfig::tau_long_s`] as the flight goes on.
//!
//! # Robustness
//!
//! - **Invalid input**: a non-finite or zero field, a field whose square
//!   overflows, a `dt_s` that is not finite or not in (0, [`MAX_DT_S`]] s,
//!   or a sample equal to the offset: rejected before any state changes
//!   ([`HardIronUpdate::RejectedInvalid`]).
//! - **Spikes**: a sample whose `|c|` differs from the previous accepted
//!   sample's by more than [`HardIronConfig::spike_threshold`] of `|B'|` is
//!   rejected, and only a counter changes: the estimator then behaves
//!   exactly as if the sample had been lost. If rejections last
//!   [`HardIronConfig::spike_recovery_s`] the new level is accepted as real,
//!   so rejection cannot starve the estimator (the recovery counter of the
//!   Fusion AHRS). The very first sample only seeds that reference, so a
//!   spike there is thrown away by the same recovery.
//! - **Step clamp**: one step moves the estimate by at most
//!   [`HardIronConfig::max_step_rate`] `|B'| dt`.
//! - **Gaps**: a tick longer than [`MAX_LEARN_DT_S`] learns as much as one of
//!   that length, so a sample after a gap counts as one sample.
//! - **Disturbances**: once converged, a sample whose `|c|` is more than
//!   [`HardIronConfig::disturbance_threshold`] of `|B'|` away from `|B'|`
//!   (a steel structure, a power line) freezes learning. If that lasts
//!   [`HardIronConfig::disturbance_recovery_s`] the environment is taken to
//!   have changed: the anchors are dropped, `|B'|` is re-learned and the
//!   estimator converges again from its current estimate. A disturbance that
//!   builds up more slowly than the threshold is partly learned before it
//!   trips the freeze.
//! - The caller's own detector can hold learning with `learn = false`.
//! - A step that fails a numerical health check (not finite) is not applied.
//!
//! # Known limit: residual motor field in manoeuvres
//!
//! Whatever the motor model leaves (5 % of the motor field in the tests) is
//! part of the samples. Its hover part is a constant the estimator cannot
//! tell from hard iron (0.2–0.8 % of `|B'|` for the simulated vehicles); the
//! part that changes with differential thrust during tilts is seen as a
//! brief inconsistency and can move the estimate by up to about 2 % of
//! `|B'|` for a second or two before later data pulls it back (measured on
//! the simulator's standard script, `cargo test --test hard_iron -- --nocapture`).
//!
//! # Measured performance
//!
//! `cargo test --test hard_iron -- --nocapture` (seeded simulator, 3 mG
//! noise, 95 % of the motor field compensated):
//!
//! | case | figure (min / median / max over seeds) |
//! |---|---|
//! | paper case (0.28 G in 0.5 G, 30 deg/s), time to stay within 5 % | 3.4 / 6.1 / 6.5 s |
//! | paper case, worst error after 30 s | 0.6 / 0.9 / 1.2 % |
//! | 20 random vehicles, standard script, error at 60 s | 0.3 / 0.9 / 2.0 % |
//! | same, worst error after 60 s | 0.4 / 1.0 / 2.2 % |
//! | same, error at the end (about 180 s) | 0.2 / 0.5 / 0.9 % |
//! | yaw only, horizontal error at the end | 0.1 / 0.3 / 0.6 % |
//! | an hour of hover after a flight, offset moved | 0.001 % |
//! | one 5 G spike | no effect |
//!
//! # Cost and size
//!
//! One square root per accepted sample (`|c|`); per block a 3x3
//! symmetric inverse (one division) and, for each of the [`ANCHORS`]
//! anchors, a handful of dot products; no trigonometry. The estimator is
//! plain `Copy` data: 160 bytes of state plus a 68-byte copy of its
//! configuration on a 32-bit target (checked by a unit test).

use crate::error::{ConfigError, check_range};
use crate::frame::Vec3;
use crate::math;

/// Number of anchors kept: enough pair directions to cover a yaw turn
/// (anchors spaced about a quarter of `|B'|` apart span roughly 90 deg of
/// heading), few enough to keep the state small.
pub const ANCHORS: usize = 4;

/// Largest accepted tick interval, s. Anything longer is a gap, not a tick.
pub const MAX_DT_S: f32 = 1.0;

/// Longest tick interval a learning step is weighted with, s: a longer tick
/// (a gap in the data) learns as much as a 10 Hz tick, so one sample cannot
/// count for seconds of data.
pub const MAX_LEARN_DT_S: f32 = 0.1;

/// Largest fraction of the measured projection removed in one step, so that
/// one long tick cannot overshoot.
const MAX_GAIN: f32 = 0.5;

/// Tuning of the [`HardIronEstimator`]. Relative thresholds are fractions of
/// the learned field strength `|B'|`, so nothing depends on the field's unit.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HardIronConfig {
    /// Learning time constant before convergence, s, in [0.05, 600].
    /// Default 0.5: the paper's 0.28 G offset stays within 5 % of `|B'|`
    /// from 6 s at most (1.0 s takes up to 7.6 s), while 3 mG of noise still
    /// moves the estimate by well under 1 mG.
    pub tau_s: f32,
    /// Learning time constant once converged, s, in [`tau_s`, 3600].
    /// Default 5.0: five times more averaging of noise and of the residual
    /// motor interference once the offset is known, while still following a
    /// slow drift within a minute.
    ///
    /// [`tau_s`]: Self::tau_s
    pub tau_converged_s: f32,
    /// Longest averaging time constant, s, reached after long flights.
    /// Default 120 s. Once converged the time constant grows from
    /// `tau_converged_s` by a quarter of the learning time seen since
    /// convergence, up to this: the estimate keeps following a real change (a
    /// new payload within minutes) but averages its own noise over ever more
    /// turns instead of wandering within it at a fixed rate (an hour of flight
    /// would otherwise move it by about 1 % of |B|). A quarter, not all of it,
    /// so the first minute after convergence still removes what is left.
    pub tau_long_s: f32,
    /// Slowest rotation that is learned from, rad/s, in [0, 1]. Default
    /// 0.087 (5 deg/s): learning runs only while the field is turning in the
    /// body frame, so that hovering (or a slow drift) does not keep applying
    /// the same few pairs, and their share of the residual motor field, over
    /// and over; the anchor-mean noise (about 1 mG per block) stays well
    /// below the 4 mG a 0.5 G field moves in a 0.1 s block at this rate.
    pub min_rotation_rate_rad_s: f32,
    /// Memory of the excitation (which body directions recent pairs moved
    /// along), s, in [0.1, 3600]. Default 3: about one manoeuvre, so that
    /// the first tilts after a long yaw-only phase are recognised as new
    /// information within a second or two (10 s left the worst vehicle of
    /// the standard script at 5.6 % of `|B'|` at 60 s instead of 1.7 %).
    pub excitation_tau_s: f32,
    /// Regularisation of the preconditioner (and the excitation share a
    /// direction needs to count as observed), dimensionless, in [0.01, 1].
    /// Default 0.02: a direction carrying a share `lambda` of the excitation
    /// converges with time constant `tau ((lambda + 0.02) / lambda)^2` —
    /// 1.1 `tau` for the horizontal axes in turns, about 2 `tau` for the
    /// vertical axis with 15 deg tilts (`lambda` near 0.05) — while the
    /// noise-level share of an unexcited axis (below 0.001) gets a gain of a
    /// few per cent of that.
    pub excitation_floor: f32,
    /// Time constant of the learned field strength and of the spread, s, in
    /// [0.05, 600]. Default 2.0: long enough to average over part of a
    /// turn, short enough to follow the estimate as it converges.
    pub monitor_tau_s: f32,
    /// Smallest distance between a sample and an anchor for the pair to be
    /// used, relative to `|B'|`, in [0.02, 1.5]. Default 0.2: 0.1 G in a
    /// 0.5 G field, 30 times the 3 mG noise, so a pair's projection is
    /// measured to a few per cent; a 0.5 G field at 60 deg inclination gets
    /// there after about 25 deg of yaw, and 15 deg tilts still make pairs
    /// (0.3 leaves the worst standard-script vehicle at 2.4 % at 60 s
    /// instead of 1.7 %).
    pub min_pair_separation: f32,
    /// Smallest distance between a new anchor and the last one, relative to
    /// `|B'|`, in [0.02, 1.5]. Default 0.25: anchors a little farther apart
    /// than a usable pair, so consecutive anchors pair with each other's
    /// neighbourhood and the four anchors cover about 90 deg of yaw.
    pub anchor_spacing: f32,
    /// Time over which raw samples are averaged into one anchor (and over
    /// which rotation is judged), s, in [0, 1]. Default 0.1: twenty samples
    /// at 200 Hz (noise / 4.5), while a 30 deg/s turn moves only 3 deg in
    /// that time. 0 makes every sample a candidate anchor.
    pub anchor_average_s: f32,
    /// Largest rate at which the estimate may move, `|B'|` per second, in
    /// [0.01, 100]. Default 1.0: about what the normal updates need at the
    /// start (an offset of 0.6 `|B'|` with `tau_s` = 0.5 s), and a single
    /// bad sample at 200 Hz moves the estimate by at most 0.5 %.
    pub max_step_rate: f32,
    /// Largest jump of `|c|` between two accepted samples, relative to
    /// `|B'|`, in [0.01, 10]. Default 0.2: a turn moves `|c|` by far less
    /// between ticks even at 10 Hz with an unconverged offset, while a
    /// sensor glitch or a read error does not.
    pub spike_threshold: f32,
    /// How long spikes must persist before their level is accepted as real,
    /// s, in [0, 60]. Default 1.0: longer than any glitch, short enough that
    /// a real change is followed promptly.
    pub spike_recovery_s: f32,
    /// Once converged, the largest deviation of `|c|` from `|B'|` that is
    /// not a disturbance, relative to `|B'|`, in [0.01, 1]. Default 0.1:
    /// ten times the converged spread; a steel structure or a power line
    /// nearby exceeds it.
    pub disturbance_threshold: f32,
    /// How long a disturbance must persist before it is taken as a new
    /// environment, s, in [0, 3600]. Default 10: flying past a disturbance
    /// takes less, landing on a new site takes more.
    pub disturbance_recovery_s: f32,
    /// RMS deviation of `|c|` from `|B'|`, relative to `|B'|`, at or below
    /// which the estimator is converged, in [0.001, 0.5]. Default 0.015:
    /// a horizontal error of a few per cent of `|B'|`, above the 0.6 % noise
    /// floor of 3 mG in 0.5 G.
    pub converged_spread: f32,
    /// Learning time, with every direction observed and the spread
    /// continuously at or below [`converged_spread`](Self::converged_spread),
    /// needed before convergence is declared, s, in [0, 3600]. Default 5:
    /// ten `tau_s`, so that the spread has seen a good part of a turn rather
    /// than a moment of hover.
    pub converged_hold_s: f32,
}

impl Default for HardIronConfig {
    fn default() -> Self {
        Self {
            tau_s: 0.5,
            tau_converged_s: 5.0,
            tau_long_s: 120.0,
            min_rotation_rate_rad_s: 0.087,
            excitation_tau_s: 3.0,
            excitation_floor: 0.02,
            monitor_tau_s: 2.0,
            min_pair_separation: 0.2,
            anchor_spacing: 0.25,
            anchor_average_s: 0.1,
            max_step_rate: 1.0,
            spike_threshold: 0.2,
            spike_recovery_s: 1.0,
            disturbance_threshold: 0.1,
            disturbance_recovery_s: 10.0,
            converged_spread: 0.015,
            converged_hold_s: 5.0,
        }
    }
}

impl HardIronConfig {
    /// `Ok` when every field is finite and in its documented range, else the
    /// error naming the first one that is not.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("tau_s", self.tau_s, 0.05, 600.0)?;
        check_range("tau_converged_s", self.tau_converged_s, self.tau_s, 3600.0)?;
        check_range(
            "tau_long_s",
            self.tau_long_s,
            self.tau_converged_s,
            36_000.0,
        )?;
        check_range(
            "min_rotation_rate_rad_s",
            self.min_rotation_rate_rad_s,
            0.0,
            1.0,
        )?;
        check_range("excitation_tau_s", self.excitation_tau_s, 0.1, 3600.0)?;
        check_range("excitation_floor", self.excitation_floor, 0.01, 1.0)?;
        check_range("monitor_tau_s", self.monitor_tau_s, 0.05, 600.0)?;
        check_range("min_pair_separation", self.min_pair_separation, 0.02, 1.5)?;
        check_range("anchor_spacing", self.anchor_spacing, 0.02, 1.5)?;
        check_range("anchor_average_s", self.anchor_average_s, 0.0, 1.0)?;
        check_range("max_step_rate", self.max_step_rate, 0.01, 100.0)?;
        check_range("spike_threshold", self.spike_threshold, 0.01, 10.0)?;
        check_range("spike_recovery_s", self.spike_recovery_s, 0.0, 60.0)?;
        check_range(
            "disturbance_threshold",
            self.disturbance_threshold,
            0.01,
            1.0,
        )?;
        check_range(
            "disturbance_recovery_s",
            self.disturbance_recovery_s,
            0.0,
            3600.0,
        )?;
        check_range("converged_spread", self.converged_spread, 0.001, 0.5)?;
        check_range("converged_hold_s", self.converged_hold_s, 0.0, 3600.0)?;
        Ok(())
    }
}

/// What one [`HardIronEstimator::update`] did with its sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum HardIronUpdate {
    /// The estimate took a step.
    Learned,
    /// Accepted, nothing learned: the field is not turning (slower than
    /// [`HardIronConfig::min_rotation_rate_rad_s`]), no anchor is far enough
    /// away to pair with, or this is the first sample.
    Idle,
    /// Accepted, learning held: by the caller (`learn = false`) or by the
    /// disturbance detector ([`HardIronStatus::disturbed`]).
    Frozen,
    /// `|c|` jumped by more than [`HardIronConfig::spike_threshold`]: ignored.
    RejectedSpike,
    /// Non-finite or zero field, or a bad `dt_s`: ignored, state unchanged.
    RejectedInvalid,
}

/// Flags and internal figures of the [`HardIronEstimator`], for logs and for
/// the caller's decisions.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HardIronStatus {
    /// The offset is trustworthy along the directions flown (see the module
    /// docs): enough learning and a small spread.
    pub converged: bool,
    /// Learning is frozen by the disturbance detector.
    pub disturbed: bool,
    /// RMS deviation of `|c|` from the learned `|B'|`, relative to `|B'|`;
    /// `None` before the first accepted sample.
    pub spread: Option<f32>,
    /// Steps taken (saturating).
    pub updates: u32,
    /// Samples rejected as spikes (saturating).
    pub rejected_spikes: u32,
    /// Anchors currently stored, 0 to [`ANCHORS`].
    pub anchors: u8,
    /// Share of the recent excitation along each body axis (the diagonal of
    /// the moving mean of `u u^T`, summing to about 1 once learning has run
    /// for [`HardIronConfig::excitation_tau_s`]). A small `z` share means the
    /// vertical component has not been observed: tilt the vehicle.
    pub excitation: Vec3,
}

/// The in-flight hard-iron estimator (see the module docs).
///
/// Plain `Copy` data: it can be saved, compared or swapped. The
/// configuration is validated once, by [`new`](Self::new) or
/// [`restore`](Self::restore).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HardIronEstimator {
    config: HardIronConfig,
    /// `s_hat`, body FRD, gauss.
    offset: Vec3,
    /// Raw (motor-compensated, not offset-corrected) anchor samples.
    anchors: [Vec3; ANCHORS],
    /// dt-weighted sum of the raw samples of the anchor being averaged, G s.
    block_sum: Vec3,
    /// Learning time of the block being averaged, s, spike-rejected ticks
    /// included, so that a lost sample does not shift later blocks.
    block_s: f32,
    /// Weight of the samples in `block_sum`, s.
    block_w: f32,
    /// Mean of the last completed block of raw samples, to tell rotation
    /// from hover.
    last_block: Vec3,
    /// Moving mean of `u u^T` over the pairs used: which body directions
    /// were excited (trace 1 once learning has run for a while).
    excitation: Sym3,
    /// `|c|` of the last accepted sample, G; 0 before the first one (an
    /// accepted `|c|` is never 0).
    last_norm: f32,
    /// Learned `|B'|`, G; 0 while unknown.
    field: f32,
    /// Moving mean of `(|c| - |B'|)^2`, G^2.
    spread2: f32,
    /// Learning time with the spread continuously at or below threshold, s.
    settled_s: f32,
    /// Duration of the current run of spike rejections, s.
    spike_s: f32,
    /// Duration of the current disturbance, s.
    disturbed_s: f32,
    updates: u32,
    rejected_spikes: u32,
    anchor_count: u8,
    /// Ring slot written next; the newest anchor is the one before it.
    anchor_next: u8,
    converged: bool,
    /// Learning time since convergence, s (grows the time constant).
    learned_converged_s: f32,
    disturbed: bool,
    /// `last_block` holds a block.
    blocks_seen: bool,
    /// Every direction has carried at least `excitation_floor` of the
    /// excitation at some time since the start.
    observed_3d: bool,
    /// `field` came from [`HardIronEstimator::restore`] and may be reported.
    field_restored: bool,
}

impl HardIronEstimator {
    /// A fresh estimator: zero offset, field strength unknown.
    pub fn new(config: HardIronConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            offset: Vec3::ZERO,
            anchors: [Vec3::ZERO; ANCHORS],
            block_sum: Vec3::ZERO,
            block_s: 0.0,
            block_w: 0.0,
            last_block: Vec3::ZERO,
            excitation: Sym3::ZERO,
            last_norm: 0.0,
            field: 0.0,
            spread2: 0.0,
            settled_s: 0.0,
            spike_s: 0.0,
            disturbed_s: 0.0,
            updates: 0,
            rejected_spikes: 0,
            anchor_count: 0,
            anchor_next: 0,
            converged: false,
            learned_converged_s: 0.0,
            disturbed: false,
            blocks_seen: false,
            observed_3d: false,
            field_restored: false,
        })
    }

    /// Warm start from saved values: the offset `s_hat` (body FRD, gauss) and
    /// the learned `|B'|` (gauss, `None` if unknown).
    ///
    /// The estimator starts unconverged (it confirms the saved offset from
    /// data) but corrects with the saved offset from the first sample. A
    /// non-finite offset, or a field strength that is not finite and
    /// positive, is refused with `parameter` `"offset_g"` or
    /// `"field_strength_g"`.
    pub fn restore(
        config: HardIronConfig,
        offset_g: Vec3,
        field_strength_g: Option<f32>,
    ) -> Result<Self, ConfigError> {
        let mut est = Self::new(config)?;
        if !offset_g.norm_squared().is_finite() {
            return Err(ConfigError {
                parameter: "offset_g",
            });
        }
        est.offset = offset_g;
        if let Some(f) = field_strength_g {
            if !(f.is_finite() && f > 0.0 && (f * f).is_finite()) {
                return Err(ConfigError {
                    parameter: "field_strength_g",
                });
            }
            est.field = f;
            est.field_restored = true;
        }
        Ok(est)
    }

    /// The configuration in use.
    pub fn config(&self) -> &HardIronConfig {
        &self.config
    }

    /// The estimated offset `s_hat`, body FRD, gauss.
    pub fn offset_g(&self) -> Vec3 {
        self.offset
    }

    /// `field_g - s_hat`: the sample with the hard iron removed. Plain
    /// arithmetic: validate the input first (as [`update`](Self::update)
    /// does) if it may be non-finite.
    pub fn corrected(&self, field_g: Vec3) -> Vec3 {
        field_g - self.offset
    }

    /// The learned field strength `|B'|`, gauss: `Some` once converged (or
    /// when restored with a value). Before that the internal value, which
    /// scales the thresholds, is still moving with the offset.
    pub fn field_strength_g(&self) -> Option<f32> {
        ((self.converged || self.field_restored) && self.field > 0.0).then_some(self.field)
    }

    /// `status().converged`, without building the rest of the status.
    pub fn is_converged(&self) -> bool {
        self.converged
    }

    /// Flags and internal figures.
    pub fn status(&self) -> HardIronStatus {
        let spread = (self.field > 0.0 && self.last_norm > 0.0)
            .then(|| math::sqrt(self.spread2.max(0.0)) / self.field);
        HardIronStatus {
            converged: self.converged,
            disturbed: self.disturbed,
            spread,
            updates: self.updates,
            rejected_spikes: self.rejected_spikes,
            anchors: self.anchor_count,
            excitation: self.excitation_seen(),
        }
    }

    /// Every direction carries at least `excitation_floor` of the excitation
    /// seen: the smallest eigenvalue of the normalised moving mean of
    /// `u u^T` is at least the floor (Sylvester's criterion on the shifted
    /// matrix, so no eigenvalues are computed).
    fn fully_excited(&self) -> bool {
        let w = self.excitation.trace();
        // Also false for a NaN trace.
        if w.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
            return false;
        }
        let m = self.excitation.scale(1.0 / w);
        let eps = self.config.excitation_floor;
        let (xx, yy, zz) = (m.xx - eps, m.yy - eps, m.zz - eps);
        let minor2 = xx * yy - m.xy * m.xy;
        let det = xx * (yy * zz - m.yz * m.yz) - m.xy * (m.xy * zz - m.yz * m.xz)
            + m.xz * (m.xy * m.yz - yy * m.xz);
        xx > 0.0 && minor2 > 0.0 && det > 0.0
    }

    fn excitation_seen(&self) -> Vec3 {
        let w = self.excitation.trace();
        if w > 0.0 {
            let k = 1.0 / w;
            Vec3::new(self.excitation.xx, self.excitation.yy, self.excitation.zz) * k
        } else {
            Vec3::ZERO
        }
    }

    /// One motor-compensated sample `field_g` (body FRD, gauss), `dt_s` (s)
    /// after the previous one. `learn = false` holds learning (the caller's
    /// own disturbance detector) while spike tracking goes on.
    ///
    /// A non-finite or zero field, or a `dt_s` not in (0, [`MAX_DT_S`]], is
    /// rejected and leaves the state unchanged.
    pub fn update(&mut self, field_g: Vec3, dt_s: f32, learn: bool) -> HardIronUpdate {
        let c2 = self.corrected(field_g).norm_squared();
        self.update_with_norm(field_g, math::sqrt(c2), dt_s, learn)
    }

    /// [`update`](Self::update) with `norm = |field_g - offset_g()|` already
    /// computed by the caller (the pipeline's disturbance check needs it too).
    pub(crate) fn update_with_norm(
        &mut self,
        field_g: Vec3,
        norm: f32,
        dt_s: f32,
        learn: bool,
    ) -> HardIronUpdate {
        let b2 = field_g.norm_squared();
        // Range tests, which NaN fails too: `x <= f32::MAX` is finiteness for
        // a positive `x`. A zero norm: the sample equals the offset, no
        // direction; a non-finite one: the difference overflows.
        let positive_finite = |x: f32| x > 0.0 && x <= f32::MAX;
        let valid = positive_finite(b2) && dt_s > 0.0 && dt_s <= MAX_DT_S;
        if !(valid && positive_finite(norm)) {
            return HardIronUpdate::RejectedInvalid;
        }

        if self.last_norm <= 0.0 {
            // The first sample only seeds the spike reference: if it is
            // itself a spike, the recovery path throws it away.
            self.last_norm = norm;
            if self.field <= 0.0 {
                self.field = norm;
            }
            return HardIronUpdate::Idle;
        }

        let cfg = &self.config;
        if abs(norm - self.last_norm) > cfg.spike_threshold * self.field {
            self.spike_s += dt_s;
            if self.spike_s < cfg.spike_recovery_s {
                self.rejected_spikes = self.rejected_spikes.saturating_add(1);
                self.block_s += math::min(dt_s, MAX_LEARN_DT_S);
                return HardIronUpdate::RejectedSpike;
            }
            // Persistent: a real change of level. Start again from it, and
            // do not mix it into the block being averaged.
            self.spike_s = 0.0;
            self.last_norm = norm;
            self.break_blocks();
            return HardIronUpdate::Idle;
        }
        self.spike_s = 0.0;
        self.last_norm = norm;

        if !learn {
            self.break_blocks();
            return HardIronUpdate::Frozen;
        }

        if self.converged {
            if abs(norm - self.field) > cfg.disturbance_threshold * self.field {
                self.disturbed_s += dt_s;
                if self.disturbed_s < cfg.disturbance_recovery_s {
                    self.disturbed = true;
                    self.break_blocks();
                    return HardIronUpdate::Frozen;
                }
                self.relearn(norm);
            } else {
                self.disturbed_s = 0.0;
                self.disturbed = false;
            }
        }

        // A long tick (a gap, or a log slower than 10 Hz) counts as one
        // sample, not as seconds of data.
        let learn_s = math::min(dt_s, MAX_LEARN_DT_S);
        self.block_sum += field_g * learn_s;
        self.block_w += learn_s;
        self.block_s += learn_s;
        // Done when nearer to full length than one more tick would get it:
        // a 10 Hz log whose stamps fall a hair short of 0.1 s still learns
        // on every sample rather than on every second one.
        if self.block_s + 0.5 * learn_s < self.config.anchor_average_s {
            return HardIronUpdate::Idle;
        }
        self.learn_block()
    }

    /// The learning step, once per completed block: the block mean is the
    /// sample, the previous block mean gives the step directions, and the
    /// block's duration is the step's weight.
    fn learn_block(&mut self) -> HardIronUpdate {
        // The block's span judges rotation; only its accepted samples weigh
        // the step, so a burst of rejected spikes adds no weight.
        let span_s = self.block_s;
        let dt_s = self.block_w;
        let mean = self.block_sum * (1.0 / dt_s);
        self.clear_block();
        let c2 = (mean - self.offset).norm_squared();
        if !(mean.is_finite() && c2.is_finite() && c2 > 0.0) {
            return HardIronUpdate::Idle;
        }
        let prev = self.last_block;
        let min_move = self.config.min_rotation_rate_rad_s * span_s * self.field;
        let moving = self.blocks_seen && (mean - prev).norm_squared() >= square(min_move);
        self.last_block = mean;
        self.blocks_seen = true;

        let step = if moving {
            self.step(mean, prev, c2, dt_s)
        } else {
            None
        };
        self.monitor(math::sqrt(c2), dt_s);
        self.store_anchor(mean);

        let cfg = &self.config;
        let result = match step {
            Some((s, excitation)) => {
                if self.converged {
                    self.learned_converged_s =
                        math::min(self.learned_converged_s + dt_s, cfg.tau_long_s);
                }
                self.offset += s;
                self.excitation = excitation;
                self.updates = self.updates.saturating_add(1);
                if self.fully_excited() {
                    self.observed_3d = true;
                }
                if self.spread2 <= square(cfg.converged_spread * self.field) && self.observed_3d {
                    self.settled_s += dt_s;
                } else {
                    self.settled_s = 0.0;
                }
                HardIronUpdate::Learned
            }
            None => HardIronUpdate::Idle,
        };
        if self.settled_s >= cfg.converged_hold_s {
            self.converged = true;
        }
        result
    }

    /// The preconditioned, averaged Kaczmarz step for the raw block mean `b`
    /// (with `|c|^2` = `c2`), with the excitation moving mean and its weight
    /// updated by the pairs it used; `None` when no anchor is far enough or
    /// the step fails its health check. `prev` is the previous block mean,
    /// which gives the step directions; `dt_s` the learning time of the block.
    fn step(&self, b: Vec3, prev: Vec3, c2: f32, dt_s: f32) -> Option<(Vec3, Sym3)> {
        let cfg = &self.config;
        let min_d2 = square(cfg.min_pair_separation * self.field);
        let count = usize::from(self.anchor_count);
        // Direction from the previous block, magnitudes from this one: their
        // noises are independent, so the noise of `c2` cannot correlate with
        // the direction it is applied along (see the module docs).
        let pair = |anchor: Vec3| {
            let d = prev - anchor;
            let d2 = d.norm_squared();
            (d2 >= min_d2 && d2 > 0.0 && (b - anchor).norm_squared() >= min_d2).then_some((d, d2))
        };
        // Pairs weighted by |d|^2, their information: the noise of a pair's
        // projection, and the noise of its direction, go as 1 / |d|.
        let mut sum = Vec3::ZERO;
        let mut dd = Sym3::ZERO;
        let mut weight = 0.0f32;
        for (d, d2) in self.anchors.iter().take(count).filter_map(|&a| pair(a)) {
            let c1 = prev - d - self.offset;
            sum += d * ((c2 - c1.norm_squared()) * 0.5);
            dd = dd + Sym3::outer(d, 1.0);
            weight += d2;
        }
        if weight <= 0.0 {
            return None;
        }
        let m = 1.0 / weight;
        let uu = dd.scale(m);

        let a = math::min(dt_s / cfg.excitation_tau_s, 1.0);
        let excitation = self.excitation + (uu + self.excitation.scale(-1.0)).scale(a);
        // Each `u u^T` has trace 1, so the trace of the moving mean is the
        // weight of the data in it: dividing by it gives the excitation seen
        // so far, not diluted by the zero it started from.
        let seen = excitation.scale(1.0 / excitation.trace());
        let a_inv = seen.inverse_plus(cfg.excitation_floor)?;
        let precondition = |v: Vec3| a_inv.mul(seen.mul(a_inv.mul(v)));

        // At most half of any pair's projection (in the preconditioned metric)
        // is removed per step, whatever the block length.
        let worst_gain = self
            .anchors
            .iter()
            .take(count)
            .filter_map(|&a| pair(a))
            .fold(0.0f32, |g, (d, d2)| {
                math::max(g, d.dot(precondition(d)) / d2)
            });
        let tau = if self.converged {
            math::min(
                cfg.tau_converged_s + 0.25 * self.learned_converged_s,
                cfg.tau_long_s,
            )
        } else {
            cfg.tau_s
        };
        let k = math::min(dt_s / tau, MAX_GAIN / math::max(worst_gain, 1.0));
        let step = (precondition(sum) * (k * m)).clamp_norm(cfg.max_step_rate * self.field * dt_s);
        let ok = step.is_finite() && (self.offset + step).norm_squared().is_finite();
        ok.then_some((step, excitation))
    }

    /// Moving field strength and spread.
    fn monitor(&mut self, norm: f32, dt_s: f32) {
        let a = math::min(dt_s / self.config.monitor_tau_s, 1.0);
        let dev = norm - self.field;
        self.spread2 += a * (dev * dev - self.spread2);
        self.field += a * dev;
    }

    /// Stores the block mean as a new anchor when it is far enough from the
    /// newest one.
    fn store_anchor(&mut self, mean: Vec3) {
        let newest = usize::from(self.anchor_next)
            .checked_sub(1)
            .unwrap_or(ANCHORS - 1);
        let far = match self.anchors.get(newest) {
            Some(&last) if self.anchor_count > 0 => {
                (mean - last).norm_squared() >= square(self.config.anchor_spacing * self.field)
            }
            _ => true,
        };
        if far {
            if let Some(slot) = self.anchors.get_mut(usize::from(self.anchor_next)) {
                *slot = mean;
            }
            self.anchor_next = if usize::from(self.anchor_next) + 1 >= ANCHORS {
                0
            } else {
                self.anchor_next + 1
            };
            if usize::from(self.anchor_count) < ANCHORS {
                self.anchor_count += 1;
            }
        }
    }

    fn clear_block(&mut self) {
        self.block_sum = Vec3::ZERO;
        self.block_s = 0.0;
        self.block_w = 0.0;
    }

    /// A break in the stream of learning samples (a freeze, a change of
    /// level): the block being averaged is dropped and the next block does
    /// not take its step direction from one before the break.
    fn break_blocks(&mut self) {
        self.clear_block();
        self.blocks_seen = false;
    }

    /// A lasting disturbance: the environment changed. Keep the offset,
    /// forget what depends on the old `|B'|`.
    fn relearn(&mut self, norm: f32) {
        self.converged = false;
        self.learned_converged_s = 0.0;
        self.disturbed = false;
        self.field_restored = false;
        self.disturbed_s = 0.0;
        self.settled_s = 0.0;
        self.anchor_count = 0;
        self.anchor_next = 0;
        self.break_blocks();
        self.field = norm;
        self.spread2 = 0.0;
    }
}

/// A symmetric 3x3 matrix.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sym3 {
    xx: f32,
    yy: f32,
    zz: f32,
    xy: f32,
    xz: f32,
    yz: f32,
}

impl Sym3 {
    const ZERO: Self = Self {
        xx: 0.0,
        yy: 0.0,
        zz: 0.0,
        xy: 0.0,
        xz: 0.0,
        yz: 0.0,
    };

    /// `k v v^T`.
    fn outer(v: Vec3, k: f32) -> Self {
        Self {
            xx: k * v.x * v.x,
            yy: k * v.y * v.y,
            zz: k * v.z * v.z,
            xy: k * v.x * v.y,
            xz: k * v.x * v.z,
            yz: k * v.y * v.z,
        }
    }

    fn trace(&self) -> f32 {
        self.xx + self.yy + self.zz
    }

    fn scale(self, k: f32) -> Self {
        Self {
            xx: k * self.xx,
            yy: k * self.yy,
            zz: k * self.zz,
            xy: k * self.xy,
            xz: k * self.xz,
            yz: k * self.yz,
        }
    }

    fn mul(&self, v: Vec3) -> Vec3 {
        Vec3::new(
            self.xx * v.x + self.xy * v.y + self.xz * v.z,
            self.xy * v.x + self.yy * v.y + self.yz * v.z,
            self.xz * v.x + self.yz * v.y + self.zz * v.z,
        )
    }

    /// `(self + eps I)^-1` for a positive semi-definite `self` and `eps > 0`,
    /// whose determinant is then at least `eps^3`; `None` if rounding or a
    /// corrupted matrix says otherwise.
    fn inverse_plus(&self, eps: f32) -> Option<Self> {
        let (xx, yy, zz) = (self.xx + eps, self.yy + eps, self.zz + eps);
        let (xy, xz, yz) = (self.xy, self.xz, self.yz);
        let adj = Self {
            xx: yy * zz - yz * yz,
            yy: xx * zz - xz * xz,
            zz: xx * yy - xy * xy,
            xy: xz * yz - xy * zz,
            xz: xy * yz - xz * yy,
            yz: xy * xz - xx * yz,
        };
        let det = xx * adj.xx + xy * adj.xy + xz * adj.xz;
        (det.is_finite() && det >= 0.5 * eps * eps * eps).then(|| adj.scale(1.0 / det))
    }
}

impl core::ops::Add for Sym3 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self {
            xx: self.xx + o.xx,
            yy: self.yy + o.yy,
            zz: self.zz + o.zz,
            xy: self.xy + o.xy,
            xz: self.xz + o.xz,
            yz: self.yz + o.yz,
        }
    }
}

#[inline]
fn abs(x: f32) -> f32 {
    if x < 0.0 { -x } else { x }
}

#[inline]
fn square(x: f32) -> f32 {
    x * x
}

#[cfg(test)]
mod tests {
    use super::*;

    /// splitmix64, for seeded noise without a dependency.
    struct Rng(u64);

    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in [0, 1).
        fn uniform(&mut self) -> f32 {
            (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
        }
        /// Standard normal (Box-Muller).
        fn normal(&mut self) -> f32 {
            let u1 = self.uniform().max(1e-7);
            let u2 = self.uniform();
            libm::sqrtf(-2.0 * libm::logf(u1)) * libm::cosf(core::f32::consts::TAU * u2)
        }
        fn noise(&mut self, sigma: f32) -> Vec3 {
            Vec3::new(self.normal(), self.normal(), self.normal()) * sigma
        }
        fn direction(&mut self) -> Vec3 {
            loop {
                let v = Vec3::new(self.normal(), self.normal(), self.normal());
                let n = v.norm();
                if n > 1e-3 {
                    return v * (1.0 / n);
                }
            }
        }
    }

    /// `R^T v` for `R = Rz(yaw) Ry(pitch) Rx(roll)`: a NED vector seen in the body.
    fn body_from_ned(roll: f32, pitch: f32, yaw: f32, v: Vec3) -> Vec3 {
        let (sy, cy) = libm::sincosf(yaw);
        let (sp, cp) = libm::sincosf(pitch);
        let (sr, cr) = libm::sincosf(roll);
        // Rz^T
        let a = Vec3::new(cy * v.x + sy * v.y, -sy * v.x + cy * v.y, v.z);
        // Ry^T
        let b = Vec3::new(cp * a.x - sp * a.z, a.y, sp * a.x + cp * a.z);
        // Rx^T
        Vec3::new(b.x, cr * b.y + sr * b.z, -sr * b.y + cr * b.z)
    }

    /// 0.5 G at 60 deg inclination, 3 deg declination.
    fn earth() -> Vec3 {
        let (si, ci) = libm::sincosf(60f32.to_radians());
        let (sd, cd) = libm::sincosf(3f32.to_radians());
        Vec3::new(0.5 * ci * cd, 0.5 * ci * sd, 0.5 * si)
    }

    /// Attitude at time `t`: yaw at `yaw_rate` rad/s, roll and pitch
    /// sinusoids of amplitude `tilt` rad at incommensurate periods.
    fn attitude(t: f32, yaw_rate: f32, tilt: f32) -> (f32, f32, f32) {
        let roll = tilt * libm::sinf(t * 0.9);
        let pitch = tilt * libm::sinf(t * 0.55 + 1.0);
        (roll, pitch, yaw_rate * t)
    }

    struct Flight {
        rate_hz: f32,
        yaw_rate: f32,
        tilt: f32,
        noise_g: f32,
        offset: Vec3,
    }

    impl Flight {
        fn sample(&self, rng: &mut Rng, t: f32) -> Vec3 {
            let (r, p, y) = attitude(t, self.yaw_rate, self.tilt);
            body_from_ned(r, p, y, earth()) + self.offset + rng.noise(self.noise_g)
        }

        /// Runs for `duration_s`; returns the estimator and the first time at
        /// which the error fell (and stayed until the end) below `within_g`.
        fn run(
            &self,
            est: &mut HardIronEstimator,
            rng: &mut Rng,
            duration_s: f32,
            within_g: f32,
        ) -> Option<f32> {
            let dt = 1.0 / self.rate_hz;
            let n = (duration_s * self.rate_hz) as usize;
            let mut since = None;
            for i in 0..n {
                let t = i as f32 * dt;
                est.update(self.sample(rng, t), dt, true);
                let err = (est.offset_g() - self.offset).norm();
                if err <= within_g {
                    since.get_or_insert(t + dt);
                } else {
                    since = None;
                }
            }
            since
        }
    }

    fn est() -> HardIronEstimator {
        HardIronEstimator::new(HardIronConfig::default()).unwrap()
    }

    #[test]
    fn identity_18_is_exact() {
        let mut rng = Rng(1);
        let s = Vec3::new(0.1, -0.2, 0.05);
        let s_hat = Vec3::new(-0.1, 0.1, 0.2);
        for _ in 0..100 {
            let b1 = body_from_ned(rng.normal(), rng.normal(), rng.normal(), earth()) + s;
            let b2 = body_from_ned(rng.normal(), rng.normal(), rng.normal(), earth()) + s;
            let (c1, c2) = (b1 - s_hat, b2 - s_hat);
            let lhs = c2.norm_squared() - c1.norm_squared();
            let rhs = 2.0 * (c2 - c1).dot(s - s_hat);
            assert!((lhs - rhs).abs() < 1e-5, "{lhs} vs {rhs}");
        }
    }

    #[test]
    fn random_offsets_converge_under_tilted_turns() {
        let mut worst = 0.0f32;
        for seed in 0..10u64 {
            let mut rng = Rng(seed);
            let mag = 0.05 + 0.3 * rng.uniform(); // 0.1-0.7 |B|
            let flight = Flight {
                rate_hz: 200.0,
                yaw_rate: 30f32.to_radians(),
                tilt: 15f32.to_radians(),
                noise_g: 0.003,
                offset: rng.direction() * mag,
            };
            let mut e = est();
            let t = flight.run(&mut e, &mut rng, 60.0, 0.01);
            let err = (e.offset_g() - flight.offset).norm();
            worst = worst.max(err);
            // Within 2 % of |B| (10 mG), and reached within 30 s.
            assert!(
                t.is_some_and(|t| t <= 30.0),
                "seed {seed}: {t:?}, err {err}"
            );
            assert!(e.status().converged, "seed {seed}");
            let f = e.field_strength_g().unwrap();
            assert!((f - 0.5).abs() < 0.01, "seed {seed}: |B| {f}");
        }
        // Noise-limited, not bias-limited: far below the 10 mG bound.
        assert!(worst < 0.004, "worst {worst}");
    }

    #[test]
    fn convergence_does_not_depend_on_the_tick_rate() {
        let mut times = [0.0f32; 3];
        for (slot, rate) in times.iter_mut().zip([10.0f32, 200.0, 1000.0]) {
            let mut rng = Rng(7);
            let flight = Flight {
                rate_hz: rate,
                yaw_rate: 30f32.to_radians(),
                tilt: 15f32.to_radians(),
                noise_g: 0.003,
                offset: Vec3::new(0.2, -0.1, 0.1),
            };
            let mut e = est();
            *slot = flight.run(&mut e, &mut rng, 40.0, 0.025).unwrap();
        }
        let (lo, hi) = times
            .iter()
            .fold((f32::MAX, 0.0f32), |(lo, hi), &t| (lo.min(t), hi.max(t)));
        assert!(lo > 1.0 && hi < 15.0, "{times:?}");
        assert!(hi - lo < 0.35 * hi, "{times:?}");
    }

    #[test]
    fn the_unit_of_the_field_does_not_matter() {
        // The same flight in gauss and in milligauss: the same estimate, scaled.
        let flight = Flight {
            rate_hz: 100.0,
            yaw_rate: 40f32.to_radians(),
            tilt: 15f32.to_radians(),
            noise_g: 0.003,
            offset: Vec3::new(-0.15, 0.2, 0.05),
        };
        let mut g = est();
        let mut mg = est();
        let mut rng = Rng(3);
        for i in 0..4000 {
            let t = i as f32 * 0.01;
            let b = flight.sample(&mut rng, t);
            let r1 = g.update(b, 0.01, true);
            let r2 = mg.update(b * 1000.0, 0.01, true);
            assert_eq!(r1, r2, "tick {i}");
        }
        let d = g.offset_g() * 1000.0 - mg.offset_g();
        assert!(d.norm() < 1e-3 * mg.offset_g().norm(), "{d:?}");
        let err = (g.offset_g() - flight.offset).norm();
        assert!(err < 0.01, "{err}");
    }

    #[test]
    fn yaw_only_learns_x_and_y_and_leaves_z_alone() {
        for seed in 0..5u64 {
            let mut rng = Rng(100 + seed);
            let flight = Flight {
                rate_hz: 200.0,
                yaw_rate: 30f32.to_radians(),
                tilt: 0.0,
                noise_g: 0.003,
                offset: rng.direction() * 0.25,
            };
            let mut e = est();
            let z0 = flight.offset.z.abs();
            let mut grown = 0.0f32;
            for i in 0..(200 * 90) {
                e.update(flight.sample(&mut rng, i as f32 * 0.005), 0.005, true);
                grown = grown.max((e.offset_g().z - flight.offset.z).abs() - z0);
            }
            let err = e.offset_g() - flight.offset;
            // Horizontal: within 1 % of |B| (5 mG).
            assert!(
                err.x.abs() < 0.005 && err.y.abs() < 0.005,
                "seed {seed}: {err:?}"
            );
            // Vertical: unobservable. Its error must not grow by more than
            // 1.5 % of |B| at any time: the noise of the step directions
            // while the large horizontal error is removed moves it a little
            // (1.1 % at worst here), and nothing moves it afterwards.
            assert!(grown < 0.0075, "seed {seed}: z error grew by {grown}");
            // And the estimator says so.
            let st = e.status();
            assert!(!st.converged, "seed {seed}");
            assert!(st.excitation.z < 0.005, "seed {seed}: {:?}", st.excitation);
            assert!((st.excitation.x + st.excitation.y - 1.0).abs() < 0.01);
        }
    }

    #[test]
    fn hover_without_rotation_never_moves_the_offset() {
        let mut rng = Rng(5);
        let s = Vec3::new(0.1, 0.05, -0.1);
        let mut e = est();
        let b = body_from_ned(0.02, -0.03, 1.0, earth()) + s;
        for _ in 0..200 * 600 {
            let r = e.update(b + rng.noise(0.003), 0.005, true);
            assert!(matches!(r, HardIronUpdate::Idle), "{r:?}");
        }
        assert_eq!(e.offset_g(), Vec3::ZERO);
        assert!(!e.status().converged);
        assert_eq!(e.field_strength_g(), None);
    }

    fn converged(seed: u64, offset: Vec3) -> (HardIronEstimator, Flight, Rng) {
        let mut rng = Rng(seed);
        let flight = Flight {
            rate_hz: 200.0,
            yaw_rate: 30f32.to_radians(),
            tilt: 15f32.to_radians(),
            noise_g: 0.003,
            offset,
        };
        let mut e = est();
        flight.run(&mut e, &mut rng, 30.0, 0.01);
        assert!(e.status().converged);
        (e, flight, rng)
    }

    #[test]
    fn a_spike_is_rejected_and_a_lasting_change_is_followed() {
        let (mut e, flight, mut rng) = converged(21, Vec3::new(0.1, 0.1, 0.1));
        let before = e.offset_g();
        let spikes = e.status().rejected_spikes;
        let b = flight.sample(&mut rng, 30.0);
        assert_eq!(
            e.update(b + Vec3::new(5.0, 0.0, 0.0), 0.005, true),
            HardIronUpdate::RejectedSpike
        );
        assert_eq!(e.offset_g(), before);
        assert_eq!(e.status().rejected_spikes, spikes + 1);
        // A level shift that persists is accepted after the recovery time.
        let shift = Vec3::new(0.0, 0.0, 0.3);
        let mut accepted_at = None;
        for i in 0..400 {
            let r = e.update(
                flight.sample(&mut rng, 30.0 + i as f32 * 0.005) + shift,
                0.005,
                true,
            );
            if r != HardIronUpdate::RejectedSpike {
                accepted_at.get_or_insert(i);
            }
        }
        // 1 s at 200 Hz: recovery on the 200th tick (the first spike counted too).
        let at = accepted_at.unwrap();
        assert!((195..=200).contains(&at), "{at}");
    }

    #[test]
    fn a_disturbance_freezes_learning_and_a_lasting_one_restarts_it() {
        let (mut e, flight, mut rng) = converged(22, Vec3::new(-0.1, 0.2, 0.0));
        let before = e.offset_g();
        // A 15 % stronger field, ramped in so it is not a spike.
        let mut t = 30.0;
        let mut frozen = 0;
        for i in 0..(200 * 9) {
            let gain = 1.0 + 0.15 * (i as f32 / 20.0).min(1.0);
            let b = (flight.sample(&mut rng, t) - flight.offset) * gain + flight.offset;
            if e.update(b, 0.005, true) == HardIronUpdate::Frozen {
                frozen += 1;
            }
            t += 0.005;
        }
        assert!(frozen > 200 * 8, "{frozen}");
        assert!(e.status().disturbed);
        let moved = (e.offset_g() - before).norm();
        assert!(moved < 0.005, "{moved}");
        // Past the 10 s recovery: learning again, converging on the new field.
        for _ in 0..(200 * 30) {
            let b = (flight.sample(&mut rng, t) - flight.offset) * 1.15 + flight.offset;
            e.update(b, 0.005, true);
            t += 0.005;
        }
        assert!(!e.status().disturbed);
        assert!(e.status().converged);
        let f = e.field_strength_g().unwrap();
        assert!((f - 0.575).abs() < 0.01, "{f}");
        assert!((e.offset_g() - flight.offset).norm() < 0.01);
    }

    #[test]
    fn learn_false_holds_the_offset() {
        let mut rng = Rng(9);
        let flight = Flight {
            rate_hz: 200.0,
            yaw_rate: 60f32.to_radians(),
            tilt: 15f32.to_radians(),
            noise_g: 0.003,
            offset: Vec3::new(0.3, 0.0, 0.0),
        };
        let mut e = est();
        for i in 0..2000 {
            let r = e.update(flight.sample(&mut rng, i as f32 * 0.005), 0.005, false);
            assert!(
                matches!(r, HardIronUpdate::Frozen | HardIronUpdate::Idle),
                "{r:?}"
            );
        }
        assert_eq!(e.offset_g(), Vec3::ZERO);
        assert_eq!(e.status().updates, 0);
    }

    #[test]
    fn bad_input_leaves_the_state_unchanged() {
        let (mut e, flight, mut rng) = converged(23, Vec3::new(0.0, -0.2, 0.1));
        let good = flight.sample(&mut rng, 30.0);
        let before = e;
        let bad_fields = [
            Vec3::new(f32::NAN, 0.0, 0.0),
            Vec3::new(0.0, f32::INFINITY, 0.0),
            Vec3::new(0.0, 0.0, f32::NEG_INFINITY),
            Vec3::ZERO,
            Vec3::new(1e30, 0.0, 0.0),
            flight.offset * 0.0 + e.offset_g(),
        ];
        for f in bad_fields {
            assert_eq!(
                e.update(f, 0.005, true),
                HardIronUpdate::RejectedInvalid,
                "{f:?}"
            );
            assert_eq!(e, before);
        }
        for dt in [0.0, -0.005, f32::NAN, f32::INFINITY, 2.0] {
            assert_eq!(
                e.update(good, dt, true),
                HardIronUpdate::RejectedInvalid,
                "{dt}"
            );
            assert_eq!(e, before);
        }
    }

    #[test]
    fn config_is_validated() {
        assert!(HardIronEstimator::new(HardIronConfig::default()).is_ok());
        type Spoil = fn(&mut HardIronConfig);
        let cases: [(&str, Spoil); 6] = [
            ("tau_s", |c| c.tau_s = 0.0),
            ("tau_converged_s", |c| c.tau_converged_s = 0.2),
            ("min_pair_separation", |c| c.min_pair_separation = f32::NAN),
            ("anchor_average_s", |c| c.anchor_average_s = -1.0),
            ("spike_threshold", |c| c.spike_threshold = f32::INFINITY),
            ("converged_spread", |c| c.converged_spread = 0.0),
        ];
        for (name, spoil) in cases {
            let mut c = HardIronConfig::default();
            spoil(&mut c);
            assert_eq!(
                HardIronEstimator::new(c),
                Err(ConfigError { parameter: name })
            );
        }
    }

    #[test]
    fn restore_starts_from_the_saved_offset() {
        let s = Vec3::new(0.1, -0.1, 0.2);
        let e = HardIronEstimator::restore(HardIronConfig::default(), s, Some(0.5)).unwrap();
        assert_eq!(e.offset_g(), s);
        assert_eq!(e.field_strength_g(), Some(0.5));
        assert_eq!(
            e.corrected(s + Vec3::new(0.3, 0.0, 0.0)),
            Vec3::new(0.3, 0.0, 0.0)
        );
        let cfg = HardIronConfig::default();
        assert_eq!(
            HardIronEstimator::restore(cfg, Vec3::new(f32::NAN, 0.0, 0.0), None),
            Err(ConfigError {
                parameter: "offset_g"
            })
        );
        for f in [0.0, -0.5, f32::NAN] {
            assert_eq!(
                HardIronEstimator::restore(cfg, s, Some(f)),
                Err(ConfigError {
                    parameter: "field_strength_g"
                })
            );
        }
    }

    #[test]
    fn preconditioner_algebra() {
        let mut rng = Rng(4);
        for _ in 0..50 {
            let mut m = Sym3::ZERO;
            for _ in 0..5 {
                let u = rng.direction();
                m = m + Sym3::outer(u, 0.2);
            }
            let eps = 0.02;
            let inv = m.inverse_plus(eps).unwrap();
            for v in [
                Vec3::new(1.0, 0.0, 0.0),
                Vec3::new(0.0, 1.0, 0.0),
                Vec3::new(0.0, 0.0, 1.0),
            ] {
                let back = inv.mul(m.mul(v) + v * eps);
                assert!((back - v).norm() < 1e-4, "{back:?} vs {v:?}");
            }
            assert!((m.trace() - 1.0).abs() < 1e-5);
        }
        // Excited only in x and y: not fully excited; add z and it is.
        let mut e = est();
        e.excitation =
            Sym3::outer(Vec3::new(1.0, 0.0, 0.0), 0.5) + Sym3::outer(Vec3::new(0.0, 1.0, 0.0), 0.5);
        assert!(!e.fully_excited());
        e.excitation = e.excitation + Sym3::outer(Vec3::new(0.0, 0.6, 0.8), 0.05);
        assert!(e.fully_excited());
        let tilted = Vec3::new(0.0, 0.6, 0.8);
        e.excitation = Sym3::outer(Vec3::new(1.0, 0.0, 0.0), 0.5) + Sym3::outer(tilted, 0.5);
        assert!(!e.fully_excited());
    }

    #[test]
    fn state_is_small() {
        let size = core::mem::size_of::<HardIronEstimator>();
        let config = core::mem::size_of::<HardIronConfig>();
        assert!(size - config <= 160, "state {}", size - config);
        assert!(size <= 228, "{size}");
    }
}
