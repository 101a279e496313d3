//! The few scalar functions the firmware path needs, in one place so that the
//! `fast-math` feature can swap them for micromath's approximations.
//!
//! | function | default (libm) | `fast-math` (micromath) |
//! |---|---|---|
//! | `sqrt` | exact (correctly rounded) | relative error about 5e-4 |
//! | `atan2` | within 1 ulp | absolute error about 0.003 rad (see the README for the heading error) |
//! | `sin_cos` | within 5e-7 for `\|x\| <= 4` (8.2e-8 measured), libm beyond | absolute error about 1e-3 |
//!
//! The README's cost table gives what each choice measures on a Cortex-M4F.

/// Square root. `sqrt(negative)` is NaN, as for `f32::sqrt`.
#[inline]
pub fn sqrt(x: f32) -> f32 {
    #[cfg(feature = "fast-math")]
    {
        if x < 0.0 {
            return f32::NAN;
        }
        micromath::F32Ext::sqrt(x)
    }
    #[cfg(not(feature = "fast-math"))]
    {
        libm::sqrtf(x)
    }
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
        libm::atan2f(y, x)
    }
}

/// `(sin x, cos x)`.
///
/// Without `fast-math`: for `|x| <= 4` (every roll and pitch) a short `f32`
/// evaluation, [`sin_cos_small`], within 5e-7 of the exact values; beyond,
/// libm's `sincosf`, which is exact but computes in software `f64` (about
/// 1300 instructions and 800 bytes of stack on a Cortex-M4F).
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
            libm::sincosf(x)
        }
    }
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
    let k = libm::roundf(x * FRAC_2_PI);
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
    fn sin_cos_hands_large_arguments_to_libm() {
        let (s, c) = sin_cos(100.0);
        assert!((f64::from(s) - 100f64.sin()).abs() < 1e-6 || cfg!(feature = "fast-math"));
        assert!((f64::from(c) - 100f64.cos()).abs() < 1e-6 || cfg!(feature = "fast-math"));
        let (s, c) = sin_cos(f32::NAN);
        assert!(s.is_nan() && c.is_nan());
    }
}
