//! The rows: what one block of samples says about the unknowns, and how much
//! it is worth.
//!
//! # Two linear measurements per sample
//!
//! A rotation keeps lengths (eq. 14), so `|b - s|^2 = |B'|^2`, which expands
//! (eq. 15) into an equation **linear** in the unknowns `s` and
//! `k = |B'|^2 - |s|^2`:
//!
//! ```text
//! |b|^2 = 2 b . s + k                                   (norm row)
//! ```
//!
//! The paper takes differences of two samples (eq. 16–18) to cancel the
//! unknown `|B'|`; here `k` is an unknown instead, which is the same
//! information without choosing pairs. The attitude gives a second equation:
//! with `d` the body-frame down vector (the third row of `R`), `d . (b - s)`
//! is the vertical component `v` of `B'`, the same at every attitude:
//!
//! ```text
//! d . b = d . s + v                                     (vertical row)
//! ```
//!
//! With the collective motor field (below) the unknowns are `x = (s, m,
//! k0, k1, v)`, nine numbers; without it `k = k0`. Both rows are linear in
//! `x`, so the least-squares solution has no linearisation to go wrong: an
//! extended Kalman filter on `|b - s| = |B'|` from a zero start was tried and
//! diverged on every recorded flight (the circle's centre and radius slide
//! together until the turn that would tell them apart; the estimate ran
//! 0.3–1 G away).
//!
//! # The collective motor field, learned in flight
//!
//! A vehicle that never had a ground ramp ([`crate::motor`]) carries its
//! motors' field unmodelled: in hover it is simply taken for hard iron, and
//! every change of throttle afterwards becomes a heading error. The
//! estimator learns one collective term on top of whatever motor model
//! there is (none, or the ramp's, which it then only refines):
//!
//! ```text
//! b = R^T B' + s + h m + n,      h = mean_i g(u_i)
//! ```
//!
//! `m` (body FRD, gauss) is the field at `h = 1`, and `g` a cubic without
//! constant term of each motor's command (`PipelineConfig::motor_shape`,
//! default `u^2`: a motor's current grows about as its thrust). The rows
//! become
//!
//! ```text
//! |b|^2 = 2 b . s + 2 h b . m + k0 + h k1 - h^2 |m|^2     (norm row)
//! d . b = d . s + h d . m + v                            (vertical row)
//! ```
//!
//! with `k0 = |B'|^2 - |s|^2` and `k1 = -2 s . m` as unknowns, so that the
//! rows stay linear; the last term of the norm row (a few per cent of
//! `|B'|^2` at most) comes from the current estimate.
//!
//! Those rows see the motor field only along `b` and `d`; the kinematic
//! rows below see it on all three axes.
//!
//! # The gyro as evidence: kinematic rows
//!
//! The Earth's field is fixed in the navigation frame, so in the body it
//! turns exactly against the body (Troni and Whitcomb 2015; PX4's
//! `FieldSensorBiasEstimator`): a navigation-fixed vector `v` in body axes
//! obeys `dv/dt = -w x v`. With `T` the rotation the gyro measured from an
//! older block `a` to this one (`T b_a` in this block's axes), the field
//! less the offset and the motor field turns with it:
//!
//! ```text
//! b - s - h m = T (b_a - s - h_a m)
//! b - T b_a   = (I - T) o + (dh I - dh_a T) m            (kinematic row)
//! ```
//!
//! with `o = s + h0 m` the offset at the centre of the unknowns and `dh =
//! h - h0`, three rows per pair, linear in the unknowns. They need neither
//! the field's strength, nor the sensor's gain, nor the World Magnetic
//! Model, and they are silent where the body does not turn (`I - T = 0`).
//! A yaw turn shows the horizontal offset, a roll or a pitch the
//! vertical one, a change of collective at a steady attitude the motor
//! field (`(h - h_a) m`): the norm row's blind spots. Each block is compared with the one [`KINEMATIC_ROW_S`] (1 s)
//! before it, or with the one a turn of [`KINEMATIC_ROW_MAX_TURN_RAD`]
//! before it if that comes first; then this block becomes the older one,
//! so that the rows do not overlap. `T` is the product of each block's
//! rotation (the rates by the trapezoid rule, to second order per block),
//! taken between the two blocks' middles.
//!
//! What they do not learn, and why:
//!
//! - **Not the offset below a turn of [`KINEMATIC_MIN_TURN_RAD`].** Where
//!   the body hardly turns, the gyro's noise is the rotation, and the offset
//!   that best explains a field that does not turn with it is the field
//!   itself (errors in the variables): ten minutes of simulated hover pulled
//!   the offset 0.4 of `|B|` towards the field. Below the turn the row
//!   takes the offset from the estimate (its uncertainty added to the noise)
//!   and learns the motor field alone, as a change of collective in hover
//!   shows it.
//!
//! Their noise, per axis, is a floor and what the data show above it:
//!
//! - both blocks' sensor noise;
//! - [`TURN_ERROR`] of the turned field per radian turned (soft iron, a
//!   compass misaligned against the gyro, the gyro's scale error);
//! - [`TILT_TURN_ERROR`] of it per radian of roll and pitch (the turn less
//!   its part about the down vector): a multirotor rolls and pitches by
//!   thrusting its motors unevenly, so the motors' differential field
//!   changes with exactly those rotations, and it is they that show the
//!   vertical offset. Without this term the rows moved the vertical offset
//!   of recorded flights where their ground calibration puts it nowhere
//!   near (181 ended 10.9 deg against raw 9.3); with the vertical offset
//!   left out of the rows instead, a simulated vehicle handed the World
//!   Magnetic Model of the wrong site kept that model's vertical offset,
//!   11 % of |B| off, for two minutes. Yaw turns keep their full weight;
//! - [`MOTOR_SHAPE_ERROR`] of the collective motor field's change between
//!   the blocks (its estimate and its uncertainty): the motors' own
//!   fields, a current that lags the command and the shape of `g` are not
//!   the collective term; without it the rows moved a ground ramp's fitted
//!   motor model by 0.7 % of |B| on one simulated vehicle;
//! - a gyro bias of [`GYRO_BIAS_RAD_S`] over the pair's interval;
//! - a compass delay of [`COMPASS_DELAY_S`] against the gyro, which turns
//!   the field by the delay times the change of rate between the blocks.
//!   On recorded flight 16 the take-off's roll wobble (0.9 rad/s one way,
//!   then the other, 0.1 s samples) moved the offset 0.2 G in one row and
//!   the heading 45 deg for 10 s until this term was in;
//! - the turned field's size is the learned strength `|B'|`, not `|b_a -
//!   o|` from the estimate: that one shrinks as the estimate errs towards
//!   the field, and the rows then claimed less noise the further off they
//!   were.
//!
//! The scatter above the floor is learned as its multiple (Mehra's
//! estimate, the innovation less what the estimate's own uncertainty
//! predicts), so that a large turn keeps its larger share; an outlier
//! counts at most as the gate.
//!
//! Measured on the recorded flights (`python3
//! ../shared/tools/real_flights.py --peers`), against the estimator with
//! the old motor rows (which learned `m` alone from the same pairs, the
//! offset taken from the estimate): heading RMS 10.9 -> 9.9 (112), 4.7 ->
//! 3.9 (118), 8.0 -> 4.7 (16), 6.6 -> 7.7 (181), 7.9 -> 7.5 (218), 8.6 ->
//! 8.0 (log171), 1.5 -> 2.2 (log0036), 3.0 -> 2.9 deg (the PX4 octocopter);
//! on `tests/hostile.rs` the median from 2.89 to 2.65 deg with a ground ramp
//! and from 2.84 to 2.63 without, the worst from 5.64 to 4.70 and 5.26 to
//! 4.49. A batch least squares of these rows alone over each whole flight
//! puts the horizontal offset of the four Erle flights (one vehicle, one
//! calibration) 0.02-0.05 G apart, a tenth of that compass's weak field,
//! while the formal 1-sigma is 1-3 mG: their errors (soft iron, the
//! motors' differential field, the compass's lag) follow the manoeuvre,
//! which is why each row counts for at
//! most one [`HardIronConfig::correlation_s`] of independent evidence. On
//! the simulated vehicles without a ramp the joint rows leave 15-51 % of
//! the motor field (median 32 %; the old motor rows 5-43 %, median 23 %),
//! and the hard iron ends 0.5-3.2 % of |B| from the truth (median 1.5 %, as
//! before).
//!
//! **Per motor** is not learned: the flight's data hardly tell the motors
//! apart (a yaw or roll manoeuvre moves them by about 15 % for a fraction
//! of a second, while the body turns too fast for a motor row), and it
//! would take `3 N` unknowns. Nor is the current: the pipeline has no
//! input for it.
//!
//! Measured on ten simulated hexacopters without a ramp
//! (`sim::Scenario::standard_no_ramp`, 5-15 % of |B| at full command, the
//! standard flight with a climb and a descent after each turn; `cargo test
//! --release --test motor_learner -- --nocapture`): 15-51 % of the motor
//! field is left at the end (median 32 %); the hard iron ends 0.5-3.2 % of
//! |B| from the truth (median 1.5 %), against 1.4-6.3 % (median 3.8 %) with
//! the term off (`motor_prior_sigma = 0`); the heading is within 0.93-1.15x
//! of the same vehicle with its ramp fitted. On the recorded flights, before
//! the kinematic rows, it applied a motor field on four of the eight and
//! moved the heading RMS by -0.2 to +0.4 deg against the term off
//! (`docs/real-flights.md`).
//!
//! # Honest noise
//!
//! Each row's weight is `w = (dt / T_c) / sigma^2`:
//!
//! - `sigma^2` is the larger of a floor and what the data show: a moving mean
//!   (time constant [`HardIronConfig::residual_tau_s`]) of the squared
//!   innovation less the part the estimate's own uncertainty predicts
//!   (`a^T C a`, Mehra's estimate), so that soft iron, unmodelled motor
//!   field, compass lag and tilt errors weigh the data down on the flights
//!   that have them, and the first minute's misfit (the estimate still far
//!   off) is not mistaken for noise.
//!   The floors: [`HardIronConfig::norm_sigma`] of `|B'|` for the norm row
//!   (which becomes `2 |B'|^2 norm_sigma` on `|b|^2`), and
//!   `|B'| cos I * tilt_sigma_rad` for the vertical row.
//! - `T_c` = [`HardIronConfig::correlation_s`]: what the model does not
//!   explain follows throttle and attitude, which change over seconds, so
//!   consecutive samples are not independent. Without this the information
//!   would grow with the sample rate and the covariance would claim a
//!   precision the data do not have (on the shared flights: 1-sigma bounds
//!   of 1 mG against errors of 20 mG).
//!   The vertical row has its own, longer correlation time
//!   ([`HardIronConfig::vertical_correlation_s`]): an AHRS's tilt error
//!   follows its accelerometer correction over tens of seconds.
//! - The vertical row does not learn the horizontal offset: it uses the
//!   norm rows' estimate of it (its uncertainty added to the row's noise).
//!   Its weight there is the tilt, a degree or two in hover, no larger than
//!   the AHRS's tilt error or the tilt-correlated motor field; learning it
//!   from there moved a simulated ten-minute hover's offset away from the
//!   truth (0.12 to 0.27 of |B|).
//! - Rows whose innovation exceeds [`HardIronConfig::gate_sigmas`] are left
//!   out (a glitch, a passing disturbance) but still feed the noise
//!   estimate, so a lasting misfit widens the noise instead of being ignored.
//! - Information fades with [`HardIronConfig::memory_s`] back to the prior,
//!   so a slow change (a new payload, temperature) is followed.

use super::*;

/// A compass's own noise relative to the field: 3 mG in 0.5 G.
const SENSOR_NOISE: f32 = 0.006;

/// Baseline of a kinematic row, s: a block is compared with the one this
/// long before it (see the module docs).
pub const KINEMATIC_ROW_S: f32 = 1.0;

/// Rotation after which a kinematic row is taken before its baseline is
/// up, rad: a fast turn has told what it can, and the error of the turned
/// field grows with the angle.
pub const KINEMATIC_ROW_MAX_TURN_RAD: f32 = 0.5;

/// How much faster a learned scatter rises than it falls.
pub const SCATTER_ATTACK: f32 = 10.0;

/// Rotation below which a kinematic row does not learn the offset, rad:
/// the offset is then taken from the estimate, and the row learns the
/// motor field alone. Where the body hardly turns, the gyro's noise is
/// the rotation, and the offset that best explains a field that does not
/// turn with it is the field itself: ten minutes of simulated hover pulled
/// the offset 0.4 of |B| towards the field. At 0.02 rad the gyro's noise
/// over a row (3.5e-4 rad) biases it by a 3000th.
pub const KINEMATIC_MIN_TURN_RAD: f32 = 0.02;

/// What a turn does to the field that the model does not explain (soft
/// iron, a misaligned compass, the gyro's scale error), relative to the
/// turned field, per radian: 6 %.
pub const TURN_ERROR: f32 = 0.06;

/// The compass's delay against the gyro allowed for in the kinematic rows,
/// 1-sigma, s: a driver's filter and a log's read-out order put the
/// compass tens of milliseconds behind the gyro, and between a roll
/// wobble's swings (0.9 rad/s to -0.9 rad/s and back) that is a turn of
/// the field the gyro did not see.
pub const COMPASS_DELAY_S: f32 = 0.05;

/// What a change of collective does to the field that the collective
/// motor field does not explain (the motors' differential field, a current
/// that lags the command, the shape of `g`), relative to the collective
/// field's change and its uncertainty.
pub const MOTOR_SHAPE_ERROR: f32 = 0.2;
/// What a roll or pitch does to the field that the model does not
/// explain, relative to the turned field, per radian: the motors thrust
/// unevenly to roll and pitch, and their differential field changes with
/// exactly those rotations.
pub const TILT_TURN_ERROR: f32 = 0.3;

/// Gyro bias allowed for in the kinematic rows, rad/s (0.17 deg/s).
pub const GYRO_BIAS_RAD_S: f32 = 0.003;

/// Which learned noise a row has.
#[derive(Clone, Copy, Debug, PartialEq)]
enum RowKind {
    Norm,
    Vertical,
}

/// An earlier block for a kinematic row: its mean field, motor term and
/// 1-sigma of noise, the rotation `T` that takes a navigation-fixed vector
/// from its body axes to the latest block's (both at the blocks' middles),
/// and the time since.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Anchor {
    b: Vec3,
    h: f32,
    sigma_g: f32,
    turn: Mat3,
    /// The block's mean body rates, rad/s.
    rate: Vec3,
    age_s: f32,
}

/// A 3x3 matrix, rows.
type Mat3 = [[f32; 3]; 3];

/// A kinematic row's three axes between their three calls: the entries on
/// `o` and `m`, the measurements, the noise floor (variance), the share of
/// independent evidence and the pair's interval; then each axis's weight
/// (0 for an axis left out) and innovation against `x_free`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct KinematicRows {
    a: [[f32; 6]; 3],
    y: [f32; 3],
    floor: f32,
    share: f32,
    age_s: f32,
    w: [f32; 3],
    nu_free: [f32; 3],
    /// For the soft-iron stage ([`KinematicPair`]): the pair's noise
    /// without [`TURN_ERROR`] (negative when the row does not learn the
    /// offset: no pair), the faster of its two rates and the change of the
    /// collective motor field.
    soft_noise: f32,
    rate: f32,
    motor_change: f32,
}

/// The kinematic row's slot: waiting to be weighed and added, or added
/// and kept (it is 124 bytes) until the soft-iron stage has read its pair
/// ([`HardIronEstimator::take_kinematic_pair`]) or the next block opens.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Kinematic {
    None,
    Rows(KinematicRows),
    Spent(KinematicRows),
}

/// What a kinematic row compared, handed to the soft-iron stage
/// ([`crate::soft_iron`]): the two blocks' fields less the estimated offset
/// and collective motor field, the gyro's rotation between them, and the
/// noise of the pair that soft iron does not explain.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct KinematicPair {
    /// The later block's field, offset and motor field removed, body FRD,
    /// gauss.
    pub field_g: Vec3,
    /// The earlier block's, in its own body axes, gauss.
    pub earlier_g: Vec3,
    /// The rotation `T` that takes a navigation-fixed vector from the
    /// earlier block's body axes to the later one's, rows.
    pub turn: [[f32; 3]; 3],
    /// Variance per axis of what neither the offset nor soft iron explains,
    /// gauss^2: both blocks' sensor noise, the collective motor field's
    /// misfit, the gyro's bias, the compass's delay and what a roll or a
    /// pitch does ([`TILT_TURN_ERROR`]). Not [`TURN_ERROR`]: soft iron is
    /// most of that.
    pub noise_var_g2: f32,
    /// The angle turned squared, rad^2.
    pub angle2: f32,
    /// The pair's interval, s.
    pub span_s: f32,
    /// The faster of the two blocks' rates, rad/s.
    pub rate_rad_s: f32,
    /// The estimated change of the collective motor field between the
    /// blocks, gauss.
    pub motor_change_g: f32,
    /// The learned field strength `|B'|`, gauss.
    pub strength_g: f32,
}

impl HardIronEstimator {
    /// Part `part` of a block's rows: the fading (and the re-centring), the
    /// norm row (its weight, then its entries), the vertical row, the
    /// kinematic row (its rotation and entries, its weights, then its
    /// entries into the information), one a call. They read
    /// the estimate and its covariance from the last solve, which none of
    /// them changes, and add to the information and to `solve`, the
    /// right-hand side.
    pub(super) fn learn_rows(&mut self, part: u8) {
        if part == 0 {
            self.open_block();
            // A pair the soft-iron stage has not read by now is dropped: the
            // re-centring is about to move what its rows are relative to.
            if let Kinematic::Spent(_) = self.kinematic {
                self.kinematic = Kinematic::None;
            }
        }
        let block = self.block;
        self.pending = Pending::Rows(part + 1);
        match part {
            0 => self.fade(block.h, block.span_s),
            // The norm row over two calls: its noise and weight, then its
            // nine entries into the information.
            1 if block.turning => {
                let (a, y, floor) = self.norm_row(&block);
                self.norm_weight = self.weigh_row(&a, y, floor, block.span_s, RowKind::Norm);
            }
            1 => self.norm_weight = None,
            2 => {
                if let Some((w, nu_free)) = self.norm_weight.take() {
                    let (a, _, _) = self.norm_row(&block);
                    self.add_weighted(&a, w, nu_free);
                }
            }
            3 => {
                let (a, y, floor) = self.vertical_row(&block);
                if let Some((w, nu_free)) =
                    self.weigh_row(&a, y, floor, block.span_s, RowKind::Vertical)
                {
                    self.add_weighted(&a, w, nu_free);
                }
            }
            4 => {
                let f = self.strength();
                let sigma_b = f * SENSOR_NOISE / math::sqrt(math::max(block.samples as f32, 1.0));
                self.kinematic = match self.kinematic_row(&block, sigma_b) {
                    Some(rows) => Kinematic::Rows(rows),
                    None => Kinematic::None,
                };
            }
            5 => {
                if let Kinematic::Rows(mut rows) = self.kinematic {
                    self.weigh_kinematic(&mut rows);
                    self.kinematic = Kinematic::Rows(rows);
                }
            }
            _ => {
                if let Kinematic::Rows(rows) = self.kinematic {
                    self.add_kinematic(&rows);
                    self.kinematic = if rows.soft_noise >= 0.0 {
                        Kinematic::Spent(rows)
                    } else {
                        Kinematic::None
                    };
                }
                self.pending = Pending::Factor(0);
            }
        }
    }

    /// The queued block's sums made means, the down vector unit, and
    /// whether the field moved since the last block enough for the norm
    /// row to learn from.
    pub(super) fn open_block(&mut self) {
        if self.block.open {
            return;
        }
        let sums = self.block;
        let k = 1.0 / sums.span_s;
        let (b, d) = (sums.b * k, sums.down * k);
        let f = self.strength();
        let moved = (b - self.last_block).norm_squared();
        let min_move = self.config.min_rotation_rate_rad_s * sums.span_s * f;
        self.block = Block {
            b,
            h: sums.h * k,
            down: d * (1.0 / math::sqrt(d.norm_squared())),
            turning: self.last_block != Vec3::ZERO && moved >= min_move * min_move,
            open: true,
            ..sums
        };
        self.last_block = b;
    }

    /// The norm row: `|b|^2 = 2 b . o + 2 dh b . m + k0 + dh k1 - dh^2
    /// |m|^2` with `dh = h - h0`, the last term (well below a per cent of
    /// `|B'|^2`) taken from the current estimate. With its noise floor.
    fn norm_row(&self, block: &Block) -> ([f32; DIM], f32, f32) {
        let (b, dh, x) = (block.b, block.h - self.h0, &self.x);
        let m2 = x[M] * x[M] + x[M + 1] * x[M + 1] + x[M + 2] * x[M + 2];
        let f = self.strength();
        // The sensor's own noise, 0.6 % of the field (3 mG in 0.5 G), in
        // quadrature.
        let sigma = self.config.norm_sigma;
        let floor = 2.0 * f * f * math::sqrt(sigma * sigma + SENSOR_NOISE * SENSOR_NOISE);
        let a = [
            2.0 * b.x,
            2.0 * b.y,
            2.0 * b.z,
            2.0 * dh * b.x,
            2.0 * dh * b.y,
            2.0 * dh * b.z,
            1.0,
            dh,
            0.0,
        ];
        (a, b.norm_squared() + dh * dh * m2, floor)
    }

    /// The vertical row: `d . b` against the vertical component, with the
    /// horizontal offset taken from the norm rows' estimate rather than
    /// learned here: its weight in this row is the tilt, a degree or two in
    /// hover, no larger than the AHRS's tilt error and the tilt-correlated
    /// motor field, and learning it from there moved a ten-minute hover's
    /// offset away from the truth (0.12 -> 0.27 |B| on one simulated
    /// vehicle). Its floor carries that offset's uncertainty.
    fn vertical_row(&self, block: &Block) -> ([f32; DIM], f32, f32) {
        let (b, d, dh, x) = (block.b, block.down, block.h - self.h0, &self.x);
        let f = self.strength();
        let cos_i = self.inclination.map_or(0.8, |p| p.cos);
        let tilt = cos_i * self.config.tilt_sigma_rad;
        let floor = f * math::sqrt(tilt * tilt + SENSOR_NOISE * SENSOR_NOISE);
        // Variance of the offset at `h` on a horizontal axis.
        let var_at = |i: usize| {
            math::max(
                self.cov_at(i, i)
                    + 2.0 * dh * self.cov_at(i, M + i)
                    + dh * dh * self.cov_at(M + i, M + i),
                0.0,
            )
        };
        let a = [0.0, 0.0, d.z, 0.0, 0.0, dh * d.z, 0.0, 0.0, 1.0];
        let y = d.dot(b) - d.x * (x[0] + dh * x[M]) - d.y * (x[1] + dh * x[M + 1]);
        let floor = math::sqrt(floor * floor + d.x * d.x * var_at(0) + d.y * d.y * var_at(1));
        (a, y, floor)
    }

    /// The weight of row `a` with measurement `y` and its innovation
    /// against `x_free`: its learned noise (at least `floor`, 1-sigma) and
    /// the share of its correlation time that the block spans. `None` for a
    /// row beyond the gate, which only teaches the noise.
    fn weigh_row(
        &mut self,
        a: &[f32; DIM],
        y: f32,
        floor: f32,
        span_s: f32,
        kind: RowKind,
    ) -> Option<(f32, f32)> {
        let cfg = &self.config;
        let (correlation_s, r) = match kind {
            RowKind::Norm => (cfg.correlation_s, self.r_norm),
            RowKind::Vertical => (cfg.vertical_correlation_s, self.r_vert),
        };
        let nu = y - dot(a, &self.x);
        let own = self.quadratic(a);
        // The noise is the innovation's square less the part the
        // estimate's own uncertainty predicts (`a^T C a`, Mehra's
        // estimate). Keeping that part in weighed the first minute's
        // large innovations into the noise for minutes afterwards: a
        // simulated vehicle with 0.35 |B| of motor field held its offset
        // back for 60 s (heading RMS 7 deg where 1 is reached), and
        // recorded flight log171 ended at 13.6 deg instead of 7.9.
        let var = math::max(r, floor * floor);
        let sample = math::max(nu * nu - own, 0.0);
        let gate = cfg.gate_sigmas * cfg.gate_sigmas * var;
        let r = if r < 0.0 {
            math::max(sample, floor * floor)
        } else {
            learn_scatter(r, math::min(sample, gate), span_s, cfg.residual_tau_s)
        };
        let gated = sample > gate;
        let share = evidence_share(span_s, correlation_s);
        match kind {
            RowKind::Norm => self.r_norm = r,
            RowKind::Vertical => self.r_vert = r,
        }
        if gated {
            self.gated_rows = self.gated_rows.saturating_add(1);
            return None;
        }
        Some((share / var, y - dot(a, &self.x_free)))
    }

    /// Adds row `a` with weight `w` and innovation `nu_free` to the
    /// information and `solve`.
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix and vector entries by index read as the algebra"
    )]
    fn add_weighted(&mut self, a: &[f32; DIM], w: f32, nu_free: f32) {
        // The lower triangle only (the factorisation reads no more), and
        // the vertical row has three entries of nine.
        for i in 0..DIM {
            if a[i] == 0.0 {
                continue;
            }
            let wa = w * a[i];
            for j in 0..=i {
                self.info[i][j] += wa * a[j];
            }
            self.solve[i] += wa * nu_free;
        }
    }

    /// The kinematic row: this block against the one [`KINEMATIC_ROW_S`]
    /// before it (or a turn of [`KINEMATIC_ROW_MAX_TURN_RAD`] before), the
    /// older one turned by the gyro's rotation since (see the module docs):
    /// per axis its entries on `o` and `m`, weight and innovation, for
    /// [`HardIronEstimator::add_kinematic`]. `None` while there is no
    /// older block or the baseline is not up.
    fn kinematic_row(&mut self, block: &Block, sigma_b: f32) -> Option<KinematicRows> {
        // The turn to the middle of this block, and to its end for the
        // next row.
        let half = block.turn.map(|t| rotation_step(t * 0.5));
        let rate = block.turn.unwrap_or(Vec3::ZERO) * (1.0 / block.span_s);
        let here = |turn: Mat3| Anchor {
            b: block.b,
            h: block.h,
            sigma_g: sigma_b,
            turn,
            rate,
            age_s: 0.0,
        };
        let (Some(half), Some(turn), Some(mut a)) = (half, block.turn, self.anchor) else {
            self.anchor = half.map(here);
            return None;
        };
        let t = mat_mul(&half, &a.turn);
        a.turn = mat_mul(&rotation_step(turn), &a.turn);
        a.age_s += block.span_s;
        // 3 - trace(T) = 2 (1 - cos angle), the angle squared to 8 %
        // at the largest turn.
        let angle2 = math::max(3.0 - t[0][0] - t[1][1] - t[2][2], 0.0);
        let turned_enough = angle2 >= KINEMATIC_ROW_MAX_TURN_RAD * KINEMATIC_ROW_MAX_TURN_RAD;
        if a.age_s + 0.5 * block.span_s < KINEMATIC_ROW_S && !turned_enough {
            self.anchor = Some(a);
            return None;
        }
        self.anchor = Some(here(half));
        // b - o - dh m = T (b_a - o - dh_a m): with `y = b - T b_a`, row i
        // is `(e_i - T_i) . o + (dh e_i - dh_a T_i) . m = y_i`.
        let dh = block.h - self.h0;
        let dha = a.h - self.h0;
        let tb = mat_vec(&t, a.b);
        let y = [block.b.x - tb.x, block.b.y - tb.y, block.b.z - tb.z];
        // The turned field is the Earth's, `|B'|`: not `b_a - o` from the
        // estimate, which the estimate's own error shortens (a runaway: the
        // nearer the offset comes to the field, the less noise the rows
        // claim).
        let f = self.strength();
        let gyro = GYRO_BIAS_RAD_S * a.age_s;
        // Below the smallest turn the offset comes from the estimate, and
        // its uncertainty is noise.
        let learn_offset = angle2 >= KINEMATIC_MIN_TURN_RAD * KINEMATIC_MIN_TURN_RAD;
        let o = self.o();
        let known = if learn_offset {
            0.0
        } else {
            angle2 * self.sigma.norm_squared()
        };
        // What a change of collective does that the collective term does
        // not explain.
        let motor = MOTOR_SHAPE_ERROR
            * (block.h - a.h)
            * (math::sqrt(self.m().norm_squared()) + math::sqrt(self.motor_sigma.norm_squared()));
        // The rotation's axis from T's antisymmetric part (T = exp(-[phi]x)),
        // and its part about the down vector, the yaw.
        let phi = Vec3::new(t[1][2] - t[2][1], t[2][0] - t[0][2], t[0][1] - t[1][0]) * 0.5;
        let yaw = phi.dot(block.down);
        let tilt2 = math::max(phi.norm_squared() - yaw * yaw, 0.0);
        // A delay `tau` turns both blocks by `tau` times their rates: the
        // rotation between them is off by `tau` times the change of rate.
        let delay = COMPASS_DELAY_S * COMPASS_DELAY_S * (rate - a.rate).norm_squared();
        // The noise floor: both blocks' sensor noise, the collective's
        // misfit, the estimate's offset where it is taken as known, what a
        // turn (and more a roll or a pitch) does that the model does not
        // explain, a gyro bias and the delay. What the data show beyond it
        // is learned as its multiple, so that a large turn's row keeps its
        // larger share of the scatter.
        let floor = sigma_b * sigma_b
            + a.sigma_g * a.sigma_g
            + motor * motor
            + known
            + (TURN_ERROR * TURN_ERROR * angle2
                + TILT_TURN_ERROR * TILT_TURN_ERROR * tilt2
                + gyro * gyro
                + delay)
                * f
                * f;
        let share = evidence_share(a.age_s, self.config.correlation_s);
        let mut rows = KinematicRows {
            a: [[0.0; 6]; 3],
            y: [0.0; 3],
            floor,
            share,
            age_s: a.age_s,
            w: [0.0; 3],
            nu_free: [0.0; 3],
            soft_noise: if learn_offset {
                sigma_b * sigma_b
                    + a.sigma_g * a.sigma_g
                    + motor * motor
                    + (TILT_TURN_ERROR * TILT_TURN_ERROR * tilt2 + gyro * gyro + delay) * f * f
            } else {
                -1.0
            },
            rate: math::sqrt(math::max(rate.norm_squared(), a.rate.norm_squared())),
            motor_change: motor.abs() / MOTOR_SHAPE_ERROR,
        };
        let ov = [o.x, o.y, o.z];
        for (i, (row, yi)) in rows.a.iter_mut().zip(&mut rows.y).enumerate() {
            let ti = t.get(i).copied().unwrap_or([0.0; 3]);
            let mut turned_o = 0.0;
            for (k, (v, o)) in ti.iter().zip(ov).enumerate() {
                let unit = if k == i { 1.0 } else { 0.0 };
                if let Some(e) = row.get_mut(k) {
                    *e = unit - v;
                }
                if let Some(e) = row.get_mut(M + k) {
                    *e = dh * unit - dha * v;
                }
                turned_o += (unit - v) * o;
            }
            *yi = y.get(i).copied().unwrap_or(0.0);
            if !learn_offset {
                *yi -= turned_o;
                row[..3].fill(0.0);
            }
        }
        Some(rows)
    }

    /// The pair of the last kinematic row that learned the offset, once,
    /// from its spent rows (see [`KinematicPair`]), under the current
    /// solution: row `i` reads `b - T b_a = (e_i - T_i) . o + (dh e_i -
    /// dh_a T_i) . m`, so `T = I - ` its offset entries, `c_k - T c_a` is
    /// its innovation and `c_k` the later block's field (the anchor's) less
    /// the offset and motor field.
    pub(super) fn spent_pair(&mut self) -> Option<KinematicPair> {
        let Kinematic::Spent(rows) = self.kinematic else {
            return None;
        };
        self.kinematic = Kinematic::None;
        let anchor = self.anchor?;
        let mut t = [[0.0; 3]; 3];
        let mut nu = [0.0; 3];
        for (i, ((ti, row), yi)) in t.iter_mut().zip(&rows.a).zip(&rows.y).enumerate() {
            for (k, v) in ti.iter_mut().enumerate() {
                let unit = if k == i { 1.0 } else { 0.0 };
                *v = unit - row.get(k).copied().unwrap_or(0.0);
            }
            let fit: f32 = row.iter().zip(&self.x).map(|(a, x)| a * x).sum();
            if let Some(n) = nu.get_mut(i) {
                *n = yi - fit;
            }
        }
        let ck = anchor.b - self.o() - self.m() * (anchor.h - self.h0);
        // c_a = T^T (c_k - nu).
        let d = ck - Vec3::new(nu[0], nu[1], nu[2]);
        let ca = Vec3::new(
            t[0][0] * d.x + t[1][0] * d.y + t[2][0] * d.z,
            t[0][1] * d.x + t[1][1] * d.y + t[2][1] * d.z,
            t[0][2] * d.x + t[1][2] * d.y + t[2][2] * d.z,
        );
        Some(KinematicPair {
            field_g: ck,
            earlier_g: ca,
            turn: t,
            noise_var_g2: rows.soft_noise,
            angle2: math::max(3.0 - t[0][0] - t[1][1] - t[2][2], 0.0),
            span_s: rows.age_s,
            rate_rad_s: rows.rate,
            motor_change_g: rows.motor_change,
            strength_g: self.strength(),
        })
    }

    /// A kinematic row's weights: per axis its innovation against the
    /// current solution less what that solution's own uncertainty predicts
    /// (Mehra's estimate), the gate, and the learned scatter.
    fn weigh_kinematic(&mut self, rows: &mut KinematicRows) {
        let cfg = self.config;
        let var = rows.floor * math::max(self.r_kin, 1.0);
        let gate = cfg.gate_sigmas * cfg.gate_sigmas * var;
        let mut sample = 0.0;
        for (((row, &yi), w), nu_free) in rows
            .a
            .iter()
            .zip(&rows.y)
            .zip(&mut rows.w)
            .zip(&mut rows.nu_free)
        {
            let mut full = [0.0; DIM];
            full[..6].copy_from_slice(row);
            let nu = yi - dot(&full, &self.x);
            let own = math::max(nu * nu - self.quadratic(&full), 0.0);
            // One yaw kick's differential motor field, a compass lag in a
            // turn's start, would otherwise set the scatter for minutes: an
            // outlier counts as the gate, so a lasting misfit still widens it.
            sample += math::min(own, gate) / (3.0 * rows.floor);
            if own > gate {
                self.gated_rows = self.gated_rows.saturating_add(1);
                *w = 0.0;
                continue;
            }
            *w = rows.share / var;
            *nu_free = yi - dot(&full, &self.x_free);
        }
        self.r_kin = if self.r_kin < 0.0 {
            1.0
        } else {
            learn_scatter(self.r_kin, sample, rows.age_s, cfg.residual_tau_s)
        };
    }

    /// Adds a kinematic row's three axes to the information (the lower
    /// triangle of its `o` and `m` block) and to `solve`.
    fn add_kinematic(&mut self, rows: &KinematicRows) {
        let mut used = false;
        for ((a, &w), &nu) in rows.a.iter().zip(&rows.w).zip(&rows.nu_free) {
            if w <= 0.0 {
                continue;
            }
            used = true;
            for (p, (info, &ap)) in self.info.iter_mut().zip(a).enumerate() {
                let wa = w * ap;
                for (v, &aq) in info.iter_mut().zip(&a[..=p]) {
                    *v += wa * aq;
                }
                axpy_at(&mut self.solve, p, wa * nu);
            }
        }
        if used {
            self.kinematic_rows = self.kinematic_rows.saturating_add(1);
        }
    }
}

/// The share of one correlation time `correlation_s` that a row over
/// `span_s` stands for: what it counts as independent evidence (all of it
/// with no correlation time).
fn evidence_share(span_s: f32, correlation_s: f32) -> f32 {
    if correlation_s > 0.0 {
        math::min(span_s / correlation_s, 1.0)
    } else {
        1.0
    }
}

/// A learned scatter `r` moved towards `sample` over `span_s`: with time
/// constant `tau_s` downwards, and [`SCATTER_ATTACK`] times faster upwards.
/// A misfit that appears (a take-off's field off the ground, a manoeuvre
/// the model does not explain) weighs the rows down within seconds, before
/// it has moved the estimate; trust comes back only slowly.
fn learn_scatter(r: f32, sample: f32, span_s: f32, tau_s: f32) -> f32 {
    let rate = if sample > r { SCATTER_ATTACK } else { 1.0 };
    r + math::min(rate * span_s / tau_s, 1.0) * (sample - r)
}

/// The rotation that takes a navigation-fixed vector from the body axes
/// before a small body rotation `phi` (rad, body axes) to those after it:
/// `exp(-[phi]x)` to second order (`v - phi x v + phi x (phi x v) / 2`).
fn rotation_step(phi: Vec3) -> Mat3 {
    let col = |e: Vec3| e - phi.cross(e) + phi.cross(phi.cross(e)) * 0.5;
    let (cx, cy, cz) = (
        col(Vec3::new(1.0, 0.0, 0.0)),
        col(Vec3::new(0.0, 1.0, 0.0)),
        col(Vec3::new(0.0, 0.0, 1.0)),
    );
    [[cx.x, cy.x, cz.x], [cx.y, cy.y, cz.y], [cx.z, cy.z, cz.z]]
}

/// `a b`.
fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    core::array::from_fn(|i| {
        core::array::from_fn(|j| a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j])
    })
}

/// `a v`.
fn mat_vec(a: &Mat3, v: Vec3) -> Vec3 {
    let row = |r: &[f32; 3]| r[0] * v.x + r[1] * v.y + r[2] * v.z;
    Vec3::new(row(&a[0]), row(&a[1]), row(&a[2]))
}
