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
//! 0.3–1 G away). The estimator keeps the information form
//! `L x = e` (`L` = prior information plus `sum w a a^T` over the rows `a`,
//! `e` = prior plus `sum w a y`) and solves it by Cholesky once per block.
//! It never holds `e` itself: after an hour its entries are sums of a
//! million and more, and in `f32` their rounding alone walked the vertical
//! offset by 3-4 % of |B| in a simulated hour of hover. Each block adds to
//! `e - L x` instead, which is zero at the previous solution, and steps `x`
//! by `L^-1` of it: the same solution, from small numbers.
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
//! A model that the flight contradicts is dropped rather than forced on
//! it: when the constraint's innovation against the unconstrained solution
//! exceeds [`CONSTRAINT_GATE_SIGMAS`] of its own and that solution's
//! uncertainty, it stays out until the next
//! [`HardIronEstimator::set_inclination`] and
//! [`HardIronStatus::inclination_conflict`] says so. Handed the model of the
//! wrong site (17 deg up for 63 deg down), the simulated flight would have
//! moved its vertical offset 1.2 |B| and its heading 26 deg; with the check
//! it is 0.03 deg from the flight with the right model.
//!
//! The model's **strength** is deliberately not used as a constraint. On
//! the shared recorded flights the magnitude of the autopilot-calibrated
//! field differs from the WMM strength by -41 % to +7 % (the Erle PXF's
//! internal compass reads 18–41 % weak, a CubeOrange 11–13 % weak): sensor
//! gains are that far off, and pulling `|B'|` to the model would pull the
//! hard iron with it. Inclinations agree far better: within 2–3 deg on most
//! flights and 5–8 deg on the worst (a z gain that differs from x and y),
//! hence the default of 3 deg.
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
//!
//! # Corrections it is unsure of stay out
//!
//! The solution `x` comes with its covariance `C = L^-1`. The offset applied
//! to the field is the prior plus the estimated change, *shrunk* per body
//! axis: a change of `r` of its own standard deviations is applied as
//! `1 - (n / r)^2` of itself, and not at all below `n` sigmas
//! (`n` = [`HardIronConfig::apply_sigmas`], default 2). A well-determined
//! change (`r` of 10 or more) is applied almost whole; one within twice its
//! uncertainty stays out. The prior `s_0` is zero (1-sigma
//! [`HardIronConfig::prior_sigma`] of `|B'|`) or a restored calibration
//! (1-sigma [`HardIronConfig::restored_sigma`]), which is therefore kept
//! unless the flight's data contradict it.
//!
//! Why 2 and this shape, measured on the shared recorded flights (heading
//! RMS against the autopilot's yaw, `replay none`): subtracting one sigma
//! (`|ds| - sigma`) left every well-learned offset a sigma short (on the
//! simulator 1.9 % of |B| at the end, against 0.6 % for the old estimator);
//! applying `r^2 / (1 + r^2)` of the change let the first half-turn of one
//! flight pull the offset 0.25 G the wrong way (the heading 60 deg off for
//! 20 s); `n = 1.5` still let it 27 deg off for 10 s. With `n = 2` no flight
//! ends worse than the raw compass and the already calibrated PX4 flight
//! stays at zero. The price is on the simulator: the offset is applied
//! later (within 11 % of |B| at 60 s, 5 % at 120 s on the worst of ten
//! random vehicles, against 4 % at 60 s when every block was trusted).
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
//! **Applied about the flight's typical collective.** The data determine
//! the offset best at the motor term they were taken at, `h_ref` (the mean
//! over the learned blocks, then a moving mean over [`REFERENCE_TAU_S`]).
//! The estimator applies `o = s + h_ref m` and `m` each shrunk by its own
//! evidence, as the offset below, and corrects a sample at motor term `h`
//! by `o + m (h - h_ref)`. A motor field the data do not support thus stays
//! out without taking the hover part of it, which `o` holds, along: the
//! estimator then behaves as without the term. [`HardIronEstimator::offset_g`]
//! is the offset at zero command, `s`: the hard iron proper, what a ground
//! calibration with the motors stopped measures.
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

use crate::error::{ConfigError, Parameter, check_range};
use crate::frame::Vec3;
use crate::math;

/// Largest accepted tick interval, s. Anything longer is a gap, not a tick.
pub const MAX_DT_S: f32 = 1.0;

/// Largest accepted motor term `|h|` (a cubic of commands in [0, 1]).
pub const MAX_MOTOR_TERM: f32 = 10.0;

/// A compass's own noise relative to the field: 3 mG in 0.5 G.
const SENSOR_NOISE: f32 = 0.006;

/// Horizontal 1-sigma, relative to `|B'|`, below which the inclination
/// constraint is applied.
const CONSTRAINT_AFTER_SIGMA: f32 = 0.1;

/// Innovation of the inclination constraint, in its sigmas, beyond which
/// the model is taken to contradict the flight and is dropped.
pub const CONSTRAINT_GATE_SIGMAS: f32 = 4.0;

/// Chi-square (three degrees of freedom) of the flight against a restored
/// calibration beyond which the calibration is dropped: one in 5000 where
/// it is right.
pub const RESTORED_GATE_CHI2: f32 = 20.0;

/// Solves between two tests of a restored calibration against the flight.
pub const RESTORED_TEST_BLOCKS: u32 = 8;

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

/// How far the moving mean of the motor term may leave the centre of the
/// unknowns before they are centred on it again.
pub const RECENTRE_STEP: f32 = 0.02;

/// Time constant of the reference motor term `h_ref`, s: the flight's
/// typical collective, about which the offset is applied.
pub const REFERENCE_TAU_S: f32 = 60.0;

/// Below this prior (relative to `|B'|`) the motor term counts as off; its
/// prior information is capped there so the solve stays well conditioned.
const MOTOR_SIGMA_MIN: f32 = 1e-4;

/// Tuning of the [`HardIronEstimator`]. Relative figures are fractions of
/// the field strength `|B'|`, so nothing depends on the field's unit.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HardIronConfig {
    /// 1-sigma of the hard iron before any data, relative to `|B'|`, in
    /// [0.01, 10]. Default 0.5: magnetised parts near a compass reach half
    /// the Earth's field (0.27 G in 0.58 G on one shared flight).
    pub prior_sigma: f32,
    /// 1-sigma of a restored (saved) hard iron, relative to `|B'|`, in
    /// [0.001, 10]. Default 0.03: a calibration from an earlier flight is
    /// trusted to 3 % unless this flight's data say otherwise.
    pub restored_sigma: f32,
    /// Floor of the unexplained scatter of `|b - s|`, relative to `|B'|`,
    /// in [0.001, 0.5]. Default 0.01: a few mG of noise plus a per cent of
    /// soft iron; the data raise it where they are worse.
    pub norm_sigma: f32,
    /// Floor of the AHRS tilt error, rad, in [0.001, 0.5]. Default 0.017
    /// (1 deg): it turns the horizontal field into the vertical row.
    pub tilt_sigma_rad: f32,
    /// Deviation of the local inclination from the World Magnetic Model,
    /// rad, in [0.001, 0.5], added to the model's own uncertainty. Default
    /// 0.052 (3 deg): local anomaly and a sensor z gain unlike x and y (see
    /// the module docs).
    pub inclination_sigma_rad: f32,
    /// Time over which what the model does not explain stays correlated, s,
    /// in [0, 60]. Default 1.0. Each block counts `block_s / correlation_s`
    /// of an independent sample.
    pub correlation_s: f32,
    /// The same for the vertical row, s, in [0, 600]. Default 10: an AHRS's
    /// tilt error is not white but follows its accelerometer correction
    /// (time constants of seconds to tens of seconds), and in hover it is as
    /// large as the tilts themselves. At the norm rows' 1 s, ten minutes of
    /// simulated hover with sub-degree tilts moved the offset by 0.2 |B|.
    pub vertical_correlation_s: f32,
    /// Time constant of the learned measurement noise, s, in [1, 3600].
    /// Default 30: a few manoeuvres.
    pub residual_tau_s: f32,
    /// Time over which old information fades back to the prior, s, in
    /// [10, 1e6]. Default 36000 (ten hours): the hard iron is static, so a
    /// flight's data are kept for the flight; shorter memories let an hour
    /// of hover fade the turns' information and pull the estimate back
    /// towards the prior (1800 s: up to 11 % of |B| in the hour-long test).
    pub memory_s: f32,
    /// Innovation beyond which a row is left out, in sigmas, in [2, 100].
    /// Default 5.
    pub gate_sigmas: f32,
    /// How many of its own sigmas a change must exceed before any of it is
    /// applied, in [0, 10]. Default 2.
    pub apply_sigmas: f32,
    /// Length of the blocks samples are averaged over before a solve, s, in
    /// [0, 1]. Default 0.1: twenty samples at 200 Hz, every sample of a
    /// 10 Hz log.
    pub block_s: f32,
    /// Slowest turn of the field in the body frame from which the norm row
    /// learns, rad/s, in [0, 1], judged from consecutive blocks. Default
    /// 0.087 (5 deg/s). In hover the samples differ by noise alone, and a
    /// sphere fitted to noise walks: ten minutes of hover moved the
    /// unshrunk estimate by a whole |B| without this gate. The vertical
    /// row learns at any rate.
    pub min_rotation_rate_rad_s: f32,
    /// Largest jump of `|b - s|` between accepted samples, relative to
    /// `|B'|`, in [0.01, 10]. Default 0.2.
    pub spike_threshold: f32,
    /// How long spikes must persist before their level is accepted, s, in
    /// [0, 60]. Default 1.0.
    pub spike_recovery_s: f32,
    /// Largest 1-sigma on every axis for the offset to count as converged,
    /// relative to `|B'|`, in [0.001, 1]. Default 0.03.
    pub converged_sigma: f32,
    /// 1-sigma of the collective motor field `m` before any data (the field
    /// at motor term `h = 1`, see the module docs), relative to `|B'|`, in
    /// [0, 10]. Default 0.2: the motor field of the shared recorded flights
    /// and of the simulated vehicles without a ground ramp is 5-17 % of
    /// `|B'|` at full command. 0 turns the in-flight motor learner off.
    pub motor_prior_sigma: f32,
}

impl HardIronConfig {
    /// The documented defaults, as a constant (for `const`s and `static`s).
    /// Build a configuration from it by struct update, `Self { field: value,
    /// ..Self::DEFAULT }`: configurations are not `#[non_exhaustive]` so that
    /// this works outside the crate, and a field added later comes with its
    /// default (only code that names every field breaks).
    pub const DEFAULT: Self = Self {
        prior_sigma: 0.5,
        restored_sigma: 0.03,
        norm_sigma: 0.01,
        tilt_sigma_rad: 0.017,
        inclination_sigma_rad: 0.052,
        correlation_s: 1.0,
        vertical_correlation_s: 10.0,
        residual_tau_s: 30.0,
        memory_s: 36000.0,
        gate_sigmas: 5.0,
        apply_sigmas: 2.0,
        block_s: 0.1,
        min_rotation_rate_rad_s: 0.087,
        spike_threshold: 0.2,
        spike_recovery_s: 1.0,
        converged_sigma: 0.03,
        motor_prior_sigma: 0.2,
    };
}

impl Default for HardIronConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl HardIronConfig {
    /// `Ok` when every field is finite and in its documented range, else the
    /// error naming the first one that is not.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(Parameter::PriorSigma, self.prior_sigma, 0.01, 10.0)?;
        check_range(Parameter::RestoredSigma, self.restored_sigma, 0.001, 10.0)?;
        check_range(Parameter::NormSigma, self.norm_sigma, 0.001, 0.5)?;
        check_range(Parameter::TiltSigmaRad, self.tilt_sigma_rad, 0.001, 0.5)?;
        check_range(
            Parameter::InclinationSigmaRad,
            self.inclination_sigma_rad,
            0.001,
            0.5,
        )?;
        check_range(Parameter::CorrelationS, self.correlation_s, 0.0, 60.0)?;
        check_range(
            Parameter::VerticalCorrelationS,
            self.vertical_correlation_s,
            0.0,
            600.0,
        )?;
        check_range(Parameter::ResidualTauS, self.residual_tau_s, 1.0, 3600.0)?;
        check_range(Parameter::MemoryS, self.memory_s, 10.0, 1e6)?;
        check_range(Parameter::GateSigmas, self.gate_sigmas, 2.0, 100.0)?;
        check_range(Parameter::ApplySigmas, self.apply_sigmas, 0.0, 10.0)?;
        check_range(Parameter::BlockS, self.block_s, 0.0, 1.0)?;
        check_range(
            Parameter::MinRotationRateRadS,
            self.min_rotation_rate_rad_s,
            0.0,
            1.0,
        )?;
        check_range(Parameter::SpikeThreshold, self.spike_threshold, 0.01, 10.0)?;
        check_range(Parameter::SpikeRecoveryS, self.spike_recovery_s, 0.0, 60.0)?;
        check_range(Parameter::ConvergedSigma, self.converged_sigma, 0.001, 1.0)?;
        check_range(
            Parameter::MotorPriorSigma,
            self.motor_prior_sigma,
            0.0,
            10.0,
        )?;
        Ok(())
    }
}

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

/// Which learned noise a row has.
#[derive(Clone, Copy, Debug, PartialEq)]
enum RowKind {
    Norm,
    Vertical,
}

/// Where the factorisation's and the inversion's parts end, rows: 600 to
/// 1300 instructions each on a Cortex-M4F, so that no part and a tick's
/// other work cost more than 1.5 compass samples (a row's fixed part, its
/// root or division and its zeros, is a few hundred; its products grow as
/// `i^2 / 2`).
const FACTOR_PARTS: [usize; 4] = [5, 7, 8, DIM];
const INVERT_PARTS: [usize; 2] = [7, DIM];

/// Calls of [`HardIronEstimator::advance`] that a block's solve takes: seven
/// for the fading and the rows (the norm row in two, the kinematic row in
/// three), the factor's parts,
/// the step, the inverse's parts, two constraint steps and the applied
/// offset.
pub const SOLVE_CALLS: usize = 7 + FACTOR_PARTS.len() + 1 + INVERT_PARTS.len() + 2 + 1;

/// The first part end after `from`.
fn next_part(parts: &[usize], from: usize) -> usize {
    parts.iter().copied().find(|&p| p > from).unwrap_or(DIM)
}

/// An earlier block for a kinematic row: its mean field, motor term and
/// 1-sigma of noise, the rotation `T` that takes a navigation-fixed vector
/// from its body axes to the latest block's (both at the blocks' middles),
/// and the time since.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Anchor {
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
struct KinematicRows {
    a: [[f32; 6]; 3],
    y: [f32; 3],
    floor: f32,
    share: f32,
    age_s: f32,
    w: [f32; 3],
    nu_free: [f32; 3],
}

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
    /// The kinematic row waiting to be added.
    kinematic: Option<KinematicRows>,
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
        Ok(Self {
            config,
            prior_offset: Vec3::ZERO,
            prior_motor: Vec3::ZERO,
            prior_sigma_g: 0.0,
            prior_info: [0.0; DIM],
            prior_mean: [0.0; DIM],
            info: [[0.0; DIM]; DIM],
            x_free: [0.0; DIM],
            x: [0.0; DIM],
            sigma: Vec3::ZERO,
            motor_sigma: Vec3::ZERO,
            cov_a: [[0.0; DIM]; DIM],
            cov_c: [0.0; DIM],
            cov_inv_d: 0.0,
            applied: Vec3::ZERO,
            applied_motor: Vec3::ZERO,
            h_ref: 0.0,
            h_ref_s: 0.0,
            h0: 0.0,
            strength_g: 0.0,
            r_norm: -1.0,
            r_vert: -1.0,
            inclination: None,
            inclination_conflict: false,
            block_b: Vec3::ZERO,
            block_d: Vec3::ZERO,
            block_h: 0.0,
            block_w: 0.0,
            last_block: Vec3::ZERO,
            block_turn: Some(Vec3::ZERO),
            block_n: 0,
            anchor: None,
            kinematic: None,
            r_kin: -1.0,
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
                // Nothing to open.
                open: true,
            },
            solve: [0.0; DIM],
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
        })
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

    /// The prior, scaled by the first sample's field strength.
    fn start(&mut self, b: Vec3, h: f32, d: Vec3) {
        self.h0 = h;
        let c = b - self.prior_offset - self.prior_motor * h;
        let f = math::max(math::sqrt(c.norm_squared()), 1e-6);
        let f = self.field_restored.unwrap_or(f);
        let cfg = &self.config;
        let sig_s = f * if self.is_restored() {
            cfg.restored_sigma
        } else {
            cfg.prior_sigma
        };
        self.prior_sigma_g = sig_s;
        // The unknowns are centred on this sample's motor term: the offset
        // there, `o0 = s0 + h m0`, and k0, k1 about it.
        let s0 = self.prior_offset + self.prior_motor * h;
        // The strength and vertical component are only loosely known (a
        // sensor's gain can be tens of per cent off): half the field.
        let sig_k = 2.0 * f * (0.5 * f);
        let sig_v = 0.5 * f;
        let m0 = self.prior_motor;
        let sig_m = f * math::max(cfg.motor_prior_sigma, MOTOR_SIGMA_MIN);
        // k1 = -2 s . m: as unsure as the product of the two.
        let sig_k1 = 2.0 * (sig_s + math::sqrt(s0.norm_squared())) * sig_m;
        let info = |sig: f32| 1.0 / (sig * sig);
        self.prior_mean = [
            s0.x,
            s0.y,
            s0.z,
            m0.x,
            m0.y,
            m0.z,
            f * f - s0.norm_squared(),
            -2.0 * s0.dot(m0),
            d.dot(c),
        ];
        self.prior_info = [
            info(sig_s),
            info(sig_s),
            info(sig_s),
            info(sig_m),
            info(sig_m),
            info(sig_m),
            info(sig_k),
            info(sig_k1),
            info(sig_v),
        ];
        self.info = [[0.0; DIM]; DIM];
        for i in 0..DIM {
            self.info[i][i] = self.prior_info[i];
        }
        self.x_free = self.prior_mean;
        self.x = self.prior_mean;
        self.sigma = Vec3::new(sig_s, sig_s, sig_s);
        self.motor_sigma = Vec3::new(sig_m, sig_m, sig_m);
        self.cov_a = self.prior_cov_a();
        self.cov_c = [0.0; DIM];
        self.cov_inv_d = 0.0;
        self.applied = s0;
        self.applied_motor = m0;
        self.started = true;
        self.update_strength();
    }

    /// Moves the centre of the unknowns to `h0 + dh`: `o' = o + dh m`,
    /// `k0' = k0 + dh k1 - dh^2 |m|^2`, `k1' = k1 - 2 dh |m|^2` (the
    /// quadratic parts from the estimate), and the information, covariance
    /// and prior with them (`L' = T^-T L T^-1`, `C' = T C T^T`).
    ///
    /// The rows hold `h - h0`; with `h0` far from where the flight's data
    /// lie, the offset and the motor field enter every row nearly in the
    /// same proportion, and in `f32` the information matrix lost the
    /// difference: an hour of simulated hover with `h0 = 0` ended in a
    /// failed factorisation and a frozen estimate 38 % of |B| off.
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    fn recentre(&mut self, dh: f32) {
        let shift = |x: &mut [f32; DIM]| {
            let m2 = x[M] * x[M] + x[M + 1] * x[M + 1] + x[M + 2] * x[M + 2];
            for i in 0..3 {
                x[i] += dh * x[M + i];
            }
            x[K0] += dh * x[K1] - dh * dh * m2;
            x[K1] -= 2.0 * dh * m2;
        };
        shift(&mut self.x);
        shift(&mut self.x_free);
        shift(&mut self.prior_mean);
        // The rows update the lower triangle only; the transform needs both.
        for i in 0..DIM {
            for j in 0..i {
                self.info[j][i] = self.info[i][j];
            }
        }
        // T = I + dh E with E taking m to o and k1 to k0 (E^2 = 0), so
        // T^-1 = I - dh E: columns then rows of L, rows then columns of C.
        // Checked access: the pairs are constants, but the loop over them is
        // not unrolled and indexing would keep its panics.
        let pairs = [(0, M), (1, M + 1), (2, M + 2), (K0, K1)];
        for &(to, from) in &pairs {
            // `v[dst] += k v[src]`, without a panic path.
            let axpy = |v: &mut [f32; DIM], dst: usize, src: usize, k: f32| {
                if let Some(&x) = v.get(src)
                    && let Some(y) = v.get_mut(dst)
                {
                    *y += k * x;
                }
            };
            for (l, a) in self.info.iter_mut().zip(self.cov_a.iter_mut()) {
                axpy(l, from, to, -dh);
                // C = A^T A: A' = A T^T, column `to` gains `dh` column `from`.
                axpy(a, to, from, dh);
            }
            axpy(&mut self.cov_c, to, from, dh);
            // The right-hand side is a covector: `T^-T` of it, as the rows
            // of `L` below.
            axpy(&mut self.solve, from, to, -dh);
        }
        for &(to, from) in &pairs {
            if let Some(src) = self.info.get(to).copied()
                && let Some(dst) = self.info.get_mut(from)
            {
                for (d, s) in dst.iter_mut().zip(src) {
                    *d -= dh * s;
                }
            }
        }
        self.reexpress_prior(dh, &pairs);
        self.applied += self.applied_motor * dh;
        self.h0 += dh;
        self.update_strength();
    }

    /// The prior about the new centre after [`Self::recentre`]'s transform,
    /// which turned it into `T^-T P T^-1`: stated about the centre, the prior
    /// stays diagonal there with the same precisions, so that a restored
    /// offset is kept at the collective the vehicle flies at (carried along,
    /// it would pin the offset at the first sample's collective, a
    /// take-off's, and leave the one at the flight's own free to move with
    /// the motor field's broad prior) and so that
    /// [`Self::test_calibration`] can take its part out. With a
    /// cold start's broad prior the two differ by `dh^2` of it.
    ///
    /// For `P` diagonal, `Q = P - T^-T P T^-1` is `dh P_to` at (from, to)
    /// and `-dh^2 P_to` at (from, from); the information gains `Q` and the
    /// right-hand side `Q (x0 - x_free)`.
    fn reexpress_prior(&mut self, dh: f32, pairs: &[(usize, usize)]) {
        for &(to, from) in pairs {
            let (Some(&p), Some(&x0_to), Some(&x0_from), Some(&x_to), Some(&x_from)) = (
                self.prior_info.get(to),
                self.prior_mean.get(to),
                self.prior_mean.get(from),
                self.x_free.get(to),
                self.x_free.get(from),
            ) else {
                continue;
            };
            let (q_cross, q_diag) = (dh * p, -dh * dh * p);
            if let Some(row) = self.info.get_mut(from) {
                axpy_at(row, to, q_cross);
                axpy_at(row, from, q_diag);
            }
            axpy_at(
                &mut self.solve,
                from,
                q_cross * (x0_to - x_to) + q_diag * (x0_from - x_from),
            );
            axpy_at(&mut self.solve, to, q_cross * (x0_from - x_from));
        }
    }

    /// What the flight says of a restored calibration (see the module
    /// docs), tested once every [`RESTORED_TEST_BLOCKS`] solves with the
    /// last solve's estimate and covariance: `Some(false)` when it
    /// contradicts it, `Some(true)` when it agrees and knows the horizontal
    /// offset at least as well as the calibration does, `None` otherwise
    /// (not restored, dropped already, not a testing solve, too little
    /// evidence). A confirmed calibration is tested on: more of the flight
    /// may contradict it.
    #[inline(never)]
    fn test_calibration(&self) -> Option<bool> {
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
    fn drop_calibration(&mut self) -> [f32; 3] {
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

    /// Part `part` of a block's rows: the fading (and the re-centring), the
    /// norm row (its weight, then its entries), the vertical row, the
    /// kinematic row (its rotation and entries, its weights, then its
    /// entries into the information), one a call. They read
    /// the estimate and its covariance from the last solve, which none of
    /// them changes, and add to the information and to `solve`, the
    /// right-hand side.
    fn learn_rows(&mut self, part: u8) {
        if part == 0 {
            self.open_block();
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
                self.kinematic = self.kinematic_row(&block, sigma_b);
            }
            5 => {
                if let Some(mut rows) = self.kinematic {
                    self.weigh_kinematic(&mut rows);
                    self.kinematic = Some(rows);
                }
            }
            _ => {
                if let Some(rows) = self.kinematic.take() {
                    self.add_kinematic(&rows);
                }
                self.pending = Pending::Factor(0);
            }
        }
    }

    /// The queued block's sums made means, the down vector unit, and
    /// whether the field moved since the last block enough for the norm
    /// row to learn from.
    fn open_block(&mut self) {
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

    /// Old information fades back to the prior (precision and mean).
    /// Fading about the current estimate instead (the prior following the
    /// estimate) left the unobserved directions with nothing to hold them:
    /// ten minutes of hover random-walked the estimate a whole |B|.
    ///
    /// The information vector is never held: its entries grow with the
    /// flight (sums of 1e6 and more after an hour) and in f32 their
    /// rounding alone moved the vertical offset by several per cent of |B|
    /// in an hour of hover. The right-hand side (`solve`) is what the
    /// fading and the rows add to `e - L x_free`, which is zero at the
    /// previous solution, so only small numbers are summed.
    ///
    /// Then the block's motor term `h` moves the reference, and the
    /// unknowns are re-centred when it has left their centre.
    fn fade(&mut self, h: f32, span_s: f32) {
        let dropped = match self.test_calibration() {
            Some(false) => self.drop_calibration(),
            Some(true) => {
                self.calibration_confirmed = true;
                [0.0; 3]
            }
            None => [0.0; 3],
        };
        let keep = 1.0 - math::min(span_s / self.config.memory_s, 1.0);
        for i in 0..DIM {
            for v in &mut self.info[i][..i] {
                *v *= keep;
            }
            let p = self.prior_info[i];
            self.info[i][i] = p + (self.info[i][i] - p) * keep;
            self.solve[i] = (1.0 - keep) * p * (self.prior_mean[i] - self.x_free[i]);
        }
        // A dropped calibration's share, faded with the rest of the data.
        for (s, d) in self.solve.iter_mut().zip(dropped) {
            *s += keep * d;
        }
        // The mean of every block so far, becoming a moving mean over
        // REFERENCE_TAU_S: the first blocks (a take-off) do not set it.
        self.h_ref_s += span_s;
        let k_ref = math::min(span_s / math::min(self.h_ref_s, REFERENCE_TAU_S), 1.0);
        self.h_ref += k_ref * (h - self.h_ref);
        if (self.h_ref - self.h0).abs() > RECENTRE_STEP {
            self.recentre(self.h_ref - self.h0);
        }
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
        let share = if correlation_s > 0.0 {
            math::min(span_s / correlation_s, 1.0)
        } else {
            1.0
        };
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

    /// Finishes any waiting solve.
    fn finish_pending(&mut self) {
        while self.pending != Pending::Idle {
            self.advance();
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
        // The noise floor: both blocks' sensor noise, what a turn does that
        // the model does not explain, a gyro bias. What the data show
        // beyond it is learned as its multiple, so that a large turn's row
        // keeps its larger share of the scatter.
        // A delay `tau` turns both blocks by `tau` times their rates: the
        // rotation between them is off by `tau` times the change of rate.
        let motor = MOTOR_SHAPE_ERROR
            * (block.h - a.h)
            * (math::sqrt(self.m().norm_squared()) + math::sqrt(self.motor_sigma.norm_squared()));
        // The rotation's axis from T's antisymmetric part (T = exp(-[phi]x)),
        // and its part about the down vector, the yaw.
        let phi = Vec3::new(t[1][2] - t[2][1], t[2][0] - t[0][2], t[0][1] - t[1][0]) * 0.5;
        let yaw = phi.dot(block.down);
        let tilt2 = math::max(phi.norm_squared() - yaw * yaw, 0.0);
        let delay = COMPASS_DELAY_S * COMPASS_DELAY_S * (rate - a.rate).norm_squared();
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
        let cfg = self.config;
        let share = if cfg.correlation_s > 0.0 {
            math::min(a.age_s / cfg.correlation_s, 1.0)
        } else {
            1.0
        };
        let mut rows = KinematicRows {
            a: [[0.0; 6]; 3],
            y: [0.0; 3],
            floor,
            share,
            age_s: a.age_s,
            w: [0.0; 3],
            nu_free: [0.0; 3],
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

    /// The inclination constraint linearised at `x`: the row `g`, its
    /// value and its variance; `None` while it does not apply.
    fn constraint(&self, x: &[f32; DIM]) -> Option<([f32; DIM], f32, f32)> {
        let p = self.inclination.filter(|_| !self.inclination_conflict)?;
        let h = self.h_ref - self.h0;
        let f = strength_of(x, h);
        // Only once the horizontal offset is known (from turns): before
        // that the constraint, linearised about an estimate that may be
        // half a field off, has nothing to pivot on, and in a long hover
        // its re-linearised steps walked the estimate a whole |B| away.
        let known = CONSTRAINT_AFTER_SIGMA * f;
        if !(f > 0.0 && self.sigma.x <= known && self.sigma.y <= known) {
            return None;
        }
        // v - sin I |B'| = 0 with |B'|^2 = k0 + h k1 + |s|^2 + 2 h s . m
        // at h = h_ref (the same at every h in the model; at h_ref the data
        // determine it, at zero command it would rest on the motor field's
        // extrapolation), linearised at x: g . x = sin I (k0 + h k1) /
        // (2 |B'|), g = -sin I / |B'| times (s + h m) on s, h s on m, 1/2 on
        // k0 and h/2 on k1, and 1 on v.
        let k = p.sin / f;
        let mut g = [0.0; DIM];
        for i in 0..3 {
            g[i] = -k * (x[i] + h * x[M + i]);
            g[M + i] = -k * h * x[i];
        }
        g[K0] = -0.5 * k;
        g[K1] = -0.5 * k * h;
        g[V] = 1.0;
        let sc = f * p.cos * p.sigma_rad;
        Some((g, 0.5 * k * (x[K0] + h * x[K1]), sc * sc))
    }

    /// Rows `from..` of the block's solve's first part, up to the next of
    /// [`FACTOR_PARTS`]: the Cholesky factor `L` of the information, written
    /// over `cov_a` (which nothing reads while a solve is pending), with
    /// the forward substitution `L y = rhs` alongside (`y` holds `rhs` in
    /// the rows not reached yet). An information that is not positive
    /// definite (it cannot be, with a positive prior, but the check is
    /// cheap) ends the solve with the estimate as it was and the prior's
    /// covariance, an estimate that claims too little rather than too much.
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    fn factor_rows(&mut self, from: usize) {
        let to = next_part(&FACTOR_PARTS, from);
        let (m, l, y) = (&self.info, &mut self.cov_a, &mut self.solve);
        // Over all rows, the others skipped: a range the optimiser can see
        // is within `DIM` leaves no index check, and no panic path.
        for i in 0..DIM {
            if i < from || i >= to {
                continue;
            }
            for j in 0..=i {
                let mut sum = m[i][j];
                for k in 0..j {
                    sum -= l[i][k] * l[j][k];
                }
                if i == j {
                    if !(sum > 0.0 && sum <= f32::MAX) {
                        self.cov_a = self.prior_cov_a();
                        self.pending = Pending::Idle;
                        return;
                    }
                    l[i][i] = math::sqrt(sum);
                } else {
                    l[i][j] = sum / l[j][j];
                }
            }
            // Above the diagonal `cov_a` is zero already: every writer keeps
            // it lower triangular.
            let mut s = y[i];
            for k in 0..i {
                s -= l[i][k] * y[k];
            }
            y[i] = s / l[i][i];
        }
        self.pending = if to < DIM {
            Pending::Factor(to as u8)
        } else {
            Pending::Step
        };
    }

    /// The back substitution `L^T dx = y`, and `x_free` stepped by `dx`. A
    /// step that is not finite ends the solve as a failed factorisation
    /// does.
    fn step_free(&mut self) {
        let (l, y) = (&self.cov_a, &self.solve);
        let mut dx = [0.0f32; DIM];
        for i in (0..DIM).rev() {
            let mut s = y[i];
            for k in i + 1..DIM {
                s -= l[k][i] * dx[k];
            }
            dx[i] = s / l[i][i];
        }
        let x_free: [f32; DIM] = core::array::from_fn(|i| self.x_free[i] + dx[i]);
        if !x_free.iter().all(|v| math::is_finite(*v)) {
            self.cov_a = self.prior_cov_a();
            self.pending = Pending::Idle;
            return;
        }
        self.x_free = x_free;
        self.pending = Pending::Invert(0);
    }

    /// Rows `from..` of `A = L^-1`, up to the next of [`INVERT_PARTS`],
    /// each written over the row of `L` it no longer needs (row `i` of `A`
    /// takes row `i` of `L` and the rows of `A` above it). Should `A` not
    /// be finite (pivots near the limits of `f32`), the prior's covariance
    /// stands in for it.
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    fn invert_rows(&mut self, from: usize) {
        let to = next_part(&INVERT_PARTS, from);
        let a = &mut self.cov_a;
        // Over all rows, as in `factor_rows`.
        for i in 0..DIM {
            if i < from || i >= to {
                continue;
            }
            // In place, left to right: entry `j` of the row reads `L`'s
            // entries `j..i` of it, none of them written yet, and the rows
            // of `A` above.
            let inv_d = 1.0 / a[i][i];
            for j in 0..i {
                let mut s = 0.0;
                for k in j..i {
                    s -= a[i][k] * a[k][j];
                }
                a[i][j] = s * inv_d;
            }
            a[i][i] = inv_d;
        }
        if to < DIM {
            self.pending = Pending::Invert(to as u8);
            return;
        }
        if !a.iter().all(|row| row.iter().all(|v| math::is_finite(*v))) {
            self.cov_a = self.prior_cov_a();
        }
        self.cov_c = [0.0; DIM];
        self.cov_inv_d = 0.0;
        self.pending = Pending::Constrain(false);
    }

    /// The diagonal `A` of the prior's covariance.
    fn prior_cov_a(&self) -> [[f32; DIM]; DIM] {
        core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                if i == j {
                    1.0 / math::sqrt(self.prior_info[i])
                } else {
                    0.0
                }
            })
        })
    }

    /// One Gauss-Newton step of the inclination constraint on top of
    /// `x_free`, linearised at `x_free` itself for the first and at the
    /// first's solution for the `second` (the first only moves the
    /// linearisation point, the second's rank-one step is kept beside `A`),
    /// into `solve` and the rank-one term (`cov_c`, `cov_inv_d`, which
    /// nothing reads while a solve is pending). `false` when there is no
    /// constraint to add or the step fails (all is then as it was). The
    /// first step's innovation against everything else known also gates the
    /// constraint: a model that the data contradict is dropped, not forced
    /// on them.
    fn gauss_newton(&mut self, second: bool) -> bool {
        let x_free = &self.x_free;
        let at = if second { &self.solve } else { x_free };
        let Some((g, y, var)) = self.constraint(at) else {
            return false;
        };
        let a = &self.cov_a;
        // C g = A^T (A g), with `A` lower triangular (whole rows for `A g`,
        // as in `quadratic`).
        let ag: [f32; DIM] = core::array::from_fn(|k| dot(&a[k], &g));
        let cg: [f32; DIM] = core::array::from_fn(|i| (i..DIM).map(|k| a[k][i] * ag[k]).sum());
        let denom = var + dot(&g, &cg);
        if denom.is_nan() || denom <= 0.0 {
            return false;
        }
        let nu = y - dot(&g, x_free);
        if !second && nu * nu > CONSTRAINT_GATE_SIGMAS * CONSTRAINT_GATE_SIGMAS * denom {
            self.inclination_conflict = true;
            return false;
        }
        let gain = nu / denom;
        self.solve = core::array::from_fn(|i| x_free[i] + cg[i] * gain);
        self.cov_c = cg;
        self.cov_inv_d = 1.0 / denom;
        true
    }

    /// The block's solve's end: the solution of the last constraint step
    /// (`constrained`) or `x_free`, its covariance, and what the evidence
    /// supports of it applied.
    fn apply(&mut self, constrained: bool) {
        // Without a constraint step, the rank-one term is still the zero
        // the inversion left.
        let x = if constrained { self.solve } else { self.x_free };
        let cov = |i: usize| self.cov_at(i, i);
        // The offset is applied at the centre `h0`, the flight's typical
        // collective, where it is known best. A motor field the data do not
        // support then stays out without taking the hover part of it, which
        // the offset there holds, out with it.
        let sd = |v: f32| math::sqrt(math::max(v, 0.0));
        let sigma = Vec3::new(sd(cov(0)), sd(cov(1)), sd(cov(2)));
        let motor_sigma = Vec3::new(sd(cov(M)), sd(cov(M + 1)), sd(cov(M + 2)));
        if !(sigma.is_finite() && motor_sigma.is_finite() && x.iter().all(|v| math::is_finite(*v)))
        {
            return;
        }
        self.x = x;
        self.sigma = sigma;
        self.motor_sigma = motor_sigma;
        self.update_strength();
        self.updates = self.updates.saturating_add(1);
        let n = self.config.apply_sigmas;
        let pm = &self.prior_mean;
        let dm = self.m() - Vec3::new(pm[M], pm[M + 1], pm[M + 2]);
        let prior_o = Vec3::new(pm[0], pm[1], pm[2]);
        let ds = self.o() - prior_o;
        // A change of `r` sigmas is applied as `1 - (n / r)^2` of itself,
        // and not at all below `n` sigmas.
        let shrink = |v: f32, s: f32| {
            let v2 = v * v;
            let ns2 = n * n * s * s;
            if v2 > ns2 { v * (1.0 - ns2 / v2) } else { 0.0 }
        };
        self.applied = prior_o
            + Vec3::new(
                shrink(ds.x, sigma.x),
                shrink(ds.y, sigma.y),
                shrink(ds.z, sigma.z),
            );
        self.applied_motor = self.prior_motor
            + Vec3::new(
                shrink(dm.x, motor_sigma.x),
                shrink(dm.y, motor_sigma.y),
                shrink(dm.z, motor_sigma.z),
            );
        let (last_b, last_h) = self.last_sample;
        self.last_norm = self.corrected_norm(last_b, last_h);
        // Converged is what the heading needs: the horizontal offset. The
        // vertical offset can stay unknown for a whole level flight without
        // a field model, and reaches the heading only through the tilt; the
        // field strength is then as unsure as the vertical offset (their
        // errors trade one for the other at a fixed vertical reading).
        let limit = self.known_limit();
        self.converged = sigma.x <= limit && sigma.y <= limit;
        self.settled = self.converged
            && sigma.z <= limit
            && (self.calibration_confirmed || !self.is_restored());
    }
}

/// `|B'|` of a solution `x` at motor term `h`, gauss: `|B'|^2 = k0 + h k1
/// + |s|^2 + 2 h s . m`, which is `|b - s - h m|^2` by the norm row.
fn strength_of(x: &[f32; DIM], h: f32) -> f32 {
    let s2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
    let sm = x[0] * x[M] + x[1] * x[M + 1] + x[2] * x[M + 2];
    math::sqrt(math::max(x[K0] + h * x[K1] + s2 + 2.0 * h * sm, 0.0))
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

/// `v[i] += k`, without a panic path.
fn axpy_at(v: &mut [f32; DIM], i: usize, k: f32) {
    if let Some(x) = v.get_mut(i) {
        *x += k;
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
            kinematic: None,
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
    #[allow(
        clippy::needless_range_loop,
        reason = "matrix entries by index read as the algebra"
    )]
    fn spread_solve_solves_and_inverts() {
        let m = spd_matrix(1.0);
        let e: [f32; DIM] = core::array::from_fn(|i| i as f32 - 3.0);
        let solve = |info: [[f32; DIM]; DIM]| {
            let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
            est.prior_info = [4.0; DIM];
            est.info = info;
            est.solve = e;
            est.pending = Pending::Factor(0);
            let mut calls = 0;
            // No inclination prior: the constraint steps add nothing.
            while !matches!(est.pending, Pending::Idle | Pending::Constrain(_)) {
                est.advance();
                calls += 1;
            }
            (est, calls)
        };
        let (est, calls) = solve(m);
        assert_eq!(calls, FACTOR_PARTS.len() + 1 + INVERT_PARTS.len());
        assert_eq!(est.pending, Pending::Constrain(false));
        for i in 0..DIM {
            assert!((dot(&m[i], &est.x_free) - e[i]).abs() < 1e-5);
        }
        // A^T A with A = L^-1 is the inverse.
        for i in 0..DIM {
            for j in 0..DIM {
                let p: f32 = (0..DIM).map(|k| m[i][k] * est.cov_at(k, j)).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((p - want).abs() < 1e-5, "{i},{j}: {p}");
                // Lower triangular, as `cov_at` and `quadratic` assume.
                if j > i {
                    assert_eq!(est.cov_a[i][j], 0.0, "{i},{j}");
                }
            }
        }
        // Not positive definite, or not finite: nothing moves, and the
        // covariance is the prior's.
        for bad_value in [-1.0, f32::NAN] {
            let mut bad = m;
            bad[2][2] = bad_value;
            let (est, _) = solve(bad);
            assert_eq!(est.pending, Pending::Idle);
            assert_eq!(
                est.x_free,
                HardIronEstimator::new(HardIronConfig::default())
                    .unwrap()
                    .x_free
            );
            for i in 0..DIM {
                for j in 0..DIM {
                    let want = if i == j { 0.5 } else { 0.0 };
                    assert_eq!(est.cov_a[i][j], want, "{i},{j}");
                }
            }
        }
    }

    /// Runs a spread solve from `solve` to the solution's step (no
    /// inclination prior: the constraint steps add nothing).
    fn run_solve(est: &mut HardIronEstimator) {
        est.pending = Pending::Factor(0);
        while !matches!(est.pending, Pending::Idle | Pending::Constrain(_)) {
            est.advance();
        }
    }

    /// A symmetric positive definite matrix: `scale (A A^T + I)`.
    fn spd_matrix(scale: f32) -> [[f32; DIM]; DIM] {
        let a: [[f32; DIM]; DIM] = core::array::from_fn(|i| {
            core::array::from_fn(|j| ((i * 7 + j * 3) % 5) as f32 * 0.3 - 0.5)
        });
        core::array::from_fn(|i| {
            core::array::from_fn(|j| {
                scale
                    * ((0..DIM).map(|k| a[i][k] * a[j][k]).sum::<f32>()
                        + f32::from(u8::from(i == j)))
            })
        })
    }

    #[test]
    fn recentring_keeps_the_prior_about_the_centre() {
        // A restored offset and motor field, no data: after the centre
        // moves by `dh` the posterior is the prior about the new centre, its
        // offset as sure as it was restored.
        let s0 = Vec3::new(0.05, -0.02, 0.08);
        let m0 = Vec3::new(0.01, 0.03, -0.02);
        let mut est = HardIronEstimator::restore(HardIronConfig::default(), s0, m0, None).unwrap();
        let d = Vec3::new(0.0, 0.0, 1.0);
        est.update(Vec3::new(0.2, 0.0, 0.4), 0.1, d, None, 0.01, true);
        let sigma_s = est.prior_sigma_g;
        let dh = 0.4;
        est.recentre(dh);
        run_solve(&mut est);
        for i in 0..3 {
            let var = est.cov_at(i, i);
            assert!(
                (var.sqrt() - sigma_s).abs() < 1e-3 * sigma_s,
                "axis {i}: sigma {} against {sigma_s}",
                var.sqrt()
            );
            assert!((est.x_free[i] - est.prior_mean[i]).abs() < 1e-6);
        }
        let o = Vec3::new(est.x_free[0], est.x_free[1], est.x_free[2]);
        assert!((o - (s0 + m0 * (0.1 + dh))).norm() < 1e-6, "{o:?}");
    }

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

    #[test]
    fn config_is_validated() {
        assert!(HardIronConfig::default().validate().is_ok());
        let bad = HardIronConfig {
            prior_sigma: 0.0,
            ..HardIronConfig::default()
        };
        assert_eq!(
            HardIronEstimator::new(bad).err().map(|e| e.parameter),
            Some(Parameter::PriorSigma)
        );
        let bad = HardIronConfig {
            gate_sigmas: f32::NAN,
            ..HardIronConfig::default()
        };
        assert_eq!(
            bad.validate().err().map(|e| e.parameter),
            Some(Parameter::GateSigmas)
        );
    }

    #[test]
    fn state_is_small() {
        // The 9x9 information matrix and the covariance's factor (kept for
        // the noise estimate), the prior and the configuration: about
        // 1.4 KiB. Guard against it growing (1284 since the spike check
        // keeps the last sample and its norm under the applied correction,
        // 1460 since the kinematic rows keep the older block's rotation and
        // a row between its three calls).
        let size = core::mem::size_of::<HardIronEstimator>();
        assert!(size <= 1460, "{size} bytes");
    }
}
