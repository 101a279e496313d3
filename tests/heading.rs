//! Tilt-compensated heading: against an independent f64 model of the field
//! over the attitude envelope, the yaw property, and every error case.

mod common;

use common::angle_err;
use multirotor_compass::experts::frame::{Attitude, AttitudeError, Tilt, Vec3};
use multirotor_compass::experts::heading::{
    HeadingConfig, HeadingError, angle_diff, magnetic_heading, true_heading,
};
use proptest::prelude::*;
use std::f64::consts::PI;

/// Required agreement with the model, rad, for the trig-free tilts
/// (quaternion, down vector). With the `fast-math` feature the arctangent is
/// micromath's, good to 0.0028 rad, so the bound is 0.003 instead.
const TOL: f64 = if cfg!(feature = "fast-math") {
    0.003
} else {
    1e-4
};

/// The same for a tilt from Euler angles. With `fast-math`, micromath's
/// sin/cos (0.002) tilt the levelled frame, and a steep field turns that into
/// heading error: 0.0173 rad measured at 80 deg inclination, hence 0.02.
const TOL_EULER: f64 = if cfg!(feature = "fast-math") {
    0.02
} else {
    1e-4
};

fn tol(form: &str) -> f64 {
    if form == "euler" { TOL_EULER } else { TOL }
}

type Mat = [[f64; 3]; 3];

fn mul(a: &Mat, b: &Mat) -> Mat {
    let mut c = [[0.0; 3]; 3];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, cij) in row.iter_mut().enumerate() {
            *cij = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// Body-to-NED `R = Rz(yaw) Ry(pitch) Rx(roll)`, built from the three
/// elementary rotations rather than the closed form the crate uses.
fn rotation(roll: f64, pitch: f64, yaw: f64) -> Mat {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rx = [[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]];
    let ry = [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]];
    let rz = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
    mul(&rz, &mul(&ry, &rx))
}

/// `R^T v`: a NED vector seen in the body frame.
fn to_body(r: &Mat, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| (0..3).map(|j| r[j][i] * v[j]).sum())
}

/// Earth field in NED: strength `f`, inclination (down positive) and declination.
fn earth_field(f: f64, inclination: f64, declination: f64) -> [f64; 3] {
    let h = f * inclination.cos();
    [
        h * declination.cos(),
        h * declination.sin(),
        f * inclination.sin(),
    ]
}

fn f32v(v: [f64; 3]) -> Vec3 {
    Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

/// Hamilton product `a b` of quaternions `[w, x, y, z]`.
fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// The body-to-NED quaternion as the product of the three axis rotations.
fn quaternion(roll: f64, pitch: f64, yaw: f64) -> [f32; 4] {
    let axis = |angle: f64, k: usize| {
        let mut q = [(angle / 2.0).cos(), 0.0, 0.0, 0.0];
        q[k] = (angle / 2.0).sin();
        q
    };
    let q = qmul(axis(yaw, 3), qmul(axis(pitch, 2), axis(roll, 1)));
    q.map(|c| c as f32)
}

/// The three attitude forms of one roll, pitch and yaw.
fn attitudes(roll: f64, pitch: f64, yaw: f64) -> [(&'static str, Attitude); 3] {
    let r = rotation(roll, pitch, yaw);
    [
        (
            "euler",
            Attitude::Euler {
                roll: roll as f32,
                pitch: pitch as f32,
            },
        ),
        (
            "quaternion",
            Attitude::Quaternion(quaternion(roll, pitch, yaw)),
        ),
        // Third row of R: the NED down axis in the body frame.
        ("down", Attitude::Down(f32v(r[2]))),
    ]
}

fn deg(d: f64) -> f64 {
    d.to_radians()
}

fn in_range(h: f32) -> bool {
    h > -std::f32::consts::PI && h <= std::f32::consts::PI
}

#[test]
fn heading_equals_yaw_over_the_envelope() {
    let cfg = HeadingConfig::default();
    let mut worst = [0.0f64; 3];
    let mut cases = 0usize;
    for inclination in [0.0, 30.0, 60.0, 80.0] {
        for declination in [0.0, 12.5, -47.0, 179.0] {
            let b_n = earth_field(0.5, deg(inclination), deg(declination));
            for roll in (-7..=7).map(|k| f64::from(k) * 10.0) {
                for pitch in (-7..=7).map(|k| f64::from(k) * 10.0) {
                    for yaw in (-12..12).map(|k| f64::from(k) * 15.0) {
                        let (r, p, y) = (deg(roll), deg(pitch), deg(yaw));
                        let b = f32v(to_body(&rotation(r, p, y), b_n));
                        for (k, (form, att)) in attitudes(r, p, y).into_iter().enumerate() {
                            let tilt = att.tilt().unwrap();
                            let h = true_heading(b, &tilt, deg(declination) as f32, &cfg)
                                .unwrap_or_else(|e| {
                                    panic!("{form} r{roll} p{pitch} y{yaw} i{inclination}: {e}")
                                });
                            let m = magnetic_heading(b, &tilt, &cfg).unwrap();
                            assert!(in_range(h) && in_range(m), "{h} {m}");
                            let e = angle_err(f64::from(h), y);
                            let em = angle_err(f64::from(m), y - deg(declination));
                            assert!(
                                e.abs() <= tol(form) && em.abs() <= tol(form),
                                "{form} roll {roll} pitch {pitch} yaw {yaw} incl {inclination} \
                                 decl {declination}: heading {h}, error {e:e} / {em:e} rad"
                            );
                            worst[k] = worst[k].max(e.abs());
                            cases += 1;
                        }
                    }
                }
            }
        }
    }
    assert_eq!(cases, 4 * 4 * 15 * 15 * 24 * 3);
    println!(
        "worst heading error (euler, quaternion, down): {:.2e} {:.2e} {:.2e} rad over {cases} cases",
        worst[0], worst[1], worst[2]
    );
}

#[test]
fn heading_does_not_depend_on_field_units_or_attitude_scale() {
    let cfg = HeadingConfig::default();
    let (r, p, y) = (deg(35.0), deg(-50.0), deg(-123.0));
    let b = to_body(&rotation(r, p, y), earth_field(0.5, deg(65.0), 0.0));
    // Gauss, milligauss, microtesla, nanotesla, and tiny / huge raw counts.
    for scale in [1.0, 1e3, 100.0, 1e5, 1e-15, 1e15] {
        let field = f32v(b.map(|c| c * scale));
        for (form, att) in attitudes(r, p, y) {
            let h = magnetic_heading(field, &att.tilt().unwrap(), &cfg).unwrap();
            let e = angle_err(f64::from(h), y);
            assert!(e.abs() <= tol(form), "{form} x{scale}: error {e:e}");
        }
    }
    // A down vector or quaternion a few percent off unit length means the same tilt.
    let q = quaternion(r, p, y).map(|c| c * 1.07);
    let d = f32v(rotation(r, p, y)[2]) * 0.95;
    for att in [Attitude::Quaternion(q), Attitude::Down(d)] {
        let h = magnetic_heading(f32v(b), &att.tilt().unwrap(), &cfg).unwrap();
        assert!(angle_err(f64::from(h), y).abs() <= TOL, "{att:?}: {h}");
    }
}

#[test]
fn angle_diff_wraps() {
    let pi = std::f32::consts::PI;
    for (a, b, want) in [
        (3.0f32, -3.0f32, 6.0 - 2.0 * f64::from(pi)),
        (-3.0, 3.0, 2.0 * f64::from(pi) - 6.0),
        (0.5, 0.25, 0.25),
        (pi, -pi, 0.0),
    ] {
        let d = angle_diff(a, b);
        assert!(in_range(d), "{d}");
        assert!(
            (f64::from(d) - want).abs() < 1e-6,
            "{a} - {b} = {d}, want {want}"
        );
    }
}

/// Rotates `v` about the unit axis `k` by `angle` (right hand), Rodrigues' formula.
fn rotate_about(v: [f64; 3], k: [f64; 3], angle: f64) -> [f64; 3] {
    let (s, c) = angle.sin_cos();
    let kv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
    let kxv = [
        k[1] * v[2] - k[2] * v[1],
        k[2] * v[0] - k[0] * v[2],
        k[0] * v[1] - k[1] * v[0],
    ];
    [0, 1, 2].map(|i| v[i] * c + kxv[i] * s + k[i] * kv * (1.0 - c))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Yawing the vehicle by `d` turns the field it sees by `-d` about the
    /// body down axis; the heading moves by `d`. The field is any direction
    /// and strength, not one built from a yaw, so this checks the heading
    /// against geometry alone.
    #[test]
    fn yawing_by_d_shifts_the_heading_by_d(
        roll in -80.0f64..80.0,
        pitch in -80.0f64..80.0,
        field in prop::array::uniform3(-1.0f64..1.0),
        strength in 0.01f64..100.0,
        d in -180.0f64..180.0,
    ) {
        let cfg = HeadingConfig::default();
        let down = rotation(deg(roll), deg(pitch), 0.0)[2];
        let n = field.iter().map(|c| c * c).sum::<f64>().sqrt();
        prop_assume!(n > 0.05);
        let b = field.map(|c| c * strength / n);
        // Keep away from the pole region the heading refuses (5 % of |B|).
        let along = (0..3).map(|i| b[i] * down[i]).sum::<f64>();
        prop_assume!((1.0 - (along / strength).powi(2)).sqrt() > 0.1);
        let b2 = rotate_about(b, down, -deg(d));
        let tilt = Tilt::from_down(f32v(down)).unwrap();
        let h1 = magnetic_heading(f32v(b), &tilt, &cfg).unwrap();
        let h2 = magnetic_heading(f32v(b2), &tilt, &cfg).unwrap();
        let e = angle_err(f64::from(h2) - f64::from(h1), deg(d));
        // With fast-math the difference of two headings carries two arctangent errors.
        let tol = if cfg!(feature = "fast-math") { 2.0 * TOL } else { TOL };
        prop_assert!(e.abs() <= tol, "h1 {} h2 {} d {} error {:e}", h1, h2, d, e);
        prop_assert!(in_range(h1) && in_range(h2));
    }

    /// Whatever the field, the result is an error or a heading in (-pi, pi], never NaN.
    #[test]
    fn never_nan(
        bits in prop::array::uniform3(any::<u32>()),
        roll in -180.0f64..180.0,
        pitch in -90.0f64..90.0,
        scale in 0.92f32..1.08,
        decl_bits in any::<u32>(),
    ) {
        let field = Vec3::new(
            f32::from_bits(bits[0]),
            f32::from_bits(bits[1]),
            f32::from_bits(bits[2]),
        );
        let tilt = Tilt::from_down(f32v(rotation(deg(roll), deg(pitch), 0.0)[2]) * scale).unwrap();
        let decl = f32::from_bits(decl_bits);
        if let Ok(h) = true_heading(field, &tilt, decl, &HeadingConfig::default()) {
            prop_assert!(in_range(h), "{:?} {} -> {}", field, decl, h);
        }
    }
}

fn level_field(inclination: f64) -> Vec3 {
    f32v(to_body(
        &rotation(0.0, 0.0, deg(30.0)),
        earth_field(0.5, deg(inclination), 0.0),
    ))
}

#[test]
fn non_finite_field_is_refused() {
    let cfg = HeadingConfig::default();
    let t = Tilt::LEVEL;
    for bad in [
        Vec3::new(f32::NAN, 0.2, 0.4),
        Vec3::new(0.2, f32::NAN, 0.4),
        Vec3::new(0.2, 0.1, f32::NAN),
        Vec3::new(f32::INFINITY, 0.2, 0.4),
        Vec3::new(0.2, f32::NEG_INFINITY, 0.4),
        // Finite, but its square overflows.
        Vec3::new(3e19, 3e19, 3e19),
    ] {
        assert_eq!(
            magnetic_heading(bad, &t, &cfg),
            Err(HeadingError::NonFiniteField)
        );
        assert_eq!(
            true_heading(bad, &t, 0.1, &cfg),
            Err(HeadingError::NonFiniteField)
        );
    }
}

#[test]
fn zero_field_is_refused() {
    let cfg = HeadingConfig::default();
    let tilt = Tilt::from_euler(0.3, -0.2).unwrap();
    for zero in [
        Vec3::ZERO,
        Vec3::new(-0.0, 0.0, -0.0),
        Vec3::new(1e-30, 0.0, 1e-30),
    ] {
        assert_eq!(
            magnetic_heading(zero, &tilt, &cfg),
            Err(HeadingError::ZeroField)
        );
    }
}

#[test]
fn near_the_magnetic_pole_there_is_no_heading() {
    let cfg = HeadingConfig::default();
    // The 5 % horizontal limit is an inclination of acos(0.05) = 87.13 deg.
    for (inclination, ok) in [
        (85.0, true),
        (86.9, true),
        (87.4, false),
        (89.0, false),
        (90.0, false),
    ] {
        for (roll, pitch) in [(0.0, 0.0), (40.0, -30.0), (-60.0, 60.0)] {
            let r = rotation(deg(roll), deg(pitch), deg(-100.0));
            let b = f32v(to_body(&r, earth_field(0.5, deg(inclination), 0.0)));
            let tilt = Tilt::from_down(f32v(r[2])).unwrap();
            let h = magnetic_heading(b, &tilt, &cfg);
            if ok {
                let e = angle_err(f64::from(h.unwrap()), deg(-100.0));
                // 0.5 G with a horizontal part of 1.7 % to 8.7 %: f32 rounding
                // is still far below the bound.
                assert!(e.abs() <= TOL, "incl {inclination}: error {e:e}");
            } else {
                assert_eq!(
                    h,
                    Err(HeadingError::WeakHorizontalField),
                    "incl {inclination}"
                );
            }
        }
    }
}

#[test]
fn nose_near_vertical_has_no_heading() {
    let cfg = HeadingConfig::default();
    let b_n = earth_field(0.5, deg(60.0), 0.0);
    // The 0.05 limit on cos(pitch) is a pitch of 87.13 deg.
    for pitch in [89.0, -89.0, 88.0, 90.0, -90.0] {
        for roll in [0.0, 30.0] {
            let r = rotation(deg(roll), deg(pitch), 0.4);
            let b = f32v(to_body(&r, b_n));
            for (form, att) in attitudes(deg(roll), deg(pitch), 0.4) {
                let tilt = att.tilt().unwrap();
                assert_eq!(
                    true_heading(b, &tilt, 0.0, &cfg),
                    Err(HeadingError::NoseVertical),
                    "{form} pitch {pitch}"
                );
            }
        }
    }
    let r = rotation(0.0, deg(86.0), 0.4);
    let tilt = Tilt::from_down(f32v(r[2])).unwrap();
    let h = true_heading(f32v(to_body(&r, b_n)), &tilt, 0.0, &cfg).unwrap();
    assert!(angle_err(f64::from(h), 0.4).abs() <= TOL, "pitch 86: {h}");
}

#[test]
fn non_finite_declination_is_refused() {
    let cfg = HeadingConfig::default();
    let b = level_field(60.0);
    for decl in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        assert_eq!(
            true_heading(b, &Tilt::LEVEL, decl, &cfg),
            Err(HeadingError::NonFiniteDeclination)
        );
    }
    // A declination far outside (-pi, pi] is still an angle: the result is wrapped.
    let h = true_heading(b, &Tilt::LEVEL, 0.2 + 6.0 * PI as f32, &cfg).unwrap();
    assert!(in_range(h));
    assert!(angle_err(f64::from(h), deg(30.0) + 0.2).abs() <= TOL, "{h}");
}

#[test]
fn bad_attitudes_are_refused() {
    use AttitudeError::{NonFinite, NotUnit, OutOfRange};
    let pi = std::f32::consts::PI;
    let cases: [(Attitude, AttitudeError); 15] = [
        (
            Attitude::Euler {
                roll: f32::NAN,
                pitch: 0.0,
            },
            NonFinite,
        ),
        (
            Attitude::Euler {
                roll: 0.0,
                pitch: f32::INFINITY,
            },
            NonFinite,
        ),
        (
            Attitude::Euler {
                roll: 0.0,
                pitch: 1.6,
            },
            OutOfRange,
        ),
        (
            Attitude::Euler {
                roll: 0.0,
                pitch: -1.6,
            },
            OutOfRange,
        ),
        (
            Attitude::Euler {
                roll: 7.0,
                pitch: 0.0,
            },
            OutOfRange,
        ),
        (
            Attitude::Euler {
                roll: -2.0 * pi - 0.01,
                pitch: 0.0,
            },
            OutOfRange,
        ),
        (Attitude::Quaternion([0.0; 4]), NotUnit),
        (Attitude::Quaternion([1.2, 0.0, 0.0, 0.0]), NotUnit),
        (Attitude::Quaternion([0.5, 0.5, 0.0, 0.0]), NotUnit),
        (Attitude::Quaternion([f32::NAN, 0.0, 0.0, 0.0]), NonFinite),
        (
            Attitude::Quaternion([1.0, 0.0, f32::INFINITY, 0.0]),
            NonFinite,
        ),
        (Attitude::Down(Vec3::ZERO), NotUnit),
        (Attitude::Down(Vec3::new(0.0, 0.0, 9.81)), NotUnit),
        (Attitude::Down(Vec3::new(0.0, f32::NAN, 1.0)), NonFinite),
        (
            Attitude::Down(Vec3::new(f32::NEG_INFINITY, 0.0, 1.0)),
            NonFinite,
        ),
    ];
    for (att, want) in cases {
        assert_eq!(att.tilt(), Err(want), "{att:?}");
    }
    // The edges of the valid ranges are accepted.
    for att in [
        Attitude::Euler {
            roll: pi,
            pitch: 0.0,
        },
        Attitude::Euler {
            roll: -pi,
            pitch: std::f32::consts::FRAC_PI_2,
        },
        Attitude::Quaternion([0.0, 0.0, 0.0, 1.09]),
        Attitude::Down(Vec3::new(0.0, 0.0, -0.91)),
    ] {
        assert!(att.tilt().is_ok(), "{att:?}");
    }
    // A roll past the wrap, by up to a turn, is the same attitude wrapped.
    for (over, wrapped) in [
        (-pi - 0.02, pi - 0.02),
        (pi + 0.5, -pi + 0.5),
        (2.0 * pi - 0.1, -0.1),
    ] {
        let down = |roll| Attitude::Euler { roll, pitch: 0.3 }.tilt().unwrap().down();
        let (a, b) = (down(over), down(wrapped));
        assert!((a - b).norm() < 1e-5, "{over}: {a:?} against {b:?}");
    }
}

/// The simulator and the heading agree on frames and on the sign of the
/// heading bias: the heading of the simulated Earth-plus-disturbance field is
/// the true yaw plus `rho`, and so is that of a recorded field with the
/// reference hard iron and motor interference taken off.
#[test]
fn simulated_field_gives_true_yaw_plus_bias() {
    use multirotor_compass::host::sim::{Scenario, Simulator};
    let cfg = HeadingConfig::default();
    let mut sc = Scenario::standard(11);
    // Noise-free readings, so any disagreement is a convention, not noise.
    sc.sensors.attitude_noise_rad = 0.0;
    sc.sensors.mag_noise_g = 0.0;
    let decl = sc.env.declination_told_rad;
    let mut sim = Simulator::new(sc);
    let (mut ticks, mut worst) = (0usize, 0.0f64);
    while let Some(tick) = sim.step(None) {
        let (row, truth) = (&tick.row, &tick.truth);
        assert!(
            truth.heading_bias_rad.abs() > deg(9.0) as f32,
            "rho {}",
            truth.heading_bias_rad
        );
        let tilt = Tilt::from_euler(row.roll_rad, row.pitch_rad).unwrap();
        let want = f64::from(truth.yaw_rad) + f64::from(truth.heading_bias_rad);
        let clean = row.mag_g.unwrap() - row.true_hard_iron_g.unwrap() - row.true_motor_g.unwrap();
        for field in [truth.earth_body_g, clean] {
            let h = true_heading(field, &tilt, decl, &cfg).unwrap();
            let e = angle_err(f64::from(h), want);
            assert!(
                e.abs() <= TOL_EULER,
                "t {}: heading {h}, error {e:e}",
                row.t_s
            );
            worst = worst.max(e.abs());
        }
        ticks += 1;
    }
    assert!(ticks > 10_000, "{ticks} ticks");
    println!("worst error against yaw + rho: {worst:.2e} rad over {ticks} ticks");
}
