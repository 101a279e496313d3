//! GNSS heading-bias estimator (paper eq. 22–30, corrected, plus an
//! accelerometer method that is not in the paper).
//!
//! # What is estimated
//!
//! A magnetic field that is constant in the navigation frame (steel in the
//! ground, a building, a wrong declination in the configuration) adds to the
//! Earth field, so the horizontal field the compass sees is the Earth's turned
//! by a constant angle. Once every body-frame disturbance is removed, the
//! tilt-compensated true heading is off by that constant (eq. 22):
//!
//! ```text
//! psi_m = psi + rho            psi_m: measured, psi: true, both clockwise from true north
//! ```
//!
//! (the tilt compensation works on `Rz(psi)^T B_n`, whose horizontal part is
//! turned by exactly `rho` whatever the roll and pitch). The estimate
//! `rho_hat` is removed from every heading (eq. 27):
//! `psi_hat = wrap(psi_m - rho_hat)`, see [`YawBiasEstimator::corrected`].
//!
//! Complex numbers below stand for horizontal NED vectors, `z = north + i east`;
//! a clockwise turn by `a` (looking down) is a product with `e^{i a}`, and the
//! levelled frame of [`crate::frame`] turns into NED as `z_n = e^{i psi} z_l`.
//!
//! The two methods, the latency, the estimate with its prior, and the GNSS
//! samples are summed up below; the derivation, gates and measurements of
//! each are in the docs of its own file under `src/experts/yaw_bias/`, beside its
//! code.
//!
//! # Course method (paper eq. 23–30)
//!
//! Early in a forward run in a velocity-controlled mode the vehicle
//! accelerates where its nose really points, so the GNSS course
//! `psi_v = atan2(v_e, v_n)` (eq. 28) stands for the true heading and
//!
//! ```text
//! e = wrap(psi_hat - psi_v) = wrap(rho - rho_hat)       (eq. 29, sign reversed)
//! rho_hat <- rho_hat + k_psi e                          (eq. 30)
//! ```
//!
//! with `k_psi = max(w / (I + w), course_gain)` from the information sum
//! (*Estimate* below). The printed `e = psi_v - psi_hat` diverges, and eq. 23,
//! 25 and 28 are printed in other sign conventions. A sample is used only
//! while the stick commands forward/backward velocity alone, early in a run
//! from rest, above a ground-speed floor set by the GNSS noise and at a small
//! yaw rate; by default only on GNSS ticks that carry no accelerometer
//! (`course_with_accel`). In a replayed log the recording autopilot's velocity
//! loop bends the course toward its own wrong heading, so there this method
//! alone recovers only part of `rho`. Derivation and gates: `course.rs`.
//!
//! # Acceleration method (not in the paper)
//!
//! The horizontal specific force, levelled, rotated into NED with the
//! *measured* heading and integrated over a GNSS interval, is the GNSS
//! velocity change over that interval turned by the bias:
//!
//! ```text
//! F = integral of e^{i psi_m(t)} f_l(t) dt = e^{i rho} dv,    rho = arg(sum z_F conj(z_v))
//! ```
//!
//! Neither the velocity loop nor a steady wind bends this relation, so the
//! method is unbiased in closed and open loop alike and needs no pilot input
//! (it is allowed unless `forward_only == Some(false)`). Gates, weights and
//! why the intervals of a push telescope: `acceleration.rs`.
//!
//! # Latency (learned, not configured)
//!
//! A GNSS velocity arrives `L` late (0.05–0.25 s on real receivers), so `F`
//! is taken over the interval shifted back by `L`, and a wrong `L` biases the
//! acceleration method. The estimator learns `L` from the flight: for each
//! of [`DELAYS`] candidates `0, 0.05, ..., 0.3 s` ([`MAX_LATENCY_S`]) it
//! compares the length `|F(d)|`, which no heading error changes, with
//! `|dv|`, adds the chi-square mismatch to the candidate's cost, and uses the
//! vertex of the parabola through the best candidate and its neighbours, with
//! the configured `gnss_latency_s` and `gnss_latency_sigma_s` as the prior
//! ([`YawBiasStatus::gnss_latency_s`], [`YawBiasStatus::gnss_latency_sigma_s`]).
//! Cost, delay bank and measurements: `latency.rs`.
//!
//! # Estimate
//!
//! Both methods vote into one information vector `S` (a complex number): its
//! length is the information `I` (rad^-2) and its argument the estimate; a
//! vote measuring `m` with weight `w` adds `w e^{i m}`, a scalar Kalman update
//! of the angle for small disagreements. `S` starts at the prior and is
//! capped at `1 / min_sigma_rad^2`, so a changed bias is still followed. The
//! votes' mean resultant length `R = |S| / W` ([`YawBiasStatus::consistency`])
//! tells agreeing votes from noise: below `min_consistency` the estimate is
//! not called converged and the applied bias goes back to the prior's centre.
//! The applied `rho_hat` ([`YawBiasEstimator::bias_rad`]) follows the
//! estimate at no more than `max_slew_rad_s`, and only on ticks where learning
//! is allowed. Details: `estimate.rs`.
//!
//! # Prior
//!
//! The prior `P = e^{i rho_0} / sigma_0^2` (of [`YawBiasEstimator::new`] or
//! [`YawBiasEstimator::restore`]) stays in `S` as one more vote. Once this
//! flight's votes alone are trustworthy and disagree with it by more than
//! `prior_conflict_sigmas` combined standard deviations, it is dropped
//! ([`YawBiasStatus::prior_dropped`]), so a bias restored from another site
//! does not hold the estimate back. The test and what a kept prior costs:
//! `estimate.rs`.
//!
//! # The AHRS tilt error (what is left)
//!
//! An attitude error `delta` of the roll and pitch the estimator is given
//! (a real AHRS: a few tenths of a degree, wandering over seconds) does two
//! things here:
//!
//! * the heading `psi_m` is off by about `tan(inclination) delta`, so each
//!   vote measures `rho` plus that error at its own time (0.3 deg of tilt
//!   error gives 0.5 deg at 60 deg inclination);
//! * the levelled specific force gets `g delta` of gravity: `F` over an
//!   interval gains `g delta T`, whose part across `dv` turns the vote by
//!   `g delta_perp / a` for a horizontal acceleration `a`.
//!
//! The leak's angle error falls as `1/a`, like the GNSS noise's
//! (`sigma_dv / |dv|`), so the weights `|dv|^2 / sigma^2` already rank votes
//! by it: weighting by acceleration against `g delta` would change nothing
//! between acceleration votes. What the weights cannot do is average the leak
//! within a push: `delta` stays put for its correlation time (2 s in the
//! simulator), longer than a push, so each push carries one draw of
//! `g delta_perp / a_push` whatever its number of intervals, and only the
//! number of pushes averages it. Nor can the GNSS see it: over a quiet
//! stretch of length `D` before a push the leak is measured with noise
//! `sqrt(2) sigma_v / D`, 0.07 m/s^2 for one second, more than `g delta`
//! (0.05 m/s^2) itself.
//!
//! Measured on the simulator's standard flight, fed the true heading
//! (`tests/yaw_bias.rs` setting): the error of one push's votes is 0.9 deg
//! RMS with no attitude error (the GNSS noise at the push's end points,
//! `sqrt(2) sigma_v / |dv_push|` = 0.8 deg for a 5 m/s push) and 1.3 deg with
//! the simulator's 0.3 deg; over a flight's 16 pushes that leaves the
//! estimate 0.0–0.6 deg off over the scored last 40 % (median 0.13 deg, 40
//! flights; seed 11: 0.59 deg closed loop, 0.04 deg with the attitude error
//! switched off). In the pipeline the heading's own errors during the pushes
//! (hard-iron and motor-model residuals, the tilt error's heading term) move
//! it by another -0.3 to +0.4 deg (median 0.07 deg). Seed 11 closed loop, the
//! worst standard flight, has 0.50 deg of heading-bias error in the scored
//! window (0.90 deg before the prior test) and 0.86 deg heading RMS (1.10
//! before; 0.66 deg with the true bias). That is the
//! floor of this estimator on that script; more pushes, harder pushes or a
//! better AHRS lower it.
//!
//! # GNSS samples
//!
//! Shared by both methods. The configured noise `gnss_velocity_noise_m_s`
//! sets every gate; a receiver's reported speed accuracy only weighs a sample
//! against the flight's typical figure, and the sample is skipped only when
//! that accuracy is absurd (negative, or above `max_speed_accuracy_m_s`), which
//! [`YawBiasStatus::blocked`] reports. A velocity jump beyond
//! `max_accel_m_s2 * dt + 6 sigma_dv` is an outlier (after
//! [`OUTLIER_RECOVERY`] in a row the new velocity is taken as the reference);
//! a gap longer than `max_gnss_gap_s` breaks continuity. Details: `gnss.rs`.
//!
//! # One sample over three ticks
//!
//! In the pipeline a sample's work is spread over three ticks, none of
//! which also runs a part of the hard-iron solve: on its own tick the
//! cumulative forces at the candidate delays and the velocity change are
//! taken from the integral as that tick has it; at the start of the next,
//! with the state as the sample's tick left it, the latency costs and both
//! methods' votes; on the one after, the estimate `arg(sum)`, the flags
//! and the output's goal. The applied bias therefore moves two ticks after
//! the sample, and [`YawBiasEstimator::is_converged`] on the vote's tick is
//! still the one before it ([`YawBiasEstimator::status`] settles the votes
//! on a copy first). [`YawBiasEstimator::update`] does all of it at once.
//!
//! # Bad input
//!
//! A tick with any non-finite number, or `dt_s <= 0`, is refused with
//! [`YawBiasInputError`] and leaves the state untouched (its specific force is
//! then missing from the integral; a long run of refused ticks is caught by the
//! magnitude gate). A tick longer than `max_gnss_gap_s` (a stalled caller)
//! breaks continuity like a GNSS gap. Absurd but finite values are gated: a velocity above
//! [`MAX_SPEED_M_S`] is an outlier, a specific force above [`MAX_ACCEL_M_S2`]
//! counts as no accelerometer.

pub mod acceleration;
mod config;
pub mod course;
pub mod estimate;
pub mod gnss;
pub mod latency;
#[cfg(test)]
mod testing;

pub use acceleration::acceleration_bias;
pub use config::YawBiasConfig;
pub use course::{course_error, course_rad};
pub use gnss::{GnssVelocity, MAX_SPEED_M_S, OUTLIER_RECOVERY};
pub use latency::{DELAY_STEP_S, DELAYS, MAX_LATENCY_S, SNAPSHOT_SPACING_S, SNAPSHOTS};

use crate::error::{ConfigError, Parameter};
use crate::frame::{Tilt, Vec3, level_to_ne, wrap_pi};
use crate::math;

use course::Phase;
use gnss::Sample;
use latency::Snapshot;

/// Time stamp of an event that never happened (a tick without a usable
/// accelerometer, say), s: far before any window, finite so that shifting it
/// never makes a NaN.
const NEVER_S: f32 = -1.0e6;

/// A specific force above this (m/s^2, about 16 g, the top range of common
/// IMUs) is treated as a missing accelerometer sample.
pub const MAX_ACCEL_M_S2: f32 = 160.0;

/// One tick's input.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct YawBiasInput {
    /// Time since the previous tick, s (> 0).
    pub dt_s: f32,
    /// `psi_m`: true-north heading after every body-frame correction and the
    /// declination, *before* bias removal, rad.
    pub heading_rad: f32,
    /// Roll and pitch.
    pub tilt: Tilt,
    /// A GNSS velocity that arrived on this tick.
    pub gnss: Option<GnssVelocity>,
    /// `Some(true)` while the pilot commands forward/backward velocity alone,
    /// `Some(false)` otherwise, `None` if the source does not report it.
    pub forward_only: Option<bool>,
    /// Body rates, FRD, rad/s.
    pub gyro_rad_s: Option<Vec3>,
    /// Specific force, body FRD, m/s^2 (reads about `(0, 0, -9.81)` level and still).
    pub accel_m_s2: Option<Vec3>,
    /// `(sin, cos)` of `heading_rad` when the caller already has them (the
    /// pipeline does, from the heading itself); `None` computes them (about
    /// 60 instructions on a Cortex-M4F, [`math::sin_cos`]).
    pub heading_sin_cos: Option<(f32, f32)>,
}

/// Why a tick was refused. The state is unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum YawBiasInputError {
    /// A number in the input is NaN or infinite.
    NonFinite,
    /// `dt_s` is zero or negative.
    NonPositiveDt,
}

impl core::fmt::Display for YawBiasInputError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::NonFinite => "heading-bias input is not finite",
            Self::NonPositiveDt => "heading-bias tick interval is not positive",
        })
    }
}

impl core::error::Error for YawBiasInputError {}

/// Why a GNSS sample gave no vote to a method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum YawBiasSkip {
    /// Learning is frozen by the caller (`learn == false`).
    Frozen,
    /// The pilot input does not allow it (`forward_only` is `Some(false)`, or not
    /// `Some(true)` for the course method).
    NotForwardOnly,
    /// No usable accelerometer over the interval (acceleration method), or the
    /// accelerometer method has the tick (course method, `course_with_accel` off).
    NoAccelerometer,
    /// Yaw rate above the gate during the interval.
    YawRate,
    /// The receiver reports an absurd speed accuracy (negative, or worse than
    /// `max_speed_accuracy_m_s`).
    SpeedAccuracy,
    /// The velocity jumped: an outlier, ignored.
    Outlier,
    /// First sample, or after a gap, a refused sample or a recovered outlier:
    /// the sample only re-anchors.
    Discontinuity,
    /// Acceleration method: velocity change too small against the noise.
    WeakAcceleration,
    /// Acceleration method: `|F|` and `|dv|` disagree.
    MagnitudeMismatch,
    /// Course method: not in the early, rising phase of a run.
    NotEarlyPhase,
    /// Course method: velocity change below the ground-speed floor.
    BelowSpeedFloor,
}

/// What one method made of a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum YawBiasVerdict {
    /// No GNSS sample on this tick.
    NoSample,
    /// The sample voted.
    Used {
        /// The measured bias minus the estimate before the vote, rad.
        innovation_rad: f32,
        /// The change of the estimate, rad (the applied bias follows it at a
        /// bounded rate).
        step_rad: f32,
    },
    /// The sample did not vote.
    Skipped(YawBiasSkip),
}

/// The result of [`YawBiasEstimator::update`].
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum YawBiasUpdate {
    /// The tick was refused; the state is unchanged.
    Rejected(YawBiasInputError),
    /// The tick was used.
    Used {
        /// The acceleration method's verdict.
        acceleration: YawBiasVerdict,
        /// The course method's verdict.
        course: YawBiasVerdict,
    },
}

/// A snapshot for logs and health checks.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct YawBiasStatus {
    /// `rho_hat` as applied, rad.
    pub bias_rad: f32,
    /// The estimate `rho_hat` is slewing to, rad (equal once it has caught up).
    pub estimate_rad: f32,
    /// Formal 1-sigma uncertainty of the estimate, `1/sqrt(I)`, rad.
    pub sigma_rad: f32,
    /// RMS of the recent innovations (both methods, exponentially weighted over
    /// about ten votes), rad.
    pub spread_rad: f32,
    /// Acceleration-method intervals that voted.
    pub acceleration_votes: u32,
    /// Course-method samples that voted.
    pub course_votes: u32,
    /// Runs that gave at least one course vote.
    pub course_runs: u16,
    /// GNSS samples rejected as outliers.
    pub outliers: u16,
    /// Mean resultant length of the votes, in [0, 1] (1: all agree).
    pub consistency: f32,
    /// `sigma_rad <= converged_sigma_rad` and `consistency >= min_consistency`.
    pub converged: bool,
    /// The prior no longer counts: it conflicted with this flight's votes and
    /// was dropped (a restored bias that was stale, say after flying somewhere
    /// else), or a very long flight discounted it away. The estimate rests on
    /// this flight's data alone.
    pub prior_dropped: bool,
    /// The GNSS latency in use, s: learned from the flight (see *Latency* in
    /// the module docs), the configured `gnss_latency_s` until the data
    /// separate the candidates.
    pub gnss_latency_s: f32,
    /// Its 1-sigma uncertainty, s (the prior's until the data say more; 0
    /// when the latency is configured as exact).
    pub gnss_latency_sigma_s: f32,
    /// GNSS intervals that the latency was learned from.
    pub latency_intervals: u32,
    /// Why the last GNSS sample could not teach the stage anything, when the
    /// reason is an input the caller controls: [`YawBiasSkip::SpeedAccuracy`]
    /// (the receiver reported an absurd accuracy) or
    /// [`YawBiasSkip::NoAccelerometer`] (no usable accelerometer, and no
    /// forward-only stick report for the course method either). `None` while
    /// the inputs allow learning, whether or not the flight gives any.
    pub blocked: Option<YawBiasSkip>,
}

/// A GNSS sample's first half done ([`YawBiasEstimator::take_gnss`]),
/// with what its tick said: the second half may wait for the next tick.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TakenSample {
    vel: [f32; 2],
    now: Option<[[f32; 2]; DELAYS]>,
    sample: Sample,
    heading_rad: f32,
    learn: bool,
    forward_only: Option<bool>,
    accel_present: bool,
}

/// Work the pipeline's tick leaves to the next one: a GNSS sample taken
/// on its tick, whose votes come at the start of the next, and then the
/// estimate, flags and goal after those votes, on the tick after that
/// ([`YawBiasEstimator::settle_votes`]), so that no tick pays for both.
///
/// `repr(u8)`: the tag is a byte of its own, `Nothing` a zero (no niche
/// in the sample's fields), so that the idle state is all zeros.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(u8)]
enum Deferred {
    Nothing,
    Sample(TakenSample),
    Votes,
}

/// Why the stage is blocked ([`YawBiasStatus::blocked`]), with explicit
/// discriminants so that "not blocked" is a zero byte.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
enum Blocked {
    No = 0,
    SpeedAccuracy = 1,
    NoAccelerometer = 2,
}

impl Blocked {
    const fn reason(self) -> Option<YawBiasSkip> {
        match self {
            Self::No => None,
            Self::SpeedAccuracy => Some(YawBiasSkip::SpeedAccuracy),
            Self::NoAccelerometer => Some(YawBiasSkip::NoAccelerometer),
        }
    }
}

/// The heading-bias estimator. Plain data; see the module docs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct YawBiasEstimator {
    config: YawBiasConfig,

    // The estimate and the applied bias (`estimate.rs`).
    /// `rho_hat` as applied to the heading: follows `target` at a bounded rate.
    bias: f32,
    /// The estimate, `arg(sum)`.
    target: f32,
    /// Where the output goes: `target` shrunk by its sigma
    /// ([`Self::shrunk_target`]), kept with the flags as the sum changes.
    goal: f32,
    /// Information vector: `|sum|` is the information (rad^-2), `arg(sum)` the estimate.
    sum: [f32; 2],
    /// Total weight behind `sum`, discounted and capped with it (rad^-2):
    /// `|sum| / weight` is the mean resultant length of the votes.
    weight: f32,
    /// Exponentially weighted mean square innovation, rad^2.
    spread2: f32,
    /// The prior's share of `sum`, discounted and capped with it; exactly
    /// zero once dropped (scaling never makes it zero otherwise).
    prior: [f32; 2],
    /// The prior's bias, rad: what the output stays at until the votes
    /// move the estimate further than their uncertainty.
    prior_rad: f32,

    // Acceleration method (`acceleration.rs`; the integral's ring, the delay
    // bank and the latency in `latency.rs`). Times are seconds since the
    // arrival of the last GNSS sample; `g` is the cumulative rotated specific
    // force since then.
    clock_s: f32,
    g: [f32; 2],
    ring: [Snapshot; SNAPSHOTS],
    /// Clock time from which the next snapshot is taken, s.
    next_snapshot_s: f32,
    ring_len: u8,
    ring_head: u8,
    /// The cumulative force at each candidate delay before the arrival of
    /// the reference sample (the last good one), in the current clock's base.
    bank: [[f32; 2]; DELAYS],
    /// `bank` holds the reference sample's values (the ring reached back).
    bank_valid: bool,
    /// Latency cost of each candidate delay, chi-square above the best.
    latency_cost: [f32; DELAYS],
    /// The latency in use, s.
    latency_s: f32,
    latency_intervals: u32,
    /// Clock times at which the last tick without a usable accelerometer,
    /// with a yaw rate above the gate, and with `forward_only == Some(false)`
    /// ended, s ([`NEVER_S`] if none since the last break).
    no_accel_s: f32,
    yaw_s: f32,
    stick_s: f32,
    blocked: Blocked,
    /// What the pipeline's next tick finishes.
    deferred: Deferred,

    // Last good GNSS sample (`gnss.rs`).
    have_ref: bool,
    ref_v: [f32; 2],
    /// Its per-axis variance for the weights, m^2/s^2.
    ref_var: f32,
    /// The flight's typical reported speed accuracy, squared, m^2/s^2 (0
    /// until a sample reports one).
    typical_acc2: f32,
    since_ref_s: f32,
    /// Typical spacing of GNSS samples, s (0 until learnt).
    period_s: f32,
    outlier_streak: u8,

    // Course method (`course.rs`).
    phase: Phase,
    run_s: f32,
    run_voted: bool,
    start_v: [f32; 2],
    last_v: [f32; 2],
    last_speed: f32,
    /// A tick since the last GNSS sample broke the course gates (forward_only, yaw).
    course_broken: bool,
    course_yaw: bool,

    acceleration_votes: u32,
    course_votes: u32,
    course_runs: u16,
    outliers: u16,
    /// The votes' consistency reaches `min_consistency`, as of the last
    /// change of `sum` or `weight`.
    consistent: bool,
    /// [`Self::is_converged`], likewise.
    converged: bool,
}

impl YawBiasEstimator {
    /// A new estimator with a zero bias and `initial_sigma_rad` of prior uncertainty.
    pub fn new(config: YawBiasConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let info = 1.0 / (config.initial_sigma_rad * config.initial_sigma_rad);
        Ok(Self::with_prior(config, 0.0, info))
    }

    /// An estimator that starts from a saved bias with `restore_sigma_rad` of
    /// prior uncertainty.
    pub fn restore(config: YawBiasConfig, bias_rad: f32) -> Result<Self, ConfigError> {
        config.validate()?;
        if !bias_rad.is_finite() {
            return Err(ConfigError {
                parameter: Parameter::BiasRad,
            });
        }
        let info = 1.0 / (config.restore_sigma_rad * config.restore_sigma_rad);
        Ok(Self::with_prior(config, wrap_pi(bias_rad), info))
    }

    fn with_prior(config: YawBiasConfig, bias: f32, info: f32) -> Self {
        let max_info = 1.0 / (config.min_sigma_rad * config.min_sigma_rad);
        let (s, c) = math::sin_cos(bias);
        let info = info.min(max_info);
        // The idle state, all zeros, with the prior and what must not start
        // at zero: the configured latency, the "never" of the timers, the
        // GNSS reference's variance and a consistent start.
        let mut estimator = Self::idle();
        estimator.config = config;
        estimator.bias = bias;
        estimator.target = bias;
        estimator.goal = bias;
        estimator.sum = [info * c, info * s];
        estimator.weight = info;
        estimator.prior = [info * c, info * s];
        estimator.prior_rad = bias;
        estimator.latency_s = config.gnss_latency_s;
        estimator.no_accel_s = NEVER_S;
        estimator.yaw_s = NEVER_S;
        estimator.stick_s = NEVER_S;
        estimator.ref_var = sq(config.gnss_velocity_noise_m_s);
        estimator.consistent = true;
        estimator.refresh_flags();
        estimator
    }

    /// The configuration in use.
    pub fn config(&self) -> &YawBiasConfig {
        &self.config
    }

    /// `rho_hat` as applied to the heading, rad, in (-pi, pi]: saved to flash
    /// and passed to [`Self::restore`] at the next power-up.
    pub fn bias_rad(&self) -> f32 {
        self.bias
    }

    /// The heading with the bias removed, `wrap(psi_m - rho_hat)` (eq. 27), rad.
    pub fn corrected(&self, heading_rad: f32) -> f32 {
        wrap_pi(heading_rad - self.bias)
    }

    /// `status().blocked`, without building the rest of the status.
    pub fn blocked(&self) -> Option<YawBiasSkip> {
        self.blocked.reason()
    }

    /// `status().converged`, without building the rest of the status; on
    /// the pipeline's tick that votes on a deferred sample, as of the votes
    /// before it (they settle on the next tick).
    pub fn is_converged(&self) -> bool {
        self.converged
    }

    /// A GNSS sample, or the estimate after its votes, waits for the next
    /// call of `update_valid`.
    pub(crate) fn has_deferred_work(&self) -> bool {
        self.deferred != Deferred::Nothing
    }

    /// Counters, uncertainty and flags (those of every vote cast, also
    /// while the pipeline has one to settle on its next tick).
    pub fn status(&self) -> YawBiasStatus {
        if self.deferred == Deferred::Votes {
            let mut settled = *self;
            settled.settle_votes();
            return settled.status();
        }
        let sigma = self.sigma();
        YawBiasStatus {
            bias_rad: self.bias,
            estimate_rad: self.target,
            sigma_rad: sigma,
            spread_rad: math::sqrt(self.spread2),
            acceleration_votes: self.acceleration_votes,
            course_votes: self.course_votes,
            course_runs: self.course_runs,
            outliers: self.outliers,
            consistency: self.consistency(),
            converged: self.is_converged(),
            prior_dropped: self.prior == [0.0; 2],
            gnss_latency_s: self.latency_s,
            gnss_latency_sigma_s: self.latency_sigma(),
            latency_intervals: self.latency_intervals,
            blocked: self.blocked.reason(),
        }
    }

    /// One tick (`dt_s > 0`). `learn == false` freezes the estimate (the
    /// tracking of runs and intervals goes on). Non-finite input is refused
    /// without touching the state.
    pub fn update(&mut self, input: &YawBiasInput, learn: bool) -> YawBiasUpdate {
        if let Err(e) = check_input(input) {
            return YawBiasUpdate::Rejected(e);
        }
        let input = YawBiasInput {
            heading_rad: wrap_pi(input.heading_rad),
            heading_sin_cos: input
                .heading_sin_cos
                .filter(|(s, c)| s.is_finite() && c.is_finite()),
            ..*input
        };
        self.update_valid(&input, learn, false, false)
    }

    /// [`update`](Self::update) for input the caller has already validated
    /// as `check_input` does, with the heading wrapped to (-pi, pi] and its
    /// `(sin, cos)`, if given, finite (the pipeline's is: it drops non-finite
    /// optional inputs, and its heading and interval are good by construction).
    ///
    /// With `per_nose`, `heading_sin_cos` is given and divided by the nose's
    /// horizontal length `c` (see `heading::true_heading_sin_cos_per_nose`),
    /// and the specific force is levelled without dividing by `c`: the same
    /// product, without a root and a division a tick.
    ///
    /// With `defer`, a GNSS sample is only taken on its tick (the forces at
    /// the candidate delays and the velocity change, read as this tick has
    /// them) and voted on at the start of the next call (its verdicts are
    /// then not returned), with the state exactly as this tick leaves it;
    /// the estimate, flags and goal after the votes follow at the start of
    /// the call after that. The dearest tick's work is split in three, and
    /// the applied bias moves two ticks later.
    pub(crate) fn update_valid(
        &mut self,
        input: &YawBiasInput,
        learn: bool,
        per_nose: bool,
        defer: bool,
    ) -> YawBiasUpdate {
        // A sample deferred from the last tick, voted on with the state as
        // that tick left it: nothing below has moved it yet. Its estimate
        // and flags then follow on the tick after, so that neither tick
        // pays for both.
        match core::mem::replace(&mut self.deferred, Deferred::Nothing) {
            Deferred::Sample(taken) => {
                self.vote_on(&taken, true);
            }
            Deferred::Votes => self.settle_votes(),
            Deferred::Nothing => {}
        }
        let dt = input.dt_s;
        let heading = input.heading_rad;
        let down = input.tilt.down();

        let max_yaw_rate = self.config.max_yaw_rate_rad_s;
        let yaw_ok = input
            .gyro_rad_s
            .is_none_or(|w| w.dot(down).abs() <= max_yaw_rate);
        let stick_ok = input.forward_only != Some(false);

        if dt > self.config.max_gnss_gap_s {
            // A stalled caller: nothing before this tick connects to what follows.
            self.break_continuity();
            return YawBiasUpdate::Used {
                acceleration: YawBiasVerdict::Skipped(YawBiasSkip::Discontinuity),
                course: YawBiasVerdict::Skipped(YawBiasSkip::Discontinuity),
            };
        }

        // Integrate the specific force rotated with the measured heading.
        let level = input
            .accel_m_s2
            .filter(|a| a.norm_squared() <= MAX_ACCEL_M_S2 * MAX_ACCEL_M_S2)
            .and_then(|a| {
                if per_nose {
                    let (x, y, z) = input.tilt.level_scaled(a);
                    Some(Vec3::new(x, y, z))
                } else {
                    input.tilt.level(a)
                }
            });
        if let Some(f) = level {
            let (s, c) = input
                .heading_sin_cos
                .unwrap_or_else(|| math::sin_cos(heading));
            let (n, e) = level_to_ne(f.x, f.y, s, c);
            self.g[0] += n * dt;
            self.g[1] += e * dt;
        }
        self.clock_s += dt;
        self.since_ref_s += dt;
        // Only bad ticks store anything: the windows they spoil are found
        // from these times on the next GNSS sample.
        if level.is_none() {
            self.no_accel_s = self.clock_s;
        }
        if !yaw_ok {
            self.yaw_s = self.clock_s;
        }
        if !stick_ok {
            self.stick_s = self.clock_s;
        }
        self.push_snapshot();

        if input.forward_only != Some(true) {
            self.course_broken = true;
        }
        if !yaw_ok {
            self.course_yaw = true;
        }
        if self.phase == Phase::Rising {
            self.run_s += dt;
        }

        let taken = input.gnss.map(|gnss| {
            self.take_gnss(
                &gnss,
                input.forward_only,
                input.accel_m_s2.is_some(),
                heading,
                learn,
                level.is_some(),
            )
        });
        let (acceleration, course) = match taken {
            None => (YawBiasVerdict::NoSample, YawBiasVerdict::NoSample),
            Some(taken) if defer => {
                self.deferred = Deferred::Sample(taken);
                (YawBiasVerdict::NoSample, YawBiasVerdict::NoSample)
            }
            Some(taken) => self.vote_on(&taken, false),
        };
        // The applied bias moves only on ticks where learning is allowed, so a
        // mixed-stick turn or a frozen stretch changes it by exactly nothing.
        if learn && stick_ok {
            self.slew(dt);
        }
        YawBiasUpdate::Used {
            acceleration,
            course,
        }
    }

    /// The first half of a GNSS sample's work (`accel_ok`: this tick had a
    /// usable accelerometer), which reads the integral as the sample's tick
    /// has it: the cumulative forces at the candidate
    /// delays, the velocity change since the reference, and why the stage
    /// is blocked, if it is.
    fn take_gnss(
        &mut self,
        gnss: &GnssVelocity,
        forward_only: Option<bool>,
        accel_present: bool,
        heading: f32,
        learn: bool,
        accel_ok: bool,
    ) -> TakenSample {
        let now = self.bank_now();
        let sample = self.take_sample(gnss);
        self.blocked = if matches!(sample, Sample::Skipped(YawBiasSkip::SpeedAccuracy)) {
            Blocked::SpeedAccuracy
        } else if !accel_ok && forward_only != Some(true) {
            Blocked::NoAccelerometer
        } else {
            Blocked::No
        };
        TakenSample {
            vel: [gnss.north_m_s, gnss.east_m_s],
            now,
            sample,
            heading_rad: heading,
            learn,
            forward_only,
            accel_present,
        }
    }

    /// The second half: both methods' votes, and the integral rebased on
    /// the sample. Exact on the tick after the sample's as well, as long as
    /// it comes before that tick's integration.
    /// (`settle_later`: the estimate after the votes waits for
    /// [`Self::settle_votes`], and the verdicts' steps read 0.)
    /// Out of line: it has two callers, and once a GNSS sample a call costs
    /// little against the 1.4 KiB of a second copy.
    #[inline(never)]
    fn vote_on(
        &mut self,
        taken: &TakenSample,
        settle_later: bool,
    ) -> (YawBiasVerdict, YawBiasVerdict) {
        let (vel, learn) = (taken.vel, taken.learn);
        let verdicts = match taken.sample {
            Sample::Skipped(why) => (YawBiasVerdict::Skipped(why), YawBiasVerdict::Skipped(why)),
            Sample::Reanchored => {
                self.set_bank(taken.now);
                self.end_run();
                self.phase = Phase::Idle;
                self.course_step(vel, speed_of(vel), 0.0);
                let v = YawBiasVerdict::Skipped(YawBiasSkip::Discontinuity);
                (v, v)
            }
            Sample::Continuous(interval) => {
                let acc = self.acceleration_vote(
                    taken.now,
                    &interval,
                    learn,
                    taken.forward_only,
                    settle_later,
                );
                let use_course = self.config.course_with_accel || !taken.accel_present;
                let course = self.course_vote(
                    vel,
                    interval.dt_s,
                    taken.heading_rad,
                    learn && use_course,
                    use_course,
                    settle_later,
                );
                (acc, course)
            }
        };
        self.rebase();
        self.course_broken = false;
        self.course_yaw = false;
        verdicts
    }

    /// Forgets the integral, the GNSS reference and any run in progress.
    fn break_continuity(&mut self) {
        self.clock_s = 0.0;
        self.g = [0.0; 2];
        self.ring_len = 0;
        self.ring_head = 0;
        self.push_snapshot();
        self.bank_valid = false;
        // Nothing before the break is reachable any more.
        self.no_accel_s = NEVER_S;
        self.yaw_s = NEVER_S;
        self.stick_s = NEVER_S;
        self.have_ref = false;
        self.since_ref_s = 0.0;
        self.outlier_streak = 0;
        self.end_run();
        self.phase = Phase::Idle;
        self.course_broken = false;
        self.course_yaw = false;
    }
}

/// The length of a north/east pair.
fn speed_of(v: [f32; 2]) -> f32 {
    math::sqrt(sq(v[0]) + sq(v[1]))
}

fn sq(x: f32) -> f32 {
    x * x
}

fn check_input(input: &YawBiasInput) -> Result<(), YawBiasInputError> {
    let finite = input.dt_s.is_finite()
        && input.heading_rad.is_finite()
        && input.gnss.is_none_or(|g| g.is_finite())
        && input.gyro_rad_s.is_none_or(Vec3::is_finite)
        && input.accel_m_s2.is_none_or(Vec3::is_finite);
    if !finite {
        return Err(YawBiasInputError::NonFinite);
    }
    if input.dt_s <= 0.0 {
        return Err(YawBiasInputError::NonPositiveDt);
    }
    Ok(())
}

/// The state before [`YawBiasEstimator::new`], every byte zero (so that a
/// `static` holding it lands in `.bss`): the idle pipeline's, not an
/// estimator to update (its configuration is zero).
impl YawBiasEstimator {
    pub(crate) const fn idle() -> Self {
        Self {
            config: YawBiasConfig {
                gnss_latency_s: 0.0,
                gnss_latency_sigma_s: 0.0,
                gnss_velocity_noise_m_s: 0.0,
                max_speed_accuracy_m_s: 0.0,
                max_gnss_gap_s: 0.0,
                max_accel_m_s2: 0.0,
                max_yaw_rate_rad_s: 0.0,
                accel_snr: 0.0,
                accel_magnitude_tolerance: 0.0,
                accel_error_m_s2: 0.0,
                course_gain: 0.0,
                course_noise_max_rad: 0.0,
                rest_speed_m_s: 0.0,
                min_push_accel_m_s2: 0.0,
                course_sigma_floor_rad: 0.0,
                course_window_s: 0.0,
                course_with_accel: false,
                max_slew_rad_s: 0.0,
                min_sigma_rad: 0.0,
                initial_sigma_rad: 0.0,
                restore_sigma_rad: 0.0,
                converged_sigma_rad: 0.0,
                min_consistency: 0.0,
                prior_conflict_sigmas: 0.0,
            },
            bias: 0.0,
            target: 0.0,
            goal: 0.0,
            sum: [0.0; 2],
            weight: 0.0,
            spread2: 0.0,
            prior: [0.0; 2],
            prior_rad: 0.0,
            clock_s: 0.0,
            g: [0.0; 2],
            ring: [Snapshot::ZERO; SNAPSHOTS],
            next_snapshot_s: 0.0,
            ring_len: 0,
            ring_head: 0,
            bank: [[0.0; 2]; DELAYS],
            bank_valid: false,
            latency_cost: [0.0; DELAYS],
            latency_s: 0.0,
            latency_intervals: 0,
            no_accel_s: 0.0,
            yaw_s: 0.0,
            stick_s: 0.0,
            blocked: Blocked::No,
            deferred: Deferred::Nothing,
            have_ref: false,
            ref_v: [0.0; 2],
            ref_var: 0.0,
            typical_acc2: 0.0,
            since_ref_s: 0.0,
            period_s: 0.0,
            outlier_streak: 0,
            phase: Phase::Idle,
            run_s: 0.0,
            run_voted: false,
            start_v: [0.0; 2],
            last_v: [0.0; 2],
            last_speed: 0.0,
            course_broken: false,
            course_yaw: false,
            acceleration_votes: 0,
            course_votes: 0,
            course_runs: 0,
            outliers: 0,
            consistent: false,
            converged: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use core::f32::consts::PI;

    use super::*;
    use crate::yaw_bias::testing::{DEG, DT, Rng, fly, late_gnss, run_profile};

    #[test]
    fn the_per_nose_path_learns_what_the_public_one_does() {
        // Pitched and rolled so far that the nose's horizontal length is
        // about 0.5: a levelled force off by that factor fails the magnitude
        // test, and the votes would differ.
        let (roll, pitch) = (0.25f32, -1.05f32);
        let tilt = Tilt::from_euler(roll, pitch).unwrap();
        let c = tilt.nose_horizontal();
        assert!(c < 0.55);
        let (psi, rho) = (1.2f32, 12.0 * DEG);
        let course = libm::sincosf(psi);
        let (st, ct) = libm::sincosf(pitch);
        let (sr, cr) = libm::sincosf(roll);
        let mut public = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        let mut shared = public;
        let mut rng = Rng(5);
        let mut v_hist = [0.0f32; 64];
        let mut v = 0.0f32;
        for k in 0..(64.0 / DT) as usize {
            let a = run_profile(k as f32 * DT);
            v += a * DT;
            v_hist[k % 64] = v;
            let gnss = late_gnss(k, &v_hist, course, &mut rng);
            // The levelled specific force (forward push, gravity) into the body.
            let (fx, fy, fz) = (a + 0.05 * rng.gauss(), 0.05 * rng.gauss(), -9.81f32);
            let (gx, gz) = (ct * fx - st * fz, st * fx + ct * fz);
            let accel = Vec3::new(gx, cr * fy + sr * gz, -sr * fy + cr * gz);
            let heading = wrap_pi(psi + rho + 0.01 * rng.gauss());
            let input = YawBiasInput {
                dt_s: DT,
                heading_rad: heading,
                tilt,
                gnss,
                forward_only: None,
                gyro_rad_s: Some(Vec3::ZERO),
                accel_m_s2: Some(accel),
                heading_sin_cos: None,
            };
            public.update(&input, true);
            // What the public path computes itself.
            let (s, co) = math::sin_cos(heading);
            let per_nose = YawBiasInput {
                heading_sin_cos: Some((s / c, co / c)),
                ..input
            };
            shared.update_valid(&per_nose, true, true, false);
        }
        let (a, b) = (public.status(), shared.status());
        assert!(a.acceleration_votes >= 20, "{a:?}");
        assert_eq!(a.acceleration_votes, b.acceleration_votes);
        assert!(wrap_pi(a.bias_rad - rho).abs() < 1.0 * DEG, "{a:?}");
        assert!(wrap_pi(a.bias_rad - b.bias_rad).abs() < 1e-4, "{a:?} {b:?}");
    }

    #[test]
    fn deferred_votes_learn_what_immediate_ones_do() {
        // The pipeline's path (a sample voted on at the start of the next
        // tick, its estimate settled on the one after) against votes cast
        // on the sample's own tick: the same sums, the applied bias two
        // ticks later.
        let (psi, rho) = (-0.7f32, -18.0 * DEG);
        let course = libm::sincosf(psi);
        let mut now = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        let mut later = now;
        let mut rng = Rng(9);
        let mut v_hist = [0.0f32; 64];
        let mut v = 0.0f32;
        let ticks = (64.0 / DT) as usize;
        let mut busy_ticks = 0;
        for k in 0..ticks + 3 {
            let a = if k < ticks {
                run_profile(k as f32 * DT)
            } else {
                0.0
            };
            v += a * DT;
            v_hist[k % 64] = v;
            let gnss = if k < ticks {
                late_gnss(k, &v_hist, course, &mut rng)
            } else {
                None
            };
            let input = YawBiasInput {
                dt_s: DT,
                heading_rad: wrap_pi(psi + rho + 0.01 * rng.gauss()),
                tilt: Tilt::LEVEL,
                gnss,
                forward_only: None,
                gyro_rad_s: Some(Vec3::ZERO),
                accel_m_s2: Some(Vec3::new(a + 0.05 * rng.gauss(), 0.0, -9.81)),
                heading_sin_cos: None,
            };
            now.update_valid(&input, true, false, false);
            later.update_valid(&input, true, false, true);
            busy_ticks += usize::from(later.has_deferred_work());
            assert!(!now.has_deferred_work());
        }
        // Settled on its own tick, not only in `status`'s copy.
        assert_eq!((now.target, now.goal), (later.target, later.goal));
        assert_eq!(now.is_converged(), later.is_converged());
        let (a, b) = (now.status(), later.status());
        assert!(a.acceleration_votes >= 20, "{a:?}");
        assert_eq!(a.acceleration_votes, b.acceleration_votes);
        assert_eq!(a.estimate_rad, b.estimate_rad, "{a:?} {b:?}");
        assert_eq!(a.sigma_rad, b.sigma_rad);
        assert!(wrap_pi(a.bias_rad - rho).abs() < 1.0 * DEG, "{a:?}");
        assert!(wrap_pi(a.bias_rad - b.bias_rad).abs() < 1e-4, "{a:?} {b:?}");
        // Each sample leaves work for one tick, and each that voted for a
        // second.
        let samples = ticks / 40;
        assert!(
            (samples..=2 * samples).contains(&busy_ticks),
            "{busy_ticks} ticks with deferred work for {samples} samples"
        );
    }

    #[test]
    fn mixed_stick_learns_exactly_nothing() {
        for &accel in &[true, false] {
            let cfg = YawBiasConfig::default();
            let mut est = YawBiasEstimator::restore(cfg, 0.1).unwrap();
            fly(&mut est, 1.0, 25.0 * DEG, 32.0, accel, Some(false), 9);
            assert_eq!(est.bias_rad(), 0.1);
            assert_eq!(
                est.status().acceleration_votes + est.status().course_votes,
                0
            );
        }
    }

    #[test]
    fn frozen_learns_nothing() {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        let input = YawBiasInput {
            dt_s: DT,
            heading_rad: 0.3,
            tilt: Tilt::LEVEL,
            gnss: Some(GnssVelocity {
                north_m_s: 1.0,
                east_m_s: 0.0,
                down_m_s: None,
                speed_accuracy_m_s: None,
            }),
            forward_only: Some(true),
            gyro_rad_s: None,
            accel_m_s2: Some(Vec3::new(1.0, 0.0, -9.8)),
            heading_sin_cos: None,
        };
        for _ in 0..2000 {
            est.update(&input, false);
        }
        assert_eq!(est.bias_rad(), 0.0);
    }

    #[test]
    fn bad_input_is_refused_without_a_trace() {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        fly(&mut est, 0.2, 15.0 * DEG, 6.0, true, Some(true), 3);
        let before = est;
        let good = YawBiasInput {
            dt_s: DT,
            heading_rad: 0.3,
            tilt: Tilt::LEVEL,
            gnss: Some(GnssVelocity {
                north_m_s: 1.0,
                east_m_s: 0.0,
                down_m_s: None,
                speed_accuracy_m_s: Some(0.1),
            }),
            forward_only: Some(true),
            gyro_rad_s: Some(Vec3::ZERO),
            accel_m_s2: Some(Vec3::new(1.0, 0.0, -9.8)),
            heading_sin_cos: None,
        };
        let nan = f32::NAN;
        let inf = f32::INFINITY;
        let mut bad = [good; 9];
        bad[0].dt_s = nan;
        bad[1].dt_s = 0.0;
        bad[2].dt_s = -DT;
        bad[3].heading_rad = inf;
        bad[4].gnss = good.gnss.map(|g| GnssVelocity {
            north_m_s: nan,
            ..g
        });
        bad[5].gnss = good.gnss.map(|g| GnssVelocity {
            speed_accuracy_m_s: Some(inf),
            ..g
        });
        bad[6].gyro_rad_s = Some(Vec3::new(0.0, nan, 0.0));
        bad[7].accel_m_s2 = Some(Vec3::new(0.0, 0.0, -inf));
        bad[8].gnss = good.gnss.map(|g| GnssVelocity {
            down_m_s: Some(nan),
            ..g
        });
        for (i, b) in bad.iter().enumerate() {
            let out = est.update(b, true);
            assert!(
                matches!(out, YawBiasUpdate::Rejected(_)),
                "case {i}: {out:?}"
            );
            assert_eq!(est, before, "case {i}");
        }
    }

    #[test]
    fn absurd_finite_values_do_not_escape() {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        fly(&mut est, 0.2, 15.0 * DEG, 6.0, true, Some(true), 4);
        for k in 0..400 {
            let huge = if k % 2 == 0 { f32::MAX } else { -1e30 };
            let input = YawBiasInput {
                dt_s: match k % 50 {
                    0 => 1e6,
                    25 => f32::MAX,
                    _ => DT,
                },
                heading_rad: huge,
                tilt: Tilt::LEVEL,
                gnss: (k % 40 == 0).then_some(GnssVelocity {
                    north_m_s: huge,
                    east_m_s: -huge,
                    down_m_s: Some(huge),
                    speed_accuracy_m_s: Some(0.0),
                }),
                forward_only: None,
                gyro_rad_s: Some(Vec3::new(huge, huge, huge)),
                accel_m_s2: Some(Vec3::new(huge, 0.0, huge)),
                heading_sin_cos: None,
            };
            est.update(&input, true);
            let st = est.status();
            assert!(
                est.bias_rad().is_finite() && st.sigma_rad.is_finite(),
                "{st:?}"
            );
            assert!(st.spread_rad.is_finite());
        }
        assert!(est.status().outliers >= 5);
        // And it still works afterwards.
        let votes = est.status().acceleration_votes;
        fly(&mut est, 0.2, 15.0 * DEG, 32.0, true, None, 6);
        assert!(est.status().acceleration_votes > votes + 10);
        let err = wrap_pi(est.bias_rad() - 15.0 * DEG);
        assert!(err.abs() < 1.5 * DEG, "{} deg", err / DEG);
    }

    #[test]
    fn restore_starts_from_the_saved_bias() {
        let est = YawBiasEstimator::restore(YawBiasConfig::default(), 0.3 + 2.0 * PI).unwrap();
        assert!((est.bias_rad() - 0.3).abs() < 1e-5);
        assert!((est.corrected(0.5) - 0.2).abs() < 1e-5);
        assert!((est.corrected(-3.0) - wrap_pi(-3.3)).abs() < 1e-5);
        let st = est.status();
        assert!(
            (st.sigma_rad - 0.087).abs() < 1e-4 && !st.converged,
            "{st:?}"
        );
    }

    #[test]
    fn state_is_small() {
        let size = core::mem::size_of::<YawBiasEstimator>();
        let config = core::mem::size_of::<YawBiasConfig>();
        // Of the 432 bytes besides the configuration, the latency takes 164:
        // the ring of eight snapshots (96 bytes, 60 more than the three a
        // fixed latency needed), the bank of seven cumulative forces (56) and
        // their costs (28). Four hold the output's goal, kept so that the
        // every-tick slew takes no root, and 100 a GNSS sample taken on its
        // tick whose votes wait for the next (its seven forces among them),
        // with a tag byte of its own (4 with padding: no niche, so that the
        // idle state is all zeros).
        assert!(size <= 528, "{size} bytes");
        assert!(
            size - config <= 432,
            "{} bytes besides the configuration",
            size - config
        );
    }
}
