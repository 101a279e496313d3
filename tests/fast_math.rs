//! Heading accuracy of the `fast-math` build (micromath's `atan2`, `sqrt`,
//! `sin`/`cos` in place of libm's).
//!
//! ```sh
//! cargo test --features fast-math --test fast_math -- --nocapture
//! ```
//!
//! The field of a known attitude and Earth field is built in `f64`; the
//! heading the crate computes from it (`f32`, approximate maths) is compared
//! with the yaw that built it, over the whole yaw circle, roll and pitch in
//! [-60, 60] deg and inclinations from 0 to 80 deg. The tilt is given both
//! ways firmware can give it: as a down vector (the heading then sees only the
//! approximate `atan2` and `sqrt`) and as Euler angles (plus the approximate
//! `sin`/`cos` of the tilt).
#![cfg(feature = "fast-math")]

use multirotor_compass::Vec3;
use multirotor_compass::experts::frame::Tilt;
use multirotor_compass::experts::heading::angle_diff;
use multirotor_compass::experts::heading::{HeadingConfig, magnetic_heading};

/// Largest heading error allowed with a down-vector tilt, deg: well inside
/// the 1-2 deg a calibrated compass is good for.
const MAX_ERR_DOWN_DEG: f32 = 0.3;
/// Largest heading error allowed with an Euler tilt up to 60 deg of
/// inclination, deg. The approximate `sin`/`cos` tilt the down vector by
/// about 1e-3 rad, which the vertical field turns into a heading error
/// growing with `tan(inclination)`.
const MAX_ERR_EULER_DEG: f32 = 0.5;
/// The same at 80 deg of inclination (`tan` 5.7 against 1.7 at 60 deg), deg.
const MAX_ERR_EULER_STEEP_DEG: f32 = 1.5;

/// Body-to-NED rotation `Rz(yaw) Ry(pitch) Rx(roll)`, applied transposed to `v`.
fn ned_to_body(roll: f64, pitch: f64, yaw: f64, v: [f64; 3]) -> [f64; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let r = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ];
    [0, 1, 2].map(|j| (0..3).map(|i| r[i][j] * v[i]).sum())
}

struct Errors {
    max: f32,
    sum2: f64,
    n: usize,
}

impl Errors {
    fn add(&mut self, e: f32) {
        self.max = self.max.max(e.abs());
        self.sum2 += f64::from(e) * f64::from(e);
        self.n += 1;
    }
    fn rms(&self) -> f64 {
        (self.sum2 / self.n.max(1) as f64).sqrt()
    }
}

#[test]
fn fast_math_heading_stays_within_its_stated_error() {
    let cfg = HeadingConfig::default();
    let deg = |d: i32| f64::from(d).to_radians();
    let new = || Errors {
        max: 0.0,
        sum2: 0.0,
        n: 0,
    };
    let (mut down_err, mut euler_err, mut euler_steep_err) = (new(), new(), new());
    for incl in (0..=80).step_by(20) {
        let b_ned = [0.5 * deg(incl).cos(), 0.0, 0.5 * deg(incl).sin()];
        for roll in (-60..=60).step_by(10) {
            for pitch in (-60..=60).step_by(10) {
                let d = ned_to_body(deg(roll), deg(pitch), 0.0, [0.0, 0.0, 1.0]);
                let down =
                    Tilt::from_down(Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32)).unwrap();
                let euler = Tilt::from_euler(deg(roll) as f32, deg(pitch) as f32).unwrap();
                // 3.7 deg steps, so the grid does not sit on atan2's octant edges.
                for k in 0..97 {
                    let yaw = -std::f64::consts::PI + f64::from(k) * std::f64::consts::TAU / 97.0;
                    let b = ned_to_body(deg(roll), deg(pitch), yaw, b_ned);
                    let field = Vec3::new(b[0] as f32, b[1] as f32, b[2] as f32);
                    let h = magnetic_heading(field, &down, &cfg).unwrap();
                    down_err.add(angle_diff(h, yaw as f32));
                    let h = magnetic_heading(field, &euler, &cfg).unwrap();
                    let e = angle_diff(h, yaw as f32);
                    if incl <= 60 {
                        euler_err.add(e);
                    } else {
                        euler_steep_err.add(e);
                    }
                }
            }
        }
    }
    eprintln!(
        "fast-math heading error over {} attitudes: down tilt max {:.3} deg, rms {:.3} deg; \
         Euler tilt (inclination <= 60 deg) max {:.3} deg, rms {:.3} deg; \
         Euler tilt (80 deg) max {:.3} deg, rms {:.3} deg",
        down_err.n,
        down_err.max.to_degrees(),
        down_err.rms().to_degrees(),
        euler_err.max.to_degrees(),
        euler_err.rms().to_degrees(),
        euler_steep_err.max.to_degrees(),
        euler_steep_err.rms().to_degrees()
    );
    assert!(down_err.max.to_degrees() <= MAX_ERR_DOWN_DEG);
    assert!(euler_err.max.to_degrees() <= MAX_ERR_EULER_DEG);
    assert!(euler_steep_err.max.to_degrees() <= MAX_ERR_EULER_STEEP_DEG);
}
