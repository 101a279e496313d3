//! Properties over arbitrary input, with proptest.
//!
//! * `CompassPipeline::<6>::step` on short random sequences of ticks built
//!   from arbitrary `f32` bit patterns (NaN, infinities, subnormals, huge),
//!   arbitrary times and arbitrary optional inputs, mixed with plausible
//!   ticks so that the deeper stages are reached: it never panics, every
//!   output number is finite, the heading is in (-pi, pi], the calibration
//!   stays finite, and a rejected tick leaves the calibration unchanged.
//! * `persist::from_bytes` on arbitrary bytes, and on blobs with a valid
//!   header and checksum around arbitrary values: it never panics; what it
//!   accepts is finite and accepted by `CompassPipeline::with_calibration`.

use core::f32::consts::{FRAC_PI_2, PI};
use std::cell::Cell;

use crc::{CRC_32_ISO_HDLC, Crc};
use multirotor_compass::GnssVelocity;
use multirotor_compass::experts::frame::wrap_pi;
use multirotor_compass::persist::{self, MAGIC, VERSION, blob_len};
use multirotor_compass::{Attitude, MotorModel, Vec3};
use multirotor_compass::{Calibration, CompassPipeline, Output, PipelineConfig, Status, Tick};
use proptest::prelude::*;
use proptest::test_runner::{RngAlgorithm, TestRng, TestRunner};

const N: usize = 6;

fn config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        // Regressions are reported in the failure message; nothing is written beside the tests.
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Any `f32` at all, with the special values and the limits of the checks
/// made likely.
fn any_f32() -> impl Strategy<Value = f32> + Clone {
    prop_oneof![
        3 => any::<u32>().prop_map(f32::from_bits),
        2 => prop::sample::select(vec![
            0.0,
            -0.0,
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
            1.0,
            -1.0,
            PI,
            -PI,
            FRAC_PI_2,
            -FRAC_PI_2,
            8.0,
            8.000001,
            16.0,
            1000.0,
            1e30,
            -1e30,
        ]),
        3 => -2.0f32..2.0,
    ]
}

/// A value in a plausible range most of the time, anything at all sometimes.
fn mostly(lo: f32, hi: f32) -> impl Strategy<Value = f32> + Clone {
    prop_oneof![9 => lo..hi, 1 => any_f32()]
}

fn vec3(s: impl Strategy<Value = f32> + Clone) -> impl Strategy<Value = Vec3> {
    (s.clone(), s.clone(), s).prop_map(|(x, y, z)| Vec3::new(x, y, z))
}

fn attitude() -> impl Strategy<Value = Attitude> {
    prop_oneof![
        6 => (mostly(-0.5, 0.5), mostly(-0.5, 0.5))
            .prop_map(|(roll, pitch)| Attitude::Euler { roll, pitch }),
        1 => (any_f32(), any_f32()).prop_map(|(roll, pitch)| Attitude::Euler { roll, pitch }),
        1 => prop::array::uniform4(any_f32()).prop_map(Attitude::Quaternion),
        1 => vec3(any_f32()).prop_map(Attitude::Down),
    ]
}

fn gnss() -> impl Strategy<Value = Option<GnssVelocity>> {
    prop::option::weighted(
        0.3,
        (
            mostly(-8.0, 8.0),
            mostly(-8.0, 8.0),
            mostly(-1.0, 1.0),
            prop::option::of(mostly(0.0, 1.0)),
        )
            .prop_map(|(n, e, d, acc)| GnssVelocity {
                north_m_s: n,
                east_m_s: e,
                down_m_s: Some(d),
                speed_accuracy_m_s: acc,
            }),
    )
}

/// How a tick's time relates to the previous one.
#[derive(Clone, Copy, Debug)]
enum Time {
    /// Forward by this many µs (0 repeats the time).
    Forward(u32),
    /// Backward by this many µs (saturating at 0).
    Back(u64),
    /// Any time at all.
    Absolute(u64),
}

fn time() -> impl Strategy<Value = Time> {
    prop_oneof![
        12 => (1u32..20_000).prop_map(Time::Forward),
        1 => any::<u32>().prop_map(Time::Forward),
        1 => Just(Time::Forward(0)),
        1 => any::<u64>().prop_map(Time::Back),
        1 => any::<u64>().prop_map(Time::Absolute),
    ]
}

/// A tick without its time, which is made from a [`Time`] along the sequence.
fn tick() -> impl Strategy<Value = (Time, Tick<N>)> {
    // Compasses slower than the IMU: some ticks carry no sample.
    let field = prop_oneof![
        8 => vec3(-0.9f32..0.9).prop_map(Some),
        2 => Just(None),
        1 => vec3(any_f32()).prop_map(Some),
    ];
    let age = prop_oneof![4 => Just(0u32), 1 => 0u32..50_000, 1 => any::<u32>()];
    (
        time(),
        (field, age),
        attitude(),
        prop::array::uniform6(mostly(0.0, 1.0)),
        prop::option::of(mostly(18.0, 26.0)),
        gnss(),
        prop::option::of(any::<bool>()),
        prop::option::of(vec3(mostly(-1.0, 1.0))),
        prop::option::of(vec3(mostly(-12.0, 12.0))),
    )
        .prop_map(
            |(
                time,
                (field_g, field_age_us),
                attitude,
                motors,
                supply_v,
                gnss,
                forward_only,
                gyro,
                accel,
            )| {
                (
                    time,
                    Tick {
                        time_us: 0,
                        field_g,
                        field_age_us,
                        attitude,
                        motors,
                        supply_v,
                        gnss,
                        forward_only,
                        gyro_rad_s: gyro,
                        accel_m_s2: accel,
                    },
                )
            },
        )
}

/// A calibration to start from: nothing, or a plausible learned one.
fn start() -> impl Strategy<Value = Calibration<N>> {
    prop_oneof![
        Just(Calibration::empty()),
        (
            prop::array::uniform6(prop::array::uniform3(prop::array::uniform3(-0.05f32..0.05))),
            prop::option::of(18.0f32..26.0),
            vec3(-0.3f32..0.3),
            vec3(-0.1f32..0.1),
            -3.0f32..3.0,
            prop::option::of(0.3f32..0.7),
            prop::option::of(-1.2f32..1.2),
        )
            .prop_map(
                |(coeffs, vref, hi, motor, rho, strength, incl)| Calibration {
                    motor: MotorModel {
                        coeffs,
                        reference_voltage_v: vref,
                    },
                    hard_iron_g: hi,
                    motor_collective_g: motor,
                    soft_iron: multirotor_compass::SoftIron::IDENTITY,
                    yaw_bias_rad: rho,
                    field_strength_g: strength,
                    inclination_rad: incl,
                }
            ),
    ]
}

fn cal_is_finite(c: &Calibration<N>) -> bool {
    c.motor
        .coeffs
        .iter()
        .flatten()
        .flatten()
        .all(|x| x.is_finite())
        && c.motor.reference_voltage_v.is_none_or(f32::is_finite)
        && c.hard_iron_g.is_finite()
        && c.yaw_bias_rad.is_finite()
        && c.field_strength_g.is_none_or(f32::is_finite)
        && c.inclination_rad.is_none_or(f32::is_finite)
}

fn output_ok(out: &Output) -> Result<(), TestCaseError> {
    prop_assert!(out.field_g.is_finite(), "field {:?}", out.field_g);
    prop_assert!(
        out.hard_iron_g.is_finite(),
        "hard iron {:?}",
        out.hard_iron_g
    );
    prop_assert!(out.yaw_bias_rad.is_finite(), "bias {}", out.yaw_bias_rad);
    if let Ok(h) = out.heading_rad {
        prop_assert!(h.is_finite() && h > -PI && h <= PI, "heading {}", h);
    }
    Ok(())
}

/// A seeded runner: the same cases on every run, so the coverage counts
/// below are reproducible.
fn runner(cases: u32) -> TestRunner {
    TestRunner::new_with_rng(
        config(cases),
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    )
}

fn run<S: Strategy>(cases: u32, strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError>) {
    if let Err(e) = runner(cases).run(&strategy, test) {
        panic!("{e}");
    }
}

#[test]
fn step_never_panics_and_rejection_changes_nothing() {
    let headings = Cell::new(0u32);
    let rejected = Cell::new(0u32);
    let learned = Cell::new(0u32);
    let strategy = (start(), prop::collection::vec(tick(), 1..48));
    run(256, strategy, |(cal, ticks)| {
        let mut p = CompassPipeline::<N>::with_calibration(PipelineConfig::default(), &cal)
            .expect("a plausible calibration");
        let mut now: u64 = 1_000_000;
        for (time, mut t) in ticks {
            now = match time {
                Time::Forward(d) => now.saturating_add(u64::from(d)),
                Time::Back(d) => now.saturating_sub(d),
                Time::Absolute(a) => a,
            };
            t.time_us = now;
            let before = p.calibration();
            let diag_before = p.diagnostics();
            let out = p.step(&t);
            output_ok(&out)?;
            let after = p.calibration();
            prop_assert!(cal_is_finite(&after), "calibration {:?}", after);
            if out.status.contains(Status::REJECTED) {
                rejected.set(rejected.get() + 1);
                prop_assert!(out.heading_rad.is_err());
                prop_assert_eq!(after, before);
                let d = p.diagnostics();
                prop_assert_eq!(d.ticks_rejected, diag_before.ticks_rejected + 1);
                prop_assert_eq!(d.ticks_accepted, diag_before.ticks_accepted);
            } else {
                prop_assert_eq!(
                    p.diagnostics().ticks_accepted,
                    diag_before.ticks_accepted + 1
                );
            }
            if out.heading_rad.is_ok() {
                headings.set(headings.get() + 1);
            }
            // Random per-tick fields jump, so the hard-iron stage mostly meets
            // them through its spike gate; either path shows it was reached.
            if out.status.contains(Status::HARD_IRON_LEARNED) || out.status.contains(Status::SPIKE)
            {
                learned.set(learned.get() + 1);
            }
        }
        Ok(())
    });
    let (h, r, l) = (headings.get(), rejected.get(), learned.get());
    println!(
        "step: {h} headings, {r} rejected ticks, {l} ticks that reached the hard-iron learning or spike path"
    );
    // The mix reaches both the rejection paths and the estimators.
    assert!(h >= 500 && r >= 500 && l >= 100, "{h} {r} {l}");
}

#[test]
fn from_bytes_never_panics_on_arbitrary_bytes() {
    run(1024, prop::collection::vec(any::<u8>(), 0..400), |bytes| {
        // Random bytes are refused before the values almost always; that
        // nothing panics and what passes is usable is the property here.
        let _refused_or_ok = check_decoded(&bytes)?;
        Ok(())
    });
}

#[test]
fn from_bytes_checks_every_value_behind_a_valid_crc() {
    let accepted = Cell::new(0u32);
    let refused = Cell::new(0u32);
    // Mostly plausible values with the odd bad one, so that both outcomes occur.
    let value = prop_oneof![60 => -1.5f32..1.5, 1 => any_f32()];
    let strategy = (
        prop_oneof![8 => 0u8..8, 1 => any::<u8>()],
        prop::collection::vec(value, 9 * N + 10),
        // The soft-iron matrix's entries about the identity's.
        prop::collection::vec(prop_oneof![60 => -0.05f32..0.05, 1 => any_f32()], 6),
    );
    run(512, strategy, |(flags, values, soft)| {
        let len = blob_len(N);
        let mut b = Vec::with_capacity(len);
        b.extend_from_slice(&MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&(N as u16).to_le_bytes());
        b.push(flags);
        for v in &values {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for (v, i) in soft.iter().zip([1.0f32, 1.0, 1.0, 0.0, 0.0, 0.0]) {
            b.extend_from_slice(&(v + i).to_le_bytes());
        }
        let crc = Crc::<u32>::new(&CRC_32_ISO_HDLC).checksum(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        prop_assert_eq!(b.len(), len);
        // Only the flag and value checks can refuse this blob.
        match check_decoded(&b)? {
            Ok(()) => accepted.set(accepted.get() + 1),
            Err(persist::PersistError::Value(_)) => refused.set(refused.get() + 1),
            Err(persist::PersistError::Flags(f)) => prop_assert!(f & !7 != 0),
            Err(e) => prop_assert!(false, "unexpected {:?}", e),
        }
        Ok(())
    });
    let (a, r) = (accepted.get(), refused.get());
    println!("valid-CRC blobs: {a} accepted, {r} refused as values");
    assert!(a >= 50 && r >= 50, "{a} accepted, {r} refused");
}

/// `from_bytes` on `bytes`; when it accepts, the calibration is finite, the
/// pipeline takes it as it is (the bias in its wrapped form) and can step.
fn check_decoded(bytes: &[u8]) -> Result<Result<(), persist::PersistError>, TestCaseError> {
    let cal = match persist::from_bytes::<N>(bytes) {
        Ok(c) => c,
        Err(e) => return Ok(Err(e)),
    };
    prop_assert!(cal_is_finite(&cal), "{:?}", cal);
    let p = CompassPipeline::<N>::with_calibration(PipelineConfig::default(), &cal);
    prop_assert!(p.is_ok(), "refused: {:?} for {:?}", p.as_ref().err(), cal);
    let mut p = p.expect("checked");
    let restored = p.calibration();
    // `-pi` and `pi` are the same bias; the estimator keeps (-pi, pi].
    let expected = Calibration {
        yaw_bias_rad: wrap_pi(cal.yaw_bias_rad),
        ..cal
    };
    prop_assert_eq!(restored, expected);
    let v = persist::to_heapless(&cal);
    let canonical = bytes_canonical(&cal);
    prop_assert_eq!(v.as_slice(), canonical.as_slice());
    let out = p.step(&Tick {
        time_us: 1,
        field_g: Some(Vec3::new(0.2, 0.05, 0.4)),
        field_age_us: 0,
        attitude: Attitude::Euler {
            roll: 0.05,
            pitch: -0.02,
        },
        motors: [0.5; N],
        supply_v: Some(22.0),
        gnss: None,
        forward_only: None,
        gyro_rad_s: None,
        accel_m_s2: None,
    });
    output_ok(&out)?;
    Ok(Ok(()))
}

/// The blob `to_bytes` writes for `cal`.
fn bytes_canonical(cal: &Calibration<N>) -> Vec<u8> {
    let mut b = vec![0u8; blob_len(N)];
    let n = persist::to_bytes(cal, &mut b).expect("fits");
    b.truncate(n);
    b
}
