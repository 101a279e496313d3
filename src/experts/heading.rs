//! Tilt-compensated magnetic heading (paper eq. 3–5, corrected).
//!
//! # Derivation
//!
//! Frames as in [`crate::frame`]: body FRD, navigation NED, `R = Rz(psi)
//! Ry(theta) Rx(phi)` from body to NED. The Earth field in NED, with horizontal
//! strength `H`, vertical `Z` and declination `delta` (true = magnetic +
//! declination), is `B_n = (H cos delta, H sin delta, Z)`. The compass reads
//! `b = R^T B_n` in the body frame (eq. 3). Undo roll and pitch (the levelled
//! frame of [`crate::frame`]):
//!
//! ```text
//! b_l = Ry(theta) Rx(phi) b = Rz(psi)^T B_n = ( H cos(delta - psi), H sin(delta - psi), Z )
//! ```
//!
//! so the magnetic heading `psi_m = psi - delta` is
//!
//! ```text
//! psi_m = atan2(-b_ly, b_lx)
//!       = atan2( sin(phi) b_z - cos(phi) b_y,
//!                cos(theta) b_x + sin(phi) sin(theta) b_y + cos(phi) sin(theta) b_z )
//! ```
//!
//! The paper's eq. 5 prints `theta` (pitch) in the places where `phi` (roll)
//! belongs, and its eq. 4 is not a rotation matrix; the line above is the
//! correct form in these frames, and the tests check it over roll and pitch
//! in [-70, 70] deg, the whole yaw circle and inclinations up to 80 deg.
//!
//! # Without trigonometry
//!
//! With the body-frame down vector `d = R^T e_z` ([`crate::frame::Tilt`]) both
//! arguments above, multiplied by `cos(theta) > 0`, are
//!
//! ```text
//! y = (d x b)_x        = d_y b_z - d_z b_y
//! x = b_x - (b . d) d_x
//! psi_m = atan2(y, x)
//! ```
//!
//! which costs one dot product, two products and one `atan2`. The true heading
//! is `wrap(psi_m + delta)`.
//!
//! # When there is no heading
//!
//! The horizontal part of the field has length `|d x b|`. When it is a small
//! fraction of `|b|` (near a magnetic pole), or when the nose points nearly
//! straight up or down (`cos(theta)` small, the heading of the nose is
//! undefined), the angle would be noise: a typed [`HeadingError`] is returned
//! instead. NaN or infinite input, and a zero field, are errors too; a heading
//! is never NaN.

use crate::frame::{Tilt, Vec3, wrap_pi};
use crate::math;

/// Limits below which no heading is given.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HeadingConfig {
    /// Smallest horizontal field as a fraction of the total field,
    /// dimensionless. Default 0.05: a heading up to an inclination of
    /// about 87 deg, where 3 mG of noise in a 0.5 G field still moves it less
    /// than about 7 deg.
    pub min_horizontal_ratio: f32,
    /// Smallest `cos(pitch)`, the horizontal length of the nose axis,
    /// dimensionless. Default 0.05: pitch up to about 87 deg.
    pub min_nose_horizontal: f32,
}

impl HeadingConfig {
    /// The documented defaults, as a constant (for `const`s and `static`s).
    /// Build a configuration from it by struct update, `Self { field: value,
    /// ..Self::DEFAULT }`: configurations are not `#[non_exhaustive]` so that
    /// this works outside the crate, and a field added later comes with its
    /// default (only code that names every field breaks).
    pub const DEFAULT: Self = Self {
        min_horizontal_ratio: 0.05,
        min_nose_horizontal: 0.05,
    };
}

impl Default for HeadingConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Why no heading could be given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum HeadingError {
    /// The field has a NaN or infinite component, or is so large its square overflows.
    NonFiniteField,
    /// The field is zero.
    ZeroField,
    /// The horizontal part of the field is below
    /// [`HeadingConfig::min_horizontal_ratio`] of the total (near a magnetic pole).
    WeakHorizontalField,
    /// The nose is too close to vertical for a heading to mean anything.
    NoseVertical,
    /// The declination is NaN or infinite.
    NonFiniteDeclination,
}

impl core::fmt::Display for HeadingError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::NonFiniteField => "field is not finite",
            Self::ZeroField => "field is zero",
            Self::WeakHorizontalField => "horizontal field too weak for a heading",
            Self::NoseVertical => "nose too close to vertical for a heading",
            Self::NonFiniteDeclination => "declination is not finite",
        })
    }
}

impl core::error::Error for HeadingError {}

/// Magnetic heading of the body, rad, clockwise from magnetic north, in (-pi, pi].
///
/// `field` is the body-frame field with every body-frame disturbance already
/// removed (any unit: only its direction matters).
pub fn magnetic_heading(
    field: Vec3,
    tilt: &Tilt,
    config: &HeadingConfig,
) -> Result<f32, HeadingError> {
    levelled(field, tilt, config).map(|(x, y)| wrap_pi(math::atan2(y, x)))
}

/// The levelled horizontal field as `(x, y) = |h| cos(theta) (cos psi_m, sin psi_m)`,
/// after every check of the module docs.
fn levelled(field: Vec3, tilt: &Tilt, config: &HeadingConfig) -> Result<(f32, f32), HeadingError> {
    let total2 = field.norm_squared();
    // One range test in the common case (NaN fails it too); only then is
    // it worth telling the two faults apart.
    if !(total2 > f32::MIN_POSITIVE && total2 <= f32::MAX) {
        return Err(if total2 <= f32::MIN_POSITIVE {
            HeadingError::ZeroField
        } else {
            HeadingError::NonFiniteField
        });
    }
    let d = tilt.down();
    let nose2 = 1.0 - d.x * d.x;
    let min_nose = config.min_nose_horizontal;
    if nose2 < min_nose * min_nose {
        return Err(HeadingError::NoseVertical);
    }
    let horizontal2 = d.cross(field).norm_squared();
    let min_h = config.min_horizontal_ratio;
    // `<=`: with a ratio of 0, a field with no horizontal part at all still
    // has no heading.
    if horizontal2 <= min_h * min_h * total2 {
        return Err(HeadingError::WeakHorizontalField);
    }
    let y = d.y * field.z - d.z * field.y;
    let x = field.x - field.dot(d) * d.x;
    Ok((x, y))
}

/// A declination with its sine and cosine, computed once.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Declination {
    /// Declination, rad: true = magnetic + declination.
    pub rad: f32,
    sin: f32,
    cos: f32,
}

impl Declination {
    /// All zeros, the sine and cosine too: not a declination, the idle
    /// pipeline's placeholder until it is started.
    pub(crate) const UNSET: Self = Self {
        rad: 0.0,
        sin: 0.0,
        cos: 0.0,
    };

    /// `None` when `rad` is not finite.
    pub fn new(rad: f32) -> Option<Self> {
        rad.is_finite().then(|| {
            let (sin, cos) = math::sin_cos(rad);
            Self { rad, sin, cos }
        })
    }
}

/// True heading `psi` with its `(sin psi, cos psi)`, without trigonometry:
/// the levelled field's direction is the magnetic heading's cosine and sine,
/// turned by the declination. For callers that rotate vectors by the heading
/// (the heading-bias stage does, every tick).
pub fn true_heading_sin_cos(
    field: Vec3,
    tilt: &Tilt,
    declination: &Declination,
    config: &HeadingConfig,
) -> Result<(f32, (f32, f32)), HeadingError> {
    heading_and_rotation(field, tilt, declination, config, 1.0)
}

/// [`true_heading_sin_cos`] with the sine and cosine divided by the nose's
/// horizontal length `c = sqrt(1 - d_x^2)` (`cos(pitch)`): the factor that
/// [`Tilt::level`] divides by. A caller that rotates levelled vectors by the
/// heading can then take [`Tilt::level_scaled`] and skip that root and
/// division; here `c` shares the heading's root. `c >= min_nose_horizontal`
/// on success.
pub(crate) fn true_heading_sin_cos_per_nose(
    field: Vec3,
    tilt: &Tilt,
    declination: &Declination,
    config: &HeadingConfig,
) -> Result<(f32, (f32, f32)), HeadingError> {
    let d = tilt.down();
    heading_and_rotation(field, tilt, declination, config, 1.0 - d.x * d.x)
}

/// The heading and its `(sin, cos) / sqrt(c2)`.
#[inline(always)]
fn heading_and_rotation(
    field: Vec3,
    tilt: &Tilt,
    declination: &Declination,
    config: &HeadingConfig,
    c2: f32,
) -> Result<(f32, (f32, f32)), HeadingError> {
    let (x, y) = levelled(field, tilt, config)?;
    let psi = wrap_pi(math::atan2_inline(y, x) + declination.rad);
    // `levelled` refused a horizontal part below `min_horizontal_ratio`, and
    // a nose within `min_nose_horizontal` of vertical, so the root is > 0.
    let k = 1.0 / math::sqrt((x * x + y * y) * c2);
    // Only a zero `min_horizontal_ratio` lets a horizontal part so small
    // that its square underflows through to here.
    if k > f32::MAX {
        return Err(HeadingError::WeakHorizontalField);
    }
    let (cm, sm) = (x * k, y * k);
    let sin = sm * declination.cos + cm * declination.sin;
    let cos = cm * declination.cos - sm * declination.sin;
    Ok((psi, (sin, cos)))
}

/// True heading, rad, clockwise from true north, in (-pi, pi]:
/// the magnetic heading plus the declination (true = magnetic + declination).
pub fn true_heading(
    field: Vec3,
    tilt: &Tilt,
    declination_rad: f32,
    config: &HeadingConfig,
) -> Result<f32, HeadingError> {
    if !declination_rad.is_finite() {
        return Err(HeadingError::NonFiniteDeclination);
    }
    magnetic_heading(field, tilt, config).map(|m| wrap_pi(m + declination_rad))
}

/// The signed difference `a - b` of two angles, wrapped to (-pi, pi].
#[inline]
pub fn angle_diff(a: f32, b: f32) -> f32 {
    wrap_pi(a - b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_of_the_true_heading_match_the_angle() {
        let cfg = HeadingConfig::default();
        for k in 0..36 {
            let yaw = k as f32 * 10f32.to_radians() - 3.0;
            for &decl in &[0.0f32, 0.3, -1.2] {
                let d = Declination::new(decl).unwrap();
                let field = Vec3::new(0.25 * (decl - yaw).cos(), 0.25 * (decl - yaw).sin(), 0.4);
                let tilt = Tilt::LEVEL;
                let (psi, (s, c)) = true_heading_sin_cos(field, &tilt, &d, &cfg).unwrap();
                assert!((psi - true_heading(field, &tilt, decl, &cfg).unwrap()).abs() < 1e-6);
                // Under fast-math the angle comes from an atan2 good to about 3e-3 rad.
                let tol = if cfg!(feature = "fast-math") {
                    6e-3
                } else {
                    1e-5
                };
                assert!(
                    (s - psi.sin()).abs() < tol && (c - psi.cos()).abs() < tol,
                    "{psi} {s} {c}"
                );
                // micromath's atan2 is good to about 3e-3 rad.
                let tol_psi = if cfg!(feature = "fast-math") {
                    5e-3
                } else {
                    1e-4
                };
                assert!(
                    (crate::frame::wrap_pi(psi - yaw)).abs() < tol_psi,
                    "{psi} vs {yaw}"
                );
            }
        }
        assert!(Declination::new(f32::NAN).is_none());
    }

    #[test]
    fn a_vertical_field_has_no_heading_even_with_no_ratio_limit() {
        let cfg = HeadingConfig {
            min_horizontal_ratio: 0.0,
            ..HeadingConfig::default()
        };
        let d = Declination::new(0.0).unwrap();
        for field in [Vec3::new(0.0, 0.0, 0.5), Vec3::new(1e-30, 0.0, 0.5)] {
            assert_eq!(
                true_heading_sin_cos(field, &Tilt::LEVEL, &d, &cfg),
                Err(HeadingError::WeakHorizontalField),
                "{field:?}"
            );
        }
        // A weak but representable horizontal part still gives a heading.
        let (_, (s, c)) =
            true_heading_sin_cos(Vec3::new(1e-6, 0.0, 0.5), &Tilt::LEVEL, &d, &cfg).unwrap();
        assert!(s.abs() < 1e-6 && (c - 1.0).abs() < 1e-6);
    }

    #[test]
    fn per_nose_sin_cos_are_the_sin_cos_over_cos_pitch() {
        let cfg = HeadingConfig::default();
        let d = Declination::new(0.2).unwrap();
        let field = Vec3::new(0.2, -0.1, 0.45);
        for &(roll, pitch) in &[(0.0f32, 0.0f32), (0.3, -0.4), (-0.7, 0.9), (1.2, 1.3)] {
            let tilt = Tilt::from_euler(roll, pitch).unwrap();
            let (psi, (s, c)) = true_heading_sin_cos(field, &tilt, &d, &cfg).unwrap();
            let (psi_n, (sn, cn)) = true_heading_sin_cos_per_nose(field, &tilt, &d, &cfg).unwrap();
            let cp = tilt.nose_horizontal();
            assert_eq!(psi, psi_n);
            assert!((sn * cp - s).abs() < 2e-6 && (cn * cp - c).abs() < 2e-6);
            // What the levelled product gives: the same rotation either way.
            let a = Vec3::new(1.0, -2.0, -9.0);
            let l = tilt.level(a).unwrap();
            let (x, y, _) = tilt.level_scaled(a);
            let direct = crate::frame::level_to_ne(l.x, l.y, s, c);
            let shared = crate::frame::level_to_ne(x, y, sn, cn);
            assert!((direct.0 - shared.0).abs() < 1e-5 && (direct.1 - shared.1).abs() < 1e-5);
        }
    }
}
