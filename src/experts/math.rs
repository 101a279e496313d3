//! The few scalar functions the firmware path needs, in one place so that the
//! `fast-math` feature can swap them for micromath's approximations.
//!
//! | function | default | `fast-math` (micromath) |
//! |---|---|---|
//! | `sqrt` | within 1 ulp ([`sqrt_newton`]) | the same (micromath's is too coarse for the hard iron) |
//! | `atan2` | within 3e-7 rad ([`atan2_poly`]) | absolute error about 0.003 rad (see the README for the heading error) |
//! | `sin_cos` | within 5e-7 for `\|x\| <= 4` (8.2e-8 measured), 1e-6 up to 1e4 rad (2.1e-7 measured) | absolute error about 1e-3 |
//!
//! The README's cost table gives what each choice measures on a Cortex-M4F.

/// Square root, [`sqrt_newton`] with or without `fast-math`: micromath's
/// (relative error about 5e-4) is too coarse for the hard-iron estimator,
/// whose sums of squares it takes the root of, and the Newton root costs
/// only about 28 instructions. `sqrt(negative)` is NaN, as for
/// `f32::sqrt`.
#[inline]
pub fn sqrt(x: f32) -> f32 {
    sqrt_newton(x)
}

/// Square root within 1 ulp of the exact value (0.74 ulp measured) (the unit tests check it
/// against `f64` over the whole normal range), in about 28 instructions on a
/// Cortex-M4F (`benches/cortex-m/run.sh` prints it: the mean of 32 calls in
/// a loop) against about 55 for libm's integer `sqrtf` (measured when it
/// was replaced): stable Rust offers
/// `no_std` code no way to reach the FPU's `VSQRT` without `unsafe`.
///
/// The classic reciprocal-square-root seed (the exponent halved by a shift),
/// two Newton steps on `1/sqrt(x)` (relative error 2e-3, then 5e-6), and one
/// Newton step on `sqrt(x)` itself, which squares that error away so that
/// only the rounding of the last operations is left. Zero, negative,
/// subnormal and non-finite arguments take a cold path: zeros and infinity
/// are their own roots, negatives and NaN give NaN, and a subnormal is scaled
/// into the normal range first (which keeps libm's `sqrtf` and its table out
/// of the firmware).
pub fn sqrt_newton(x: f32) -> f32 {
    if !(f32::MIN_POSITIVE..=f32::MAX).contains(&x) {
        return sqrt_special(x);
    }
    sqrt_normal(x)
}

#[cold]
#[inline(never)]
fn sqrt_special(x: f32) -> f32 {
    // 2^48, so that the smallest subnormal, 2^-149, becomes the normal 2^-101;
    // its root is then exactly 2^24 times too large.
    const SCALE: f32 = 281_474_976_710_656.0;
    const UNSCALE: f32 = 1.0 / 16_777_216.0;
    if x == 0.0 || x == f32::INFINITY {
        x
    } else if x > 0.0 {
        sqrt_normal(x * SCALE) * UNSCALE
    } else {
        f32::NAN
    }
}

/// [`sqrt_newton`] for a normal, positive, finite `x`.
#[inline(always)]
fn sqrt_normal(x: f32) -> f32 {
    let mut y = f32::from_bits(0x5f37_5a86 - (x.to_bits() >> 1));
    let half = 0.5 * x;
    y *= 1.5 - half * y * y;
    y *= 1.5 - half * y * y;
    let r = x * y;
    r + 0.5 * y * (x - r * r)
}

/// `x` is neither NaN nor infinite, as one comparison: `f32::is_finite` tests
/// the bits through the integer unit, several instructions on a Cortex-M4F.
#[inline]
pub fn is_finite(x: f32) -> bool {
    x.abs() <= f32::MAX
}

/// The smaller of `a` and `b` for ordered arguments (with a NaN, `a`).
///
/// `f32::min` must return the non-NaN argument, which costs a call to
/// `fminf` (about 35 instructions) on a Cortex-M4F; this is two.
#[inline]
pub fn min(a: f32, b: f32) -> f32 {
    if b < a { b } else { a }
}

/// The larger of `a` and `b` for ordered arguments (with a NaN, `a`); see
/// [`min`].
#[inline]
pub fn max(a: f32, b: f32) -> f32 {
    if b > a { b } else { a }
}

/// Four-quadrant arctangent of `y / x`, in [-pi, pi].
#[inline]
pub fn atan2(y: f32, x: f32) -> f32 {
    #[cfg(feature = "fast-math")]
    {
        micromath::F32Ext::atan2(y, x)
    }
    #[cfg(not(feature = "fast-math"))]
    {
        atan2_poly(y, x)
    }
}

/// [`atan2`] written out in the caller: for the one `atan2` of every tick,
/// the heading's, where a call would cost about 25 instructions in saved
/// registers. The others (GNSS votes, the inclination learner) call one
/// shared copy, which keeps 1.2 KiB of code out of the firmware.
#[inline(always)]
pub(crate) fn atan2_inline(y: f32, x: f32) -> f32 {
    #[cfg(feature = "fast-math")]
    {
        micromath::F32Ext::atan2(y, x)
    }
    #[cfg(not(feature = "fast-math"))]
    {
        atan2_body(y, x)
    }
}

/// Four-quadrant arctangent within 3e-7 rad of the exact value (2.9e-7
/// measured near pi, where one ulp is 2.4e-7; the unit tests check it
/// against `f64`), in about 75 instructions on a Cortex-M4F
/// (`benches/cortex-m/run.sh`, as for [`sqrt_newton`]; micromath's, with
/// `fast-math`, 36) against about 80 for libm's `atan2f` (measured when it
/// was replaced).
///
/// The ratio `a = min(|x|, |y|) / max(|x|, |y|)` in [0, 1] is reduced to
/// `|t| <= tan(pi/12)` with `atan(a) = pi/6 + atan((a sqrt 3 - 1) / (a + sqrt 3))`
/// when `a > tan(pi/12)`, where the Taylor series to `t^11` is within 5e-9;
/// octant and quadrant then come from the signs and the order of `|x|`,
/// `|y|`. Zero, infinite and NaN arguments give what C's `atan2f` gives
/// (signed zeros included).
#[inline(never)]
pub fn atan2_poly(y: f32, x: f32) -> f32 {
    atan2_body(y, x)
}

#[inline(always)]
fn atan2_body(y: f32, x: f32) -> f32 {
    use core::f32::consts::{FRAC_PI_2, FRAC_PI_6, PI};
    const TAN_PI_12: f32 = 0.267_949_2;
    const SQRT_3: f32 = 1.732_050_8;
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = if ay > ax { (ax, ay) } else { (ay, ax) };
    let a = if lo > 0.0 && hi <= f32::MAX {
        lo / hi
    } else if x.is_nan() || y.is_nan() {
        return f32::NAN;
    } else if lo == hi {
        // Both zero (a = 0 below gives C's signed 0 or pi), or both infinite.
        if lo == 0.0 { 0.0 } else { 1.0 }
    } else {
        // On an axis, or one argument infinite: the ratio is exactly 0.
        0.0
    };
    let (base, t) = if a > TAN_PI_12 {
        (FRAC_PI_6, (a * SQRT_3 - 1.0) / (a + SQRT_3))
    } else {
        (0.0, a)
    };
    let t2 = t * t;
    let poly = t
        * (1.0
            + t2 * (-1.0 / 3.0
                + t2 * (1.0 / 5.0 + t2 * (-1.0 / 7.0 + t2 * (1.0 / 9.0 + t2 * (-1.0 / 11.0))))));
    let mut r = base + poly;
    if ay > ax {
        r = FRAC_PI_2 - r;
    }
    if x.is_sign_negative() {
        r = PI - r;
    }
    if y.is_sign_negative() { -r } else { r }
}

/// `(sin x, cos x)`.
///
/// Without `fast-math`: [`sin_cos_small`] for `|x| <= 4` (every roll, pitch
/// and wrapped heading), within 5e-7 of the exact values; larger arguments
/// are first reduced by the nearest multiple of `2 pi` (Cody–Waite, `2 pi`
/// in three parts), which keeps 1e-6 up to `|x|` of 1e4 rad (the unit tests
/// check it) and beyond that is as good as the argument's own rounding. No
/// `f64` and no tables: libm's `sincosf` computes in software `f64` (about
/// 1300 instructions, 800 bytes of stack and 9 KiB of code on a Cortex-M4F).
/// A non-finite `x` gives NaN.
#[inline]
pub fn sin_cos(x: f32) -> (f32, f32) {
    #[cfg(feature = "fast-math")]
    {
        (micromath::F32Ext::sin(x), micromath::F32Ext::cos(x))
    }
    #[cfg(not(feature = "fast-math"))]
    {
        if x.abs() <= 4.0 {
            sin_cos_small(x)
        } else {
            // Near +-pi after the reduction, inside the |x| <= 4 range.
            sin_cos_small(reduce_2pi(x).clamp(-4.0, 4.0))
        }
    }
}

/// `(sin x, cos x)` for an angle the caller has already bounded to
/// `|x| <= 4` (a validated roll or pitch, a wrapped heading): [`sin_cos`]
/// without its large-argument branch, whose call would cost the caller
/// registers and stack; outside that range the result is finite but
/// inaccurate. With `fast-math`, micromath's.
#[inline]
pub fn sin_cos_bounded(x: f32) -> (f32, f32) {
    #[cfg(feature = "fast-math")]
    {
        (micromath::F32Ext::sin(x), micromath::F32Ext::cos(x))
    }
    #[cfg(not(feature = "fast-math"))]
    {
        sin_cos_small(x)
    }
}

/// `x` minus the nearest multiple of `2 pi`, in [-pi, pi] up to rounding,
/// for finite `|x|` up to 8e6 rad; NaN for a non-finite `x`. Within a few
/// `f32` roundings up to 1e4 rad, as good as the argument's own rounding
/// beyond. From 8e6 rad on `f32` spacing exceeds 1 rad, the angle carries no
/// information and only a finite result is owed (callers clamp it).
#[cold]
pub fn reduce_2pi(x: f32) -> f32 {
    // 2 pi = TWO_PI_HI + TWO_PI_MID + TWO_PI_LO, TWO_PI_HI with eight
    // significant bits so that k * TWO_PI_HI is exact for |k| < 2^16.
    const TWO_PI_HI: f32 = 6.281_25;
    const TWO_PI_MID: f32 = 1.935_307_2e-3;
    const TWO_PI_LO: f32 = 1.025_313_2e-11;
    if !x.is_finite() {
        return f32::NAN;
    }
    // `round_small` saturates beyond 2^31 turns, where the second pass takes over.
    let k = round_small(x * (0.5 * core::f32::consts::FRAC_1_PI));
    let r = ((x - k * TWO_PI_HI) - k * TWO_PI_MID) - k * TWO_PI_LO;
    if x.abs() > 8.0e6 {
        // k * TWO_PI_HI rounds here; a second pass narrows what is left.
        let k = libm::roundf(r * (0.5 * core::f32::consts::FRAC_1_PI));
        return (r - k * TWO_PI_HI) - k * TWO_PI_MID;
    }
    r
}

/// `q` rounded half away from zero, as `roundf`, by the FPU's truncating
/// conversion: a call to `roundf` would cost its callers registers and
/// stack. Exact for `|q| < 2^31`; beyond, it saturates (NaN gives 0).
#[inline]
pub(crate) fn round_small(q: f32) -> f32 {
    (q + if q < 0.0 { -0.5 } else { 0.5 }) as i32 as f32
}

/// `(sin x, cos x)` for `|x| <= 4`, in `f32` without tables, within 5e-7
/// (absolute) of the exact values; the unit tests check it against `f64` on a
/// dense grid.
///
/// `x = k pi/2 + r` with `|r| <= pi/4` (`pi/2` split in two parts so that
/// `k pi/2` is subtracted without losing `r`), then the Taylor series of
/// `sin r` to `r^9` and of `cos r` to `r^10`, whose truncation errors at
/// `pi/4` are below 2e-9, and the quadrant `k mod 4` picks signs and order.
/// Outside `|x| <= 4` the result is still finite but less accurate: use
/// [`sin_cos`], which hands such arguments to libm.
pub fn sin_cos_small(x: f32) -> (f32, f32) {
    const FRAC_2_PI: f32 = core::f32::consts::FRAC_2_PI;
    // pi/2 = PIO2_HI + PIO2_LO, PIO2_HI with its low 12 bits zero so that
    // k * PIO2_HI is exact for |k| <= 3.
    const PIO2_HI: f32 = 1.570_312_5;
    const PIO2_LO: f32 = 4.838_268e-4;
    // |x| <= 4 keeps the quadrant far inside i32; NaN gives 0, whose result
    // is still NaN.
    let k = round_small(x * FRAC_2_PI);
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let r2 = r * r;
    let s = r
        * (1.0
            + r2 * (-1.0 / 6.0
                + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362_880.0)))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40_320.0 + r2 * (-1.0 / 3_628_800.0)))));
    // `k` is a small integer here; `as` saturates for anything else.
    match (k as i32) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_sin_cos_is_within_its_bound() {
        let mut worst = 0.0f64;
        let n = 200_000;
        for i in 0..=n {
            let x = -4.0 + 8.0 * i as f32 / n as f32;
            let (s, c) = sin_cos_small(x);
            let xd = f64::from(x);
            let e = (f64::from(s) - xd.sin())
                .abs()
                .max((f64::from(c) - xd.cos()).abs());
            worst = worst.max(e);
        }
        std::println!("sin_cos_small: worst absolute error {worst:e} on [-4, 4]");
        // Two-sided by construction (absolute errors); the bound the docs state.
        assert!(worst < 5e-7, "worst {worst:e}");
        assert!(worst > 0.0, "the comparison must see rounding at all");
        for &x in &[
            0.0f32,
            1e-30,
            -0.0,
            core::f32::consts::FRAC_PI_2,
            core::f32::consts::PI,
            -4.0,
            4.0,
        ] {
            let (s, c) = sin_cos_small(x);
            assert!((s * s + c * c - 1.0).abs() < 1e-6, "{x}");
        }
    }

    #[test]
    fn is_finite_agrees_with_the_bit_test() {
        for x in [
            0.0f32,
            -0.0,
            1.0,
            -7.5e-39,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ] {
            assert_eq!(is_finite(x), x.is_finite(), "{x}");
        }
    }

    #[test]
    fn newton_sqrt_is_within_one_ulp() {
        let mut worst_ulp = 0.0f64;
        // Every exponent of the normal range, with a dense mantissa sweep.
        let mut bits = f32::MIN_POSITIVE.to_bits();
        while bits < f32::MAX.to_bits() {
            let x = f32::from_bits(bits);
            let exact = f64::from(x).sqrt();
            let got = f64::from(sqrt_newton(x));
            let ulp = f64::from(f32::EPSILON) * exact;
            worst_ulp = worst_ulp.max((got - exact).abs() / ulp);
            bits += 997;
        }
        std::println!("sqrt_newton: worst error {worst_ulp:.2} ulp");
        assert!(worst_ulp <= 1.0, "{worst_ulp}");
        assert!(worst_ulp > 0.0);
        assert_eq!(sqrt_newton(0.0), 0.0);
        assert_eq!(sqrt_newton(4.0), 2.0);
        assert!(sqrt_newton(-1.0).is_nan() && sqrt_newton(f32::NAN).is_nan());
        assert_eq!(sqrt_newton(f32::INFINITY), f32::INFINITY);
        assert!(sqrt_newton(f32::NEG_INFINITY).is_nan());
        assert!(sqrt_newton(-0.0) == 0.0 && sqrt_newton(-0.0).is_sign_negative());
        // Subnormals, from the smallest to the largest, within 1 ulp as well.
        let mut bits = 1u32;
        while bits < f32::MIN_POSITIVE.to_bits() {
            let x = f32::from_bits(bits);
            let exact = f64::from(x).sqrt();
            let ulp = f64::from(f32::EPSILON) * exact;
            assert!((f64::from(sqrt_newton(x)) - exact).abs() <= ulp, "{x:e}");
            bits = bits * 3 + 1;
        }
    }

    #[test]
    fn polynomial_atan2_is_within_its_bound() {
        let mut worst = 0.0f64;
        let n = 100_000;
        for i in 0..n {
            // Every direction, several radii (the result must not depend on them).
            let th = -3.2 + 6.4 * i as f64 / n as f64;
            for r in [1e-30f64, 1e-3, 1.0, 7e3, 1e30] {
                let (y, x) = ((r * th.sin()) as f32, (r * th.cos()) as f32);
                let exact = f64::from(y).atan2(f64::from(x));
                worst = worst.max((f64::from(atan2_poly(y, x)) - exact).abs());
            }
        }
        std::println!("atan2_poly: worst error {worst:e} rad");
        assert!(worst < 3e-7, "{worst:e}");
        assert!(worst > 0.0);
        // Edge cases follow libm (and C): signed zeros, axes, infinities, NaN.
        let special = [0.0f32, -0.0, 1.0, -1.0, f32::INFINITY, f32::NEG_INFINITY];
        for (y, x) in special
            .iter()
            .flat_map(|&y| special.iter().map(move |&x| (y, x)))
        {
            let (got, want) = (atan2_poly(y, x), libm::atan2f(y, x));
            // Within one ulp, and zeros with libm's sign.
            let same =
                got.to_bits() == want.to_bits() || (want != 0.0 && (got - want).abs() <= 2.5e-7);
            assert!(same, "atan2({y}, {x}) = {got}, libm {want}");
        }
        assert!(atan2_poly(f32::NAN, 1.0).is_nan() && atan2_poly(1.0, f32::NAN).is_nan());
        assert_eq!(atan2_poly(-1.0, -1.0), -3.0 * core::f32::consts::FRAC_PI_4);
    }

    #[test]
    fn min_and_max_order_their_arguments() {
        assert_eq!((min(1.0, 2.0), min(2.0, 1.0)), (1.0, 1.0));
        assert_eq!((max(1.0, 2.0), max(2.0, 1.0)), (2.0, 2.0));
        assert_eq!(min(-0.0, 3.0), -0.0);
        assert!(min(f32::NAN, 1.0).is_nan() && max(f32::NAN, 1.0).is_nan());
        assert_eq!((min(1.0, f32::NAN), max(1.0, f32::NAN)), (1.0, 1.0));
    }

    #[test]
    #[cfg(not(feature = "fast-math"))]
    fn sin_cos_reduces_large_arguments() {
        let mut worst = 0.0f64;
        let n = 400_000;
        for i in 0..=n {
            // Both signs, 4 to 1e4 rad, spaced so that every reduction
            // multiple up to about 1600 is met many times.
            let t = i as f64 / n as f64;
            let x = (4.0 * (2500f64).powf(t) * if i % 2 == 0 { 1.0 } else { -1.0 }) as f32;
            let (s, c) = sin_cos(x);
            let xd = f64::from(x);
            worst = worst
                .max((f64::from(s) - xd.sin()).abs())
                .max((f64::from(c) - xd.cos()).abs());
        }
        std::println!("sin_cos: worst absolute error {worst:e} on 4 <= |x| <= 1e4");
        assert!(worst < 1e-6, "worst {worst:e}");
        assert!(worst > 0.0);
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let (s, c) = sin_cos(bad);
            assert!(s.is_nan() && c.is_nan());
        }
        for huge in [f32::MAX, -3e30, 9e6] {
            let (s, c) = sin_cos(huge);
            assert!((s * s + c * c - 1.0).abs() < 1e-5, "{huge}");
        }
    }
}
