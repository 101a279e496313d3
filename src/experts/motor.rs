//! Per-motor interference model (paper eq. 8–9), with a battery-voltage extension.
//!
//! # The model
//!
//! Each motor's current flows through its ESC, its power leads and the motor
//! itself, and the magnetic field of that current reaches the compass. The
//! field is linear in the current and fixed in the body frame (the wiring does
//! not move), so motor `k` adds a body-frame field that depends only on its
//! command `u_k`. The paper (eq. 8) models each body axis with a cubic without
//! a constant term — the constant belongs to the hard iron, and a stopped
//! motor draws no current:
//!
//! ```text
//! b_k(u) = [ a_kx  b_kx  c_kx ]   [ u^3 ]
//!          [ a_ky  b_ky  c_ky ] . [ u^2 ]          (eq. 8)
//!          [ a_kz  b_kz  c_kz ]   [ u   ]
//! ```
//!
//! and the motors' fields add (eq. 9):
//!
//! ```text
//! b_Bd = sum_k b_k(u_k)                            (eq. 9)
//! ```
//!
//! The field is in gauss in body FRD (x forward, y right, z down), the same
//! frame and unit as the raw magnetometer after the board-to-body rotation;
//! `u` is the normalised command, 0 stopped (or the idle floor), 1 full. The
//! corrected field is `b_raw - b_Bd` (eq. 7: `b_B = b_BE + b_Bs + b_Bd + R^T b_Ns`).
//! Eq. 8 as printed is already in these terms; [`MotorModel::coeffs`]`[k][axis]`
//! stores the row `[a, b, c]` of motor `k + 1` for axis x, y, z. Evaluation is
//! by Horner's rule, `((a u + b) u + c) u`: three multiply-adds per axis.
//!
//! # Battery sag: the voltage extension
//!
//! The paper fits the field against the command alone, which holds while the
//! pack voltage is the one the ramp was recorded at. The field follows the
//! battery-side current `I_b` (power leads and ESC input, which dominate the
//! field at the compass). With `s = V / V_ref` the ratio of the supply voltage
//! to the ramp's, an ESC at command `u` applies the average voltage `u V =
//! (u s) V_ref` to its motor, so the motor runs as if commanded `u s` on the
//! reference pack and draws the same motor current `I_m(u s)`. The battery
//! current is the duty cycle times the motor current, `I_b = u I_m`, hence
//!
//! ```text
//! I_b(u, V) = u I_m(u s) = I_b,ref(u s) / s     =>     b_k(u, V) = b_k(u s) / s
//! ```
//!
//! At a sagging pack (`s < 1`) the same command gives less current, but the
//! same thrust needs a higher command (`u s` unchanged) and then draws `1 / s`
//! times the battery current: the paper's model, which sees only the higher
//! command, gets both effects wrong. The simulator's law is exactly this one
//! (`I = (u s)^p / s`); the acceptance tests measure what it recovers on a
//! flight with 10 % sag.
//!
//! When [`MotorModel::reference_voltage_v`] is set and the caller gives a
//! plausible supply voltage, that is what [`MotorModel::interference`]
//! evaluates (`u s` clamped to [0, 1], the range the model was fitted on). At
//! `V = V_ref` it is exactly eq. 8.
//!
//! A voltage that is NaN, infinite, zero or negative, or that makes `s` leave
//! [`MIN_VOLTAGE_RATIO`, `MAX_VOLTAGE_RATIO`] (a broken ADC reading rather
//! than a sagging pack), is ignored: the paper's model is evaluated instead and
//! [`Interference::voltage_scaled`] is `false`. Without a reference voltage
//! the model is always the paper's.
//!
//! # Robustness
//!
//! A command outside [0, 1] is clamped (the model was fitted on [0, 1] and a
//! cubic extrapolates wildly) and the clamp is reported in
//! [`Interference::clamped`]. A NaN or infinite command is an error naming
//! the motor. [`MotorModel::validate`] checks a model restored from storage;
//! [`MotorModel::interference`] never returns a non-finite field even for a
//! model that skipped validation.

use crate::frame::Vec3;
use crate::math;

/// Largest magnitude accepted for a single coefficient, gauss.
///
/// 16 G is the full scale of the widest-range magnetometers in use (for
/// example ±16 G); a fitted coefficient beyond it is a corrupted file or a
/// broken fit, not a motor.
pub const MAX_COEFFICIENT_G: f32 = 16.0;

/// Largest plausible reference voltage, V: a 24-cell pack at full charge is
/// about 101 V; 1000 V leaves room for any vehicle and still catches garbage.
pub const MAX_REFERENCE_VOLTAGE_V: f32 = 1000.0;

/// Smallest supply-to-reference voltage ratio the voltage extension accepts.
///
/// A lithium cell goes from 4.2 V to about 3.0 V under load (ratio 0.71);
/// below 0.5 the reading is a fault, not sag.
pub const MIN_VOLTAGE_RATIO: f32 = 0.5;

/// Largest supply-to-reference voltage ratio the voltage extension accepts
/// (a fresher pack than the ramp's, or a high-voltage cell chemistry, stays
/// well under 1.5).
pub const MAX_VOLTAGE_RATIO: f32 = 1.5;

/// The per-motor cubic model of eq. 8–9.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MotorModel<const N: usize> {
    /// `coeffs[k][axis] = [a, b, c]`: motor `k + 1`'s field on body axis
    /// `axis` (0 = x, 1 = y, 2 = z) is `a u^3 + b u^2 + c u`, gauss.
    pub coeffs: [[[f32; 3]; 3]; N],
    /// The supply voltage the model was fitted at, V; `None` for the
    /// paper's command-only model.
    pub reference_voltage_v: Option<f32>,
}

/// The summed interference of all motors on one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Interference {
    /// Body-frame interference field, gauss; subtract it from the raw field.
    pub field_g: Vec3,
    /// At least one command (or voltage-scaled command) was outside [0, 1] and was clamped.
    pub clamped: bool,
    /// The voltage extension was applied (a reference voltage is set and the
    /// supply voltage was given and plausible).
    pub voltage_scaled: bool,
}

/// Why a model could not be evaluated or restored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum MotorError {
    /// The command of motor `motor` (1-based) is NaN or infinite.
    NonFiniteCommand {
        /// Motor number, 1-based as in the mixer.
        motor: u8,
    },
    /// A coefficient of motor `motor` (1-based) on `axis` (0 = x, 1 = y, 2 = z) is NaN or infinite.
    NonFiniteCoefficient {
        /// Motor number, 1-based.
        motor: u8,
        /// Body axis, 0 = x, 1 = y, 2 = z.
        axis: u8,
    },
    /// A coefficient is larger in magnitude than [`MAX_COEFFICIENT_G`].
    CoefficientOutOfRange {
        /// Motor number, 1-based.
        motor: u8,
        /// Body axis, 0 = x, 1 = y, 2 = z.
        axis: u8,
    },
    /// The reference voltage is not finite or not in (0, [`MAX_REFERENCE_VOLTAGE_V`]].
    BadReferenceVoltage,
}

impl core::fmt::Display for MotorError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::NonFiniteCommand { motor } => write!(f, "command of motor {motor} is not finite"),
            Self::NonFiniteCoefficient { motor, axis } => write!(
                f,
                "motor {motor} coefficient on axis {} is not finite",
                axis_name(axis)
            ),
            Self::CoefficientOutOfRange { motor, axis } => write!(
                f,
                "motor {motor} coefficient on axis {} exceeds {MAX_COEFFICIENT_G} G",
                axis_name(axis)
            ),
            Self::BadReferenceVoltage => {
                f.write_str("reference voltage is not a plausible voltage")
            }
        }
    }
}

impl core::error::Error for MotorError {}

fn axis_name(axis: u8) -> char {
    match axis {
        0 => 'x',
        1 => 'y',
        _ => 'z',
    }
}

/// 1-based motor number of index `k`, saturating (the error types carry a `u8`).
pub(crate) fn motor_number(k: usize) -> u8 {
    u8::try_from(k.saturating_add(1)).unwrap_or(u8::MAX)
}

/// Evaluates one motor's cubic (eq. 8) at `u` by Horner's rule, gauss.
#[inline]
pub fn motor_field(coeffs: &[[f32; 3]; 3], u: f32) -> Vec3 {
    let axis = |c: &[f32; 3]| ((c[0] * u + c[1]) * u + c[2]) * u;
    Vec3::new(axis(&coeffs[0]), axis(&coeffs[1]), axis(&coeffs[2]))
}

/// The voltage ratio `s = V / V_ref` when both are usable, else `None`.
#[inline]
pub fn voltage_ratio(reference_voltage_v: Option<f32>, supply_v: Option<f32>) -> Option<f32> {
    let v_ref = reference_voltage_v?;
    let v = supply_v?;
    let s = v / v_ref;
    // With `v > 0`, the range test on `s` is the whole check: it fails for a
    // NaN or infinite `s`, which is what a NaN, infinite, zero or negative
    // `v_ref`, or an infinite `v`, gives (and `v_ref = v / s > 0` follows).
    (v > 0.0 && (MIN_VOLTAGE_RATIO..=MAX_VOLTAGE_RATIO).contains(&s)).then_some(s)
}

/// Every command within [0, `hi`], tested on the bits: non-negative floats
/// order as their bit patterns, and -0, negatives, NaN and infinities all
/// compare above. Nearly every tick passes, and then needs no clamp.
#[inline(always)]
fn all_within(commands: &[f32], hi: f32) -> bool {
    let hi_bits = hi.to_bits();
    commands
        .iter()
        .fold(true, |ok, u| ok & (u.to_bits() <= hi_bits))
}

/// The largest command the model is evaluated at, `min(1, 1/s)` (1 without
/// a ratio): clamping the command to [0, `min(1, 1/s)`] is clamping `u s` to
/// [0, 1], done before the product.
#[inline(always)]
fn command_limit(ratio: Option<f32>) -> f32 {
    ratio.map_or(1.0, |s| math::min(1.0, 1.0 / s))
}

impl<const N: usize> MotorModel<N> {
    /// No interference at all (every coefficient zero, no reference voltage).
    pub const fn zero() -> Self {
        Self {
            coeffs: [[[0.0; 3]; 3]; N],
            reference_voltage_v: None,
        }
    }

    /// The summed interference of all motors (eq. 9) for these commands and,
    /// optionally, this supply voltage (V).
    ///
    /// Commands outside [0, 1] are clamped (reported in
    /// [`Interference::clamped`]); see the module docs for the voltage
    /// extension and when the voltage is ignored. Never allocates, never
    /// panics, never returns a non-finite field: a model that skipped
    /// [`validate`](Self::validate) and whose sum is not finite (a NaN or
    /// infinite coefficient, or one far out of range) gives the error that
    /// `validate` gives.
    pub fn interference(
        &self,
        commands: &[f32; N],
        supply_v: Option<f32>,
    ) -> Result<Interference, MotorError> {
        let ratio = voltage_ratio(self.reference_voltage_v, supply_v);
        let hi = command_limit(ratio);
        let in_range = all_within(commands, hi);
        // One loop for each case rather than a test of `ratio` per motor.
        let (field, clamped) = match (in_range, ratio) {
            (true, Some(s)) => (self.sum_unclamped(commands, |u| u * s), false),
            (true, None) => (self.sum_unclamped(commands, |u| u), false),
            (false, _) => self.sum_clamped(commands, hi, ratio.unwrap_or(1.0)),
        };
        // poly(u s) / s: one division for all motors.
        let field = match ratio {
            Some(s) => field * (1.0 / s),
            None => field,
        };
        // One check for the sum instead of one a motor: a non-finite term
        // makes the sum non-finite, and only then is the culprit looked for.
        if !field.is_finite() {
            return Err(self.non_finite_sum_error(commands));
        }
        Ok(Interference {
            field_g: field,
            clamped,
            voltage_scaled: ratio.is_some(),
        })
    }

    /// What [`interference`](Self::interference) says of `commands` without
    /// evaluating the model: the same error for a non-finite command, and
    /// the same `clamped` and `voltage_scaled` flags (its `field_g` is
    /// zero). For the ticks that carry no compass sample, where the field
    /// is not needed but the commands are still checked.
    pub fn check_commands(
        &self,
        commands: &[f32; N],
        supply_v: Option<f32>,
    ) -> Result<Interference, MotorError> {
        let ratio = voltage_ratio(self.reference_voltage_v, supply_v);
        let hi = command_limit(ratio);
        let in_range = all_within(commands, hi);
        if !in_range && commands.iter().any(|u| !u.is_finite()) {
            return Err(self.non_finite_sum_error(commands));
        }
        Ok(Interference {
            field_g: Vec3::ZERO,
            // -0 fails the bit test but is not moved by the clamp.
            clamped: !in_range && commands.iter().any(|&u| u < 0.0 || u > hi),
            voltage_scaled: ratio.is_some(),
        })
    }

    /// `sum poly_k(arg(u_k))` over the motors, for commands already known to
    /// be within [0, `hi`].
    #[inline(always)]
    fn sum_unclamped(&self, commands: &[f32; N], arg: impl Fn(f32) -> f32) -> Vec3 {
        let mut field = Vec3::ZERO;
        for (&u, c) in commands.iter().zip(self.coeffs.iter()) {
            field += motor_field(c, arg(u));
        }
        field
    }

    /// `sum poly_k(s x_k)` over the motors, with each command clamped to
    /// [0, `hi`] first as `x_k`, and whether any was. No branch a motor: a NaN
    /// or infinite command is only noticed by the caller, from a sum that is
    /// not finite, and then named by the cold path. Out of line: only ticks
    /// with a command out of range come here.
    #[inline(never)]
    fn sum_clamped(&self, commands: &[f32; N], hi: f32, s: f32) -> (Vec3, bool) {
        let mut field = Vec3::ZERO;
        // `u * 0` is zero for a finite command and NaN otherwise; the sum
        // carries it into the field's single finiteness check. Clamping alone
        // would turn an infinite command into a finite `hi`.
        let mut poison = 0.0;
        // How far the commands were moved, summed: positive when any was
        // clamped (arithmetic, where a flag would take a compare a motor).
        let mut moved = 0.0;
        for (&u, c) in commands.iter().zip(self.coeffs.iter()) {
            poison += u * 0.0;
            let x = math::min(math::max(u, 0.0), hi);
            moved += (u - x).abs();
            field += motor_field(c, x * s);
        }
        field.x += poison;
        (field, moved > 0.0)
    }

    /// The error for a non-finite sum: the first motor whose command is not
    /// finite, else what [`validate`](Self::validate) finds (finite
    /// coefficients within range cannot give a non-finite sum, so it finds
    /// one; the fallback names motor 1 rather than panic).
    #[cold]
    fn non_finite_sum_error(&self, commands: &[f32; N]) -> MotorError {
        if let Some(k) = commands.iter().position(|u| !u.is_finite()) {
            return MotorError::NonFiniteCommand {
                motor: motor_number(k),
            };
        }
        self.validate()
            .err()
            .unwrap_or(MotorError::CoefficientOutOfRange { motor: 1, axis: 0 })
    }

    /// Checks that every coefficient is finite and at most
    /// [`MAX_COEFFICIENT_G`] in magnitude, and that a reference voltage, if
    /// any, is finite and in (0, [`MAX_REFERENCE_VOLTAGE_V`]]. Use it on a
    /// model restored from storage.
    pub fn validate(&self) -> Result<(), MotorError> {
        for (k, motor) in self.coeffs.iter().enumerate() {
            check_motor(k, motor)?;
        }
        if let Some(v) = self.reference_voltage_v
            && !(v.is_finite() && v > 0.0 && v <= MAX_REFERENCE_VOLTAGE_V)
        {
            return Err(MotorError::BadReferenceVoltage);
        }
        Ok(())
    }
}

impl<const N: usize> Default for MotorModel<N> {
    fn default() -> Self {
        Self::zero()
    }
}

/// The first bad coefficient of motor index `k`, if any.
fn check_motor(k: usize, motor: &[[f32; 3]; 3]) -> Result<(), MotorError> {
    let motor_no = motor_number(k);
    for (axis, row) in (0u8..).zip(motor.iter()) {
        if row.iter().any(|c| !c.is_finite()) {
            return Err(MotorError::NonFiniteCoefficient {
                motor: motor_no,
                axis,
            });
        }
        if row.iter().any(|c| c.abs() > MAX_COEFFICIENT_G) {
            return Err(MotorError::CoefficientOutOfRange {
                motor: motor_no,
                axis,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_commands_agrees_with_interference() {
        let mut m = MotorModel::<3>::zero();
        m.coeffs[1][0] = [0.01, 0.002, -0.001];
        let cases: [[f32; 3]; 8] = [
            [0.1, 0.5, 0.9],
            [0.0, -0.0, 1.0],
            [-0.1, 0.5, 0.5],
            [0.5, 1.2, 0.5],
            [f32::NAN, 0.5, 0.5],
            [0.5, f32::INFINITY, 0.5],
            [0.5, 0.5, f32::NEG_INFINITY],
            [0.99, 0.99, 0.99],
        ];
        for reference in [None, Some(25.2)] {
            m.reference_voltage_v = reference;
            for supply in [None, Some(22.0), Some(f32::NAN)] {
                for u in &cases {
                    let full = m.interference(u, supply);
                    let check = m.check_commands(u, supply);
                    match (full, check) {
                        (Ok(a), Ok(b)) => {
                            assert_eq!(
                                (a.clamped, a.voltage_scaled),
                                (b.clamped, b.voltage_scaled),
                                "{u:?} {supply:?}"
                            );
                        }
                        (Err(a), Err(b)) => assert_eq!(a, b, "{u:?}"),
                        (a, b) => panic!("{u:?} {supply:?}: {a:?} against {b:?}"),
                    }
                }
            }
        }
    }

    fn model() -> MotorModel<2> {
        MotorModel {
            coeffs: [
                [[0.01, 0.02, -0.005], [-0.03, 0.01, 0.0], [0.0, 0.04, 0.002]],
                [
                    [-0.02, 0.0, 0.01],
                    [0.005, -0.01, 0.003],
                    [0.02, 0.01, -0.001],
                ],
            ],
            reference_voltage_v: None,
        }
    }

    fn naive(c: &[[f32; 3]; 3], u: f32) -> Vec3 {
        let f = |r: &[f32; 3]| r[0] * u * u * u + r[1] * u * u + r[2] * u;
        Vec3::new(f(&c[0]), f(&c[1]), f(&c[2]))
    }

    #[test]
    fn horner_matches_the_power_form_and_sums_motors() {
        let m = model();
        for i in 0..=20 {
            let u1 = i as f32 / 20.0;
            let u2 = 1.0 - u1 * 0.7;
            let got = m.interference(&[u1, u2], None).unwrap();
            let want = naive(&m.coeffs[0], u1) + naive(&m.coeffs[1], u2);
            assert!((got.field_g - want).norm() < 1e-7, "{u1}");
            assert!(!got.clamped && !got.voltage_scaled);
        }
    }

    #[test]
    fn zero_command_and_zero_model_give_zero() {
        let m = model();
        let r = m.interference(&[0.0, 0.0], Some(12.0)).unwrap();
        assert_eq!(r.field_g, Vec3::ZERO);
        let z = MotorModel::<2>::zero()
            .interference(&[0.3, 0.9], None)
            .unwrap();
        assert_eq!(z.field_g, Vec3::ZERO);
    }

    #[test]
    fn out_of_range_commands_are_clamped_and_reported() {
        let m = model();
        let hi = m.interference(&[1.7, 0.0], None).unwrap();
        let one = m.interference(&[1.0, 0.0], None).unwrap();
        assert!(hi.clamped && !one.clamped);
        assert_eq!(hi.field_g, one.field_g);
        let lo = m.interference(&[-0.2, 0.0], None).unwrap();
        assert!(lo.clamped);
        assert_eq!(lo.field_g, Vec3::ZERO);
    }

    #[test]
    fn non_finite_command_names_the_motor() {
        let m = model();
        assert_eq!(
            m.interference(&[0.5, f32::NAN], None),
            Err(MotorError::NonFiniteCommand { motor: 2 })
        );
        assert_eq!(
            m.interference(&[f32::INFINITY, 0.1], None),
            Err(MotorError::NonFiniteCommand { motor: 1 })
        );
    }

    #[test]
    fn the_in_range_path_and_the_clamping_path_agree() {
        let mut m = model();
        m.reference_voltage_v = Some(16.0);
        let grid = [0.0f32, 0.1, 0.37, 0.5, 0.66, 0.83, 0.95, 1.0];
        for &supply in &[None, Some(12.8), Some(16.0), Some(19.2)] {
            let ratio = voltage_ratio(m.reference_voltage_v, supply);
            let hi = command_limit(ratio);
            let s = ratio.unwrap_or(1.0);
            for &a in &grid {
                for &b in &grid {
                    let got = m.interference(&[a, b], supply).unwrap();
                    let (field, clamped) = m.sum_clamped(&[a, b], hi, s);
                    let want = field * (1.0 / s);
                    assert!((got.field_g - want).norm() < 1e-7, "{a} {b} {supply:?}");
                    assert_eq!(got.clamped, clamped, "{a} {b} {supply:?}");
                }
            }
        }
        // At 19.2 V (s = 1.2), commands above 1/1.2 are clamped, on either path.
        assert!(m.interference(&[0.95, 0.1], Some(19.2)).unwrap().clamped);
        assert!(!m.interference(&[0.8, 0.1], Some(19.2)).unwrap().clamped);
    }

    #[test]
    fn an_unvalidated_model_names_its_worst_fault() {
        let mut m = MotorModel::<3>::zero();
        m.coeffs[0][1] = [40.0, 0.0, 0.0];
        m.coeffs[2][2] = [0.0, f32::NAN, 0.0];
        // A bad command first, then what `validate` says.
        assert_eq!(
            m.interference(&[0.5, f32::NEG_INFINITY, 0.5], None),
            Err(MotorError::NonFiniteCommand { motor: 2 })
        );
        let err = m.interference(&[0.5, 0.5, 0.0], Some(12.0));
        assert_eq!(
            err,
            Err(MotorError::CoefficientOutOfRange { motor: 1, axis: 1 })
        );
        assert_eq!(err.err(), m.validate().err());
        m.coeffs[0][1] = [4.0, 0.0, 0.0];
        assert_eq!(
            m.interference(&[0.5, 0.5, 0.0], None),
            Err(MotorError::NonFiniteCoefficient { motor: 3, axis: 2 })
        );
        // Finite terms whose sum overflows: the first coefficient out of range.
        let mut m = MotorModel::<2>::zero();
        m.coeffs[0][0] = [f32::MAX, 0.0, 0.0];
        m.coeffs[1][0] = [f32::MAX, 0.0, 0.0];
        assert_eq!(
            m.interference(&[1.0, 1.0], None),
            Err(MotorError::CoefficientOutOfRange { motor: 1, axis: 0 })
        );
        // The same model is fine while the terms stay finite.
        assert!(m.interference(&[0.0, 0.0], None).is_ok());
    }

    #[test]
    fn voltage_extension_follows_the_current_law() {
        let mut m = model();
        m.reference_voltage_v = Some(25.0);
        // At the reference voltage it is exactly the paper's model.
        let at_ref = m.interference(&[0.6, 0.4], Some(25.0)).unwrap();
        let paper = m.interference(&[0.6, 0.4], None).unwrap();
        assert!(at_ref.voltage_scaled && !paper.voltage_scaled);
        assert!((at_ref.field_g - paper.field_g).norm() < 1e-7);
        // At 10 % sag: poly(0.9 u) / 0.9.
        let s = 0.9;
        let sag = m.interference(&[0.6, 0.4], Some(22.5)).unwrap();
        let want = (naive(&m.coeffs[0], 0.6 * s) + naive(&m.coeffs[1], 0.4 * s)) * (1.0 / s);
        assert!((sag.field_g - want).norm() < 1e-6);
        assert!(!sag.clamped);
        // A fresher pack than the reference saturates u s at 1.
        let fresh = m.interference(&[1.0, 0.0], Some(30.0)).unwrap();
        assert!(fresh.clamped && fresh.voltage_scaled);
        let want = naive(&m.coeffs[0], 1.0) * (25.0 / 30.0);
        assert!((fresh.field_g - want).norm() < 1e-6);
    }

    #[test]
    fn implausible_voltages_fall_back_to_the_paper_model() {
        let mut m = model();
        m.reference_voltage_v = Some(25.0);
        let paper = m.interference(&[0.6, 0.4], None).unwrap();
        for v in [
            f32::NAN,
            f32::INFINITY,
            -3.0,
            0.0,
            5.0,
            80.0,
            f32::MIN_POSITIVE,
        ] {
            let r = m.interference(&[0.6, 0.4], Some(v)).unwrap();
            assert!(!r.voltage_scaled, "{v}");
            assert_eq!(r.field_g, paper.field_g, "{v}");
        }
    }

    #[test]
    fn validate_catches_bad_coefficients_and_voltage() {
        let mut m = model();
        assert_eq!(m.validate(), Ok(()));
        m.coeffs[1][2][0] = f32::NAN;
        assert_eq!(
            m.validate(),
            Err(MotorError::NonFiniteCoefficient { motor: 2, axis: 2 })
        );
        // Evaluation refuses rather than returning NaN.
        assert_eq!(
            m.interference(&[0.0, 0.5], None),
            Err(MotorError::NonFiniteCoefficient { motor: 2, axis: 2 })
        );
        m.coeffs[1][2][0] = 20.0;
        assert_eq!(
            m.validate(),
            Err(MotorError::CoefficientOutOfRange { motor: 2, axis: 2 })
        );
        m.coeffs[1][2][0] = 0.0;
        for v in [0.0, -1.0, f32::NAN, 2000.0] {
            m.reference_voltage_v = Some(v);
            assert_eq!(m.validate(), Err(MotorError::BadReferenceVoltage), "{v}");
        }
        m.reference_voltage_v = Some(50.4);
        assert_eq!(m.validate(), Ok(()));
    }

    #[test]
    fn overflowing_coefficients_never_give_a_non_finite_field() {
        let mut m = MotorModel::<2>::zero();
        m.coeffs[0][0] = [f32::MAX, f32::MAX, f32::MAX];
        m.coeffs[1][0] = [f32::MAX, 0.0, 0.0];
        for u in [0.5f32, 1.0] {
            assert!(m.interference(&[u, u], None).is_err());
        }
    }
}
