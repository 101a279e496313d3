//! A yaw from GNSS velocity and the IMU alone: a Gaussian-sum filter after
//! Paul Riseborough's `EKFGSF_yaw` (ArduPilot EKF3, PX4 EKF2), and a check
//! of the compass against it ([`CompassCheck`]).
//!
//! The compass is not used at all: a vehicle that accelerates horizontally
//! shows its yaw in how its body-frame specific force turns into the
//! velocity change GNSS sees. Before any acceleration the yaw is unknown
//! over the whole circle, which one Kalman filter cannot represent; a bank
//! of `M` small ones started around the circle, weighted by how well each
//! predicts the GNSS velocity, can.
//!
//! # States and frames
//!
//! Navigation frame NED, body FRD, yaw `psi` clockwise from true north in
//! (-pi, pi] (as in [`crate::frame`]). Each model `k` has the state
//!
//! ```text
//! x = (v_n, v_e, psi)        horizontal NED velocity, m/s; yaw, rad
//! ```
//!
//! with covariance `P` (3 x 3, symmetric, six numbers stored) and a weight
//! `w_k`, the weights summing to 1.
//!
//! # Prediction (the IMU)
//!
//! The tilt is the pipeline's (the down vector `d` in the body, from the
//! autopilot's AHRS). With it the tick's specific force `f` (m/s^2) goes into
//! the levelled frame (the body turned level about its yaw,
//! [`Tilt::level_scaled`]): `(x_l, y_l) = (f_x - (f.d) d_x, d_z f_y - d_y f_z)
//! / c`, `c = cos(pitch) = sqrt(d_y^2 + d_z^2)`; gravity is vertical there and
//! drops out of the horizontal pair. The tick's yaw change is the ZYX yaw
//! rate `(w_y d_y + w_z d_z) / c^2` times `dt`. A levelled pair turns into NED
//! with the yaw, `dv_ne = Rz(psi) (x_l, y_l) dt`, so each model predicts
//!
//! ```text
//! v <- v + Rz(psi) dv_l,     psi <- psi + dpsi
//! ```
//!
//! and its covariance `P <- F P F^T + Q` with the Jacobian of that step,
//!
//! ```text
//!     | 1  0  -dv_e |                 Q = diag(q_v, q_v, q_psi) T
//! F = | 0  1   dv_n |,   (dv_n, dv_e) = Rz(psi) dv_l,
//!     | 0  0    1   |
//! ```
//!
//! `q_v`, `q_psi` the squared random walks of [`GnssYawConfig`], `T` the
//! interval. The per-tick tilt and yaw change are common to every model
//! (they share the tilt), so the IMU is integrated once, not `M` times:
//! in chunks of [`CHUNK_S`] levelled once each (the `delay` module), whose
//! levelled increments are summed in the frame of the yaw at the start of
//! the interval (each turned by the yaw change up to its middle, to second
//! order), `dV = sum Rz(dpsi_0..i) dv_l,i`, `dPsi = sum dpsi_i`, and a model
//! predicts the whole interval in one step with `Rz(psi_k) dV`. Products of
//! `F` of this shape add their corner terms, so the one step's `F` is the
//! product of the ticks' exactly; only where the yaw noise enters within
//! the interval differs. The prediction therefore runs once per GNSS
//! sample (decimated to the GNSS rate): in the unit tests' flight the
//! composite yaw of the decimated filter and of one predicted on every
//! tick differ by at most 0.004 deg, the sigma by 0.5 %
//! (`predicting_every_tick_changes_nothing`), while the per-tick cost drops
//! from `M` sines, cosines and covariance updates to one integration (on
//! the host, `cargo bench --bench step -- gnss-yaw`: see `docs/cost.md`).
//!
//! # Correction (GNSS velocity)
//!
//! A GNSS sample `z = (v_n, v_e)` with per-axis variance `r` (its reported
//! accuracy, at least [`GnssYawConfig::velocity_sigma_m_s`]) observes the
//! first two states, `H = [I_2 0]`:
//!
//! ```text
//! y = z - (v_n, v_e),   S = P[0..2, 0..2] + r I,   K = P H^T S^-1 (3 x 2)
//! x <- x + K y,         P <- P - K H P
//! ```
//!
//! The yaw is corrected through the covariance between it and the
//! velocity that the prediction built (`F`'s corner terms): only a model
//! that has seen an acceleration learns its yaw. The normalised innovation
//! `n = y^T S^-1 y` tests each model.
//!
//! # Weights and the composite
//!
//! Each model's likelihood of the sample is the Gaussian density
//! `p_k = exp(-n_k / 2) / (2 pi sqrt(det S_k))`, and Bayes' rule makes the
//! weights `w_k <- w_k p_k / sum_j w_j p_j`. They are computed relative to
//! the best model (`exp((n_min - n_k) / 2) / sqrt(det S_k)`), which leaves
//! the normalised weights as they are and keeps the products inside `f32`; a
//! weight is held above 1e-5 so that a model can come back, as in the
//! original. The composite yaw is the weighted circular mean and its
//! variance the weighted spread plus the models' own variances,
//!
//! ```text
//! psi_c = atan2(sum w_k sin psi_k, sum w_k cos psi_k)
//! s_c^2 = sum w_k (P_k[2, 2] + wrap(psi_k - psi_c)^2)
//! ```
//!
//! both right across +-pi (the mean of 179 and -179 deg is 180, not 0). The
//! models start at `-pi + (k + 1/2) 2 pi / M` with velocity `z`, variance
//! `r` and a yaw sigma of half their spacing, so before an acceleration the
//! composite sigma is about 100 deg (five models): never trustworthy. The
//! yaw is trustworthy ([`GnssYawEstimator::is_trustworthy`]) while `s_c`
//! is below [`GnssYawConfig::trust_sigma_rad`] and has been, with each
//! composite within three of that sigma of the last one carried by the
//! gyro, for [`GnssYawConfig::settle_s`]: with weak or conflicting evidence
//! the weight can hop from model to model, each hop confident, and that
//! is not a yaw to trust (on a recorded flight the composite hopped by 60
//! to 100 deg between samples with a sigma of 6 deg). Between samples the
//! reported yaw is the composite turned by the yaw change since.
//!
//! # Bad input (each a documented [`GnssYawReject`])
//!
//! - An IMU tick with a non-finite or absurd gyro or specific force, or the
//!   nose within 0.5 deg of vertical, is not integrated; the interval it
//!   belongs to is incomplete, and its sample only re-anchors the models'
//!   velocities (yaws kept, their variance grown by 0.5 rad/s over the
//!   missing time) instead of correcting them.
//! - A tick interval not in (0, `max_imu_dt_s`] (NaN, negative, zero, huge)
//!   or unknown ([`GnssYawEstimator::lose`]), and no sample fused for
//!   `max_gnss_gap_s`, start the bank over from the next sample.
//! - A GNSS sample with a non-finite value, a speed above 200 m/s, or an
//!   accuracy negative or above `max_speed_accuracy_m_s` is skipped; one
//!   while not flying is not fused.
//! - A GNSS sample whose normalised innovation exceeds `gate_sigmas^2` in
//!   every model (a 10 m/s velocity jump) is rejected whole: the models are
//!   predicted, not corrected, and the weights stay. After
//!   [`OUTLIER_RECOVERY`] rejections in a row the velocities are re-anchored
//!   on the new sample (a receiver that really jumped is followed, without
//!   a correction of any yaw).
//! - A correction that would leave a non-finite state, a negative variance
//!   or weights that do not sum to a positive number is not applied (the
//!   prediction stands) and counted; nothing non-finite is ever kept.
//!
//! # The work, spread over ticks
//!
//! Every tick only adds its IMU data to the chunk being filled. The
//! pipeline holds a GNSS sample on its own tick ([`hold_gnss`](GnssYawEstimator::hold_gnss))
//! and queues it on the next with room ([`push_gnss`](GnssYawEstimator::push_gnss):
//! the interval's sums taken); its fusion is then `2 M + 1` parts of
//! [`advance`](GnssYawEstimator::advance), one per call: each model's
//! prediction and innovation test (with the roots and sines the
//! correction needs), each model's correction and weight (the first also
//! the bank's decision), and the composite. The pipeline's
//! [`advance_when`](GnssYawEstimator::advance_when) does one thing a
//! tick on the ticks without a GNSS sample: a held sample, a chunk due to
//! close, or, on a tick with a compass sample (the imu-only ticks carry
//! the hard-iron solve's parts), a part; on any tick once a part has waited
//! [`MAX_PART_WAIT`] ticks. A sample that arrives with parts still waiting
//! finishes them first. The composite is therefore some 15 compass samples
//! late (0.15 s with a 100 Hz compass), the yaw turned meanwhile carried by
//! the gyro. Measured costs: `docs/cost.md`.
//!
//! # Where this one differs from the original
//!
//! - **One tilt for every model.** The original runs a small complementary
//!   AHRS per model, because its yaw and its tilt correction are tied in
//!   each (the gravity estimate is turned by the model's yaw). The pipeline
//!   already has a trustworthy roll and pitch from the autopilot's AHRS
//!   ([`Tick::attitude`](crate::Tick::attitude)), and the per-model AHRS
//!   would cost `M` rotation-matrix updates per tick. With a shared tilt
//!   the per-tick work is one integration for the whole bank, and the
//!   prediction can be decimated exactly (above). The price: the tilt's
//!   error is common to every model instead of being estimated `M` ways, so
//!   it leaks `g delta` of gravity into every model's acceleration alike
//!   (0.05 m/s^2 for 0.3 deg, within the velocity random walk).
//! - **Decimated prediction**, above; the original predicts every model on
//!   every IMU sample.
//! - **Whole-sample rejection.** The original clips each model's
//!   innovation at 5 sigma and always fuses; here a sample beyond the gate
//!   in every model is rejected, as a glitch must not turn the yaw at all,
//!   and clipping is kept for the models beyond it in an accepted sample.
//! - **Random walks per second** instead of noise per IMU sample, so the
//!   tuning does not change with the IMU rate.
//! - **Its own delayed horizon.** The original runs on the EKF's delayed
//!   time horizon; here the IMU is held back by a configured latency
//!   ([`GnssYawConfig::gnss_latency_s`], 0.15 s, in chunks of
//!   [`CHUNK_S`]: the `delay` module) and the yaw turned since is added
//!   back for the present. Against the shared recorded flights' reference
//!   yaw it took the rows within 10 deg from 83 to 90 % on the fastest
//!   flight and from 56 to 96 % on a slow one (`tests/gnss_yaw_real.rs`'s
//!   sweep, before the settle time below was added).
//! - **A steady composite before trust** ([`GnssYawConfig::settle_s`],
//!   above): the original trusts the variance alone.
//!
//! [`Tilt::level_scaled`]: crate::frame::Tilt::level_scaled

mod check;
mod config;
mod delay;

pub use check::CompassCheck;
pub use config::{CompassCheckConfig, GnssYawConfig};
pub use delay::{CHUNK_S, MAX_LATENCY_S};

use delay::{Delay, Interval};

use crate::error::ConfigError;
use crate::frame::{Tilt, Vec3, wrap_pi};
use crate::math;
use crate::yaw_bias::GnssVelocity;

/// Consecutive whole-sample rejections after which the models' velocities
/// are re-anchored on the new sample: a single glitch is never followed, a
/// receiver that really jumped is within a second at 5 Hz.
pub const OUTLIER_RECOVERY: u8 = 3;

/// A GNSS speed above this (m/s) is skipped as absurd.
pub const MAX_SPEED_M_S: f32 = 200.0;

/// Smallest weight a model keeps (as in the original), so that one that
/// fell behind can come back when the others stop explaining the data.
pub const MIN_WEIGHT: f32 = 1e-5;

/// Smallest variance kept on the diagonal of a model's covariance, as in
/// the original: rounding must not make one zero or negative.
const MIN_VARIANCE: f32 = 1e-6;

/// The yaw rate assumed over IMU time that was not integrated, rad/s: its
/// product with the missing time grows the models' yaw sigma.
const MISSING_YAW_RATE_RAD_S: f32 = 0.5;

/// A gyro rate above this (rad/s, 2000 deg/s) or a specific force above
/// this (m/s^2, 16 g) is beyond any IMU's range: a fault.
const MAX_RATE_RAD_S: f32 = 35.0;
const MAX_ACCEL_M_S2: f32 = 160.0;

/// Calls of [`GnssYawEstimator::advance_when`] not allowed to run a part
/// after which one runs anyway: a caller whose allowed ticks never come
/// (no compass at all) still gets each fusion done within
/// `(2 M + 1) (MAX_PART_WAIT + 1)` ticks.
pub const MAX_PART_WAIT: u8 = 8;

/// `cos^2(pitch)` below which the levelled frame is not trusted (the nose
/// within about 0.5 deg of vertical).
const MIN_NOSE_HORIZONTAL2: f32 = 1e-4;

/// A composite yaw and its standard deviation.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GnssYaw {
    /// Yaw, rad, clockwise from true north, (-pi, pi].
    pub yaw_rad: f32,
    /// Its standard deviation, rad.
    pub sigma_rad: f32,
}

/// Why an input was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum GnssYawReject {
    /// The tick interval was not in (0, `max_imu_dt_s`]: the bank starts
    /// over from the next sample.
    Interval,
    /// The gyro or specific force was non-finite or beyond any IMU's range:
    /// the interval is incomplete.
    Imu,
    /// The nose was within 0.5 deg of vertical: the interval is incomplete.
    NoseVertical,
    /// The GNSS sample had a non-finite value or an absurd speed.
    Gnss,
    /// The reported speed accuracy was negative or above
    /// `max_speed_accuracy_m_s`.
    Accuracy,
    /// The vehicle was not flying: the sample was not fused.
    NotFlying,
    /// The sample's innovation was beyond the gate in every model.
    Innovation,
    /// A correction failed its numerical check and was not applied.
    Numerical,
}

impl GnssYawReject {
    const ALL: [Self; 8] = [
        Self::Interval,
        Self::Imu,
        Self::NoseVertical,
        Self::Gnss,
        Self::Accuracy,
        Self::NotFlying,
        Self::Innovation,
        Self::Numerical,
    ];

    /// 1 + its place in `ALL`; 0 stands for none.
    fn code(self) -> u8 {
        Self::ALL
            .iter()
            .position(|&r| r == self)
            .map_or(0, |i| i as u8 + 1)
    }

    fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code).checked_sub(1)?).copied()
    }
}

/// What a GNSS sample did on arrival.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum GnssYawSample {
    /// The bank was (re)started from it.
    Started,
    /// Its fusion is queued ([`GnssYawEstimator::advance`]).
    Queued,
    /// It re-anchored the models' velocities without a correction (after
    /// an incomplete interval or [`OUTLIER_RECOVERY`] rejections).
    Reanchored,
}

/// Counters and the bank's state, for logs.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct GnssYawStatus<const M: usize> {
    /// The bank is running (started from a sample, not reset since).
    pub started: bool,
    /// Each model's yaw, rad, as of its last prediction.
    pub yaw_rad: [f32; M],
    /// Each model's weight.
    pub weight: [f32; M],
    /// Samples fused.
    pub fused: u32,
    /// Samples rejected by the innovation gate.
    pub rejected: u32,
    /// Samples that only re-anchored the velocities.
    pub reanchored: u32,
    /// Times the bank started (over).
    pub starts: u32,
    /// Corrections refused by the numerical check.
    pub numerical: u32,
    /// The last input not used, and why.
    pub last_reject: Option<GnssYawReject>,
    /// Parts of a sample's fusion still waiting.
    pub pending_parts: u8,
}

/// One model: its state, covariance (upper triangle: 00 01 02 11 12 22)
/// and weight, and its innovation statistics between the two passes.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Model {
    v: [f32; 2],
    psi: f32,
    p: [f32; 6],
    w: f32,
    /// Normalised innovation, `det S` and `1 / sqrt(det S)` of the queued
    /// sample, and `(sin, cos)` of the predicted yaw: the correction part's
    /// roots and trigonometry done in the prediction part, to even the two.
    nis: f32,
    det: f32,
    rsd: f32,
    sc: [f32; 2],
}

impl Model {
    /// All zeros, for the idle state; never used before `start`.
    const IDLE: Self = Self {
        v: [0.0; 2],
        psi: 0.0,
        p: [0.0; 6],
        w: 0.0,
        nis: 0.0,
        det: 0.0,
        rsd: 0.0,
        sc: [0.0; 2],
    };

    const ZERO: Self = Self {
        v: [0.0; 2],
        psi: 0.0,
        p: [0.0; 6],
        w: 0.0,
        nis: 0.0,
        det: 1.0,
        rsd: 1.0,
        sc: [0.0, 1.0],
    };
}

/// A queued sample: the interval up to it, the measurement and how far
/// its fusion has got.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Job {
    interval: Interval,
    z: [f32; 2],
    r: f32,
    /// Next part: `0..M` predict, `M..2M` correct (the first decides), `2M`
    /// the composite.
    part: u8,
    nis_min: f32,
    /// Unnormalised new weights' sum and weighted yaw vector.
    sum_w: f32,
    sum_cos: f32,
    sum_sin: f32,
}

/// The Gaussian-sum yaw estimator: `M` three-state EKFs (5 by default). See
/// the module docs. Plain data, no heap; every method is constant time
/// except [`finish`](Self::finish) (at most `2 M + 1` parts).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GnssYawEstimator<const M: usize = 5> {
    config: GnssYawConfig,
    /// Squared random walks and gate, precomputed.
    q_v: f32,
    q_psi: f32,
    gate2: f32,
    trust_var: f32,
    models: [Model; M],
    started: bool,
    /// The interval the next sample is fused over, up to `latency` ago,
    /// and the IMU since.
    live: Interval,
    delay: Delay,
    job: Option<Job>,
    /// The composite as of its epoch, its variance, and the yaw turned
    /// from that epoch to the start of `live`.
    composite: GnssYaw,
    composite_var: f32,
    since_composite_rad: f32,
    since_fused_s: f32,
    /// How long the composite has been confident and steady, s.
    steady_s: f32,
    /// The last tick's interval, s (0 when unknown).
    tick_s: f32,
    outliers: u8,
    /// Calls of `advance_when` a queued part has waited.
    waited: u8,
    /// A sample held by [`hold_gnss`](Self::hold_gnss), and whether the
    /// vehicle was flying.
    held: GnssVelocity,
    held_flying: bool,
    /// `held` holds a sample (plain fields, not an `Option`: the idle
    /// state must be all zeros to land in `.bss`).
    has_held: bool,
    fused: u32,
    rejected: u32,
    reanchored: u32,
    starts: u32,
    numerical: u32,
    /// The last input not used, as [`GnssYawReject::code`] (0: none).
    last_reject: u8,
}

impl<const M: usize> GnssYawEstimator<M> {
    /// An estimator with a zero configuration that rejects every tick, for
    /// `const` contexts (a pipeline's idle state); [`new`](Self::new)
    /// builds a working one.
    pub const fn idle() -> Self {
        Self {
            config: GnssYawConfig {
                velocity_sigma_m_s: 0.0,
                max_speed_accuracy_m_s: 0.0,
                gnss_latency_s: 0.0,
                velocity_random_walk_m_s_per_sqrt_s: 0.0,
                yaw_random_walk_rad_per_sqrt_s: 0.0,
                gate_sigmas: 0.0,
                trust_sigma_rad: 0.0,
                settle_s: 0.0,
                max_gnss_gap_s: 0.0,
                max_imu_dt_s: 0.0,
                check: CompassCheckConfig::ZERO,
            },
            q_v: 0.0,
            q_psi: 0.0,
            gate2: 0.0,
            trust_var: 0.0,
            models: [Model::IDLE; M],
            started: false,
            live: Interval::IDLE,
            delay: Delay::IDLE,
            job: None,
            composite: GnssYaw {
                yaw_rad: 0.0,
                sigma_rad: 0.0,
            },
            composite_var: 0.0,
            since_composite_rad: 0.0,
            since_fused_s: 0.0,
            steady_s: 0.0,
            tick_s: 0.0,
            outliers: 0,
            waited: 0,
            held: GnssVelocity::new(0.0, 0.0),
            held_flying: false,
            has_held: false,
            fused: 0,
            rejected: 0,
            reanchored: 0,
            starts: 0,
            numerical: 0,
            last_reject: 0,
        }
    }

    /// A bank waiting for its first GNSS sample.
    pub fn new(config: GnssYawConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let mut e = Self::idle();
        e.reset();
        e.config = config;
        e.q_v =
            config.velocity_random_walk_m_s_per_sqrt_s * config.velocity_random_walk_m_s_per_sqrt_s;
        e.q_psi = config.yaw_random_walk_rad_per_sqrt_s * config.yaw_random_walk_rad_per_sqrt_s;
        e.gate2 = config.gate_sigmas * config.gate_sigmas;
        e.trust_var = config.trust_sigma_rad * config.trust_sigma_rad;
        Ok(e)
    }

    /// The settings in force.
    pub fn config(&self) -> &GnssYawConfig {
        &self.config
    }

    /// Forgets the bank (not the counters): the next sample starts it over.
    pub fn reset(&mut self) {
        self.has_held = false;
        self.started = false;
        self.live = Interval::ZERO;
        self.delay = Delay::ZERO;
        self.job = None;
        self.since_fused_s = 0.0;
        self.outliers = 0;
    }

    /// An IMU interval of unknown length (a new time base, a stall): the
    /// bank starts over from the next sample.
    pub fn lose(&mut self) {
        self.tick_s = 0.0;
        self.reset();
    }

    /// Integrates one IMU tick: `dt_s` since the last, the body rates (rad/s)
    /// and the specific force (m/s^2), body FRD, and the tilt. Costs one
    /// square root and one division, whatever `M`.
    pub fn integrate(
        &mut self,
        dt_s: f32,
        gyro_rad_s: Vec3,
        accel_m_s2: Vec3,
        tilt: &Tilt,
    ) -> Result<(), GnssYawReject> {
        // NaN fails this too.
        if !(dt_s > 0.0 && dt_s <= self.config.max_imu_dt_s) {
            self.lose();
            return self.refuse(GnssYawReject::Interval);
        }
        self.age(dt_s);
        let w2 = gyro_rad_s.norm_squared();
        let f2 = accel_m_s2.norm_squared();
        if !(w2 <= MAX_RATE_RAD_S * MAX_RATE_RAD_S && f2 <= MAX_ACCEL_M_S2 * MAX_ACCEL_M_S2) {
            self.miss(dt_s);
            return self.refuse(GnssYawReject::Imu);
        }
        let d = tilt.down();
        if d.y * d.y + d.z * d.z < MIN_NOSE_HORIZONTAL2 {
            self.miss(dt_s);
            return self.refuse(GnssYawReject::NoseVertical);
        }
        self.delay.push(Some((gyro_rad_s, accel_m_s2, d)), dt_s);
        if self.delay.overdue() {
            self.close_chunk();
        }
        Ok(())
    }

    fn miss(&mut self, dt_s: f32) {
        self.delay.push(None, dt_s);
        if self.delay.overdue() {
            self.close_chunk();
        }
    }

    fn close_chunk(&mut self) {
        self.delay.close(self.config.gnss_latency_s, &mut self.live);
    }

    /// A tick of `dt_s` without IMU data: the interval is incomplete.
    pub fn skip(&mut self, dt_s: f32) {
        if !(dt_s > 0.0 && dt_s <= self.config.max_imu_dt_s) {
            self.lose();
            return;
        }
        self.age(dt_s);
        self.miss(dt_s);
    }

    /// The last tick's interval, s, as given to [`integrate`](Self::integrate)
    /// or [`skip`](Self::skip); 0 when it was refused or unknown.
    pub fn tick_s(&self) -> f32 {
        self.tick_s
    }

    fn age(&mut self, dt_s: f32) {
        self.tick_s = dt_s;
        self.since_fused_s += dt_s;
        let gap = self.config.max_gnss_gap_s;
        if (self.started && self.since_fused_s > gap) || self.live.t_s > gap {
            self.reset();
        }
    }

    fn refuse<T>(&mut self, why: GnssYawReject) -> Result<T, GnssYawReject> {
        self.last_reject = why.code();
        Err(why)
    }

    /// A GNSS velocity sample, arriving on this tick (after the tick's
    /// [`integrate`](Self::integrate)). `flying`: the vehicle is airborne
    /// (the original fuses only then: a vehicle carried by hand is turned
    /// and shaken in ways no model explains). Work left from the previous
    /// sample is finished first.
    pub fn push_gnss(
        &mut self,
        gnss: &GnssVelocity,
        flying: bool,
    ) -> Result<GnssYawSample, GnssYawReject> {
        let (n, e) = (gnss.north_m_s, gnss.east_m_s);
        let speed2 = n * n + e * e;
        // NaN fails this too.
        if !(0.0..=MAX_SPEED_M_S * MAX_SPEED_M_S).contains(&speed2) {
            return self.refuse(GnssYawReject::Gnss);
        }
        let floor = self.config.velocity_sigma_m_s;
        let sigma = match gnss.speed_accuracy_m_s {
            None => floor,
            Some(a) if a >= 0.0 && a <= self.config.max_speed_accuracy_m_s => math::max(a, floor),
            Some(_) => return self.refuse(GnssYawReject::Accuracy),
        };
        if !flying {
            return self.refuse(GnssYawReject::NotFlying);
        }
        self.finish();
        if self.config.gnss_latency_s <= 0.0 {
            self.close_chunk();
        }
        let z = [n, e];
        let r = sigma * sigma;
        if !self.started {
            self.start(z, r);
            return Ok(GnssYawSample::Started);
        }
        let interval = self.live;
        self.live = Interval::ZERO;
        self.since_composite_rad = wrap_pi(self.since_composite_rad + interval.dpsi);
        if interval.missing_s > 0.0 || self.outliers >= OUTLIER_RECOVERY {
            self.reanchor(&interval, z, r);
            return Ok(GnssYawSample::Reanchored);
        }
        self.job = Some(Job {
            interval,
            z,
            r,
            part: 0,
            nis_min: f32::INFINITY,
            sum_w: 0.0,
            sum_cos: 0.0,
            sum_sin: 0.0,
        });
        Ok(GnssYawSample::Queued)
    }

    /// A GNSS sample arriving on this tick, held for the next call of
    /// [`advance_when`](Self::advance_when), which pushes it
    /// ([`push_gnss`](Self::push_gnss)) instead of its other work: the
    /// sample's tick is the dearest of the caller's, and the few ticks'
    /// wait shortens the latency compensated by as much (a fraction of a
    /// chunk). A sample still held when the next arrives is pushed first.
    pub fn hold_gnss(&mut self, gnss: &GnssVelocity, flying: bool) {
        if self.has_held {
            let (g, f) = (self.held, self.held_flying);
            let _ = self.push_gnss(&g, f);
        }
        self.held = *gnss;
        self.held_flying = flying;
        self.has_held = true;
    }

    fn start(&mut self, z: [f32; 2], r: f32) {
        let spacing = core::f32::consts::TAU / M as f32;
        let half = 0.5 * spacing;
        let w = 1.0 / M as f32;
        for (k, m) in self.models.iter_mut().enumerate() {
            *m = Model {
                v: z,
                psi: -core::f32::consts::PI + half + k as f32 * spacing,
                p: [r, 0.0, 0.0, r, 0.0, half * half],
                w,
                ..Model::ZERO
            };
        }
        self.started = true;
        self.live = Interval::ZERO;
        self.delay = Delay::ZERO;
        self.job = None;
        // The original's starting figure: far from trustworthy.
        self.composite = GnssYaw {
            yaw_rad: 0.0,
            sigma_rad: core::f32::consts::FRAC_PI_2,
        };
        self.composite_var = self.composite.sigma_rad * self.composite.sigma_rad;
        self.since_composite_rad = 0.0;
        self.since_fused_s = 0.0;
        self.steady_s = 0.0;
        self.outliers = 0;
        self.starts = self.starts.saturating_add(1);
    }

    /// New velocities from the sample, the yaws carried over the interval
    /// with their variance grown by the time not integrated.
    fn reanchor(&mut self, interval: &Interval, z: [f32; 2], r: f32) {
        let grow = MISSING_YAW_RATE_RAD_S * interval.missing_s;
        let grow = grow * grow + self.q_psi * interval.t_s;
        for m in &mut self.models {
            m.v = z;
            m.psi = wrap_pi(m.psi + interval.dpsi);
            m.p = [r, 0.0, 0.0, r, 0.0, m.p[5] + grow];
        }
        self.composite_var += grow;
        self.composite.sigma_rad = math::sqrt(self.composite_var);
        self.since_fused_s = 0.0;
        self.outliers = 0;
        self.reanchored = self.reanchored.saturating_add(1);
    }

    /// Does one part of the queued sample's fusion; `false` when there was
    /// none.
    pub fn advance(&mut self) -> bool {
        let Some(mut job) = self.job else {
            return false;
        };
        let m = M as u8;
        let part = job.part;
        if part < m {
            if let Some(model) = self.models.get_mut(usize::from(part)) {
                predict(model, &job.interval, self.q_v, self.q_psi);
                innovation(model, job.z, job.r);
                job.nis_min = math::min(job.nis_min, model.nis);
            }
        } else if part < 2 * m {
            // The bank's decision, on the first correction part: a NaN
            // fails it too (a sample no model can test is no sample).
            if part == m && !(..=self.gate2).contains(&job.nis_min) {
                self.rejected = self.rejected.saturating_add(1);
                self.outliers = self.outliers.saturating_add(1);
                self.last_reject = GnssYawReject::Innovation.code();
                self.job = None;
                return true;
            }
            if let Some(model) = self.models.get_mut(usize::from(part - m)) {
                let turn = correct(model, &job, self.gate2);
                if turn.is_none() {
                    self.numerical = self.numerical.saturating_add(1);
                    self.last_reject = GnssYawReject::Numerical.code();
                }
                let (s, c) = turned_sin_cos(model, turn.unwrap_or(0.0));
                let w = model.w * density(model, job.nis_min);
                // Held in `nis` (no longer needed) until the composite.
                model.nis = w;
                job.sum_w += w;
                job.sum_cos += w * c;
                job.sum_sin += w * s;
            }
        } else {
            self.compose(&job);
            self.job = None;
            return true;
        }
        job.part = part + 1;
        self.job = Some(job);
        true
    }

    /// The weights from the likelihoods held in `nis` by the correction
    /// parts, and the composite.
    fn compose(&mut self, job: &Job) {
        let sum = job.sum_w;
        if !(sum > 0.0 && math::is_finite(sum) && math::is_finite(job.sum_cos + job.sum_sin)) {
            // Every model's correction stands; the weights and composite
            // stay as they were (the yaws moved by their corrections).
            self.numerical = self.numerical.saturating_add(1);
            self.last_reject = GnssYawReject::Numerical.code();
            return;
        }
        let inv = 1.0 / sum;
        for m in &mut self.models {
            m.w = math::max(m.nis * inv, MIN_WEIGHT);
        }
        let psi_c = math::atan2(job.sum_sin, job.sum_cos);
        // The last composite carried by the gyro to this sample.
        let carried = self.composite.yaw_rad + self.since_composite_rad;
        let jump = wrap_pi(psi_c - carried);
        let mut var = 0.0;
        let mut total = 0.0;
        for m in &self.models {
            let d = wrap_pi(m.psi - psi_c);
            var += m.w * (m.p[5] + d * d);
            total += m.w;
        }
        self.composite_var = var / total;
        // Confident and where the last composite said, or the clock of a
        // steady composite starts again: a bank whose weight hops between
        // models (weak, conflicting evidence) is confident in each hop.
        let jump_limit = 3.0 * self.config.trust_sigma_rad;
        self.steady_s =
            if self.composite_var < self.trust_var && jump * jump <= jump_limit * jump_limit {
                self.steady_s + job.interval.t_s
            } else {
                0.0
            };
        self.composite = GnssYaw {
            yaw_rad: psi_c,
            sigma_rad: math::sqrt(self.composite_var),
        };
        // The composite is as of the sample; `live` started there.
        self.since_composite_rad = 0.0;
        self.since_fused_s = 0.0;
        self.outliers = 0;
        self.fused = self.fused.saturating_add(1);
    }

    /// The work between samples, for a tick without one: pushes a held
    /// sample ([`hold_gnss`](Self::hold_gnss)), or else closes the IMU chunk
    /// being filled when it is due, or else does one part of a queued
    /// fusion ([`advance`](Self::advance)) when `allowed` (a cheap tick) or
    /// once a part has waited [`MAX_PART_WAIT`] calls. `true` when one ran.
    pub fn advance_when(&mut self, allowed: bool) -> bool {
        if self.has_held {
            self.has_held = false;
            let (gnss, flying) = (self.held, self.held_flying);
            // Counted in the status like any sample.
            let _ = self.push_gnss(&gnss, flying);
            return true;
        }
        // One or the other: each alone is a few hundred instructions.
        if self.delay.due() {
            self.close_chunk();
            return true;
        }
        if self.job.is_none() {
            self.waited = 0;
            return false;
        }
        if allowed || self.waited >= MAX_PART_WAIT {
            self.waited = 0;
            self.advance()
        } else {
            self.waited += 1;
            false
        }
    }

    /// Does every part still waiting.
    pub fn finish(&mut self) {
        // Bounded: each call moves a part on, and a job has 2 M + 1.
        for _ in 0..=2 * M {
            if !self.advance() {
                break;
            }
        }
    }

    /// Predicts every model over the IMU integrated since the last
    /// prediction, now (finishing any queued work first). The estimator
    /// needs no call of it: a sample's fusion predicts over its interval.
    /// Calling it on every tick undoes the decimation, which the module
    /// docs measure; the results differ only by rounding.
    pub fn predict(&mut self) {
        self.finish();
        if !self.started || self.live.missing_s > 0.0 {
            return;
        }
        let interval = self.live;
        for m in &mut self.models {
            predict(m, &interval, self.q_v, self.q_psi);
        }
        self.since_composite_rad = wrap_pi(self.since_composite_rad + interval.dpsi);
        self.live = Interval::ZERO;
    }

    /// The composite yaw now (turned by the gyro since the last fusion) and
    /// its sigma as of that fusion, trustworthy or not; `None` before the
    /// first sample.
    pub fn estimate(&self) -> Option<GnssYaw> {
        self.started.then(|| GnssYaw {
            yaw_rad: wrap_pi(
                self.composite.yaw_rad
                    + self.since_composite_rad
                    + self.live.dpsi
                    + self.delay.ahead_rad(),
            ),
            sigma_rad: self.composite.sigma_rad,
        })
    }

    /// `true` while the composite's sigma is below
    /// [`GnssYawConfig::trust_sigma_rad`].
    pub fn is_trustworthy(&self) -> bool {
        self.started && self.composite_var < self.trust_var && self.steady_s >= self.config.settle_s
    }

    /// The estimate, only when trustworthy.
    pub fn trustworthy(&self) -> Option<GnssYaw> {
        if self.is_trustworthy() {
            self.estimate()
        } else {
            None
        }
    }

    /// Counters and the bank, for logs.
    pub fn status(&self) -> GnssYawStatus<M> {
        let mut yaw_rad = [0.0; M];
        let mut weight = [0.0; M];
        for ((y, w), m) in yaw_rad.iter_mut().zip(weight.iter_mut()).zip(&self.models) {
            *y = m.psi;
            *w = m.w;
        }
        GnssYawStatus {
            started: self.started,
            yaw_rad,
            weight,
            fused: self.fused,
            rejected: self.rejected,
            reanchored: self.reanchored,
            starts: self.starts,
            numerical: self.numerical,
            last_reject: GnssYawReject::from_code(self.last_reject),
            pending_parts: self
                .job
                .map_or(0, |j| (2 * M as u8 + 1).saturating_sub(j.part)),
        }
    }
}

impl<const M: usize> Default for GnssYawEstimator<M> {
    fn default() -> Self {
        // The defaults validate (a unit test checks it).
        Self::new(GnssYawConfig::DEFAULT).unwrap_or(Self::idle())
    }
}

/// One model over an interval: `v += Rz(psi) dV`, `psi += dPsi`,
/// `P = F P F^T + Q` (module docs).
fn predict(m: &mut Model, i: &Interval, q_v: f32, q_psi: f32) {
    let (s, c) = math::sin_cos_bounded(m.psi);
    let dn = c * i.dv[0] - s * i.dv[1];
    let de = s * i.dv[0] + c * i.dv[1];
    // F's corner terms.
    let (a, b) = (-de, dn);
    let [p00, p01, p02, p11, p12, p22] = m.p;
    let qv = q_v * i.t_s;
    m.p = [
        p00 + 2.0 * a * p02 + a * a * p22 + qv,
        p01 + a * p12 + b * p02 + a * b * p22,
        p02 + a * p22,
        p11 + 2.0 * b * p12 + b * b * p22 + qv,
        p12 + b * p22,
        p22 + q_psi * i.t_s,
    ];
    floor_variances(&mut m.p);
    m.v = [m.v[0] + dn, m.v[1] + de];
    m.psi = wrap_pi(m.psi + i.dpsi);
}

fn floor_variances(p: &mut [f32; 6]) {
    p[0] = math::max(p[0], MIN_VARIANCE);
    p[3] = math::max(p[3], MIN_VARIANCE);
    p[5] = math::max(p[5], MIN_VARIANCE);
}

/// The innovation's `S` and the model's normalised innovation, kept in the
/// model for the decision and the correction.
fn innovation(m: &mut Model, z: [f32; 2], r: f32) {
    let (s00, s01, s11) = (m.p[0] + r, m.p[1], m.p[3] + r);
    let det = s00 * s11 - s01 * s01;
    let (y0, y1) = (z[0] - m.v[0], z[1] - m.v[1]);
    // `det >= r^2 > 0` for a positive semi-definite `P`; a NaN or a
    // non-positive one makes the model untestable (infinite).
    m.nis = if det > 0.0 {
        (y0 * y0 * s11 - 2.0 * y0 * y1 * s01 + y1 * y1 * s00) / det
    } else {
        f32::INFINITY
    };
    if m.nis.is_nan() || m.nis < 0.0 {
        m.nis = f32::INFINITY;
    }
    m.det = det;
    m.rsd = if det > 0.0 {
        1.0 / math::sqrt(det)
    } else {
        0.0
    };
    let (s, c) = math::sin_cos_bounded(m.psi);
    m.sc = [s, c];
}

/// The Kalman correction of one model (innovation clipped to the gate);
/// the model is left as predicted when the result fails the numerical
/// check. The yaw's correction, rad, when applied.
fn correct(m: &mut Model, job: &Job, gate2: f32) -> Option<f32> {
    let r = job.r;
    let [p00, p01, p02, p11, p12, p22] = m.p;
    let (s00, s01, s11) = (p00 + r, p01, p11 + r);
    let det = m.det;
    if det.is_nan() || det <= 0.0 || !m.nis.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let scale = if m.nis > gate2 {
        math::sqrt(gate2 / m.nis)
    } else {
        1.0
    };
    let (y0, y1) = ((job.z[0] - m.v[0]) * scale, (job.z[1] - m.v[1]) * scale);
    // K = P[:, 0..2] S^-1, row by row.
    let k = |pi0: f32, pi1: f32| ((pi0 * s11 - pi1 * s01) * inv, (pi1 * s00 - pi0 * s01) * inv);
    let (k00, k01) = k(p00, p01);
    let (k10, k11) = k(p01, p11);
    let (k20, k21) = k(p02, p12);
    let v = [m.v[0] + k00 * y0 + k01 * y1, m.v[1] + k10 * y0 + k11 * y1];
    let turn = k20 * y0 + k21 * y1;
    let psi = m.psi + turn;
    // P - K H P, upper triangle: (K H P)_ij = K_i0 P_0j + K_i1 P_1j.
    let p = [
        p00 - (k00 * p00 + k01 * p01),
        p01 - (k00 * p01 + k01 * p11),
        p02 - (k00 * p02 + k01 * p12),
        p11 - (k10 * p01 + k11 * p11),
        p12 - (k10 * p02 + k11 * p12),
        p22 - (k20 * p02 + k21 * p12),
    ];
    let finite = p.iter().all(|x| math::is_finite(*x))
        && math::is_finite(v[0] + v[1])
        && math::is_finite(psi);
    if !finite || p[0] < 0.0 || p[3] < 0.0 || p[5] < 0.0 {
        return None;
    }
    m.v = v;
    m.psi = wrap_pi(psi);
    m.p = p;
    floor_variances(&mut m.p);
    Some(turn)
}

/// The model's likelihood of the sample relative to the best model's
/// exponent: `exp((n_min - n) / 2) / sqrt(det S)`.
fn density(m: &Model, nis_min: f32) -> f32 {
    if m.det.is_nan() || m.det <= 0.0 || !m.nis.is_finite() {
        return 0.0;
    }
    exp_neg(0.5 * (nis_min - m.nis)) * m.rsd
}

/// `(sin, cos)` of the corrected yaw: those of the predicted yaw turned by
/// the correction `d` to second order, or computed whole for a correction
/// beyond 0.3 rad (where the second order's error, `d^3 / 6`, would pass
/// 0.005).
fn turned_sin_cos(m: &Model, d: f32) -> (f32, f32) {
    if d.abs() > 0.3 {
        return math::sin_cos_bounded(m.psi);
    }
    let [s, c] = m.sc;
    let k = 1.0 - 0.5 * d * d;
    (s * k + c * d, c * k - s * d)
}

/// `e^x` for `x <= 0`, within 3e-6 relative of the exact value down to
/// `x = -87` (the unit tests check it against `f64`), 0 below and for NaN:
/// `x log2(e) = n + f`, `|f| <= 1/2`, `2^f` by its Taylor series to the
/// sixth power and `2^n` built as the exponent bits. No table, no `f64`.
fn exp_neg(x: f32) -> f32 {
    // NaN fails this too.
    if x.is_nan() || x < -87.0 {
        return 0.0;
    }
    let x = math::min(x, 0.0);
    let y = x * core::f32::consts::LOG2_E;
    let n = math::round_small(y);
    let t = (y - n) * core::f32::consts::LN_2;
    let p = 1.0
        + t * (1.0
            + t * (0.5
                + t * (1.0 / 6.0 + t * (1.0 / 24.0 + t * (1.0 / 120.0 + t * (1.0 / 720.0))))));
    // n in [-126, 0]: a normal power of two.
    let bits = ((n as i32 + 127).clamp(1, 254) as u32) << 23;
    p * f32::from_bits(bits)
}

#[cfg(test)]
mod tests;
