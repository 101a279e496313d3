//! Frames, vectors, attitude and angle wrapping.
//!
//! # Conventions
//!
//! | quantity | convention |
//! |---|---|
//! | body frame | FRD: x forward, y right, z down |
//! | navigation frame | NED: x north, y east, z down |
//! | roll `phi`, pitch `theta`, yaw `psi` | aerospace Z-Y-X Euler angles of the body with respect to NED |
//! | yaw / heading | clockwise from north looking down, wrapped to (-pi, pi] |
//!
//! The body-to-NED rotation is `R = Rz(psi) Ry(theta) Rx(phi)`, so a vector
//! measured in the body frame is `v_n = R v_b` in NED and a fixed NED vector
//! reads `v_b = R^T v_n` in the body frame (paper eq. 3; the paper's printed
//! matrix, eq. 4, mixes roll and pitch — this is the standard one).
//!
//! # Tilt without trigonometry
//!
//! A compass heading needs only the *tilt* of the body: the direction of
//! gravity ("down", the NED z axis) seen in the body frame,
//!
//! ```text
//! d = R^T e_z = ( -sin(theta), sin(phi) cos(theta), cos(phi) cos(theta) ).
//! ```
//!
//! [`Tilt`] stores that unit vector. It can be built from Euler angles (two
//! `sin`/`cos` pairs), from a unit quaternion, or from the down vector directly
//! (an AHRS usually has it, and then no trigonometry is needed at all: libm's
//! `sinf` costs about 1300 instructions on a Cortex-M4F).
//!
//! # Levelled frame
//!
//! [`Tilt::level`] expresses a body vector `v` in the *levelled* frame: the
//! body frame rotated by roll and pitch back to horizontal, i.e. `Rz(psi)^T v_n`.
//! Its x axis is the horizontal projection of the body nose, its y axis points
//! horizontally to the right and z is down. With `d` as above and
//! `c = sqrt(1 - d_x^2)` (that is `cos(theta)`):
//!
//! ```text
//! x_l = (v_x - (v . d) d_x) / c
//! y_l = (d_z v_y - d_y v_z) / c
//! z_l = v . d
//! ```
//!
//! and the levelled frame turns into NED by the yaw alone:
//! `n = x_l cos(psi) - y_l sin(psi)`, `e = x_l sin(psi) + y_l cos(psi)`.

use core::f32::consts::{PI, TAU};
use core::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

use crate::math;

/// A 3-vector of `f32`, in whichever frame its owner documents.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct Vec3 {
    /// First component (forward in FRD, north in NED).
    pub x: f32,
    /// Second component (right in FRD, east in NED).
    pub y: f32,
    /// Third component (down in both frames).
    pub z: f32,
}

impl Vec3 {
    /// The zero vector.
    pub const ZERO: Self = Self::new(0.0, 0.0, 0.0);

    /// A vector from its components.
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }

    /// A vector from an array `[x, y, z]`.
    pub const fn from_array(a: [f32; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    /// The components as an array `[x, y, z]`.
    pub const fn to_array(self) -> [f32; 3] {
        [self.x, self.y, self.z]
    }

    /// Dot product.
    #[inline]
    pub fn dot(self, o: Self) -> f32 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    /// Cross product `self x o`.
    #[inline]
    pub fn cross(self, o: Self) -> Self {
        Self::new(
            self.y * o.z - self.z * o.y,
            self.z * o.x - self.x * o.z,
            self.x * o.y - self.y * o.x,
        )
    }

    /// Squared Euclidean norm.
    #[inline]
    pub fn norm_squared(self) -> f32 {
        self.dot(self)
    }

    /// Euclidean norm.
    #[inline]
    pub fn norm(self) -> f32 {
        math::sqrt(self.norm_squared())
    }

    /// `true` when every component is finite (neither NaN nor infinite).
    #[inline]
    pub fn is_finite(self) -> bool {
        // A finite `v * 0` is a signed zero; an infinite or NaN one is NaN,
        // and NaN survives the sum. Three multiplications and one compare on
        // the FPU instead of three bit tests through the integer unit.
        self.x * 0.0 + self.y * 0.0 + self.z * 0.0 == 0.0
    }

    /// Component `i` (0 `x`, 1 `y`, 2 `z`); `None` for any other index.
    #[inline]
    pub fn get(self, i: usize) -> Option<f32> {
        match i {
            0 => Some(self.x),
            1 => Some(self.y),
            2 => Some(self.z),
            _ => None,
        }
    }

    /// The vector scaled so that no component exceeds `limit` in norm; a
    /// vector shorter than `limit` is returned as it is.
    #[inline]
    pub fn clamp_norm(self, limit: f32) -> Self {
        let n2 = self.norm_squared();
        if n2 > limit * limit && n2 > 0.0 {
            self * (limit / math::sqrt(n2))
        } else {
            self
        }
    }
}

impl From<[f32; 3]> for Vec3 {
    /// `[x, y, z]`.
    fn from(a: [f32; 3]) -> Self {
        Self::from_array(a)
    }
}

impl From<Vec3> for [f32; 3] {
    /// `[x, y, z]`.
    fn from(v: Vec3) -> Self {
        v.to_array()
    }
}

impl Add for Vec3 {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl AddAssign for Vec3 {
    #[inline]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}

impl Sub for Vec3 {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl SubAssign for Vec3 {
    #[inline]
    fn sub_assign(&mut self, o: Self) {
        *self = *self - o;
    }
}

impl Neg for Vec3 {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self::new(-self.x, -self.y, -self.z)
    }
}

impl Mul<f32> for Vec3 {
    type Output = Self;
    #[inline]
    fn mul(self, k: f32) -> Self {
        Self::new(self.x * k, self.y * k, self.z * k)
    }
}

/// Wraps an angle to (-pi, pi].
///
/// Non-finite input is returned unchanged (callers validate before).
#[inline]
pub fn wrap_pi(a: f32) -> f32 {
    // Nearly every call already has its angle in range (a heading), or one
    // turn off (the sum or difference of two): a few comparisons and at most
    // one exact subtraction (Sterbenz: `a` is within a factor two of `TAU`).
    if a > -PI && a <= PI {
        return a;
    }
    let w = if a > PI { a - TAU } else { a + TAU };
    if w > -PI && w <= PI {
        return w;
    }
    wrap_far(a)
}

/// [`wrap_pi`] for angles more than a turn out of range, or not finite.
#[inline(never)]
fn wrap_far(a: f32) -> f32 {
    if !a.is_finite() {
        return a;
    }
    // The nearest multiple of 2 pi off, then one fix-up for rounding at the
    // ends; beyond 8e6 rad (where f32 spacing exceeds 1 rad) only the range
    // is owed, and the clamp keeps it.
    let mut w = math::reduce_2pi(a);
    if w > PI {
        w -= TAU;
    } else if w < -PI {
        w += TAU;
    }
    w = w.clamp(-PI, PI);
    if w <= -PI { w + TAU } else { w }
}

/// Why an attitude was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum AttitudeError {
    /// A component is NaN or infinite.
    NonFinite,
    /// Roll beyond a whole turn (outside [-2 pi, 2 pi]: no AHRS is a turn
    /// off, a unit is wrong) or pitch outside [-pi/2, pi/2].
    OutOfRange,
    /// A quaternion or down vector whose norm is too far from 1 (more than
    /// [`UNIT_TOLERANCE`]) to be a rotation or a direction: most likely a bug
    /// upstream, so it is refused rather than silently normalised.
    NotUnit,
}

impl core::fmt::Display for AttitudeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::NonFinite => "attitude is not finite",
            Self::OutOfRange => "roll or pitch out of range",
            Self::NotUnit => "quaternion or down vector is not of unit length",
        })
    }
}

impl core::error::Error for AttitudeError {}

/// Relative tolerance on the norm of a quaternion or down vector: 10 %
/// covers the drift of any working AHRS and catches a wrong unit or a zero.
pub const UNIT_TOLERANCE: f32 = 0.1;

/// The attitude of the body, as firmware has it.
///
/// Only roll and pitch (the tilt) are used; the yaw of a quaternion is ignored
/// because the heading is what this crate computes.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Attitude {
    /// Aerospace Z-Y-X Euler angles, radians. Costs two `sin`/`cos` pairs.
    Euler {
        /// Roll `phi`, rad, in [-pi, pi]; up to a turn beyond it is wrapped
        /// (an AHRS or a log may overshoot the wrap by a sample).
        roll: f32,
        /// Pitch `theta`, rad, in [-pi/2, pi/2].
        pitch: f32,
    },
    /// Unit quaternion `[w, x, y, z]` rotating body vectors into NED. No trigonometry.
    Quaternion([f32; 4]),
    /// Gravity direction (NED down axis) in body FRD: reads `(0, 0, 1)` when
    /// level. Need not be exactly unit length (it is normalised). No trigonometry.
    Down(Vec3),
}

impl Attitude {
    /// Validates the attitude and reduces it to its tilt.
    pub fn tilt(&self) -> Result<Tilt, AttitudeError> {
        match *self {
            Self::Euler { roll, pitch } => Tilt::from_euler(roll, pitch),
            Self::Quaternion(q) => Tilt::from_quaternion(q),
            Self::Down(d) => Tilt::from_down(d),
        }
    }
}

/// A validated tilt: the unit down vector in body FRD.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Tilt {
    down: Vec3,
}

impl Tilt {
    /// Level flight.
    pub const LEVEL: Self = Self {
        down: Vec3::new(0.0, 0.0, 1.0),
    };

    /// From roll and pitch, radians: roll in [-2 pi, 2 pi] (wrapped to
    /// [-pi, pi]), pitch in [-pi/2, pi/2].
    pub fn from_euler(roll: f32, pitch: f32) -> Result<Self, AttitudeError> {
        // A roll just past the wrap is the same attitude (a recorded flight
        // logged -181 deg during a flip, 35 rows refused); one beyond a turn
        // is a wrong unit. The range tests fail for NaN and infinities too;
        // only then is it worth telling the two faults apart.
        let roll = if (-PI..=PI).contains(&roll) || !(-TAU..=TAU).contains(&roll) {
            roll
        } else {
            wrap_pi(roll)
        };
        if !(-PI..=PI).contains(&roll) || !(-PI / 2.0..=PI / 2.0).contains(&pitch) {
            return Err(if roll.is_finite() && pitch.is_finite() {
                AttitudeError::OutOfRange
            } else {
                AttitudeError::NonFinite
            });
        }
        // Both within [-pi, pi] here.
        let (sr, cr) = math::sin_cos_bounded(roll);
        let (sp, cp) = math::sin_cos_bounded(pitch);
        Ok(Self {
            down: Vec3::new(-sp, sr * cp, cr * cp),
        })
    }

    /// From a unit quaternion `[w, x, y, z]` (body to NED).
    pub fn from_quaternion(q: [f32; 4]) -> Result<Self, AttitudeError> {
        let [w, x, y, z] = q;
        let n2 = w * w + x * x + y * y + z * z;
        // As in `from_down`: non-finite components fail the unit test first.
        if !unit_enough(n2) {
            return Err(if q.iter().all(|c| c.is_finite()) {
                AttitudeError::NotUnit
            } else {
                AttitudeError::NonFinite
            });
        }
        // Third row of R(q): the NED z axis seen in the body frame.
        let inv = 1.0 / n2;
        Ok(Self {
            down: Vec3::new(
                2.0 * (x * z - w * y) * inv,
                2.0 * (y * z + w * x) * inv,
                (w * w - x * x - y * y + z * z) * inv,
            ),
        })
    }

    /// From a body-frame down vector (need not be exactly unit length).
    pub fn from_down(d: Vec3) -> Result<Self, AttitudeError> {
        let n2 = d.norm_squared();
        // A NaN or infinite component fails the unit test too; only then is
        // it worth telling the two apart.
        if !unit_enough(n2) {
            return Err(if d.is_finite() {
                AttitudeError::NotUnit
            } else {
                AttitudeError::NonFinite
            });
        }
        Ok(Self {
            down: d * rsqrt_near_one(n2),
        })
    }

    /// The unit down vector in body FRD.
    pub fn down(&self) -> Vec3 {
        self.down
    }

    /// `cos(pitch)`: the horizontal length of the body nose axis.
    #[inline]
    pub fn nose_horizontal(&self) -> f32 {
        math::sqrt(math::max(1.0 - self.down.x * self.down.x, 0.0))
    }

    /// `v` in the levelled frame (see the module docs). Returns the unscaled
    /// horizontal pair `(x_l c, y_l c)` with `c = cos(pitch)`, plus `z_l`; the
    /// common factor `c` does not change a direction, so the heading needs no division.
    #[inline]
    pub fn level_scaled(&self, v: Vec3) -> (f32, f32, f32) {
        let d = self.down;
        let vd = v.dot(d);
        (v.x - vd * d.x, d.z * v.y - d.y * v.z, vd)
    }

    /// `v` in the levelled frame: `(x_l, y_l, z_l)`. `None` when the nose is
    /// within about 0.06 deg of vertical and the levelled axes are undefined.
    pub fn level(&self, v: Vec3) -> Option<Vec3> {
        let c = self.nose_horizontal();
        if c < 1e-3 {
            return None;
        }
        let (x, y, z) = self.level_scaled(v);
        let k = 1.0 / c;
        Some(Vec3::new(x * k, y * k, z))
    }
}

/// `1 / sqrt(n2)` for `n2` within the unit test's range, without a root or
/// a division: the Taylor series to second order (within 0.3 % there), then
/// two Newton steps, each squaring the relative error (about 1e-10 left,
/// below `f32` rounding).
#[inline]
fn rsqrt_near_one(n2: f32) -> f32 {
    let e = n2 - 1.0;
    let mut y = 1.0 + e * (-0.5 + 0.375 * e);
    let half = 0.5 * n2;
    y *= 1.5 - half * y * y;
    y * (1.5 - half * y * y)
}

fn unit_enough(n2: f32) -> bool {
    let lo = (1.0 - UNIT_TOLERANCE) * (1.0 - UNIT_TOLERANCE);
    let hi = (1.0 + UNIT_TOLERANCE) * (1.0 + UNIT_TOLERANCE);
    (lo..=hi).contains(&n2)
}

/// Rotates a levelled-frame horizontal pair `(x_l, y_l)` by the heading `psi`
/// into (north, east).
#[inline]
pub fn level_to_ne(x_l: f32, y_l: f32, sin_psi: f32, cos_psi: f32) -> (f32, f32) {
    (x_l * cos_psi - y_l * sin_psi, x_l * sin_psi + y_l * cos_psi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vec3_converts_from_and_to_arrays_and_get_names_only_its_axes() {
        let v = Vec3::from([1.0, 2.0, 3.0]);
        assert_eq!(v, Vec3::new(1.0, 2.0, 3.0));
        assert_eq!(<[f32; 3]>::from(v), [1.0, 2.0, 3.0]);
        assert_eq!(
            (0..4).map(|i| v.get(i)).collect::<heapless::Vec<_, 4>>(),
            [Some(1.0), Some(2.0), Some(3.0), None]
        );
        assert_eq!(v.get(usize::MAX), None);
    }

    #[test]
    fn rsqrt_near_one_is_exact_to_rounding_over_the_unit_range() {
        let lo = (1.0 - UNIT_TOLERANCE) * (1.0 - UNIT_TOLERANCE);
        let hi = (1.0 + UNIT_TOLERANCE) * (1.0 + UNIT_TOLERANCE);
        let mut worst = 0.0f64;
        for k in 0..=100_000 {
            let n2 = lo + (hi - lo) * k as f32 / 100_000.0;
            let want = 1.0 / f64::from(n2).sqrt();
            worst = worst.max((f64::from(rsqrt_near_one(n2)) - want).abs() / want);
        }
        // Two ulps of f32 at most.
        assert!(worst < 2.4e-7, "relative error {worst:e}");
    }

    #[test]
    fn is_finite_means_every_component_is() {
        let specials = [
            0.0f32,
            -0.0,
            1.0,
            -3e38,
            f32::MAX,
            f32::MIN_POSITIVE,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        for &x in &specials {
            for &y in &specials {
                for &z in &specials {
                    let v = Vec3::new(x, y, z);
                    let want = x.is_finite() && y.is_finite() && z.is_finite();
                    assert_eq!(v.is_finite(), want, "{v:?}");
                }
            }
        }
    }

    #[test]
    fn wrap_lands_in_half_open_interval() {
        for k in -20..=20 {
            let a = k as f32 * 0.7;
            let w = wrap_pi(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            let back = (a - w) / TAU;
            assert!((back - libm::roundf(back)).abs() < 1e-4, "{a} -> {w}");
        }
        for huge in [1e4f32, -3.3e5, 8.1e6, -1e9, 3e38, f32::MAX, f32::MIN] {
            let w = wrap_pi(huge);
            assert!(w > -PI && w <= PI, "{huge} -> {w}");
        }
        assert_eq!(wrap_pi(-PI), PI);
        assert_eq!(wrap_pi(PI), PI);
        assert_eq!(wrap_pi(0.0), 0.0);
    }

    #[test]
    fn euler_and_quaternion_agree() {
        for &(roll, pitch, yaw) in &[
            (0.3f32, -0.4f32, 1.0f32),
            (-1.2, 0.9, -2.5),
            (0.0, 0.0, 0.0),
        ] {
            let t1 = Tilt::from_euler(roll, pitch).unwrap();
            let (sr, cr) = libm::sincosf(roll / 2.0);
            let (sp, cp) = libm::sincosf(pitch / 2.0);
            let (sy, cy) = libm::sincosf(yaw / 2.0);
            let q = [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ];
            let t2 = Tilt::from_quaternion(q).unwrap();
            // micromath's sin/cos are good to about 1e-3.
            let tol = if cfg!(feature = "fast-math") {
                3e-3
            } else {
                1e-5
            };
            assert!((t1.down() - t2.down()).norm() < tol);
        }
    }

    #[test]
    fn bad_attitudes_are_refused() {
        assert_eq!(
            Tilt::from_euler(f32::NAN, 0.0),
            Err(AttitudeError::NonFinite)
        );
        assert_eq!(Tilt::from_euler(0.0, 2.0), Err(AttitudeError::OutOfRange));
        assert_eq!(Tilt::from_quaternion([0.0; 4]), Err(AttitudeError::NotUnit));
        assert_eq!(Tilt::from_down(Vec3::ZERO), Err(AttitudeError::NotUnit));
        assert_eq!(
            Tilt::from_down(Vec3::new(f32::INFINITY, 0.0, 1.0)),
            Err(AttitudeError::NonFinite)
        );
    }
}
