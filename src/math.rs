//! The few scalar functions the firmware path needs, in one place so that the
//! `fast-math` feature can swap them for micromath's approximations.
//!
//! | function | default (libm) | `fast-math` (micromath) |
//! |---|---|---|
//! | `sqrt` | exact (correctly rounded) | relative error about 5e-4 |
//! | `atan2` | within 1 ulp | absolute error about 0.004 rad... see the README for the measured heading error |
//! | `sin_cos` | within 1 ulp | absolute error about 1e-3 |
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
#[inline]
pub fn sin_cos(x: f32) -> (f32, f32) {
    #[cfg(feature = "fast-math")]
    {
        (micromath::F32Ext::sin(x), micromath::F32Ext::cos(x))
    }
    #[cfg(not(feature = "fast-math"))]
    {
        libm::sincosf(x)
    }
}
