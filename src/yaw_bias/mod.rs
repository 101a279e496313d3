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
//! # Course method (paper eq. 23–30)
//!
//! In a velocity-controlled mode the autopilot turns the pilot's forward
//! command into NED along its *believed* heading `psi_b` (eq. 23, which in NED
//! with a clockwise heading reads `r_n = r cos psi_b`, `r_e = + r sin psi_b`;
//! the paper's minus sign belongs to a counter-clockwise convention), and
//! rotates the NED control back into the body with the same `psi_b` (eq. 25,
//! `u_fwd = u_n cos psi_b + u_e sin psi_b`, `u_right = -u_n sin psi_b + u_e cos psi_b`;
//! the printed signs are mixed). Whatever `psi_b` is, the first control is a
//! pure pitch (eq. 26), so the vehicle first accelerates where its nose really
//! points, `psi`. The GNSS course in the crate's convention is
//!
//! ```text
//! psi_v = atan2(v_e, v_n)                      (eq. 28, printed as -atan(v_e / v_n))
//! ```
//!
//! and early in a forward run `psi_v ~ psi`. With `psi_hat = psi_m - rho_hat`
//! the error and the integrator are
//!
//! ```text
//! e = wrap(psi_hat - psi_v) = wrap(rho - rho_hat)       (eq. 29, sign reversed)
//! rho_hat <- rho_hat + k_psi e                          (eq. 30)
//! ```
//!
//! The paper leaves `k_psi` a constant. Here each sample is a vote in the
//! information sum described under *Estimate* below, which makes
//! `k_psi = max(w / (I + w), course_gain)` with `w = 1 / sigma^2`,
//! `sigma = max(sigma_dv / |dv|, course_sigma_floor_rad)`: the first, nearly
//! unbent sample of the first run takes most of a large bias out at once (a
//! constant 0.25 wasted it, and noise then dominated), later samples average,
//! and the floor keeps a changed bias reachable.
//!
//! The paper prints `e = psi_v - psi_hat`, which is `rho_hat - rho`: with eq. 30
//! the error then grows by `(1 + k_psi)` per sample. Its eq. 28 also uses the
//! opposite heading convention to eq. 22 and 27, so no single consistent reading
//! of eq. 28–30 converges; the form above does (the unit tests show both).
//! A backward run is used with its course turned by `pi`: whether a run goes
//! backward is read from the sign of its velocity along the corrected heading,
//! which assumes `|rho - rho_hat| < 90 deg`.
//!
//! ## Gating (why each gate exists)
//!
//! * `forward_only == Some(true)` on every tick of the run: a multirotor can fly
//!   sideways, so the course says nothing about the nose unless the pilot
//!   commands forward/backward velocity alone.
//! * Early phase only. The velocity loop soon pulls the course toward the
//!   believed heading (the course then converges to `psi_b`, not `psi`, and the
//!   information is gone). A run starts at the last GNSS sample *at rest*:
//!   speed below `rest_speed_m_s` and velocity changed by less than
//!   `min_push_accel_m_s2 * dt` (plus 3 sigma of noise) since the sample
//!   before (so in gusty hover,
//!   which never gets near zero, the drift still counts as rest, while the first
//!   sample of a push does not). Samples are used for `course_window_s` after
//!   it, while the speed keeps rising and the mean acceleration since the start
//!   stays above `min_push_accel_m_s2` (gust drift is no push). The course of
//!   the velocity *change* since the sample at rest is used, so the drift at
//!   the start does not bias it.
//! * A ground-speed floor from the GNSS noise: the course of a velocity change
//!   with per-axis noise `sigma_dv` has noise about `sigma_dv / |dv|`, so samples
//!   below `sigma_dv / course_noise_max_rad` are skipped (a 0.05 m/s receiver
//!   gives about 0.7 m/s instead of a fixed 5 m/s floor that small copters
//!   rarely reach in the early phase).
//! * Small yaw rate (`|omega . d| <= max_yaw_rate_rad_s`), the receiver's speed
//!   accuracy when it reports one, outliers and gaps (see below).
//!
//! In firmware the autopilot steers with `psi_hat`, so each run starts closer to
//! the truth and the course method converges (closed loop). In a replayed log
//! the recording autopilot believed its own wrong heading all flight and its
//! velocity loop bends the course toward it within a few tenths of a second:
//! the course samples are then biased toward zero bias and the course method
//! alone recovers only part of `rho` (the tests measure how much).
//!
//! # Acceleration method (not in the paper)
//!
//! The accelerometer measures the specific force `f`, and the horizontal
//! acceleration is exactly `a_h = (R f)_h`, drag and wind included. Levelled
//! with roll and pitch, `f_l = Rz(psi)^T a_h`. Rotated with the *measured*
//! heading instead of the true one and integrated over an interval,
//!
//! ```text
//! F = integral of e^{i psi_m(t)} f_l(t) dt = e^{i rho} integral of e^{i psi} f_l dt = e^{i rho} dv
//! ```
//!
//! where `dv` is the GNSS velocity change over the same interval. So
//! `z_F conj(z_v) = e^{i rho} |dv|^2` and `rho = arg(sum z_F conj(z_v))`. Neither
//! the velocity loop nor a steady wind bends this relation, so the method is
//! unbiased in closed and open loop alike, and needs no pilot input: it is
//! allowed when `forward_only` is `Some(true)` or `None` (a source that does not
//! report the stick, such as a recorded log), never when `Some(false)`.
//!
//! * Latency: a GNSS velocity is `L` old when it arrives, so `dv` between two
//!   samples is compared with `F` between the two arrival times *minus* `L`,
//!   which the estimator learns (see *Latency* below).
//! * Real acceleration: `|dv| >= accel_snr * sigma_dv`, and `|F|` must match
//!   `|dv|` within `accel_magnitude_tolerance` (plus the noise): a GNSS glitch, a
//!   lost tick or an accelerometer fault shows up as a mismatch.
//! * An interval whose delayed window `[t_{k-1} - L, t_k]` holds a tick
//!   without a usable accelerometer, with a yaw rate above the gate, or with
//!   `forward_only == Some(false)` is skipped (the window reaches into the sample
//!   period before, so one bad tick costs one or two intervals). Only bad ticks
//!   store anything: the time of the last of each kind.
//!
//! Each accepted interval adds `z_F conj(z_v) / sigma^2` to the information
//! sum below, with `sigma^2 = sigma_dv^2 + (accel_error_m_s2 T)^2`: its length
//! is about `|dv|^2 / sigma^2`, the inverse square of the interval's angle
//! noise `sigma / |dv|`. Summed as they are (not as angles), the intervals of a
//! push telescope: `sum F_k conj(N_k - N_{k-1}) = sum (F_k - F_{k+1}) conj(N_k)`
//! for the velocity noise `N_k`, which nearly vanishes while the acceleration
//! is steady, so the noise comes mostly from the end points of each push and
//! the formal `1/sqrt(I)` is conservative. An interval over `m` sample periods
//! (after a rejected outlier or a dropout) would weigh `m^2` single ones while
//! replacing only `m`, so its vote is divided by `m` (the period is learnt from
//! the samples): a lost sample then moves the estimate by hundredths of a degree.
//!
//! # Latency (learned, not configured)
//!
//! Real receivers deliver velocity 0.05–0.25 s late, and a wrong latency
//! biases the acceleration method: with 0.1 s assumed and 0.25 s real, the
//! standard flight ended 2.3–2.7 deg off (median; up to 5.2 deg) in open loop.
//! So the latency is learnt from the flight itself. With `C(t)` the
//! cumulative rotated specific force (the integral `F` above, from a fixed
//! origin) and a sample `k` arriving at `t_k` carrying `v(t_k - L)`, a
//! candidate delay `d` gives
//!
//! ```text
//! F_k(d) = C(t_k - d) - C(t_{k-1} - d) = e^{i rho} (v(t_k - d) - v(t_{k-1} - d))
//! dv_k   = v(t_k - L) - v(t_{k-1} - L) + n_k
//! F_k(d) - e^{i rho} dv_k ~ -(d - L) e^{i rho} (a(t_k - L) - a(t_{k-1} - L)) - e^{i rho} n_k
//! ```
//!
//! The mismatch is the latency error times the change of acceleration over
//! the interval: nothing in steady flight, much where a push starts or stops.
//!
//! *What is compared.* The direction of `F` against `dv` is `rho`, unknown
//! and what the votes measure; the length `|F_k(d)|` does not depend on
//! `rho`, nor on any heading error (a rotation keeps lengths), including those
//! that vary over a turn (hard-iron residuals, compass lag). In a push along a
//! line the acceleration changes along `dv`, so the latency error shows
//! almost all in the length. The lengths lose what a curved path would show
//! in direction; a joint fit, `min_rho sum |dv - e^{-i rho} F(d)|^2 =
//! sum |dv|^2 + sum |F|^2 - 2 |sum F conj(dv)|`, would use it, but it ties
//! the latency to one `rho` for the whole flight, and every heading error
//! that changes moves it. The vertical axis (`v_d` against the integral of
//! `f_d + g`) is heading-free too, but the GNSS vertical velocity is about
//! twice as noisy, level flight has little vertical acceleration, and it
//! needs `g` and the accelerometer's vertical bias and scale within a few
//! hundredths of a m/s^2 (a 1 % scale error is 0.1 m/s^2): not used.
//!
//! *Cost.* Squared lengths, with the noise taken out:
//! `m_k(d) = |F_k(d)|^2 - (|dv_k|^2 - 2 s_g^2)`, `s_g = sqrt(2) c` the
//! per-axis noise of a change for the configured noise `c`. Since
//! `E|dv + n|^2 = |dv|^2 + 2 s_g^2`, `E m^2 = (|F(d)|^2 - |dv|^2)^2 + Var`,
//! least at the true latency; without the correction the noise favours the
//! candidates with the longer `F` (shorter latencies at the start of a push),
//! and plain lengths would need the Rice mean of `|dv + n|` instead. Each
//! term is divided by `Var |dv + n|^2 = 4 s^2 (|F(L_hat)|^2 + s^2)`, the
//! interval's variance `s^2` as the vote's weight has it, so the costs are
//! chi-squares; one interval adds at most 9 (3 sigma) to a candidate, and
//! the costs are kept relative to the best, so they stay small.
//!
//! *Bank.* [`DELAYS`] candidates, `0, 0.05, ..., 0.3 s`
//! ([`MAX_LATENCY_S`]). Every tick integrates `C` (as before) and every
//! [`SNAPSHOT_SPACING_S`] stores a snapshot in a ring of [`SNAPSHOTS`] (eight,
//! so it reaches back at least 0.35 s); on each GNSS sample the seven
//! `C(t_k - d_j)` are interpolated from it in one pass and kept for the next
//! interval's start, so the bank costs seven interpolations, seven squared
//! lengths and seven weighted squares per GNSS sample, nothing per tick.
//! Time and `C` are re-based on each sample's arrival, so both stay small
//! and `f32` keeps its precision over a flight of any length.
//!
//! *Estimate.* `J_j = cost_j + ((d_j - L_0) / sigma_0)^2`, with the
//! configured `gnss_latency_s` and `gnss_latency_sigma_s` as the prior; the
//! latency in use `L_hat` is the vertex of the parabola through the best
//! candidate and its neighbours (within one step of the best), its sigma
//! `h sqrt(2 / (J_{c-1} - 2 J_c + J_{c+1}))` ([`YawBiasStatus::gnss_latency_s`],
//! [`YawBiasStatus::gnss_latency_sigma_s`]). Until the pushes separate the
//! candidates the prior holds `L_hat` at `L_0`. The votes use `F(L_hat)`,
//! linear between candidates (off by about `h^2/8` times the change of jerk
//! over the interval, a few mm/s). An interval teaches the latency only if
//! its widest window `[t_{k-1} - 0.3 s, t_k]` had the accelerometer on every
//! tick, learning is not frozen, and `|F(L_hat)|` matches `|dv|` as a vote's
//! must; it is judged, and voted on, with the latency learnt *before* it: on
//! random specific force, free to choose among seven delays, one interval
//! otherwise passed its own gate and steered the heading by 17 deg.
//!
//! *Measured* (`tests/yaw_bias.rs`, `unknown_gnss_latency_is_learned`, and a
//! sweep of the same flights): over 300 standard flights (10 seeds, closed
//! and open loop, 1, 5 and 10 Hz, 0.05–0.25 s, prior 0.1 s) the learned
//! latency is within -0.005..+0.023 s of the simulator's (which delays by up
//! to one 5 ms tick more than asked), and the bias within 0.84 deg, against
//! 1.7 deg (0.05 s) and 5.2 deg (0.25 s) with the latency fixed at 0.1 s.
//! Open loop is where a wrong latency hurts: the recording autopilot's wrong
//! heading bends the path, so the acceleration turns across the velocity
//! and a shifted window turns `F` against `dv`; closed-loop pushes are
//! straight and the error goes into the length, which the vote ignores. On
//! the recorded flights it finds 0.148–0.156 s for three flights of one Erle
//! PXF quad (the same receiver, learnt three times independently), 0.25 s
//! for an ArduCopter 3.3 log and 0.05 s for an ArduCopter 3.4 one.
//!
//! # Estimate
//!
//! Both methods vote into one information vector `S` (a complex number): its
//! length is the information `I` (rad^-2) and its argument the estimate. A vote
//! measuring `m` with weight `w` adds `w e^{i m}`, so for small disagreements
//!
//! ```text
//! arg(S + w e^{i m}) ~ arg S + w / (I + w) wrap(m - arg S)
//! ```
//!
//! — a scalar Kalman update of the angle, exact for the acceleration method's
//! `arg(sum z_F conj(z_v))`. Votes that disagree shorten `S`, so conflicting
//! data lower the confidence. `S` starts at `e^{i rho_0} / sigma_0^2` (the prior
//! of [`YawBiasEstimator::new`] or [`YawBiasEstimator::restore`]) and is capped at
//! `1 / min_sigma_rad^2`, so the gain never vanishes and a changed bias is
//! still followed. The applied `rho_hat` ([`YawBiasEstimator::bias_rad`])
//! follows `arg S` at no more than `max_slew_rad_s` (the bounded step), and
//! only on ticks where learning is allowed: a correction never reaches the
//! autopilot as a jump, and a mixed-stick or frozen tick changes it by exactly
//! nothing.
//!
//! Votes that disagree shorten `S` only slowly (like `sqrt(n)` for votes that
//! point anywhere), so the formal `1 / sqrt(I)` keeps shrinking even when the
//! data are noise. The estimator therefore also keeps the total weight `W`
//! behind `S` and its mean resultant length `R = |S| / W` (circular
//! statistics: 1 when all votes agree, near 0 when they point anywhere).
//! Below `min_consistency` the estimate is not called converged and the
//! applied bias goes back (at the same bounded rate) to the prior's centre:
//! on data where the method does not hold, such as recorded logs with the
//! accelerometer averaged over 10 Hz rows, the estimator does not steer the
//! heading with noise. It first held still instead, keeping whatever a
//! moment of chance agreement had applied: on the recorded flights started
//! from the autopilot's own calibration (`tests/real_logs.rs`), flights 16
//! and 181 ended with -4.6 and -5.7 deg applied from votes that scattered by
//! 60 and 93 deg (consistency 0.79 and 0.31), and the heading 5.3 and 5.8 deg
//! RMS off where the calibration alone gives 2.4 and 1.9; going back, they
//! end at 2.5 and 1.9. The price is on flights where such votes happened to
//! offset a wrong hard iron: flight 16 from cold, 6.0 -> 8.0 deg (the raw
//! compass 10.0), and flight 118 from the calibration, 5.9 -> 7.3.
//!
//! By default the course method votes only on GNSS ticks that carry no
//! accelerometer; `course_with_accel` lets both vote (in closed loop that is
//! safe, in a replayed log the course votes pull toward zero bias).
//!
//! # Prior
//!
//! The prior `P = e^{i rho_0} / sigma_0^2` stays in `S` as one more vote, and
//! a stale one never leaves: a bias restored from another site (or a
//! calibration's zero) 20 deg off with `restore_sigma_rad` = 5 deg adds
//! 132 rad^-2 to the roughly 8000 of a standard flight's votes and holds the
//! estimate back by `|P| sin(20 deg) / |S|`, about 0.35 deg, to the end. In the
//! pipeline's acceptance flights (which start from a calibration whose bias
//! is 0, with `rho` 15–32 deg) that pull was 0.3–0.6 deg (median 0.4 deg over
//! 40 standard flights, true heading fed in, averaged over the scored last
//! 40 %): the largest part of the heading-bias error, and the part that made
//! seed 11 (closed loop) miss 1.0 deg RMS.
//!
//! So the prior's share of `S` is kept (discounted and capped with it), and
//! on every vote the votes alone, `D = S - P`, judge it once they are
//! trustworthy on their own (`1/sqrt|D| <= converged_sigma_rad` and
//! `|D| / W_D >= min_consistency`; the formal sigma of one vote, or of votes
//! that scatter, says nothing about a conflict). If the angle between them
//! exceeds `prior_conflict_sigmas` combined standard deviations,
//!
//! ```text
//! arg(D conj(P))^2 > k^2 (1/|P| + 1/|D|)
//! ```
//!
//! the prior is dropped (`S <- D`, `W <- W - |P|`, [`YawBiasStatus::prior_dropped`])
//! and the estimate rests on this flight alone; a consistent prior stays and
//! keeps its (small) information. With the 5 deg restore prior the test
//! reaches a conflict of about 15 deg; a smaller one stays in and pulls by
//! less than `|P| sin(15 deg) / |S|`, 0.25 deg. The zero prior of
//! [`YawBiasEstimator::new`] (30 deg, 3.7 rad^-2) is dropped only by a
//! conflict beyond 90 deg, and pulls by at most `|P| / |S|`, 0.03 deg at the
//! end of a standard flight.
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
//! Shared by both methods. A receiver's speed accuracy `a` is a 1-sigma
//! figure, and pessimistic by a factor of its own (an M8-class receiver
//! reports 0.1–0.5 m/s in normal flight): it informs, never silences. The
//! configured noise `c` is what the receiver really delivers and sets the
//! scale (every gate, the latency's noise correction); `a` ranks the samples
//! against the flight's typical figure `abar` (a running mean of `a^2` over
//! about 20 samples), with the per-axis variance `c^2 (c^2 + a^2) / (c^2 +
//! abar^2)` in the weights: proportional to `1 / (c^2 + a^2)`, so a sample
//! worse than usual counts less, while a steady figure leaves the weights as
//! `c` sets them, and a sample that claims far better than usual gains at
//! most a factor 2. Weighted by `1 / (c^2 + a^2)` alone, a steady 0.3 m/s
//! cut the information 18 times, and the restore prior (132 rad^-2) then held
//! a 25 deg bias 4.5 deg short through the pipeline; gated on `a` as before,
//! 0.3 m/s stopped every vote. Only a negative accuracy, or one above
//! `max_speed_accuracy_m_s`, is skipped as absurd, and
//! [`YawBiasStatus::blocked`] says so (as it does when a sample arrives with
//! no usable accelerometer and no forward-only stick report: neither method
//! can learn), and the pipeline's `Status::YAW_BIAS_BLOCKED` with it. A
//! sample whose velocity jumps from the last
//! good one by more than `max_accel_m_s2 * dt + 6 sigma_dv` (a 20 m/s glitch) is an
//! outlier and leaves no trace; after [`OUTLIER_RECOVERY`] outliers in a row the
//! new velocity is taken as the reference, without a vote, so a rejection cannot
//! starve the estimator. A gap longer than `max_gnss_gap_s` (a dropout) breaks
//! continuity: the next sample only re-anchors.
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

use core::f32::consts::PI;

use crate::error::{ConfigError, check_range};
use crate::frame::{Tilt, Vec3, level_to_ne, wrap_pi};
use crate::math;

/// Candidate GNSS latencies of the delay bank: `0, DELAY_STEP_S, ...,
/// MAX_LATENCY_S` (see *Latency* in the module docs).
pub const DELAYS: usize = 7;

/// Spacing of the candidate latencies, s.
pub const DELAY_STEP_S: f32 = 0.05;

/// Largest latency the estimator can learn or be configured with, s: real
/// receivers deliver velocity 0.05–0.25 s late.
pub const MAX_LATENCY_S: f32 = DELAY_STEP_S * (DELAYS - 1) as f32;

/// Snapshots of the cumulative rotated specific force kept for the latency
/// shift. Spaced at least [`SNAPSHOT_SPACING_S`] apart, the oldest of eight
/// is at least 0.35 s old, so the ring always reaches back past
/// `t - MAX_LATENCY_S`.
pub const SNAPSHOTS: usize = 8;

/// Smallest spacing of the snapshots, s. The cumulative force is an integral
/// of the acceleration, so linear interpolation between snapshots this far
/// apart errs by at most `h^2/8` times the jerk: 3 mm/s at 10 m/s^3.
pub const SNAPSHOT_SPACING_S: f32 = 0.05;

/// Time stamp of an event that never happened (a tick without a usable
/// accelerometer, say), s: far before any window, finite so that shifting it
/// never makes a NaN.
const NEVER_S: f32 = -1.0e6;

/// Largest share of one GNSS interval in a candidate's latency cost
/// (chi-square, 3 sigma squared).
const INTERVAL_COST_CAP: f32 = 9.0;

/// A latency cost above this (in units of chi-square) says nothing more: the
/// candidate is out of the question. Keeps the sums finite over any flight.
const MAX_LATENCY_COST: f32 = 1.0e7;

/// Consecutive GNSS outliers after which the new velocity is accepted as the
/// reference (without a vote): a receiver that really jumped is followed
/// within a second at 5 Hz, a single glitch never is.
pub const OUTLIER_RECOVERY: u8 = 3;

/// A GNSS speed above this (m/s) is treated as an outlier: no multirotor flies
/// at 720 km/h, and squaring larger values risks overflow.
pub const MAX_SPEED_M_S: f32 = 200.0;

/// A specific force above this (m/s^2, about 16 g, the top range of common
/// IMUs) is treated as a missing accelerometer sample.
pub const MAX_ACCEL_M_S2: f32 = 160.0;

/// Weight of a new reported accuracy in the flight's typical one: about the
/// last 20 samples (4 s at 5 Hz), long enough to be typical, short enough to
/// follow a sky that changes.
const ACCURACY_SMOOTHING: f32 = 0.05;

/// One GNSS velocity sample, NED.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GnssVelocity {
    /// North velocity, m/s.
    pub north_m_s: f32,
    /// East velocity, m/s.
    pub east_m_s: f32,
    /// Down velocity, m/s (not used; carried for completeness).
    pub down_m_s: f32,
    /// The receiver's speed accuracy estimate (1 sigma), m/s, if it reports one.
    pub speed_accuracy_m_s: Option<f32>,
}

impl GnssVelocity {
    /// `true` when every value present is finite.
    #[inline]
    pub fn is_finite(&self) -> bool {
        Vec3::new(self.north_m_s, self.east_m_s, self.down_m_s).is_finite()
            && self.speed_accuracy_m_s.is_none_or(math::is_finite)
    }
}

/// Tuning of [`YawBiasEstimator`]. Validated once by [`YawBiasConfig::validate`]
/// (called by the constructors).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct YawBiasConfig {
    /// Age of a GNSS velocity when it arrives, s: the prior of the learned
    /// latency (see *Latency* in the module docs), and the latency used until
    /// the data say otherwise. Default 0.1: typical of u-blox receivers at
    /// 5 Hz. Range [0, [`MAX_LATENCY_S`]].
    pub gnss_latency_s: f32,
    /// Prior uncertainty (1 sigma) of `gnss_latency_s`, s; 0 takes the
    /// configured latency as exact and learns none. Default 0.1: real
    /// receivers deliver 0.05–0.25 s late, and the flight's own pushes
    /// overrule this prior within a minute. Range [0, 1].
    pub gnss_latency_sigma_s: f32,
    /// Per-axis GNSS velocity noise (1 sigma), m/s: what the receiver really
    /// delivers. Every gate uses it; the weights use it alone when the
    /// receiver reports no accuracy, and blended with the reported accuracy
    /// when it does. Default 0.05: a good single-band receiver in open sky.
    /// Range [0.005, 2].
    pub gnss_velocity_noise_m_s: f32,
    /// Samples whose reported speed accuracy (1 sigma) is worse than this, or
    /// negative, are absurd and skipped, m/s; better ones are all used, with
    /// a weight from their accuracy (see *GNSS samples* in the module docs).
    /// Default 5: a receiver that reports this has no velocity solution to
    /// speak of, while 0.1–0.5 is what M8-class receivers report in normal
    /// flight. Range (0, 100].
    pub max_speed_accuracy_m_s: f32,
    /// A longer gap between GNSS samples breaks continuity, s. Default 1.0:
    /// five missed samples at 5 Hz. Range [0.05, 10].
    pub max_gnss_gap_s: f32,
    /// Largest horizontal acceleration a real velocity change can show, m/s^2;
    /// a larger jump is an outlier. Default 15: a 57 deg tilt, beyond what a
    /// velocity-mode multirotor pulls. Range [1, 100].
    pub max_accel_m_s2: f32,
    /// Largest yaw rate (about the vertical) at which samples are used, rad/s.
    /// Default 0.35 (20 deg/s): the GNSS course and the heading are taken at
    /// slightly different times, and this keeps that error below 2 deg.
    /// Range (0, 10].
    pub max_yaw_rate_rad_s: f32,
    /// Acceleration method: smallest `|dv| / sigma_dv` of an interval,
    /// dimensionless. Default 3: the interval's angle noise stays below 20 deg,
    /// where the linearised update is still accurate. Range [1, 100].
    pub accel_snr: f32,
    /// Acceleration method: largest relative mismatch between `|F|` and `|dv|`,
    /// dimensionless. Default 0.3: drag and wind are already in `F`, so a
    /// larger mismatch is a glitch, a lost tick or a wrong latency. Range (0, 1].
    pub accel_magnitude_tolerance: f32,
    /// Acceleration method: error of the levelled horizontal specific force
    /// (attitude error times g, accelerometer bias), m/s^2, used in the
    /// interval weights. Default 0.05: 0.3 deg of attitude error. Range [0, 2].
    pub accel_error_m_s2: f32,
    /// Course method: floor on the gain `k_psi` of eq. 30 per accepted sample,
    /// dimensionless (the gain is otherwise `w / (I + w)`, see the module docs).
    /// Default 0.05: a changed bias is still followed within a few dozen
    /// samples, while one sample's 3 deg noise moves the estimate 0.15 deg.
    /// Range [0, 1].
    pub course_gain: f32,
    /// Course method: largest course noise of a usable sample, rad; sets the
    /// ground-speed floor `sigma_dv / course_noise_max_rad`. Default 0.1
    /// (5.7 deg): a 0.7 m/s floor with a 0.05 m/s receiver. Range [0.01, 1].
    pub course_noise_max_rad: f32,
    /// Course method: speed below which (while also steady, see
    /// `min_push_accel_m_s2`) the vehicle counts as at rest, so the next rise
    /// starts a run, m/s. Default 1.0: above the drift of a velocity hold in
    /// 1.5 m/s gusts, a fifth of a typical run speed. Range (0, 5].
    pub rest_speed_m_s: f32,
    /// Course method: smallest mean acceleration since the sample at rest,
    /// m/s^2, for a sample to count as part of a push; a sample whose velocity
    /// changed faster than this since the previous one is not at rest. Default
    /// 1.0: a velocity-mode push reaches 2–5 m/s^2, gust drift stays well
    /// below 1. Range [0, 20].
    pub min_push_accel_m_s2: f32,
    /// Course method: floor on one sample's angle noise, rad, used in its
    /// weight. Default 0.05 (3 deg): the velocity loop bends even the early
    /// course by a few degrees. Range (0, 1].
    pub course_sigma_floor_rad: f32,
    /// Course method: how long after the last sample at rest a run's samples
    /// are used, s. Default 0.6: the first two or three samples of a push at
    /// 5 Hz; later ones are bent further toward the believed heading by the
    /// velocity loop (a 0.8 s window doubles the open-loop shortfall in the
    /// tests, a 0.4 s one leaves too few samples). Range (0, 10].
    pub course_window_s: f32,
    /// Let the course method vote on ticks that carry an accelerometer, too.
    /// Default false: in a replayed log the course is bent toward the recording
    /// autopilot's wrong heading and would pull the unbiased acceleration
    /// method toward zero bias.
    pub course_with_accel: bool,
    /// Largest rate at which the applied bias follows the estimate, rad/s.
    /// Default 0.5 (29 deg/s, 0.14 deg per 200 Hz tick): the autopilot's yaw
    /// loop never sees a heading jump, and a 35 deg correction still lands
    /// within 1.2 s, before the next run. Range (0, 100].
    pub max_slew_rad_s: f32,
    /// Floor on the estimate's formal uncertainty, rad: caps the information so
    /// the gain never vanishes and a changed bias is still followed. Default
    /// 0.0087 (0.5 deg). Range (0, 1].
    pub min_sigma_rad: f32,
    /// Prior uncertainty of a new estimator (bias 0), rad. Default 0.52 (30 deg):
    /// biases of tens of degrees are common and the first votes must win.
    /// Range (0, 10].
    pub initial_sigma_rad: f32,
    /// Prior uncertainty of a restored bias, rad. Default 0.087 (5 deg): the
    /// vehicle may fly somewhere else today, so a few runs can overrule it.
    /// Range (0, 10].
    pub restore_sigma_rad: f32,
    /// The estimate counts as converged below this formal uncertainty, rad.
    /// Default 0.026 (1.5 deg). Range (0, 1].
    pub converged_sigma_rad: f32,
    /// Smallest mean resultant length of the (weighted) votes for the
    /// estimate to be applied or called converged, dimensionless in (0, 1].
    /// Default 0.9, a weighted circular spread of about 26 deg: simulated
    /// flights stay above 0.96 in every scenario, while recorded logs whose
    /// votes scatter (accelerometer averaged over 10 Hz rows, an unknown GNSS
    /// latency) fall to 0.7–0.9 and then leave the applied bias where it is,
    /// rather than steering the heading with noise.
    pub min_consistency: f32,
    /// The prior (the saved bias of [`YawBiasEstimator::restore`], or the
    /// zero of [`YawBiasEstimator::new`]) is dropped from the estimate once
    /// this flight's votes alone carry at least its information and disagree
    /// with it by more than this many combined standard deviations,
    /// dimensionless (see *Prior* in the module docs). Default 3: the usual
    /// outlier threshold; a prior that is right is dropped by mistake about
    /// once in 400 tests, and then only costs at most half the information
    /// at that moment. Range [1, 100].
    pub prior_conflict_sigmas: f32,
}

impl Default for YawBiasConfig {
    fn default() -> Self {
        Self {
            gnss_latency_s: 0.1,
            gnss_latency_sigma_s: 0.1,
            gnss_velocity_noise_m_s: 0.05,
            max_speed_accuracy_m_s: 5.0,
            max_gnss_gap_s: 1.0,
            max_accel_m_s2: 15.0,
            max_yaw_rate_rad_s: 0.35,
            accel_snr: 3.0,
            accel_magnitude_tolerance: 0.3,
            accel_error_m_s2: 0.05,
            course_gain: 0.05,
            course_noise_max_rad: 0.1,
            rest_speed_m_s: 1.0,
            min_push_accel_m_s2: 1.0,
            course_sigma_floor_rad: 0.05,
            course_window_s: 0.6,
            course_with_accel: false,
            max_slew_rad_s: 0.5,
            min_sigma_rad: 0.0087,
            initial_sigma_rad: 0.52,
            restore_sigma_rad: 0.087,
            converged_sigma_rad: 0.026,
            min_consistency: 0.9,
            prior_conflict_sigmas: 3.0,
        }
    }
}

impl YawBiasConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("gnss_latency_s", self.gnss_latency_s, 0.0, MAX_LATENCY_S)?;
        check_range("gnss_latency_sigma_s", self.gnss_latency_sigma_s, 0.0, 1.0)?;
        check_range(
            "gnss_velocity_noise_m_s",
            self.gnss_velocity_noise_m_s,
            0.005,
            2.0,
        )?;
        check_positive("max_speed_accuracy_m_s", self.max_speed_accuracy_m_s, 100.0)?;
        check_range("max_gnss_gap_s", self.max_gnss_gap_s, 0.05, 10.0)?;
        check_range("max_accel_m_s2", self.max_accel_m_s2, 1.0, 100.0)?;
        check_positive("max_yaw_rate_rad_s", self.max_yaw_rate_rad_s, 10.0)?;
        check_range("accel_snr", self.accel_snr, 1.0, 100.0)?;
        check_positive(
            "accel_magnitude_tolerance",
            self.accel_magnitude_tolerance,
            1.0,
        )?;
        check_range("accel_error_m_s2", self.accel_error_m_s2, 0.0, 2.0)?;
        check_range("course_gain", self.course_gain, 0.0, 1.0)?;
        check_range("course_noise_max_rad", self.course_noise_max_rad, 0.01, 1.0)?;
        check_positive("rest_speed_m_s", self.rest_speed_m_s, 5.0)?;
        check_range("min_push_accel_m_s2", self.min_push_accel_m_s2, 0.0, 20.0)?;
        check_positive("course_sigma_floor_rad", self.course_sigma_floor_rad, 1.0)?;
        check_positive("course_window_s", self.course_window_s, 10.0)?;
        check_positive("max_slew_rad_s", self.max_slew_rad_s, 100.0)?;
        check_positive("min_sigma_rad", self.min_sigma_rad, 1.0)?;
        check_positive("initial_sigma_rad", self.initial_sigma_rad, 10.0)?;
        check_positive("restore_sigma_rad", self.restore_sigma_rad, 10.0)?;
        check_positive("converged_sigma_rad", self.converged_sigma_rad, 1.0)?;
        check_positive("min_consistency", self.min_consistency, 1.0)?;
        check_range(
            "prior_conflict_sigmas",
            self.prior_conflict_sigmas,
            1.0,
            100.0,
        )?;
        Ok(())
    }
}

fn check_positive(parameter: &'static str, value: f32, hi: f32) -> Result<(), ConfigError> {
    check_range(parameter, value, 0.0, hi)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError { parameter })
    }
}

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

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Snapshot {
    t_s: f32,
    n: f32,
    e: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    /// Waiting for a sample at rest.
    Idle,
    /// At rest; the next faster sample starts a run.
    Armed,
    /// Early in a run.
    Rising,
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
#[derive(Clone, Copy, Debug, PartialEq)]
enum Deferred {
    Nothing,
    Sample(TakenSample),
    Votes,
}

/// The heading-bias estimator. Plain data; see the module docs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct YawBiasEstimator {
    config: YawBiasConfig,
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

    // Acceleration method. Times are seconds since the arrival of the last
    // GNSS sample; `g` is the cumulative rotated specific force since then.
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
    blocked: Option<YawBiasSkip>,
    /// What the pipeline's next tick finishes.
    deferred: Deferred,

    // Last good GNSS sample.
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

    // Course method.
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

/// A GNSS sample continuous with the last one: the velocity change, its
/// length, its per-axis variance for the weights and the time since.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Interval {
    dv: [f32; 2],
    dv_norm: f32,
    var_dv: f32,
    dt_s: f32,
}

/// What a GNSS sample did to the shared reference.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Sample {
    /// Continuous with the last one.
    Continuous(Interval),
    /// Skipped for the given reason; nothing re-anchored.
    Skipped(YawBiasSkip),
    /// The sample became the new reference without a vote.
    Reanchored,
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
                parameter: "bias_rad",
            });
        }
        let info = 1.0 / (config.restore_sigma_rad * config.restore_sigma_rad);
        Ok(Self::with_prior(config, wrap_pi(bias_rad), info))
    }

    fn with_prior(config: YawBiasConfig, bias: f32, info: f32) -> Self {
        let max_info = 1.0 / (config.min_sigma_rad * config.min_sigma_rad);
        let (s, c) = math::sin_cos(bias);
        let info = info.min(max_info);
        let mut estimator = Self {
            config,
            bias,
            target: bias,
            goal: bias,
            sum: [info * c, info * s],
            weight: info,
            spread2: 0.0,
            prior: [info * c, info * s],
            prior_rad: bias,
            clock_s: 0.0,
            g: [0.0; 2],
            ring: [Snapshot::default(); SNAPSHOTS],
            next_snapshot_s: 0.0,
            ring_len: 0,
            ring_head: 0,
            bank: [[0.0; 2]; DELAYS],
            bank_valid: false,
            latency_cost: [0.0; DELAYS],
            latency_s: config.gnss_latency_s,
            latency_intervals: 0,
            no_accel_s: NEVER_S,
            yaw_s: NEVER_S,
            stick_s: NEVER_S,
            blocked: None,
            deferred: Deferred::Nothing,
            have_ref: false,
            ref_v: [0.0; 2],
            ref_var: sq(config.gnss_velocity_noise_m_s),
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
            consistent: true,
            converged: false,
        };
        estimator.refresh_flags();
        estimator
    }

    /// Recomputes [`Self::is_converged`], the consistency flag and the
    /// output's goal from the sum and weight, which change only here and in
    /// [`Self::vote`]: the every-tick callers then read two flags and a
    /// number.
    fn refresh_flags(&mut self) {
        // sigma = 1 / sqrt(I) <= converged_sigma, squared twice; consistency
        // >= min_consistency, squared (`min_consistency` is at most 1, so
        // the cap of the consistency at 1 does not matter). No root, no
        // division.
        let info2 = self.information2();
        self.consistent =
            self.weight <= 0.0 || info2 >= sq(self.config.min_consistency * self.weight);
        self.converged = info2 * sq(sq(self.config.converged_sigma_rad)) >= 1.0 && self.consistent;
        // Votes that disagree support no correction: the output goes back
        // to the prior's centre rather than holding what a moment of chance
        // agreement applied.
        self.goal = if self.consistent {
            self.shrunk_target()
        } else {
            self.base()
        };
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
        self.blocked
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

    fn sigma(&self) -> f32 {
        let info = self.information();
        if info > 0.0 {
            1.0 / math::sqrt(info)
        } else {
            f32::INFINITY
        }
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
            blocked: self.blocked,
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
            Some(YawBiasSkip::SpeedAccuracy)
        } else if !accel_ok && forward_only != Some(true) {
            Some(YawBiasSkip::NoAccelerometer)
        } else {
            None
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

    fn max_info(&self) -> f32 {
        1.0 / (self.config.min_sigma_rad * self.config.min_sigma_rad)
    }

    fn push_snapshot(&mut self) {
        // Every tick comes here: one comparison with a stored due time rather
        // than a look into the ring.
        if self.ring_len > 0 && self.clock_s < self.next_snapshot_s {
            return;
        }
        self.next_snapshot_s = self.clock_s + SNAPSHOT_SPACING_S;
        let snap = Snapshot {
            t_s: self.clock_s,
            n: self.g[0],
            e: self.g[1],
        };
        let head = usize::from(self.ring_head) % SNAPSHOTS;
        if let Some(slot) = self.ring.get_mut(head) {
            *slot = snap;
        }
        self.ring_head = ((head + 1) % SNAPSHOTS) as u8;
        self.ring_len = (self.ring_len.saturating_add(1)).min(SNAPSHOTS as u8);
    }

    /// Snapshots oldest first, then the current state.
    fn history(&self) -> impl Iterator<Item = Snapshot> + '_ {
        let len = usize::from(self.ring_len).min(SNAPSHOTS);
        let head = usize::from(self.ring_head);
        (0..len)
            .filter_map(move |j| {
                self.ring
                    .get((head + SNAPSHOTS - len + j) % SNAPSHOTS)
                    .copied()
            })
            .chain(core::iter::once(Snapshot {
                t_s: self.clock_s,
                n: self.g[0],
                e: self.g[1],
            }))
    }

    /// The cumulative rotated specific force at each candidate delay before
    /// now, `C(t - d_j)`, in one pass over the history (the delays' times
    /// ascend as `j` falls); `None` if the history does not reach back to
    /// `t - MAX_LATENCY_S`.
    fn bank_now(&self) -> Option<[[f32; 2]; DELAYS]> {
        let mut out = [[0.0f32; 2]; DELAYS];
        let mut points = self.history();
        let mut a = points.next()?;
        let mut b = points.next()?;
        for (j, slot) in out.iter_mut().enumerate().rev() {
            let tau = self.clock_s - delay_of(j);
            if tau < a.t_s {
                return None;
            }
            while tau > b.t_s {
                a = b;
                b = points.next()?;
            }
            let span = b.t_s - a.t_s;
            let u = if span > 0.0 {
                (tau - a.t_s) / span
            } else {
                1.0
            };
            *slot = [a.n + u * (b.n - a.n), a.e + u * (b.e - a.e)];
        }
        Some(out)
    }

    /// Makes `now` (from [`Self::bank_now`]) the reference sample's bank.
    fn set_bank(&mut self, now: Option<[[f32; 2]; DELAYS]>) {
        if let Some(b) = now {
            self.bank = b;
        }
        self.bank_valid = now.is_some();
    }

    /// Re-bases time and the cumulative force on the arrival of the sample
    /// just handled, so that both stay small and `f32` keeps its precision
    /// over a flight of any length.
    fn rebase(&mut self) {
        let (t0, g0) = (self.clock_s, self.g);
        self.clock_s = 0.0;
        self.g = [0.0; 2];
        self.next_snapshot_s -= t0;
        for s in self.ring.iter_mut() {
            s.t_s -= t0;
            s.n -= g0[0];
            s.e -= g0[1];
        }
        for b in self.bank.iter_mut() {
            b[0] -= g0[0];
            b[1] -= g0[1];
        }
        // Clamped, so that an event long past never drifts toward -inf.
        self.no_accel_s = math::max(self.no_accel_s - t0, NEVER_S);
        self.yaw_s = math::max(self.yaw_s - t0, NEVER_S);
        self.stick_s = math::max(self.stick_s - t0, NEVER_S);
    }

    /// Per-axis variance of a sample for the weights, m^2/s^2: the configured
    /// noise `c`, scaled by `(c^2 + a^2) / (c^2 + abar^2)` for a reported
    /// accuracy `a` against the flight's typical one `abar` (see *GNSS
    /// samples* in the module docs), and learns `abar`.
    fn sample_var(&mut self, gnss: &GnssVelocity) -> f32 {
        let c2 = sq(self.config.gnss_velocity_noise_m_s);
        let Some(a) = gnss.speed_accuracy_m_s else {
            return c2;
        };
        let a2 = a * a;
        if self.typical_acc2 > 0.0 {
            self.typical_acc2 += ACCURACY_SMOOTHING * (a2 - self.typical_acc2);
        } else {
            self.typical_acc2 = a2;
        }
        // A sample that claims far better than usual gains at most a factor 2.
        math::max(c2 * (c2 + a2) / (c2 + self.typical_acc2), 0.5 * c2)
    }

    /// Per-axis noise of a velocity change for the gates, m/s: the
    /// configured noise of two samples.
    fn gate_sigma_dv(&self) -> f32 {
        core::f32::consts::SQRT_2 * self.config.gnss_velocity_noise_m_s
    }

    /// Outlier, accuracy and gap checks shared by both methods; moves the reference.
    fn take_sample(&mut self, gnss: &GnssVelocity) -> Sample {
        let cfg = self.config;
        let v = [gnss.north_m_s, gnss.east_m_s];
        if gnss
            .speed_accuracy_m_s
            .is_some_and(|a| !(a >= 0.0 && a <= cfg.max_speed_accuracy_m_s))
        {
            // Not an outlier, just absurd: keep continuity with the last good one.
            return Sample::Skipped(YawBiasSkip::SpeedAccuracy);
        }
        let var = self.sample_var(gnss);
        if v[0].abs() > MAX_SPEED_M_S || v[1].abs() > MAX_SPEED_M_S {
            self.outliers = self.outliers.saturating_add(1);
            return Sample::Skipped(YawBiasSkip::Outlier);
        }
        if !self.have_ref || self.since_ref_s > cfg.max_gnss_gap_s {
            self.set_ref(v, var);
            return Sample::Reanchored;
        }
        let dv = [v[0] - self.ref_v[0], v[1] - self.ref_v[1]];
        let jump = speed_of(dv);
        if jump > cfg.max_accel_m_s2 * self.since_ref_s + 6.0 * self.gate_sigma_dv() {
            self.outliers = self.outliers.saturating_add(1);
            self.outlier_streak = self.outlier_streak.saturating_add(1);
            if self.outlier_streak >= OUTLIER_RECOVERY {
                self.set_ref(v, var);
                return Sample::Reanchored;
            }
            return Sample::Skipped(YawBiasSkip::Outlier);
        }
        let dt_s = self.since_ref_s;
        let var_dv = var + self.ref_var;
        self.set_ref(v, var);
        Sample::Continuous(Interval {
            dv,
            dv_norm: jump,
            var_dv,
            dt_s,
        })
    }

    fn set_ref(&mut self, v: [f32; 2], var: f32) {
        self.have_ref = true;
        self.ref_v = v;
        self.ref_var = var;
        self.since_ref_s = 0.0;
        self.outlier_streak = 0;
    }

    fn acceleration_vote(
        &mut self,
        now: Option<[[f32; 2]; DELAYS]>,
        interval: &Interval,
        learn: bool,
        forward_only: Option<bool>,
        settle_later: bool,
    ) -> YawBiasVerdict {
        let cfg = self.config;
        let prev_valid = self.bank_valid;
        let prev = self.bank;
        self.set_bank(now);
        let (Some(cur), true) = (now, prev_valid) else {
            return YawBiasVerdict::Skipped(YawBiasSkip::Discontinuity);
        };
        // F_j = C(t_k - d_j) - C(t_{k-1} - d_j) for every candidate.
        let mut bank = [[0.0f32; 2]; DELAYS];
        for ((f, c), p) in bank.iter_mut().zip(cur.iter()).zip(prev.iter()) {
            *f = [c[0] - p[0], c[1] - p[1]];
        }
        let Interval {
            dv,
            dv_norm,
            var_dv,
            dt_s,
        } = *interval;
        // The reference sample arrived at `t_ref`; its window for delay `d`
        // starts at `t_ref - d`.
        let t_ref = self.clock_s - dt_s;
        let sf = cfg.accel_error_m_s2 * dt_s;
        let var = var_dv + sf * sf;
        // The vote uses the latency learnt before this interval, which then
        // teaches the latency: an interval is never judged by a latency
        // fitted to itself.
        let latency = self.latency_s;
        if learn && cfg.gnss_latency_sigma_s > 0.0 && self.no_accel_s <= t_ref - MAX_LATENCY_S {
            self.learn_latency(&bank, dv_norm, var);
        }
        let start = t_ref - latency;
        if self.no_accel_s > start {
            return YawBiasVerdict::Skipped(if forward_only == Some(false) {
                YawBiasSkip::NotForwardOnly
            } else {
                YawBiasSkip::NoAccelerometer
            });
        }
        if forward_only == Some(false) || self.stick_s > start {
            return YawBiasVerdict::Skipped(YawBiasSkip::NotForwardOnly);
        }
        if self.yaw_s > start {
            return YawBiasVerdict::Skipped(YawBiasSkip::YawRate);
        }
        if !learn {
            return YawBiasVerdict::Skipped(YawBiasSkip::Frozen);
        }
        let sigma_dv = self.gate_sigma_dv();
        if dv_norm < cfg.accel_snr * sigma_dv {
            return YawBiasVerdict::Skipped(YawBiasSkip::WeakAcceleration);
        }
        let f = at_delay(&bank, latency);
        let f_norm = speed_of(f);
        if !self.magnitudes_agree(f_norm, dv_norm) {
            return YawBiasVerdict::Skipped(YawBiasSkip::MagnitudeMismatch);
        }
        // z_F conj(z_v) / sigma^2: summed as they are, the intervals of a push
        // telescope (see the module docs).
        // An interval over `m` sample periods (after a rejected sample or a
        // dropout) has m^2 times the weight of one, but only the information of
        // the m it replaces: scaled by 1/m, a lost sample leaves the sum as it
        // would have been.
        let periods = self.sample_periods(dt_s);
        let inv = 1.0 / (var * periods);
        let re = (f[0] * dv[0] + f[1] * dv[1]) * inv;
        let im = (f[1] * dv[0] - f[0] * dv[1]) * inv;
        let (innovation, step) = self.vote([re, im], 0.0, settle_later);
        self.acceleration_votes = self.acceleration_votes.saturating_add(1);
        YawBiasVerdict::Used {
            innovation_rad: innovation,
            step_rad: step,
        }
    }

    /// `|F|` and `|dv|` agree within `accel_magnitude_tolerance` plus the
    /// noise: a GNSS glitch, a lost tick or an accelerometer fault does not.
    fn magnitudes_agree(&self, f_norm: f32, dv_norm: f32) -> bool {
        let big = math::max(dv_norm, f_norm);
        (f_norm - dv_norm).abs()
            <= self.config.accel_magnitude_tolerance * big + 3.0 * self.gate_sigma_dv()
    }

    /// Adds one interval's mismatch to every candidate delay's cost and moves
    /// the latency to the best (see *Latency* in the module docs). `bank` is
    /// `F_j`, `var` the per-axis variance of `dv` and of `F` for the weights.
    fn learn_latency(&mut self, bank: &[[f32; 2]; DELAYS], dv_norm: f32, var: f32) {
        // |dv + n|^2 has the mean |dv|^2 + 2 sigma_dv^2 (two axes): compare
        // |F_j|^2 with it less that, so the noise does not favour the
        // candidates with the longer |F| (the configured noise is the real
        // one; the reported accuracy only weighs).
        let target = sq(dv_norm) - 2.0 * sq(self.gate_sigma_dv());
        // The gate is the vote's, at the latency in use: an interval that it
        // does not explain is a glitch or garbage (specific force unrelated
        // to the velocity), not evidence. Seven candidates to choose from
        // would explain too much.
        let f_in_use = at_delay(bank, self.latency_s);
        let f2_in_use = sq(f_in_use[0]) + sq(f_in_use[1]);
        if !self.magnitudes_agree(math::sqrt(f2_in_use), dv_norm) {
            return;
        }
        // Var |dv + n|^2 = 4 s^2 (|dv|^2 + s^2) for a per-axis variance s^2;
        // |F|^2 at the latency in use stands for |dv|^2 (the same for every
        // candidate, and free of the GNSS noise).
        let w = 1.0 / (4.0 * var * (f2_in_use + var));
        let mut m2 = [0.0f32; DELAYS];
        for (m, f) in m2.iter_mut().zip(bank.iter()) {
            *m = sq(f[0]) + sq(f[1]) - target;
        }
        let mut low = f32::MAX;
        for (c, m) in self.latency_cost.iter_mut().zip(m2.iter()) {
            // Truncated at 3 sigma: one interval, a glitch or a gust the
            // accelerometer saw differently, cannot outvote many.
            let chi2 = math::min(w * sq(*m), INTERVAL_COST_CAP);
            *c = math::min(*c + chi2, MAX_LATENCY_COST);
            low = math::min(low, *c);
        }
        // Only the differences count: keeping the best at zero keeps the sums
        // small whatever the length of the flight.
        for c in self.latency_cost.iter_mut() {
            *c -= low;
        }
        self.latency_intervals = self.latency_intervals.saturating_add(1);
        self.latency_s = self.best_latency().0;
        // (The sigma, a root, is left to `status`.)
    }

    /// Each candidate's cost plus the prior's, `((d_j - L_0) / sigma_0)^2`.
    fn latency_totals(&self) -> [f32; DELAYS] {
        let cfg = &self.config;
        // Capped, so that a prior sigma of a few picoseconds (valid, if odd)
        // gives finite totals rather than infinities whose difference is NaN.
        let inv = math::min(1.0 / sq(cfg.gnss_latency_sigma_s), 1.0e12);
        let mut out = self.latency_cost;
        for (j, t) in out.iter_mut().enumerate() {
            *t += sq(delay_of(j) - cfg.gnss_latency_s) * inv;
        }
        out
    }

    /// The latency of least total cost, refined by the parabola through the
    /// best candidate and its neighbours, s, and that parabola's second
    /// difference (0 when it has no minimum).
    fn best_latency(&self) -> (f32, f32) {
        let cfg = &self.config;
        if cfg.gnss_latency_sigma_s <= 0.0 {
            return (cfg.gnss_latency_s, 0.0);
        }
        let totals = self.latency_totals();
        let mut j_best = 0;
        let mut lowest = f32::MAX;
        for (j, &t) in totals.iter().enumerate() {
            if t < lowest {
                lowest = t;
                j_best = j;
            }
        }
        // The three points around the best, the end ones at the ends.
        let c = j_best.clamp(1, DELAYS - 2);
        let at = |j: usize| totals.get(j).copied().unwrap_or(0.0);
        let (a, b, d) = (at(c - 1), at(c), at(c + 1));
        let curvature = a - 2.0 * b + d;
        let best = delay_of(j_best);
        // The totals are finite (capped costs, a finite prior): no NaN here.
        if curvature <= 0.0 {
            return (best, 0.0);
        }
        let vertex = delay_of(c) + 0.5 * DELAY_STEP_S * (a - d) / curvature;
        // Never further than one step from the best grid point, nor outside
        // the bank.
        let lo = math::max(best - DELAY_STEP_S, 0.0);
        let hi = math::min(best + DELAY_STEP_S, MAX_LATENCY_S);
        (math::min(math::max(vertex, lo), hi), curvature)
    }

    /// The latency's 1-sigma uncertainty from the parabola's curvature (the
    /// cost is a chi-square: one sigma is one unit above the minimum), s; the
    /// prior's when the costs have no minimum, 0 when the latency is fixed.
    fn latency_sigma(&self) -> f32 {
        let prior = self.config.gnss_latency_sigma_s;
        match self.best_latency() {
            _ if prior <= 0.0 => 0.0,
            (_, c) if c > 0.0 => math::min(DELAY_STEP_S * math::sqrt(2.0 / c), prior),
            _ => prior,
        }
    }

    /// How many GNSS periods `dt_s` spans (at least 1), learning the period
    /// from the intervals that span about one.
    fn sample_periods(&mut self, dt_s: f32) -> f32 {
        if self.period_s <= 0.0 || dt_s < 0.75 * self.period_s {
            self.period_s = dt_s;
        } else if dt_s < 1.5 * self.period_s {
            self.period_s += 0.1 * (dt_s - self.period_s);
        }
        // `round_small` saturates beyond 2^31 periods, far past any gap gate.
        math::max(math::round_small(dt_s / self.period_s), 1.0)
    }

    /// `|sum|`, rad^-2.
    fn information(&self) -> f32 {
        math::sqrt(self.information2())
    }

    fn information2(&self) -> f32 {
        sq(self.sum[0]) + sq(self.sum[1])
    }

    /// Adds a vote, an information vector `w e^{i m}` for a measurement `m` of
    /// `rho` with weight `w`, to the sum: the gain is `w / (I + w)`, raised to
    /// `min_gain` by discounting the past, and the information is capped.
    /// Returns the innovation `m - rho_hat` and the change of the estimate
    /// (0 when `settle_later`: the estimate then follows on the next
    /// [`Self::update_valid`]).
    fn vote(&mut self, vote: [f32; 2], min_gain: f32, settle_later: bool) -> (f32, f32) {
        // The innovation is against the estimate of every earlier vote.
        if self.deferred == Deferred::Votes {
            self.settle_votes();
        }
        let w = math::sqrt(sq(vote[0]) + sq(vote[1]));
        let e = wrap_pi(math::atan2(vote[1], vote[0]) - self.target);
        // `w <= MAX` is finiteness for a positive `w`, as a comparison.
        if !(w > 0.0 && w <= f32::MAX) {
            return (e, 0.0);
        }
        // Roots only where a ratio of informations needs one; the tests
        // compare squares.
        if min_gain > 0.0 {
            let info = self.information();
            if info > 0.0 && w < min_gain * (info + w) {
                let keep = w * (1.0 - min_gain) / (min_gain * info);
                self.sum = [self.sum[0] * keep, self.sum[1] * keep];
                self.prior = [self.prior[0] * keep, self.prior[1] * keep];
                self.weight *= keep;
            }
        }
        self.sum = [self.sum[0] + vote[0], self.sum[1] + vote[1]];
        self.weight += w;
        let info2 = self.information2();
        let max_info = self.max_info();
        if info2 > max_info * max_info {
            let k = max_info / math::sqrt(info2);
            self.sum = [self.sum[0] * k, self.sum[1] * k];
            self.prior = [self.prior[0] * k, self.prior[1] * k];
            self.weight *= k;
        }
        self.test_prior();
        self.spread2 += 0.1 * (e * e - self.spread2);
        if settle_later {
            // The step is not known yet; nothing reads it on this path.
            self.deferred = Deferred::Votes;
            return (e, 0.0);
        }
        let before = self.target;
        self.settle_votes();
        (e, wrap_pi(self.target - before))
    }

    /// The estimate `arg(sum)`, the flags and the goal after votes.
    fn settle_votes(&mut self) {
        // Votes that cancel leave no direction to speak of (information at
        // most 1e-6): keep the estimate. The accurate arctangent in both
        // builds: the estimate is taken a few times a second, and
        // `fast-math`'s 0.003 rad would be a bias on every heading (an
        // hour-long flight's ended 0.24 deg off with it, 0.02 at ten
        // minutes).
        if self.information2() > 1e-12 {
            self.target = wrap_pi(math::atan2_poly(self.sum[1], self.sum[0]));
        }
        self.refresh_flags();
        if self.deferred == Deferred::Votes {
            self.deferred = Deferred::Nothing;
        }
    }

    /// Drops the prior when this flight's votes, on their own, would count as
    /// converged and disagree with it by more than `prior_conflict_sigmas`
    /// combined standard deviations (see *Prior* in the module docs). Runs on
    /// votes only, never on a tick without GNSS.
    fn test_prior(&mut self) {
        // Dropped already (or never there): nothing to test.
        if self.prior == [0.0; 2] {
            return;
        }
        let cfg = &self.config;
        let p = self.prior;
        let d = [self.sum[0] - p[0], self.sum[1] - p[1]];
        let info_p = math::sqrt(sq(p[0]) + sq(p[1]));
        let info_d = math::sqrt(sq(d[0]) + sq(d[1]));
        let weight_d = self.weight - info_p;
        // Only data that are trustworthy on their own judge the prior: the
        // formal sigma of a single vote, or of votes that scatter, says
        // nothing about a conflict.
        let trusted =
            info_d * sq(cfg.converged_sigma_rad) >= 1.0 && info_d >= cfg.min_consistency * weight_d;
        if !(info_p > 0.0 && trusted) {
            return;
        }
        // The angle between the two is gap = arg(d conj(p)); the prior goes
        // when gap^2 > k^2 (sigma_p^2 + sigma_d^2), sigma^2 = 1 / information.
        let (cross, dot) = (d[1] * p[0] - d[0] * p[1], d[0] * p[0] + d[1] * p[1]);
        let k = cfg.prior_conflict_sigmas;
        let limit2 = k * k * (info_p + info_d) / (info_p * info_d);
        // Within a quarter turn |gap| <= |tan gap|: a tangent inside the limit
        // keeps the prior without computing the angle (the usual case).
        if dot > 0.0 && sq(cross) <= limit2 * sq(dot) {
            return;
        }
        let gap = math::atan2(cross, dot);
        if gap * gap > limit2 {
            self.sum = d;
            self.weight = math::max(self.weight - info_p, info_d);
            self.prior = [0.0; 2];
        }
    }

    /// Mean resultant length of the votes (prior included), in [0, 1]: near 1
    /// when they agree, near 0 when they point anywhere. The formal sigma
    /// shrinks with every vote whatever the votes say; this does not.
    fn consistency(&self) -> f32 {
        if self.weight > 0.0 {
            math::min(self.information() / self.weight, 1.0)
        } else {
            1.0
        }
    }

    /// The prior's centre: the correction to stay at without evidence. A
    /// dropped prior (it conflicted with this flight) leaves none.
    fn base(&self) -> f32 {
        if self.prior == [0.0; 2] {
            0.0
        } else {
            self.prior_rad
        }
    }

    /// The prior's centre plus the estimate's change from it shrunk by its
    /// sigma: a correction it is unsure of stays out, a change smaller than
    /// its own uncertainty is not applied (on a recorded
    /// flight, five scattered votes at take-off gave -4 deg +- 4 deg,
    /// applied whole the heading was 3 deg worse for the whole flight).
    fn shrunk_target(&self) -> f32 {
        let base = self.base();
        let change = wrap_pi(self.target - base);
        // A change of `r` sigmas is applied as `1 - 1/r^2` of itself, and
        // not at all below one sigma. A NaN or infinite sigma keeps the
        // correction out too.
        let (c2, s2) = (change * change, self.sigma() * self.sigma());
        if c2 > s2 {
            wrap_pi(base + change * (1.0 - s2 / c2))
        } else {
            base
        }
    }

    /// Moves the output toward its goal by at most `max_slew_rad_s * dt`:
    /// the shrunk estimate while the votes agree, the prior's centre while
    /// they do not (see [`YawBiasConfig::min_consistency`]).
    fn slew(&mut self, dt: f32) {
        // Most ticks: the output has reached its goal and stays there
        // (exactly what the full step below would leave).
        let goal = self.goal;
        if self.bias == goal {
            return;
        }
        let limit = self.config.max_slew_rad_s * dt;
        let gap = wrap_pi(goal - self.bias);
        // Within reach: land on the goal exactly.
        if gap.abs() <= limit {
            self.bias = goal;
            return;
        }
        // Comparisons, not `clamp` (a panic path for a NaN limit) nor
        // `f32::min`/`max` (calls on a Cortex-M4F).
        let d = math::min(math::max(gap, -limit), limit);
        self.bias = wrap_pi(self.bias + d);
    }

    /// Course-method state machine and vote for one continuous sample that
    /// arrived `spacing_s` after the previous good one.
    fn course_vote(
        &mut self,
        v: [f32; 2],
        spacing_s: f32,
        heading: f32,
        learn: bool,
        active: bool,
        settle_later: bool,
    ) -> YawBiasVerdict {
        let cfg = self.config;
        let broken = self.course_broken;
        let speed = speed_of(v);
        let last_speed = self.last_speed;
        if broken {
            self.end_run();
            self.phase = Phase::Idle;
        }
        self.course_step(v, speed, spacing_s);
        if broken {
            return YawBiasVerdict::Skipped(YawBiasSkip::NotForwardOnly);
        }
        if self.phase != Phase::Rising {
            return YawBiasVerdict::Skipped(YawBiasSkip::NotEarlyPhase);
        }
        // Gates on the configured noise, the weight on the reported one too.
        let sigma_dv = self.gate_sigma_dv();
        if self.run_s > cfg.course_window_s || speed < last_speed - 3.0 * sigma_dv {
            self.end_run();
            self.phase = Phase::Idle;
            return YawBiasVerdict::Skipped(YawBiasSkip::NotEarlyPhase);
        }
        if !active {
            return YawBiasVerdict::Skipped(YawBiasSkip::NoAccelerometer);
        }
        if self.course_yaw {
            return YawBiasVerdict::Skipped(YawBiasSkip::YawRate);
        }
        if !learn {
            return YawBiasVerdict::Skipped(YawBiasSkip::Frozen);
        }
        let dv = [v[0] - self.start_v[0], v[1] - self.start_v[1]];
        let dv_norm = speed_of(dv);
        if dv_norm * cfg.course_noise_max_rad < sigma_dv {
            return YawBiasVerdict::Skipped(YawBiasSkip::BelowSpeedFloor);
        }
        let Some(course) = course_rad(dv[0], dv[1]) else {
            return YawBiasVerdict::Skipped(YawBiasSkip::BelowSpeedFloor);
        };
        if dv_norm < cfg.min_push_accel_m_s2 * self.run_s {
            // Too slow a change for a push from rest: gust drift, not the pilot.
            return YawBiasVerdict::Skipped(YawBiasSkip::WeakAcceleration);
        }
        let psi_hat = self.corrected(heading);
        let (s, c) = math::sin_cos(psi_hat);
        let backward = dv[0] * c + dv[1] * s < 0.0;
        // `psi_hat` is what the autopilot steered with; `bias + e` = `psi_m - psi_v`
        // is the sample's absolute measurement of `rho`.
        let e = course_error(psi_hat, course, backward);
        let sigma_w = math::sqrt(2.0 * self.ref_var);
        let sigma = math::max(sigma_w / dv_norm, cfg.course_sigma_floor_rad);
        let (sm, cm) = math::sin_cos(wrap_pi(self.bias + e));
        let w = 1.0 / (sigma * sigma);
        let (innovation, step) = self.vote([w * cm, w * sm], cfg.course_gain, settle_later);
        self.course_votes = self.course_votes.saturating_add(1);
        self.run_voted = true;
        YawBiasVerdict::Used {
            innovation_rad: innovation,
            step_rad: step,
        }
    }

    /// Phase transitions on a sample's speed: a sample at rest arms, the next
    /// faster one starts a run whose clock counts from the sample at rest.
    /// `speed` is `|v|`, which the caller has at hand.
    fn course_step(&mut self, v: [f32; 2], speed: f32, spacing_s: f32) {
        // At rest: slow, and not already accelerating (so the first sample of
        // a push never becomes its own reference).
        // |change| <= limit, compared in square (the limit is not negative).
        let change2 = sq(v[0] - self.last_v[0]) + sq(v[1] - self.last_v[1]);
        let noise = 3.0 * self.gate_sigma_dv();
        let at_rest = speed <= self.config.rest_speed_m_s
            && change2 <= sq(self.config.min_push_accel_m_s2 * spacing_s + noise);
        self.last_v = v;
        match self.phase {
            Phase::Armed if at_rest => {
                // Average consecutive samples at rest: the reference's noise is
                // common to every sample of the run.
                self.start_v[0] += 0.5 * (v[0] - self.start_v[0]);
                self.start_v[1] += 0.5 * (v[1] - self.start_v[1]);
            }
            Phase::Idle if at_rest => {
                self.phase = Phase::Armed;
                self.start_v = v;
            }
            Phase::Armed => {
                self.phase = Phase::Rising;
                self.run_voted = false;
                self.run_s = spacing_s;
            }
            Phase::Rising if at_rest => {
                self.end_run();
                self.phase = Phase::Armed;
                self.start_v = v;
            }
            _ => {}
        }
        self.last_speed = speed;
    }

    fn end_run(&mut self) {
        if self.phase == Phase::Rising && self.run_voted {
            self.course_runs = self.course_runs.saturating_add(1);
        }
        self.run_voted = false;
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

/// The `j`-th candidate delay, s.
fn delay_of(j: usize) -> f32 {
    j as f32 * DELAY_STEP_S
}

/// The bank's `F` at a latency in [0, [`MAX_LATENCY_S`]], linear between
/// the candidates.
fn at_delay(bank: &[[f32; 2]; DELAYS], latency_s: f32) -> [f32; 2] {
    let x = latency_s * (1.0 / DELAY_STEP_S);
    // `as` saturates (a NaN gives 0): no panic, and the index stays in range.
    let j = (x as usize).min(DELAYS - 2);
    let u = x - j as f32;
    match (bank.get(j), bank.get(j + 1)) {
        (Some(a), Some(b)) => [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])],
        _ => [0.0; 2],
    }
}

/// GNSS course `psi_v = atan2(v_e, v_n)` (eq. 28 in this crate's convention),
/// rad, in (-pi, pi]; `None` for a zero velocity.
pub fn course_rad(north_m_s: f32, east_m_s: f32) -> Option<f32> {
    if north_m_s == 0.0 && east_m_s == 0.0 {
        return None;
    }
    Some(wrap_pi(math::atan2(east_m_s, north_m_s)))
}

/// Course-method error `e = wrap(psi_hat - psi_v)` (eq. 29 with the sign that
/// converges), with the course of a backward run turned by `pi`. Feeding it to
/// `rho_hat += k e` drives `rho_hat` toward `rho`.
pub fn course_error(corrected_heading_rad: f32, course_rad: f32, backward: bool) -> f32 {
    let course = if backward {
        course_rad + PI
    } else {
        course_rad
    };
    wrap_pi(corrected_heading_rad - course)
}

/// The bias one interval measures, `arg(z_F conj(z_v))`, rad: `f` is the
/// integral of the specific force rotated with the measured heading, `dv` the
/// GNSS velocity change over the same (delayed) interval, both `[north, east]`.
pub fn acceleration_bias(f: [f32; 2], dv: [f32; 2]) -> f32 {
    let re = f[0] * dv[0] + f[1] * dv[1];
    let im = f[1] * dv[0] - f[0] * dv[1];
    wrap_pi(math::atan2(im, re))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEG: f32 = PI / 180.0;
    const DT: f32 = 0.005;

    /// xorshift64* with Box-Muller: seeded, reproducible noise.
    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f32 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let x = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
            ((x >> 40) as f32 + 0.5) / (1u64 << 24) as f32
        }
        fn gauss(&mut self) -> f32 {
            let (u, v) = (self.uniform(), self.uniform());
            libm::sqrtf(-2.0 * libm::logf(u)) * libm::cosf(2.0 * PI * v)
        }
    }

    /// Forward acceleration of a straight forward-and-back run, m/s^2, at `t` s:
    /// rest, push to 5 m/s at 4 m/s^2, cruise, brake, rest, then the same
    /// backward. 16 s.
    fn run_profile(t: f32) -> f32 {
        let t = t % 16.0;
        let a = 4.0;
        match t {
            t if (1.0..2.25).contains(&t) => a,
            t if (4.5..5.75).contains(&t) => -a,
            t if (9.0..10.25).contains(&t) => -a,
            t if (12.5..13.75).contains(&t) => a,
            _ => 0.0,
        }
    }

    /// The GNSS velocity of a run along the course `(sin, cos)` on every
    /// 40th tick `k` (5 Hz), 0.1 s late and with 5 cm/s of noise per axis;
    /// `hist` holds the forward speed of the last 64 ticks by `k % 64`.
    fn late_gnss(
        k: usize,
        hist: &[f32; 64],
        (s, c): (f32, f32),
        rng: &mut Rng,
    ) -> Option<GnssVelocity> {
        const LATE_TICKS: usize = 20;
        (k % 40 == 39).then(|| {
            let old = hist[(k + hist.len() - LATE_TICKS) % hist.len()];
            GnssVelocity {
                north_m_s: old * c + 0.05 * rng.gauss(),
                east_m_s: old * s + 0.05 * rng.gauss(),
                down_m_s: 0.0,
                speed_accuracy_m_s: None,
            }
        })
    }

    /// Straight runs along the true heading `psi` (no velocity loop: the
    /// course is the nose), fed through the estimator; returns it.
    fn fly(
        est: &mut YawBiasEstimator,
        psi: f32,
        rho: f32,
        seconds: f32,
        with_accel: bool,
        forward_only: Option<bool>,
        seed: u64,
    ) {
        let mut rng = Rng(seed);
        let steps = (seconds / DT) as usize;
        let mut v_fwd_hist = [0.0f32; 64];
        let mut v_fwd = 0.0f32;
        let course = libm::sincosf(psi);
        for k in 0..steps {
            let t = k as f32 * DT;
            let a = run_profile(t);
            v_fwd += a * DT;
            v_fwd_hist[k % 64] = v_fwd;
            let gnss = late_gnss(k, &v_fwd_hist, course, &mut rng);
            let accel = Vec3::new(a + 0.05 * rng.gauss(), 0.05 * rng.gauss(), -9.81);
            let input = YawBiasInput {
                dt_s: DT,
                heading_rad: wrap_pi(psi + rho + 0.01 * rng.gauss()),
                tilt: Tilt::LEVEL,
                gnss,
                forward_only,
                gyro_rad_s: Some(Vec3::ZERO),
                accel_m_s2: with_accel.then_some(accel),
                heading_sin_cos: None,
            };
            let before = est.bias_rad();
            let out = est.update(&input, true);
            assert!(matches!(out, YawBiasUpdate::Used { .. }));
            // The applied bias never steps by more than the slew bound.
            let step = wrap_pi(est.bias_rad() - before).abs();
            assert!(step <= est.config().max_slew_rad_s * DT * 1.0001, "{step}");
        }
    }

    #[test]
    fn course_sign_converges_and_paper_sign_diverges() {
        for &rho in &[30.0 * DEG, -25.0 * DEG, 170.0 * DEG] {
            for &psi in &[0.0, 2.0, -2.9] {
                for &backward in &[false, true] {
                    let course = if backward { wrap_pi(psi + PI) } else { psi };
                    let psi_m = wrap_pi(psi + rho);
                    let (mut ours, mut paper) = (0.0f32, 0.0f32);
                    let mut paper_closest = PI;
                    for n in 0..60 {
                        ours += 0.25 * course_error(wrap_pi(psi_m - ours), course, backward);
                        // Eq. 29 as printed: e = psi_v - psi_hat.
                        paper -= 0.25 * course_error(wrap_pi(psi_m - paper), course, backward);
                        ours = wrap_pi(ours);
                        paper = wrap_pi(paper);
                        if n == 0 {
                            // One step of the printed sign grows the error by 1 + k.
                            let grown = wrap_pi(paper - rho).abs() / rho.abs();
                            assert!((grown - 1.25).abs() < 1e-3 || rho.abs() * 1.25 > PI);
                        }
                        if n >= 10 {
                            paper_closest = paper_closest.min(wrap_pi(paper - rho).abs());
                        }
                    }
                    let err = wrap_pi(ours - rho).abs();
                    assert!(err < 1e-3, "rho {rho} psi {psi} back {backward}: {ours}");
                    // The printed sign never comes back within 90 deg of rho.
                    assert!(paper_closest > PI / 2.0, "rho {rho} psi {psi}: {paper}");
                }
            }
        }
    }

    #[test]
    fn course_follows_crate_convention() {
        let cases = [
            ((1.0, 0.0), 0.0),
            ((0.0, 1.0), PI / 2.0),
            ((-1.0, 0.0), PI),
            ((0.0, -1.0), -PI / 2.0),
            ((1.0, 1.0), PI / 4.0),
        ];
        for ((n, e), want) in cases {
            let got = course_rad(n, e).unwrap();
            assert!((got - want).abs() < 1e-6, "({n}, {e}) -> {got}");
        }
        assert_eq!(course_rad(0.0, 0.0), None);
    }

    #[test]
    fn acceleration_bias_inverts_the_rotation() {
        let mut rng = Rng(7);
        for _ in 0..200 {
            let rho = (rng.uniform() * 2.0 - 1.0) * 3.1;
            let dv = [rng.gauss(), rng.gauss()];
            let (s, c) = libm::sincosf(rho);
            // F = e^{i rho} dv.
            let f = [dv[0] * c - dv[1] * s, dv[0] * s + dv[1] * c];
            let got = acceleration_bias(f, dv);
            // micromath's atan2 errs by up to about 3e-3 rad.
            let tol = if cfg!(feature = "fast-math") {
                5e-3
            } else {
                1e-4
            };
            assert!(wrap_pi(got - rho).abs() < tol, "{rho} -> {got}");
        }
    }

    #[test]
    fn delay_interpolation_is_linear_and_bounded() {
        let bank: [[f32; 2]; DELAYS] = core::array::from_fn(|j| [j as f32, -2.0 * j as f32]);
        let f = at_delay(&bank, 2.5 * DELAY_STEP_S);
        assert!(
            (f[0] - 2.5).abs() < 1e-5 && (f[1] + 5.0).abs() < 1e-5,
            "{f:?}"
        );
        assert_eq!(at_delay(&bank, 0.0), [0.0, 0.0]);
        let end = at_delay(&bank, MAX_LATENCY_S);
        assert!((end[0] - 6.0).abs() < 1e-5 && (end[1] + 12.0).abs() < 1e-5);
        // Outside the range (never passed in): finite, no panic.
        for x in [f32::NAN, -1.0, 10.0] {
            let f = at_delay(&bank, x);
            assert!(f[0].is_finite() || x.is_nan(), "{x}: {f:?}");
        }
    }

    #[test]
    fn a_tiny_latency_prior_stays_finite() {
        for sigma in [1e-30, 1e-6, 1e-3] {
            let cfg = YawBiasConfig {
                gnss_latency_sigma_s: sigma,
                ..YawBiasConfig::default()
            };
            let mut est = YawBiasEstimator::new(cfg).unwrap();
            fly(&mut est, 0.4, 20.0 * DEG, 16.0, true, None, 12);
            let st = est.status();
            assert!(st.latency_intervals > 10, "{st:?}");
            assert!((st.gnss_latency_s - 0.1).abs() < 1e-3, "{sigma}: {st:?}");
            assert!(st.gnss_latency_sigma_s.is_finite() && st.bias_rad.is_finite());
        }
    }

    #[test]
    fn the_bank_reads_the_integral_at_each_delay() {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        // 1 m/s^2 north, level, nose north, for 1 s at 200 Hz: C(t) = t.
        let input = YawBiasInput {
            dt_s: DT,
            heading_rad: 0.0,
            tilt: Tilt::LEVEL,
            gnss: None,
            forward_only: None,
            gyro_rad_s: None,
            accel_m_s2: Some(Vec3::new(1.0, 0.0, -9.81)),
            heading_sin_cos: None,
        };
        assert!(est.bank_now().is_none(), "no history yet");
        for _ in 0..200 {
            est.update(&input, true);
        }
        let bank = est.bank_now().unwrap();
        for (j, b) in bank.iter().enumerate() {
            let want = est.clock_s - delay_of(j);
            assert!(
                (b[0] - want).abs() < 1e-4 && b[1].abs() < 1e-5,
                "{j}: {b:?}, want {want}"
            );
        }
    }

    #[test]
    fn acceleration_method_recovers_the_bias() {
        for (i, &(psi, rho)) in [(0.0, 30.0 * DEG), (2.0, -20.0 * DEG), (-2.5, 35.0 * DEG)]
            .iter()
            .enumerate()
        {
            let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
            fly(&mut est, psi, rho, 64.0, true, None, 11 + i as u64);
            let err = wrap_pi(est.bias_rad() - rho);
            let st = est.status();
            assert!(
                err.abs() < 1.0 * DEG,
                "psi {psi} rho {rho}: err {} deg",
                err / DEG
            );
            assert!(
                st.acceleration_votes >= 20 && st.acceleration_votes <= 200,
                "{st:?}"
            );
            assert_eq!(st.course_votes, 0);
            assert!(st.converged, "{st:?}");
        }
    }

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
    fn course_method_alone_recovers_the_bias() {
        for (i, &(psi, rho)) in [(0.0, 30.0 * DEG), (1.0, -25.0 * DEG)].iter().enumerate() {
            let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
            // Eight runs each way; the course of their first two samples has
            // about 3 deg of noise per run.
            fly(&mut est, psi, rho, 128.0, false, Some(true), 21 + i as u64);
            let err = wrap_pi(est.bias_rad() - rho);
            let st = est.status();
            assert!(
                err.abs() < 2.0 * DEG,
                "psi {psi} rho {rho}: err {} deg",
                err / DEG
            );
            assert_eq!(st.acceleration_votes, 0);
            assert!(st.course_runs >= 14 && st.course_runs <= 16, "{st:?}");
        }
    }

    #[test]
    fn no_pilot_report_means_no_course_votes() {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        fly(&mut est, 0.5, 20.0 * DEG, 32.0, false, None, 5);
        assert_eq!(est.bias_rad(), 0.0);
        assert_eq!(est.status().course_votes, 0);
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
                down_m_s: 0.0,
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
                down_m_s: 0.0,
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
        bad[8].gnss = good.gnss.map(|g| GnssVelocity { down_m_s: nan, ..g });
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
                    down_m_s: huge,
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
    fn a_gnss_glitch_and_a_dropout_barely_move_it() {
        let rho = 30.0 * DEG;
        let cfg = YawBiasConfig::default();
        let mut clean = YawBiasEstimator::new(cfg).unwrap();
        fly(&mut clean, 0.4, rho, 16.0, true, None, 8);
        for glitch in [Vec3::new(20.0, 0.0, 0.0), Vec3::new(0.0, -20.0, 0.0)] {
            let mut est = clean;
            // The vehicle is at rest: a 20 m/s jump on one sample.
            let mut input = YawBiasInput {
                dt_s: DT,
                heading_rad: 0.4 + rho,
                tilt: Tilt::LEVEL,
                gnss: None,
                forward_only: None,
                gyro_rad_s: Some(Vec3::ZERO),
                accel_m_s2: Some(Vec3::new(0.0, 0.0, -9.81)),
                heading_sin_cos: None,
            };
            let before = est.bias_rad();
            for k in 0..400 {
                let v = if k == 199 { glitch } else { Vec3::ZERO };
                input.gnss = (k % 40 == 39).then_some(GnssVelocity {
                    north_m_s: v.x,
                    east_m_s: v.y,
                    down_m_s: 0.0,
                    speed_accuracy_m_s: None,
                });
                // A 200 ms dropout right after the glitch.
                if (200..240).contains(&k) {
                    input.gnss = None;
                }
                est.update(&input, true);
            }
            let moved = (est.bias_rad() - before).abs();
            assert!(moved < 0.2 * DEG, "moved {} deg", moved / DEG);
            assert_eq!(est.status().outliers, clean.status().outliers + 1);
        }
    }

    #[test]
    fn every_config_field_is_checked() {
        assert!(YawBiasConfig::default().validate().is_ok());
        let d = YawBiasConfig::default();
        let cases: [(&str, YawBiasConfig); 24] = [
            (
                "gnss_latency_s",
                YawBiasConfig {
                    gnss_latency_s: -0.1,
                    ..d
                },
            ),
            (
                "gnss_latency_s",
                YawBiasConfig {
                    // Beyond the bank.
                    gnss_latency_s: 0.35,
                    ..d
                },
            ),
            (
                "gnss_latency_sigma_s",
                YawBiasConfig {
                    gnss_latency_sigma_s: f32::NAN,
                    ..d
                },
            ),
            (
                "gnss_velocity_noise_m_s",
                YawBiasConfig {
                    gnss_velocity_noise_m_s: 0.0,
                    ..d
                },
            ),
            (
                "max_speed_accuracy_m_s",
                YawBiasConfig {
                    max_speed_accuracy_m_s: 0.0,
                    ..d
                },
            ),
            (
                "max_gnss_gap_s",
                YawBiasConfig {
                    max_gnss_gap_s: f32::NAN,
                    ..d
                },
            ),
            (
                "max_accel_m_s2",
                YawBiasConfig {
                    max_accel_m_s2: 0.5,
                    ..d
                },
            ),
            (
                "max_yaw_rate_rad_s",
                YawBiasConfig {
                    max_yaw_rate_rad_s: 0.0,
                    ..d
                },
            ),
            (
                "accel_snr",
                YawBiasConfig {
                    accel_snr: 0.0,
                    ..d
                },
            ),
            (
                "accel_magnitude_tolerance",
                YawBiasConfig {
                    accel_magnitude_tolerance: 2.0,
                    ..d
                },
            ),
            (
                "accel_error_m_s2",
                YawBiasConfig {
                    accel_error_m_s2: -1.0,
                    ..d
                },
            ),
            (
                "course_gain",
                YawBiasConfig {
                    course_gain: 1.5,
                    ..d
                },
            ),
            (
                "course_noise_max_rad",
                YawBiasConfig {
                    course_noise_max_rad: 0.0,
                    ..d
                },
            ),
            (
                "rest_speed_m_s",
                YawBiasConfig {
                    rest_speed_m_s: f32::INFINITY,
                    ..d
                },
            ),
            (
                "min_push_accel_m_s2",
                YawBiasConfig {
                    min_push_accel_m_s2: -1.0,
                    ..d
                },
            ),
            (
                "course_sigma_floor_rad",
                YawBiasConfig {
                    course_sigma_floor_rad: 0.0,
                    ..d
                },
            ),
            (
                "course_window_s",
                YawBiasConfig {
                    course_window_s: 0.0,
                    ..d
                },
            ),
            (
                "max_slew_rad_s",
                YawBiasConfig {
                    max_slew_rad_s: 0.0,
                    ..d
                },
            ),
            (
                "min_sigma_rad",
                YawBiasConfig {
                    min_sigma_rad: 0.0,
                    ..d
                },
            ),
            (
                "initial_sigma_rad",
                YawBiasConfig {
                    initial_sigma_rad: 0.0,
                    ..d
                },
            ),
            (
                "restore_sigma_rad",
                YawBiasConfig {
                    restore_sigma_rad: -1.0,
                    ..d
                },
            ),
            (
                "converged_sigma_rad",
                YawBiasConfig {
                    converged_sigma_rad: 0.0,
                    ..d
                },
            ),
            (
                "min_consistency",
                YawBiasConfig {
                    min_consistency: 1.5,
                    ..d
                },
            ),
            (
                "prior_conflict_sigmas",
                YawBiasConfig {
                    prior_conflict_sigmas: 0.5,
                    ..d
                },
            ),
        ];
        for (name, cfg) in cases {
            assert_eq!(
                YawBiasEstimator::new(cfg).err(),
                Some(ConfigError { parameter: name })
            );
        }
        assert_eq!(
            YawBiasEstimator::restore(d, f32::NAN).err(),
            Some(ConfigError {
                parameter: "bias_rad"
            })
        );
    }

    #[test]
    fn a_stale_restored_bias_is_dropped_a_good_one_kept() {
        let rho = 25.0 * DEG;
        let cfg = YawBiasConfig::default();
        let fly_from = |saved: f32, cfg: YawBiasConfig| {
            let mut est = YawBiasEstimator::restore(cfg, saved).unwrap();
            fly(&mut est, 0.7, rho, 64.0, true, None, 31);
            (wrap_pi(est.bias_rad() - rho) / DEG, est.status())
        };
        let (fresh, _) = {
            let mut est = YawBiasEstimator::new(cfg).unwrap();
            fly(&mut est, 0.7, rho, 64.0, true, None, 31);
            (wrap_pi(est.bias_rad() - rho) / DEG, est.status())
        };
        // Saved 25 deg off (another site): dropped, as if never restored.
        let (stale, st) = fly_from(0.0, cfg);
        // The same, with the conflict test disabled in effect.
        let kept_cfg = YawBiasConfig {
            prior_conflict_sigmas: 100.0,
            ..cfg
        };
        let (pulled, kept) = fly_from(0.0, kept_cfg);
        // Saved 1 deg off: consistent with the votes, kept.
        let (good, good_st) = fly_from(rho + 1.0 * DEG, cfg);
        assert!(st.prior_dropped && st.converged, "{st:?}");
        assert!(
            (stale - fresh).abs() < 0.03,
            "dropped: {stale:.3} deg, fresh: {fresh:.3} deg"
        );
        // Kept, the stale prior's 132 rad^-2 against about 12000 of votes
        // pulls by about 132 sin(25 deg) / 12000 rad, 0.27 deg.
        assert!(!kept.prior_dropped, "{kept:?}");
        let pull = fresh - pulled;
        assert!((0.15..0.4).contains(&pull), "pull {pull:.3} deg");
        assert!(!good_st.prior_dropped, "{good_st:?}");
        assert!(good.abs() < 0.5, "{good:.3} deg");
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
        // Of the 428 bytes besides the configuration, the latency takes 164:
        // the ring of eight snapshots (96 bytes, 60 more than the three a
        // fixed latency needed), the bank of seven cumulative forces (56) and
        // their costs (28). Four hold the output's goal, kept so that the
        // every-tick slew takes no root, and 100 a GNSS sample taken on its
        // tick whose votes wait for the next (its seven forces among them).
        assert!(size <= 524, "{size} bytes");
        assert!(
            size - config <= 428,
            "{} bytes besides the configuration",
            size - config
        );
    }
}
