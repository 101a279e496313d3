//! Streaming least-squares fit of the motor model (eq. 8) from a ground ramp.
//!
//! # The procedure (paper section 2, Fig. 2)
//!
//! The vehicle stands still and level. The motors are first all stopped for
//! a while (the *start baseline*), then ramped slowly one at a time from
//! stopped to full and back while the others stay stopped, and finally all
//! stopped again (the *end baseline*). The raw field, commands and, when the
//! vehicle has it, the supply voltage are pushed tick by tick into
//! [`MotorFit::push`]; [`MotorFit::solve`] turns what was accumulated into a
//! [`MotorModel`] and per-motor fit statistics. A sample counts for motor `k`
//! when `k` is the only motor above [`MotorFitConfig::idle_command`], or the
//! only one with a non-zero command; it is a baseline sample when every
//! command is at or below the idle command (and not a lone non-zero one).
//!
//! Memory is fixed and does not depend on the number of samples: only sums
//! (moments) are kept, so firmware can run the procedure on the vehicle
//! itself. `size_of::<MotorFit<6>>()` is 1 656 bytes on `thumbv7em-none-eabihf`
//! and on x86-64 (checked by the unit tests to stay under 2 KiB; it grows
//! by 240 bytes per motor).
//!
//! # The maths
//!
//! With the vehicle still, the raw field (eq. 7) is the baseline `b(t)` (Earth
//! field, hard iron, sensor offset, and a slow sensor drift) plus the field of
//! the one motor `k` running:
//!
//! ```text
//! f(t) = b(t) + b_k(u(t)),     b(t) = b_s + d (t - t_s)
//! ```
//!
//! where `b_s` is the mean field of the start baseline, `t_s` its mean time,
//! and `d` a linear drift, gauss/s. `b_s` and `t_s` are known when the first
//! motor starts; `d` only once the end baseline has been seen,
//! `d = (b_e - b_s) / (t_e - t_s)`. So per motor and axis, with
//! `g = f - b_s` and `tau = t - t_s`, the target `y = s (g - d tau)` and the
//! regressor `phi = [v^3, v^2, v]` (where `v = u s`, see below), the normal
//! equations of eq. 8 are
//!
//! ```text
//! G beta = r,     G = sum phi phi^T,     r = sum phi s g  -  d sum phi s tau
//! ```
//!
//! Every sum on the right is accumulated while `d` is still unknown, and `d`
//! is applied in [`MotorFit::solve`]: that is what lets a drift that is only
//! known at the end be subtracted. The residual sum of squares comes from the
//! same kind of moments, `SS_res = sum y^2 - beta^T r` with
//! `sum y^2 = sum s^2 g^2 - 2 d sum s^2 tau g + d^2 sum s^2 tau^2`, and
//! `R^2 = 1 - SS_res / SS_tot` with `SS_tot = sum y^2 - (sum y)^2 / n`.
//! `G` has only five distinct entries (the sums of `v^2 .. v^6`).
//!
//! `G` is equilibrated (`D^-1 G D^-1` with `D = sqrt(diag G)`) so that its
//! condition number measures how well the ramp covers the command range, not
//! the units; it is checked against [`MotorFitConfig::max_condition`] from
//! its singular values and then solved by nalgebra's Cholesky
//! decomposition. A uniform ramp over [0, 1] gives a condition number of
//! about 2.6e3 (see the unit tests).
//!
//! Sums are kept in `f32` with compensated (Kahan) addition: a ramp is tens
//! of thousands of samples and the residual is a small difference of large
//! sums, which plain `f32` addition would lose.
//!
//! # Battery voltage
//!
//! When every start-baseline sample carries a plausible supply voltage (finite,
//! in (0, [`MAX_REFERENCE_VOLTAGE_V`]]), its mean is the reference voltage
//! `V_ref` of the fitted model, and every motor sample must then carry one
//! too, within the ratios [`crate::motor`] accepts. Otherwise the model has
//! no reference voltage. With `s = V / V_ref` the model of [`crate::motor`] is
//! `b_k(u, V) = p_k(u s) / s`, so the fit regresses `s g` on the powers of
//! `v = u s`. Without voltages `s = 1` and this is the paper's fit.
//!
//! # What is refused
//!
//! Per sample ([`Rejection`]): a non-finite field or command, a field beyond
//! [`MAX_FIELD_G`], a time that does not increase, two motors running at
//! once, a missing voltage in a voltage-aware fit. Samples within
//! [`MotorFitConfig::settle_s`] of a command step are skipped
//! ([`SampleUse::Settling`]). A motor starting before the start baseline is
//! long enough is an error ([`FitError::NoBaseline`]), with the fit left as
//! it was. At the end ([`FitError`]): a motor never ramped, too few samples,
//! a command span too narrow, an ill-conditioned ramp, no end baseline.
//! A rejected sample never changes the sums (a well-formed one, such as two
//! motors on, still counts as a command step for the settling timer).

use nalgebra::{Cholesky, Matrix3, Vector3};

use crate::error::{ConfigError, Parameter, check_range};
use crate::frame::Vec3;
use crate::math;
use crate::motor::{MAX_REFERENCE_VOLTAGE_V, MotorModel, motor_number, voltage_ratio};

/// Largest field component accepted, gauss: the full scale of the
/// widest-range magnetometers in use. Anything beyond is a bus error.
pub const MAX_FIELD_G: f32 = 16.0;

/// Settings of the ramp fit.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MotorFitConfig {
    /// Command at or below which a motor counts as stopped when another
    /// motor runs, dimensionless (normalised command), in [0, 0.5]. A sample
    /// where every command is at or below it is a baseline sample, unless
    /// exactly one command is non-zero: that motor is then the only current
    /// source and the sample belongs to its ramp. Default 0.02: it absorbs
    /// the jitter of a PWM-to-command conversion on stopped motors, and below
    /// 2 % command a motor draws well under 0.2 % of its full-command current.
    pub idle_command: f32,
    /// Change of a command between two samples that counts as a step,
    /// dimensionless, in (0, 1]. Default 0.02: a slow ramp changes by far
    /// less per tick (0 to 1 in 10 s is 0.0005 per 200 Hz tick), while a
    /// motor switched on or off jumps by more.
    pub step_command: f32,
    /// Time skipped after a command step while the motor speed and current
    /// settle, s, in [0, 10]. Default 0.3: about five mechanical time
    /// constants of a typical multirotor motor and propeller.
    pub settle_s: f32,
    /// Smallest command span (largest minus smallest command used) of each
    /// motor's ramp, dimensionless, in (0, 1]. Default 0.5: the cubic must
    /// cover hover and above; it extrapolates badly.
    pub min_span: f32,
    /// Fewest samples per motor, in [10, 10^8]. Default 200: one second at
    /// 200 Hz, which averages 3 mG noise down to well under 1 mG per coefficient.
    pub min_samples: u32,
    /// Fewest samples in each motors-off baseline, in [10, 10^8]. Default 50:
    /// 0.25 s at 200 Hz puts the baseline mean within 0.5 mG for 3 mG noise.
    pub min_baseline_samples: u32,
    /// Largest condition number of the equilibrated normal matrix,
    /// dimensionless, in [10, 10^6]. Default 2e4: about eight times that of a
    /// uniform ramp over [0, 1] (2.6e3), which still leaves `f32` with three
    /// significant digits in the coefficients.
    pub max_condition: f32,
    /// Whether [`MotorFit::solve`] requires an end baseline (and so corrects
    /// a linear drift). Default `true`: without it a drift of the sensor
    /// during the ramp goes into the coefficients unnoticed.
    pub require_end_baseline: bool,
}

impl MotorFitConfig {
    /// The documented defaults, as a constant (for `const`s and `static`s).
    /// Build a configuration from it by struct update, `Self { field: value,
    /// ..Self::DEFAULT }`: configurations are not `#[non_exhaustive]` so that
    /// this works outside the crate, and a field added later comes with its
    /// default (only code that names every field breaks).
    pub const DEFAULT: Self = Self {
        idle_command: 0.02,
        step_command: 0.02,
        settle_s: 0.3,
        min_span: 0.5,
        min_samples: 200,
        min_baseline_samples: 50,
        max_condition: 2.0e4,
        require_end_baseline: true,
    };
}

impl Default for MotorFitConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

fn check_count(parameter: Parameter, value: u32) -> Result<(), ConfigError> {
    if (10..=100_000_000).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError { parameter })
    }
}

impl MotorFitConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range(Parameter::IdleCommand, self.idle_command, 0.0, 0.5)?;
        check_range(
            Parameter::StepCommand,
            self.step_command,
            f32::MIN_POSITIVE,
            1.0,
        )?;
        check_range(Parameter::SettleS, self.settle_s, 0.0, 10.0)?;
        check_range(Parameter::MinSpan, self.min_span, f32::MIN_POSITIVE, 1.0)?;
        check_count(Parameter::MinSamples, self.min_samples)?;
        check_count(Parameter::MinBaselineSamples, self.min_baseline_samples)?;
        check_range(Parameter::MaxCondition, self.max_condition, 10.0, 1.0e6)?;
        Ok(())
    }
}

/// What [`MotorFit::push`] did with a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SampleUse {
    /// Added to the start baseline (all motors stopped, before any ramp).
    StartBaseline,
    /// All motors stopped after a ramp: counted toward the end baseline,
    /// which is the last such stretch (one followed by another ramp was a
    /// pause, and is dropped when the next motor starts).
    TrailingBaseline,
    /// Added to the fit of motor `motor` (1-based).
    Motor {
        /// Motor number, 1-based.
        motor: u8,
    },
    /// Skipped: within [`MotorFitConfig::settle_s`] of a command step.
    Settling,
    /// Refused, for the reason given; the sums are unchanged.
    Rejected(Rejection),
}

/// Why a sample was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Rejection {
    /// The field or a command is NaN or infinite.
    NonFinite,
    /// A field component exceeds [`MAX_FIELD_G`].
    FieldOutOfRange,
    /// The time is not after the previous accepted sample's.
    TimeNotIncreasing,
    /// More than one motor is running: the procedure ramps one at a time.
    TwoMotorsOn,
    /// The fit uses voltages (the start baseline had them) but this motor
    /// sample has none, or an implausible one.
    MissingVoltage,
    /// A counter is full (more than 4 * 10^9 samples).
    SampleLimit,
}

impl core::fmt::Display for Rejection {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::NonFinite => "field or command is not finite",
            Self::FieldOutOfRange => "field component beyond MAX_FIELD_G",
            Self::TimeNotIncreasing => "time is not after the previous sample's",
            Self::TwoMotorsOn => "more than one motor is running",
            Self::MissingVoltage => "no plausible supply voltage",
            Self::SampleLimit => "sample counter is full",
        })
    }
}

impl core::error::Error for Rejection {}

/// Why no model could be fitted, or why a sample broke the procedure.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum FitError {
    /// Fewer than [`MotorFitConfig::min_baseline_samples`] motors-off samples
    /// before the first ramp.
    NoBaseline,
    /// Fewer than [`MotorFitConfig::min_baseline_samples`] motors-off samples
    /// after the last ramp, and the config requires them.
    NoEndBaseline,
    /// Motor `motor` (1-based) never ran alone.
    NeverRamped {
        /// Motor number, 1-based.
        motor: u8,
    },
    /// Motor `motor` has fewer than [`MotorFitConfig::min_samples`] samples.
    TooFewSamples {
        /// Motor number, 1-based.
        motor: u8,
        /// Samples it has.
        samples: u32,
    },
    /// Motor `motor`'s commands span less than [`MotorFitConfig::min_span`].
    SpanTooNarrow {
        /// Motor number, 1-based.
        motor: u8,
        /// Its span, dimensionless.
        span: f32,
    },
    /// Motor `motor`'s normal equations are too ill-conditioned to solve
    /// (a stuck or barely moving command).
    IllConditioned {
        /// Motor number, 1-based.
        motor: u8,
        /// Condition number of the equilibrated normal matrix (infinite when singular).
        condition: f32,
    },
    /// Motor `motor`'s solution is not finite or has a coefficient beyond
    /// [`crate::motor::MAX_COEFFICIENT_G`].
    BadSolution {
        /// Motor number, 1-based.
        motor: u8,
    },
}

impl core::fmt::Display for FitError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::NoBaseline => f.write_str("too few motors-off samples before the first ramp"),
            Self::NoEndBaseline => f.write_str("too few motors-off samples after the last ramp"),
            Self::NeverRamped { motor } => write!(f, "motor {motor} was never ramped alone"),
            Self::TooFewSamples { motor, samples } => {
                write!(f, "motor {motor} has only {samples} usable samples")
            }
            Self::SpanTooNarrow { motor, span } => {
                write!(f, "motor {motor} commands span only {span:.3}")
            }
            Self::IllConditioned { motor, condition } => write!(
                f,
                "motor {motor} ramp is ill-conditioned (condition number {condition:.3e})"
            ),
            Self::BadSolution { motor } => {
                write!(
                    f,
                    "motor {motor} fit gave non-finite or absurd coefficients"
                )
            }
        }
    }
}

impl core::error::Error for FitError {}

/// Fit statistics of one motor on one body axis.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AxisFit {
    /// `[a, b, c]` of `a u^3 + b u^2 + c u`, gauss.
    pub coeffs: [f32; 3],
    /// RMS of the fit residual, gauss (includes the sensor noise).
    pub residual_rms_g: f32,
    /// Coefficient of determination, dimensionless (0 when the axis sees
    /// no variation at all).
    pub r_squared: f32,
    /// Interference at full command, `a + b + c`, gauss.
    pub full_command_g: f32,
    /// The same, in percent of the start baseline's field magnitude.
    pub full_command_percent: f32,
}

/// Fit statistics of one motor.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MotorFitStats {
    /// Samples used.
    pub samples: u32,
    /// Largest minus smallest (voltage-scaled) command used, dimensionless.
    pub span: f32,
    /// Condition number of the equilibrated normal matrix.
    pub condition: f32,
    /// Per body axis x, y, z.
    pub axes: [AxisFit; 3],
    /// Magnitude of the full-command interference vector, gauss.
    pub full_command_g: f32,
}

/// The result of a fit.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct MotorFitReport<const N: usize> {
    /// The fitted model, ready for [`MotorModel::interference`].
    pub model: MotorModel<N>,
    /// Per motor, in mixer order.
    pub motors: [MotorFitStats; N],
    /// Mean field of the start baseline, body FRD, gauss.
    pub baseline_g: Vec3,
    /// Linear drift of the baseline, gauss/s; `None` without an end baseline.
    pub drift_g_per_s: Option<Vec3>,
}

/// Progress counters, for a ground-station display or a log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FitProgress<const N: usize> {
    /// Start-baseline samples.
    pub start_baseline: u32,
    /// Samples of the current trailing (end) baseline.
    pub end_baseline: u32,
    /// Samples accumulated per motor.
    pub motor_samples: [u32; N],
    /// Samples rejected so far.
    pub rejected: u32,
}

/// A compensated (Kahan) running sum.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct KSum {
    sum: f32,
    carry: f32,
}

impl KSum {
    #[inline]
    fn add(&mut self, x: f32) {
        let y = x - self.carry;
        let t = self.sum + y;
        self.carry = (t - self.sum) - y;
        self.sum = t;
    }

    #[inline]
    fn get(&self) -> f32 {
        self.sum
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct KVec {
    c: [KSum; 3],
}

impl KVec {
    #[inline]
    fn add(&mut self, v: Vec3) {
        for (c, x) in self.c.iter_mut().zip(v.to_array()) {
            c.add(x);
        }
    }

    #[inline]
    fn get(&self) -> Vec3 {
        let [x, y, z] = self.c;
        Vec3::new(x.get(), y.get(), z.get())
    }
}

/// Sums of one motors-off stretch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Baseline {
    n: u32,
    /// Sum of the field minus the origin field, gauss.
    field: KVec,
    /// Sum of the time since the first sample, s.
    time: KSum,
    /// Sum of the voltages, V, and how many samples had one.
    volts: KSum,
    n_volts: u32,
}

impl Baseline {
    fn add(&mut self, field: Vec3, tau: f32, supply_v: Option<f32>) {
        self.n += 1;
        self.field.add(field);
        self.time.add(tau);
        if let Some(v) =
            supply_v.filter(|v| v.is_finite() && *v > 0.0 && *v <= MAX_REFERENCE_VOLTAGE_V)
        {
            self.volts.add(v);
            self.n_volts += 1;
        }
    }

    /// `(mean field, mean time)`; `None` when empty.
    fn mean(&self) -> Option<(Vec3, f32)> {
        if self.n == 0 {
            return None;
        }
        let inv = 1.0 / self.n as f32;
        Some((self.field.get() * inv, self.time.get() * inv))
    }
}

/// Normal-equation moments of one motor (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
struct MotorSums {
    n: u32,
    v_min: f32,
    v_max: f32,
    /// Sums of `v^2 ..= v^6`: the five distinct entries of `G`.
    powers: [KSum; 5],
    /// `sum phi_i s g_axis`, indexed `[axis][i]`.
    phi_g: [[KSum; 3]; 3],
    /// `sum phi_i s tau`.
    phi_tau: [KSum; 3],
    /// `sum s^2 g^2`, `sum s^2 tau g`, `sum s g` per axis.
    gg: KVec,
    tau_g: KVec,
    g: KVec,
    /// `sum s tau`, `sum s^2 tau^2`.
    tau: KSum,
    tau_tau: KSum,
}

impl Default for MotorSums {
    fn default() -> Self {
        Self {
            n: 0,
            v_min: f32::INFINITY,
            v_max: f32::NEG_INFINITY,
            powers: Default::default(),
            phi_g: Default::default(),
            phi_tau: Default::default(),
            gg: KVec::default(),
            tau_g: KVec::default(),
            g: KVec::default(),
            tau: KSum::default(),
            tau_tau: KSum::default(),
        }
    }
}

impl MotorSums {
    /// Adds one sample: scaled command `v = u s`, field relative to the start
    /// baseline `g`, time relative to the start baseline `tau`, ratio `s`.
    fn add(&mut self, v: f32, g: Vec3, tau: f32, s: f32) {
        self.n += 1;
        self.v_min = self.v_min.min(v);
        self.v_max = self.v_max.max(v);
        let v2 = v * v;
        let v3 = v2 * v;
        let mut p = v2;
        for sum in &mut self.powers {
            sum.add(p);
            p *= v;
        }
        let phi = [v3, v2, v];
        let sg = g * s;
        for (row, sg_axis) in self.phi_g.iter_mut().zip(sg.to_array()) {
            for (sum, phi_i) in row.iter_mut().zip(phi) {
                sum.add(phi_i * sg_axis);
            }
        }
        for (sum, phi_i) in self.phi_tau.iter_mut().zip(phi) {
            sum.add(phi_i * s * tau);
        }
        self.gg
            .add(Vec3::new(sg.x * sg.x, sg.y * sg.y, sg.z * sg.z));
        self.tau_g.add(sg * (s * tau));
        self.g.add(sg);
        self.tau.add(s * tau);
        self.tau_tau.add(s * tau * s * tau);
    }

    fn span(&self) -> f32 {
        if self.n == 0 {
            0.0
        } else {
            self.v_max - self.v_min
        }
    }
}

/// Equilibrated condition number of a symmetric positive semi-definite
/// 3x3 matrix, with the scaling `D = sqrt(diag G)`; `None` if a diagonal
/// entry is not positive.
fn equilibrate(g: &Matrix3<f32>) -> Option<(Matrix3<f32>, Vector3<f32>)> {
    let d = Vector3::new(g[(0, 0)], g[(1, 1)], g[(2, 2)]);
    if d.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return None;
    }
    let inv = d.map(|x| 1.0 / math::sqrt(x));
    let scaled = Matrix3::from_fn(|i, j| g[(i, j)] * inv[i] * inv[j]);
    Some((scaled, inv))
}

/// Condition number (largest over smallest eigenvalue) of a symmetric
/// positive semi-definite 3x3 matrix; infinite when singular or not finite.
///
/// The eigenvalues come in closed form (the trigonometric solution of the
/// characteristic cubic) rather than from nalgebra's SVD, whose iteration
/// carries panic paths that firmware must not link.
fn condition_number(m: &Matrix3<f32>) -> f32 {
    let (lo, hi) = symmetric_eigen_range(m);
    if lo > 0.0 && hi.is_finite() {
        hi / lo
    } else {
        f32::INFINITY
    }
}

/// Smallest and largest eigenvalue of the symmetric part of `m`.
///
/// The largest from the trigonometric solution; the other two from the
/// quadratic left after dividing it out, the smaller as `det / (hi mid)` so
/// that no cancellation eats it (at a condition number of 1e4 it is 1e-4 of
/// the others). libm throughout, whatever `fast-math` says: the fit runs once,
/// and an approximate square root would swamp the small eigenvalue.
// `max`/`min` rather than `clamp`: `f32::clamp` links a panic path.
#[allow(clippy::manual_clamp)]
fn symmetric_eigen_range(m: &Matrix3<f32>) -> (f32, f32) {
    let a = |i: usize, j: usize| 0.5 * (m[(i, j)] + m[(j, i)]);
    let off = a(0, 1) * a(0, 1) + a(0, 2) * a(0, 2) + a(1, 2) * a(1, 2);
    let trace = a(0, 0) + a(1, 1) + a(2, 2);
    let q = trace / 3.0;
    let (d0, d1, d2) = (a(0, 0) - q, a(1, 1) - q, a(2, 2) - q);
    let p2 = d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * off;
    if p2.is_nan() || p2 <= 0.0 {
        // A multiple of the identity (or not finite).
        return (q, q);
    }
    let p = libm::sqrtf(p2 / 6.0);
    let det3 = |b: &dyn Fn(usize, usize) -> f32| {
        b(0, 0) * (b(1, 1) * b(2, 2) - b(1, 2) * b(1, 2))
            - b(0, 1) * (b(0, 1) * b(2, 2) - b(1, 2) * b(0, 2))
            + b(0, 2) * (b(0, 1) * b(1, 2) - b(1, 1) * b(0, 2))
    };
    // det((A - q I) / p) / 2, in [-1, 1] up to rounding.
    let shifted = |i: usize, j: usize| (a(i, j) - if i == j { q } else { 0.0 }) / p;
    let r = (0.5 * det3(&shifted)).max(-1.0).min(1.0);
    let hi = q + 2.0 * p * libm::cosf(libm::acosf(r) / 3.0);
    let det = det3(&a);
    if hi.is_nan() || hi <= 0.0 || det.is_nan() || det <= 0.0 {
        return (det.min(0.0), hi);
    }
    let t = trace - hi;
    let disc = (t * t - 4.0 * det / hi).max(0.0);
    let mid = 0.5 * (t + libm::sqrtf(disc));
    let lo = if mid > 0.0 { det / (hi * mid) } else { 0.0 };
    (lo, hi)
}

/// The streaming ramp fit. See the module docs.
#[derive(Clone, Debug, PartialEq)]
pub struct MotorFit<const N: usize> {
    config: MotorFitConfig,
    /// Time and field of the first accepted sample: the origins of the sums.
    origin: Option<(u64, Vec3)>,
    last_time_us: Option<u64>,
    last_commands: [f32; N],
    settle_until_us: u64,
    start: Baseline,
    /// Start baseline frozen when the first motor ran: `(mean field
    /// relative to the origin, mean time since the origin, V_ref)`.
    frozen: Option<(Vec3, f32, Option<f32>)>,
    trailing: Baseline,
    motors: [MotorSums; N],
    rejected: u32,
}

impl<const N: usize> MotorFit<N> {
    /// A fit with this config, or the first parameter out of range.
    pub fn new(config: MotorFitConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self::empty(config))
    }

    /// A fit with no samples, for a config already validated.
    fn empty(config: MotorFitConfig) -> Self {
        Self {
            config,
            origin: None,
            last_time_us: None,
            last_commands: [0.0; N],
            settle_until_us: 0,
            start: Baseline::default(),
            frozen: None,
            trailing: Baseline::default(),
            motors: [MotorSums::default(); N],
            rejected: 0,
        }
    }

    /// The config in use.
    pub fn config(&self) -> &MotorFitConfig {
        &self.config
    }

    /// Forgets every sample (to restart the procedure).
    pub fn reset(&mut self) {
        *self = Self::empty(self.config);
    }

    /// Counters of what has been accumulated.
    pub fn progress(&self) -> FitProgress<N> {
        let mut motor_samples = [0; N];
        for (out, m) in motor_samples.iter_mut().zip(self.motors.iter()) {
            *out = m.n;
        }
        FitProgress {
            start_baseline: self.start.n,
            end_baseline: self.trailing.n,
            motor_samples,
            rejected: self.rejected,
        }
    }

    fn reject(&mut self, why: Rejection) -> Result<SampleUse, FitError> {
        self.rejected = self.rejected.saturating_add(1);
        Ok(SampleUse::Rejected(why))
    }

    /// Feeds one tick: time, µs (monotonic); raw body-frame field, gauss;
    /// normalised motor commands; supply voltage, V, if measured.
    ///
    /// Returns what was done with the sample (see [`SampleUse`]). The only
    /// error is [`FitError::NoBaseline`], when a motor runs alone before the
    /// start baseline has [`MotorFitConfig::min_baseline_samples`] samples;
    /// the fit is then left unchanged and the start baseline can continue.
    pub fn push(
        &mut self,
        time_us: u64,
        field_g: Vec3,
        commands: &[f32; N],
        supply_v: Option<f32>,
    ) -> Result<SampleUse, FitError> {
        if self.last_time_us.is_some_and(|last| time_us <= last) {
            return self.reject(Rejection::TimeNotIncreasing);
        }
        if !field_g.is_finite() || commands.iter().any(|u| !u.is_finite()) {
            return self.reject(Rejection::NonFinite);
        }
        if field_g.to_array().iter().any(|c| c.abs() > MAX_FIELD_G) {
            return self.reject(Rejection::FieldOutOfRange);
        }

        let idle = self.config.idle_command;
        let mut running = None;
        let mut n_running = 0usize;
        for (k, &u) in commands.iter().enumerate() {
            if u > idle {
                n_running += 1;
                running = Some((k, u.clamp(0.0, 1.0)));
            }
        }
        if n_running == 0 {
            // A lone motor below the idle command is still the only current
            // source: its samples belong to its ramp, not to a baseline.
            let mut nonzero = commands.iter().enumerate().filter(|&(_, &u)| u > 0.0);
            if let (Some((k, &u)), None) = (nonzero.next(), nonzero.next()) {
                n_running = 1;
                running = Some((k, u.min(1.0)));
            }
        }
        if n_running == 1
            && self.frozen.is_none()
            && self.start.n < self.config.min_baseline_samples
        {
            return Err(FitError::NoBaseline);
        }

        // The sample is well formed: track command steps, whatever it is used for.
        let (origin_us, origin_field) = *self.origin.get_or_insert((time_us, field_g));
        let step = commands
            .iter()
            .zip(self.last_commands.iter())
            .any(|(u, last)| {
                (u.clamp(0.0, 1.0) - last.clamp(0.0, 1.0)).abs() > self.config.step_command
            });
        if step && self.last_time_us.is_some() {
            let settle_us = (self.config.settle_s * 1.0e6) as u64;
            self.settle_until_us = time_us.saturating_add(settle_us);
        }
        self.last_commands = *commands;
        self.last_time_us = Some(time_us);

        if n_running > 1 {
            return self.reject(Rejection::TwoMotorsOn);
        }
        if time_us < self.settle_until_us {
            return Ok(SampleUse::Settling);
        }
        let since_origin_s = time_us.saturating_sub(origin_us) as f32 * 1.0e-6;
        let rel_field = field_g - origin_field;

        let Some((k, u)) = running else {
            return match self.frozen {
                None => {
                    if self.start.n == u32::MAX {
                        return self.reject(Rejection::SampleLimit);
                    }
                    self.start.add(rel_field, since_origin_s, supply_v);
                    Ok(SampleUse::StartBaseline)
                }
                Some((b_s, t_s, _)) => {
                    if self.trailing.n == u32::MAX {
                        return self.reject(Rejection::SampleLimit);
                    }
                    self.trailing
                        .add(rel_field - b_s, since_origin_s - t_s, None);
                    Ok(SampleUse::TrailingBaseline)
                }
            };
        };

        let (b_s, t_s, v_ref) = match self.frozen {
            Some(f) => f,
            None => {
                let (b, t) = self.start.mean().unwrap_or((Vec3::ZERO, 0.0));
                let v_ref = (self.start.n_volts == self.start.n && self.start.n > 0)
                    .then(|| self.start.volts.get() / self.start.n_volts as f32);
                let f = (b, t, v_ref);
                self.frozen = Some(f);
                f
            }
        };
        let s = match v_ref {
            None => 1.0,
            Some(_) => match voltage_ratio(v_ref, supply_v) {
                Some(s) => s,
                None => return self.reject(Rejection::MissingVoltage),
            },
        };
        let Some(sums) = self.motors.get_mut(k) else {
            return self.reject(Rejection::SampleLimit);
        };
        if sums.n == u32::MAX {
            return self.reject(Rejection::SampleLimit);
        }
        // Any motors-off stretch before this sample was a pause, not the end.
        self.trailing = Baseline::default();
        sums.add((u * s).min(1.0), rel_field - b_s, since_origin_s - t_s, s);
        Ok(SampleUse::Motor {
            motor: motor_number(k),
        })
    }

    /// Fits every motor from what has been pushed so far. Does not change
    /// the fit, so it can be called again after more samples.
    pub fn solve(&self) -> Result<MotorFitReport<N>, FitError> {
        let min_base = self.config.min_baseline_samples;
        let (b_s, _, v_ref) = match self.frozen {
            Some(f) => f,
            None => {
                if self.start.n < min_base {
                    return Err(FitError::NoBaseline);
                }
                return Err(FitError::NeverRamped { motor: 1 });
            }
        };
        let origin_field = self.origin.map_or(Vec3::ZERO, |(_, f)| f);
        let baseline_g = origin_field + b_s;

        let drift = match self.trailing.mean() {
            Some((g_e, tau_e)) if self.trailing.n >= min_base && tau_e > 1.0e-3 => {
                Some(g_e * (1.0 / tau_e))
            }
            _ => None,
        };
        if drift.is_none() && self.config.require_end_baseline {
            return Err(FitError::NoEndBaseline);
        }
        let d = drift.unwrap_or(Vec3::ZERO);
        let baseline_norm = baseline_g.norm();

        let mut model = MotorModel::<N>::zero();
        model.reference_voltage_v = v_ref;
        let mut stats = [MotorFitStats::default(); N];
        for (k, ((sums, coeffs), st)) in self
            .motors
            .iter()
            .zip(model.coeffs.iter_mut())
            .zip(stats.iter_mut())
            .enumerate()
        {
            *st = self.solve_motor(k, sums, d, baseline_norm, coeffs)?;
        }
        Ok(MotorFitReport {
            model,
            motors: stats,
            baseline_g,
            drift_g_per_s: drift,
        })
    }

    fn solve_motor(
        &self,
        k: usize,
        m: &MotorSums,
        d: Vec3,
        baseline_norm: f32,
        coeffs: &mut [[f32; 3]; 3],
    ) -> Result<MotorFitStats, FitError> {
        let motor = motor_number(k);
        if m.n == 0 {
            return Err(FitError::NeverRamped { motor });
        }
        if m.n < self.config.min_samples {
            return Err(FitError::TooFewSamples {
                motor,
                samples: m.n,
            });
        }
        let span = m.span();
        if span < self.config.min_span {
            return Err(FitError::SpanTooNarrow { motor, span });
        }
        let [p2, p3, p4, p5, p6] = m.powers.map(|s| s.get());
        #[rustfmt::skip]
        let g = Matrix3::new(
            p6, p5, p4,
            p5, p4, p3,
            p4, p3, p2,
        );
        let ill = |condition| FitError::IllConditioned { motor, condition };
        let (scaled, inv_d) = equilibrate(&g).ok_or(ill(f32::INFINITY))?;
        let condition = condition_number(&scaled);
        if condition.is_nan() || condition > self.config.max_condition {
            return Err(ill(condition));
        }
        let chol = Cholesky::new(scaled).ok_or(ill(condition))?;

        let n = m.n as f32;
        let phi_tau = Vector3::new(m.phi_tau[0].get(), m.phi_tau[1].get(), m.phi_tau[2].get());
        let d = d.to_array();
        let (gg, tau_g, sum_g) = (
            m.gg.get().to_array(),
            m.tau_g.get().to_array(),
            m.g.get().to_array(),
        );
        let mut axes = [AxisFit::default(); 3];
        for (axis, (fit, out)) in axes.iter_mut().zip(coeffs.iter_mut()).enumerate() {
            let row = m.phi_g.get(axis).copied().unwrap_or_default();
            let dj = d.get(axis).copied().unwrap_or(0.0);
            let r = Vector3::new(row[0].get(), row[1].get(), row[2].get()) - phi_tau * dj;
            let z = chol.solve(&r.component_mul(&inv_d));
            let beta = z.component_mul(&inv_d);
            if beta
                .iter()
                .any(|b| !(b.is_finite() && b.abs() <= crate::motor::MAX_COEFFICIENT_G))
            {
                return Err(FitError::BadSolution { motor });
            }
            let gg_j = gg.get(axis).copied().unwrap_or(0.0);
            let tau_g_j = tau_g.get(axis).copied().unwrap_or(0.0);
            let g_j = sum_g.get(axis).copied().unwrap_or(0.0);
            let sum_y2 = gg_j - 2.0 * dj * tau_g_j + dj * dj * m.tau_tau.get();
            let sum_y = g_j - dj * m.tau.get();
            let ss_res = (sum_y2 - beta.dot(&r)).max(0.0);
            let ss_tot = sum_y2 - sum_y * sum_y / n;
            let r_squared = if ss_tot > 0.0 {
                (1.0 - ss_res / ss_tot).clamp(0.0, 1.0)
            } else {
                0.0
            };
            *out = [beta[0], beta[1], beta[2]];
            let full = beta[0] + beta[1] + beta[2];
            *fit = AxisFit {
                coeffs: *out,
                residual_rms_g: math::sqrt(ss_res / n),
                r_squared,
                full_command_g: full,
                full_command_percent: percent(full.abs(), baseline_norm),
            };
        }
        let full = Vec3::new(
            axes[0].full_command_g,
            axes[1].full_command_g,
            axes[2].full_command_g,
        );
        Ok(MotorFitStats {
            samples: m.n,
            span,
            condition,
            axes,
            full_command_g: full.norm(),
        })
    }
}

/// `100 x / of`, or 0 when `of` is zero (a dead sensor reads no baseline).
fn percent(x: f32, of: f32) -> f32 {
    if of > f32::MIN_POSITIVE {
        100.0 * x / of
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    /// A small deterministic generator (xorshift64*), for seeded noise.
    struct Rng(u64);
    impl Rng {
        fn next_f32(&mut self) -> f32 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let r = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
            (r >> 40) as f32 / (1u64 << 24) as f32
        }
        /// Roughly normal, unit variance (sum of 12 uniforms).
        fn gauss(&mut self) -> f32 {
            (0..12).map(|_| self.next_f32()).sum::<f32>() - 6.0
        }
    }

    const TRUE: [[[f32; 3]; 3]; 2] = [
        [
            [0.02, 0.03, -0.004],
            [-0.01, -0.02, 0.002],
            [0.015, 0.01, 0.0],
        ],
        [[-0.03, 0.0, 0.01], [0.0, 0.025, 0.0], [0.01, -0.02, 0.004]],
    ];

    const BASE: Vec3 = Vec3::new(0.21, -0.05, 0.43);

    /// Commands of a two-motor ramp at 100 Hz: baseline, motor 1 up and
    /// down, pause, motor 2 up and down, and (if `end`) a final baseline.
    fn ramp_commands(end: bool) -> std::vec::Vec<[f32; 2]> {
        let tri = |i: usize, n: usize| 1.0 - (2.0 * i as f32 / n as f32 - 1.0).abs();
        let mut c = std::vec![[0.0, 0.0]; 300];
        c.extend((0..2000).map(|i| [tri(i, 2000), 0.0]));
        c.extend(std::iter::repeat_n([0.0, 0.0], 200));
        c.extend((0..2000).map(|i| [0.0, tri(i, 2000)]));
        if end {
            c.extend(std::iter::repeat_n([0.0, 0.0], 300));
        }
        c
    }

    /// Pushes that ramp with the `TRUE` model, noise `sigma` gauss and a
    /// drift of `drift` gauss/s on every axis.
    fn ramp(fit: &mut MotorFit<2>, sigma: f32, drift: f32, end: bool, seed: u64) {
        let model = MotorModel::<2> {
            coeffs: TRUE,
            reference_voltage_v: None,
        };
        let mut rng = Rng(seed);
        for (i, cmd) in ramp_commands(end).iter().enumerate() {
            let t = i as f32 * 0.01;
            let noise = Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()) * sigma;
            let f = BASE
                + model.interference(cmd, None).unwrap().field_g
                + Vec3::new(1.0, 1.0, 1.0) * (drift * t)
                + noise;
            fit.push(i as u64 * 10_000, f, cmd, None).unwrap();
        }
    }

    /// Largest error of motor `k`'s fitted field against the truth over [0, 1], gauss.
    fn max_error(model: &MotorModel<2>, k: usize) -> f32 {
        let truth = MotorModel::<1> {
            coeffs: [TRUE[k]],
            reference_voltage_v: None,
        };
        let fitted = MotorModel::<1> {
            coeffs: [model.coeffs[k]],
            reference_voltage_v: None,
        };
        (0..=20)
            .map(|i| {
                let u = i as f32 / 20.0;
                (fitted.interference(&[u], None).unwrap().field_g
                    - truth.interference(&[u], None).unwrap().field_g)
                    .norm()
            })
            .fold(0.0, f32::max)
    }

    #[test]
    fn exact_cubic_is_recovered() {
        let mut fit = MotorFit::<2>::new(MotorFitConfig::default()).unwrap();
        ramp(&mut fit, 0.0, 0.0, true, 1);
        let r = fit.solve().unwrap();
        for (k, motor) in TRUE.iter().enumerate() {
            for (axis, row) in motor.iter().enumerate() {
                let scale = row.iter().fold(0.0f32, |m, c| m.max(c.abs()));
                for (i, &c) in row.iter().enumerate() {
                    let got = r.model.coeffs[k][axis][i];
                    std::println!("{k} {axis} {i}: {got} vs {c}");
                    assert!(
                        (got - c).abs() <= 0.01 * scale,
                        "{k} {axis} {i}: {got} vs {c}"
                    );
                }
                assert!(r.motors[k].axes[axis].residual_rms_g < 1e-4);
            }
            assert!(r.motors[k].span > 0.95 && r.motors[k].span <= 1.0);
            assert!(max_error(&r.model, k) < 1e-4);
        }
        assert!(r.drift_g_per_s.unwrap().norm() < 1e-5);
        assert!((r.baseline_g - BASE).norm() < 1e-5);
    }

    #[test]
    fn drift_known_only_at_the_end_is_removed() {
        // 0.1 mG/s: 4.8 mG over the ramp, more than the interference of a weak axis.
        let drift = 1.0e-4;
        let mut fit = MotorFit::<2>::new(MotorFitConfig::default()).unwrap();
        ramp(&mut fit, 0.003, drift, true, 7);
        let r = fit.solve().unwrap();
        let d = r.drift_g_per_s.unwrap();
        // Two 300-sample baselines 45 s apart with 3 mG noise: the drift's
        // standard error is 3 mG * sqrt(2 / 300) / 45 s = 5.4e-6 G/s; 4 sigma.
        for c in d.to_array() {
            assert!((c - drift).abs() < 2.2e-5, "{d:?}");
        }
        for k in 0..2 {
            let e = max_error(&r.model, k);
            // The cubic's standard error at full command is about 0.35 mG
            // (2000 samples, 3 mG noise, three axes); over 40 seeds the
            // largest error over [0, 1] stays under 1 mG.
            assert!(e < 1.5e-3, "motor {k}: {e}");
            for a in r.motors[k].axes {
                // What is left is the sensor noise.
                assert!(
                    a.residual_rms_g > 0.0025 && a.residual_rms_g < 0.0035,
                    "{a:?}"
                );
            }
        }
        // Motor 1, axis x: 0.046 G at full command.
        let full = r.motors[0].axes[0];
        assert!((full.full_command_g - 0.046).abs() < 0.002, "{full:?}");
        let pct = 0.046 / BASE.norm() * 100.0;
        assert!((full.full_command_percent - pct).abs() < 0.5, "{full:?}");
        assert!(full.r_squared > 0.95 && full.r_squared <= 1.0, "{full:?}");

        // Without the end baseline the drift goes into motor 2's coefficients.
        let cfg = MotorFitConfig {
            require_end_baseline: false,
            ..MotorFitConfig::default()
        };
        let mut no_end = MotorFit::<2>::new(cfg).unwrap();
        ramp(&mut no_end, 0.003, drift, false, 7);
        let r = no_end.solve().unwrap();
        assert_eq!(r.drift_g_per_s, None);
        let e = max_error(&r.model, 1);
        std::println!("drift uncorrected, motor 2: max error {e}");
        assert!(e > 2.0e-3, "{e}");
    }

    #[test]
    fn voltage_aware_fit_recovers_the_reference_model() {
        let truth = MotorModel::<2> {
            coeffs: TRUE,
            reference_voltage_v: Some(24.0),
        };
        let mut fit = MotorFit::<2>::new(MotorFitConfig::default()).unwrap();
        let cmds = ramp_commands(true);
        // The baseline reads 24 V, then the pack sags to 20 V (s = 0.83).
        let n = cmds.len() as f32;
        let volts = |i: usize| {
            if i <= 300 {
                24.0
            } else {
                24.0 - 4.0 * i as f32 / n
            }
        };
        let mut missing = 0;
        for (i, cmd) in cmds.iter().enumerate() {
            let v = volts(i);
            let f = BASE + truth.interference(cmd, Some(v)).unwrap().field_g;
            let t = i as u64 * 10_000;
            let used = fit.push(t, f, cmd, Some(v)).unwrap();
            assert!(!matches!(used, SampleUse::Rejected(_)), "{i}: {used:?}");
            // A motor sample without voltage cannot be used.
            if i % 500 == 250 && cmd.iter().any(|&u| u > 0.1) {
                assert_eq!(
                    fit.push(t + 1, f, cmd, None),
                    Ok(SampleUse::Rejected(Rejection::MissingVoltage))
                );
                missing += 1;
            }
        }
        assert!(missing > 4);
        let r = fit.solve().unwrap();
        assert_eq!(r.model.reference_voltage_v, Some(24.0));
        for k in 0..2 {
            assert!(max_error(&r.model, k) < 1e-4, "motor {k}");
        }
        // The same data fitted as the paper does (no voltages) is biased.
        let mut paper = MotorFit::<2>::new(MotorFitConfig::default()).unwrap();
        for (i, cmd) in cmds.iter().enumerate() {
            let v = volts(i);
            let f = BASE + truth.interference(cmd, Some(v)).unwrap().field_g;
            paper.push(i as u64 * 10_000, f, cmd, None).unwrap();
        }
        let p = paper.solve().unwrap();
        assert_eq!(p.model.reference_voltage_v, None);
        assert!(max_error(&p.model, 1) > 3e-3, "{}", max_error(&p.model, 1));
    }

    #[test]
    fn uniform_ramp_condition_number() {
        let mut p = [0.0f32; 5];
        for i in 0..=1000 {
            let u = i as f32 / 1000.0;
            for (j, s) in p.iter_mut().enumerate() {
                *s += libm::powf(u, (j + 2) as f32);
            }
        }
        let [p2, p3, p4, p5, p6] = p;
        let g = Matrix3::new(p6, p5, p4, p5, p4, p3, p4, p3, p2);
        let (s, _) = equilibrate(&g).unwrap();
        let c = condition_number(&s);
        assert!(c > 2.0e3 && c < 3.0e3, "{c}");
        let def = MotorFitConfig::default().max_condition;
        assert!(def > 5.0 * c && def < 20.0 * c);
    }

    #[test]
    fn bad_samples_are_rejected_without_changing_the_fit() {
        let mut fit = MotorFit::<2>::new(MotorFitConfig::default()).unwrap();
        let f = Vec3::new(0.2, 0.0, 0.4);
        assert_eq!(
            fit.push(1000, f, &[0.0, 0.0], None),
            Ok(SampleUse::StartBaseline)
        );
        let before = fit.clone();
        let cases: [(u64, Vec3, [f32; 2], Rejection); 5] = [
            (1000, f, [0.0, 0.0], Rejection::TimeNotIncreasing),
            (900, f, [0.0, 0.0], Rejection::TimeNotIncreasing),
            (
                2000,
                Vec3::new(f32::NAN, 0.0, 0.0),
                [0.0, 0.0],
                Rejection::NonFinite,
            ),
            (2000, f, [f32::INFINITY, 0.0], Rejection::NonFinite),
            (
                2000,
                Vec3::new(0.0, 40.0, 0.0),
                [0.0, 0.0],
                Rejection::FieldOutOfRange,
            ),
        ];
        for (t, field, cmd, why) in cases {
            assert_eq!(fit.push(t, field, &cmd, None), Ok(SampleUse::Rejected(why)));
        }
        assert_eq!(fit.progress().rejected, 5);
        let mut cleared = fit.clone();
        cleared.rejected = 0;
        assert_eq!(cleared, before);
        // Two motors on.
        assert_eq!(
            fit.push(3000, f, &[0.5, 0.5], None),
            Ok(SampleUse::Rejected(Rejection::TwoMotorsOn))
        );
        // A motor before the baseline is long enough: an error, fit unchanged.
        let before = fit.clone();
        assert_eq!(
            fit.push(4000, f, &[0.5, 0.0], None),
            Err(FitError::NoBaseline)
        );
        assert_eq!(fit, before);
        assert_eq!(fit.solve(), Err(FitError::NoBaseline));
    }

    #[test]
    fn settling_skips_samples_after_a_step() {
        let mut fit = MotorFit::<1>::new(MotorFitConfig::default()).unwrap();
        let f = Vec3::new(0.2, 0.0, 0.4);
        let mut t = 0u64;
        for _ in 0..100 {
            assert_eq!(fit.push(t, f, &[0.0], None), Ok(SampleUse::StartBaseline));
            t += 10_000;
        }
        // Step to 0.5: 0.3 s of settling at 100 Hz is 30 samples.
        let mut settling = 0;
        for _ in 0..100 {
            match fit.push(t, f, &[0.5], None).unwrap() {
                SampleUse::Settling => settling += 1,
                SampleUse::Motor { motor: 1 } => {}
                other => panic!("{other:?}"),
            }
            t += 10_000;
        }
        assert_eq!(settling, 30);
        assert_eq!(fit.progress().motor_samples, [70]);
    }

    #[test]
    fn bad_ramps_give_typed_errors() {
        let cfg = MotorFitConfig::default();
        let f = Vec3::new(0.2, 0.0, 0.4);
        let run = |cmd: &dyn Fn(usize) -> [f32; 2], n: usize| {
            let mut fit = MotorFit::<2>::new(cfg).unwrap();
            let mut t = 0u64;
            for _ in 0..100 {
                fit.push(t, f, &[0.0, 0.0], None).unwrap();
                t += 10_000;
            }
            for i in 0..n {
                fit.push(t, f, &cmd(i), None).unwrap();
                t += 10_000;
            }
            for _ in 0..100 {
                fit.push(t, f, &[0.0, 0.0], None).unwrap();
                t += 10_000;
            }
            fit.solve()
        };
        let ramp = |i: usize| (i % 1000) as f32 / 1000.0;
        // Motor 2 never runs.
        assert_eq!(
            run(&|i| [ramp(i), 0.0], 1000),
            Err(FitError::NeverRamped { motor: 2 })
        );
        // Motor 2 stuck at one command.
        let stuck = run(
            &|i| if i < 1000 { [ramp(i), 0.0] } else { [0.0, 0.6] },
            2000,
        );
        assert!(
            matches!(stuck, Err(FitError::SpanTooNarrow { motor: 2, .. })),
            "{stuck:?}"
        );
        // Motor 2 ramped only a little.
        let short = run(
            &|i| {
                if i < 1000 {
                    [ramp(i), 0.0]
                } else {
                    [0.0, 0.1 + 0.2 * ramp(i)]
                }
            },
            2000,
        );
        assert!(
            matches!(short, Err(FitError::SpanTooNarrow { motor: 2, .. })),
            "{short:?}"
        );
        // Motor 2 too briefly.
        let brief = run(
            &|i| {
                if i < 1000 {
                    [ramp(i), 0.0]
                } else {
                    [0.0, (i - 1000) as f32 / 100.0]
                }
            },
            1100,
        );
        assert!(
            matches!(brief, Err(FitError::TooFewSamples { motor: 2, .. })),
            "{brief:?}"
        );
        // Motor 2 jumps between two commands only: a wide span, singular equations.
        let two = run(
            &|i| {
                if i < 1000 {
                    [ramp(i), 0.0]
                } else if i < 1500 {
                    [0.0, 0.3]
                } else {
                    [0.0, 0.9]
                }
            },
            2000,
        );
        assert!(
            matches!(two, Err(FitError::IllConditioned { motor: 2, .. })),
            "{two:?}"
        );
    }

    #[test]
    fn no_end_baseline_is_an_error_by_default() {
        let f = Vec3::new(0.2, 0.0, 0.4);
        let run = |config: MotorFitConfig| {
            let mut fit = MotorFit::<1>::new(config).unwrap();
            let mut t = 0;
            for _ in 0..100 {
                fit.push(t, f, &[0.0], None).unwrap();
                t += 10_000;
            }
            for i in 0..1000 {
                fit.push(t, f, &[i as f32 / 1000.0], None).unwrap();
                t += 10_000;
            }
            fit.solve()
        };
        assert_eq!(run(MotorFitConfig::default()), Err(FitError::NoEndBaseline));
        let r = run(MotorFitConfig {
            require_end_baseline: false,
            ..MotorFitConfig::default()
        })
        .unwrap();
        assert_eq!(r.drift_g_per_s, None);
        assert!(r.motors[0].full_command_g < 1e-5);
    }

    #[test]
    fn config_is_validated() {
        let ok = MotorFitConfig::default();
        assert!(ok.validate().is_ok());
        let bad = [
            (
                MotorFitConfig {
                    idle_command: -0.1,
                    ..ok
                },
                "idle_command",
            ),
            (
                MotorFitConfig {
                    step_command: 0.0,
                    ..ok
                },
                "step_command",
            ),
            (
                MotorFitConfig {
                    settle_s: f32::NAN,
                    ..ok
                },
                "settle_s",
            ),
            (
                MotorFitConfig {
                    min_span: 1.5,
                    ..ok
                },
                "min_span",
            ),
            (
                MotorFitConfig {
                    min_samples: 3,
                    ..ok
                },
                "min_samples",
            ),
            (
                MotorFitConfig {
                    min_baseline_samples: 0,
                    ..ok
                },
                "min_baseline_samples",
            ),
            (
                MotorFitConfig {
                    max_condition: 1e9,
                    ..ok
                },
                "max_condition",
            ),
        ];
        for (cfg, name) in bad {
            assert_eq!(
                MotorFit::<2>::new(cfg).err().map(|e| e.parameter.name()),
                Some(name)
            );
        }
    }

    #[test]
    fn memory_is_a_fixed_struct_linear_in_the_motor_count() {
        use core::mem::size_of;
        let per_motor = size_of::<MotorFit<8>>() - size_of::<MotorFit<7>>();
        assert_eq!(
            size_of::<MotorFit<6>>() + 2 * per_motor,
            size_of::<MotorFit<8>>()
        );
        assert!(
            size_of::<MotorFit<6>>() <= 2048,
            "{}",
            size_of::<MotorFit<6>>()
        );
        std::println!(
            "MotorFit<6>: {} bytes, {} per motor",
            size_of::<MotorFit<6>>(),
            per_motor
        );
    }

    #[test]
    fn closed_form_eigenvalues_match_a_known_spectrum() {
        // Q diag(4, 2, 0.5) Q^T for a rotation Q: eigenvalues 4, 2, 0.5.
        let (c, s) = (0.6f32, 0.8f32);
        let q = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
        let d = Matrix3::from_diagonal(&Vector3::new(4.0, 2.0, 0.5));
        let m = q * d * q.transpose();
        let (lo, hi) = symmetric_eigen_range(&m);
        assert!(
            (lo - 0.5).abs() < 1e-5 && (hi - 4.0).abs() < 1e-5,
            "{lo} {hi}"
        );
        assert!((condition_number(&m) - 8.0).abs() < 1e-4);
        assert_eq!(condition_number(&Matrix3::zeros()), f32::INFINITY);
        assert_eq!(condition_number(&Matrix3::identity()), 1.0);
        let nan = Matrix3::from_element(f32::NAN);
        assert_eq!(condition_number(&nan), f32::INFINITY);
    }
}
