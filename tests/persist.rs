//! The flash blob of `persist`: exact round trips, every corruption refused
//! with the documented error, and a pipeline restored from the bytes that
//! carries on exactly where the saved one stopped.
//!
//! Corrupted blobs with a *correct* checksum are built by recomputing the
//! CRC-32/ISO-HDLC here with the `crc` crate, independently of the library,
//! so the value checks behind the checksum are reached.

mod common;

use crc::{CRC_32_ISO_HDLC, Crc};
use multirotor_compass::experts::motor::MotorModel;
use multirotor_compass::host::evaluate::fit_motor_model;
use multirotor_compass::host::replay::{TimeBase, tick_from_row};
use multirotor_compass::host::sim::{Rng, Scenario, SimTick, Simulator, Steering};
use multirotor_compass::persist::{
    self, MAGIC, MAX_LEN, PersistError, VERSION, blob_len, from_bytes, to_bytes, to_heapless,
};
use multirotor_compass::{Calibration, CompassPipeline, PipelineConfig, Tick};
use multirotor_compass::{CalibrationField, SoftIron, Vec3};

const CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Uniform `f32` in [lo, hi) from the simulator's seeded generator.
fn range(rng: &mut Rng, lo: f32, hi: f32) -> f32 {
    rng.range(f64::from(lo), f64::from(hi)) as f32
}

/// Which optional fields a synthetic calibration carries: bit 0 reference
/// voltage, bit 1 field strength, bit 2 inclination (the blob's flag bits).
fn synthetic<const N: usize>(seed: u64, optional: u8) -> Calibration<N> {
    let mut rng = Rng::new(seed);
    let mut motor = MotorModel::<N>::zero();
    for m in motor.coeffs.iter_mut() {
        for axis in m.iter_mut() {
            for c in axis.iter_mut() {
                *c = range(&mut rng, -0.2, 0.2);
            }
        }
    }
    motor.reference_voltage_v = (optional & 1 != 0).then(|| range(&mut rng, 10.0, 60.0));
    Calibration {
        motor,
        hard_iron_g: Vec3::new(
            range(&mut rng, -0.6, 0.6),
            range(&mut rng, -0.6, 0.6),
            range(&mut rng, -0.6, 0.6),
        ),
        motor_collective_g: Vec3::new(
            range(&mut rng, -0.1, 0.1),
            range(&mut rng, -0.1, 0.1),
            range(&mut rng, -0.1, 0.1),
        ),
        soft_iron: synthetic_soft_iron(&mut rng),
        yaw_bias_rad: range(&mut rng, -3.1, 3.1),
        field_strength_g: (optional & 2 != 0).then(|| range(&mut rng, 0.2, 0.7)),
        inclination_rad: (optional & 4 != 0).then(|| range(&mut rng, -1.5, 1.5)),
    }
}

/// A soft-iron matrix as the pipeline saves one: symmetric, trace 3,
/// within 5 % of the identity.
fn synthetic_soft_iron(rng: &mut Rng) -> SoftIron {
    let (a, z) = (range(rng, -0.05, 0.05), range(rng, -0.05, 0.05));
    SoftIron {
        xx: 1.0 + a - 0.5 * z,
        yy: 1.0 - a - 0.5 * z,
        zz: 1.0 + z,
        xy: range(rng, -0.05, 0.05),
        xz: range(rng, -0.05, 0.05),
        yz: range(rng, -0.05, 0.05),
    }
}

fn blob<const N: usize>(cal: &Calibration<N>) -> Vec<u8> {
    let mut buf = vec![0u8; blob_len(N)];
    assert_eq!(to_bytes(cal, &mut buf), Ok(blob_len(N)));
    buf
}

/// Rewrites the trailing CRC so the blob passes the checksum again.
fn fix_crc(b: &mut [u8]) {
    let n = b.len() - 4;
    let crc = CRC.checksum(&b[..n]);
    b[n..].copy_from_slice(&crc.to_le_bytes());
}

fn set_f32(b: &mut [u8], offset: usize, v: f32) {
    b[offset..offset + 4].copy_from_slice(&v.to_le_bytes());
}

/// Flies `scenario` closed loop with a fresh pipeline for `seconds` and
/// returns the pipeline, its config and the simulator (to carry on from there).
fn learn<const N: usize>(
    scenario: Scenario,
    seconds: f64,
) -> (
    CompassPipeline<N>,
    PipelineConfig,
    Simulator,
    TimeBase,
    Option<f32>,
) {
    let model = fit_motor_model::<N>(&scenario.vehicle, scenario.seed ^ 0xF17)
        .expect("motor fit")
        .model;
    let config = PipelineConfig {
        declination_rad: Some(scenario.env.declination_told_rad),
        ..PipelineConfig::default()
    };
    let mut p = CompassPipeline::new(config, model).expect("config");
    let mut sim = Simulator::new(scenario.with_steering(Steering::ClosedLoop));
    let mut time = TimeBase::default();
    let mut believed = None;
    while let Some(st) = sim.step(believed) {
        let tick = tick_from_row::<N>(&st.row, time.time_us(st.row.t_s));
        believed = p.step(&tick).heading_rad.ok();
        if st.row.t_s >= seconds {
            break;
        }
    }
    (p, config, sim, time, believed)
}

fn learned<const N: usize>(scenario: Scenario) -> Calibration<N> {
    let (p, ..) = learn::<N>(scenario, 150.0);
    let cal = p.calibration();
    assert!(
        cal.field_strength_g.is_some() && cal.inclination_rad.is_some(),
        "the flight should have taught the optional fields: {cal:?}"
    );
    cal
}

/// `from_bytes(to_bytes(cal)) == cal`, and bit-exact: encoding the decoded
/// calibration gives the same bytes (so no float was rounded or normalised).
fn assert_round_trip<const N: usize>(cal: &Calibration<N>, what: &str) {
    let b = blob(cal);
    assert_eq!(b.len(), blob_len(N), "{what}");
    let back = from_bytes::<N>(&b).unwrap_or_else(|e| panic!("{what}: {e}"));
    assert_eq!(&back, cal, "{what}");
    assert_eq!(blob(&back), b, "{what}: not bit-exact");
    assert_eq!(
        to_heapless(cal).as_slice(),
        b.as_slice(),
        "{what}: to_heapless"
    );
}

fn round_trips_for<const N: usize>() {
    for optional in 0..8u8 {
        for seed in 0..16u64 {
            let cal = synthetic::<N>(seed * 8 + u64::from(optional), optional);
            assert_round_trip(
                &cal,
                &format!("N = {N}, optional {optional:03b}, seed {seed}"),
            );
        }
    }
    assert_round_trip(&Calibration::<N>::empty(), &format!("N = {N}, empty"));
}

#[test]
fn round_trip_is_exact_for_every_motor_count_and_optional_field() {
    round_trips_for::<1>();
    round_trips_for::<4>();
    round_trips_for::<6>();
    round_trips_for::<8>();
    round_trips_for::<12>();
}

#[test]
fn round_trip_is_exact_for_calibrations_learned_in_flight() {
    assert_round_trip(&learned::<4>(Scenario::quad(21)), "quad, learned");
    assert_round_trip(&learned::<6>(Scenario::standard(22)), "hexa, learned");
    assert_round_trip(&learned::<8>(Scenario::octo(23)), "octo, learned");
    // Early in a flight nothing optional is known yet.
    let (p, ..) = learn::<6>(Scenario::standard(24), 1.0);
    let early = p.calibration();
    assert_eq!(early.field_strength_g, None);
    assert_eq!(early.inclination_rad, None);
    assert_round_trip(&early, "hexa, after 1 s");
}

/// The error a single-bit flip at `bit` of a valid blob must give.
fn expected_flip_error(b: &[u8], bit: usize) -> PersistError {
    let byte = bit / 8;
    let mut c = b.to_vec();
    c[byte] ^= 1 << (bit % 8);
    match byte {
        0..=3 => PersistError::Magic,
        // A flip to an older version the reader still takes reads that
        // version's layout, whose checksum is elsewhere.
        4..=5 => match u16::from_le_bytes([c[4], c[5]]) {
            1..VERSION => PersistError::Checksum,
            v => PersistError::Version(v),
        },
        6..=7 => PersistError::MotorCount(u16::from_le_bytes([c[6], c[7]])),
        8 if bit % 8 >= 3 => PersistError::Flags(c[8]),
        _ => PersistError::Checksum,
    }
}

fn every_bit_flip_is_rejected_for<const N: usize>(cal: &Calibration<N>) {
    let b = blob(cal);
    let mut c = b.clone();
    for bit in 0..8 * b.len() {
        c[bit / 8] ^= 1 << (bit % 8);
        let got = from_bytes::<N>(&c);
        assert_eq!(
            got,
            Err(expected_flip_error(&b, bit)),
            "N = {N}: flip of bit {bit} (byte {})",
            bit / 8
        );
        c[bit / 8] ^= 1 << (bit % 8);
    }
    assert_eq!(c, b);
}

#[test]
fn every_single_bit_flip_is_rejected() {
    every_bit_flip_is_rejected_for(&synthetic::<1>(1, 0b111));
    every_bit_flip_is_rejected_for(&synthetic::<4>(2, 0b000));
    every_bit_flip_is_rejected_for(&synthetic::<6>(3, 0b111));
    every_bit_flip_is_rejected_for(&synthetic::<6>(4, 0b010));
    every_bit_flip_is_rejected_for(&synthetic::<8>(5, 0b101));
    every_bit_flip_is_rejected_for(&synthetic::<12>(6, 0b111));
    every_bit_flip_is_rejected_for(&learned::<6>(Scenario::standard(25)));
}

/// Every truncation is refused; trailing bytes (the rest of a flash page)
/// are ignored.
fn every_truncation_is_rejected_for<const N: usize>(cal: &Calibration<N>) {
    let b = blob(cal);
    let len = blob_len(N);
    for k in 0..len {
        assert_eq!(
            from_bytes::<N>(&b[..k]),
            Err(PersistError::Length {
                expected: len,
                actual: k
            }),
            "N = {N}: truncated to {k}"
        );
    }
    for extra in [0u8, 0xFF] {
        let mut page = b.clone();
        page.resize(MAX_LEN.max(len + 1), extra);
        assert_eq!(
            from_bytes::<N>(&page).as_ref(),
            Ok(cal),
            "N = {N}: in a page padded with {extra:#04x}"
        );
    }
    assert_eq!(from_bytes::<N>(&b).as_ref(), Ok(cal));
}

#[test]
fn every_truncation_is_rejected_and_the_rest_of_a_page_ignored() {
    every_truncation_is_rejected_for(&synthetic::<1>(7, 0b111));
    every_truncation_is_rejected_for(&synthetic::<4>(8, 0b011));
    every_truncation_is_rejected_for(&synthetic::<6>(9, 0b111));
    every_truncation_is_rejected_for(&synthetic::<8>(10, 0b000));
    every_truncation_is_rejected_for(&synthetic::<12>(11, 0b110));
}

#[test]
fn wrong_header_fields_give_their_typed_errors_even_with_a_valid_crc() {
    let cal = synthetic::<6>(12, 0b111);
    let b = blob(&cal);
    assert_eq!(&b[..4], &MAGIC);

    let mut c = b.clone();
    c[..4].copy_from_slice(b"MCAM");
    fix_crc(&mut c);
    assert_eq!(from_bytes::<6>(&c), Err(PersistError::Magic));

    for v in [0u16, VERSION + 1, 0xFFFF] {
        let mut c = b.clone();
        c[4..6].copy_from_slice(&v.to_le_bytes());
        fix_crc(&mut c);
        assert_eq!(from_bytes::<6>(&c), Err(PersistError::Version(v)), "{v}");
    }

    for n in [0u16, 5, 7, 0xFFFF] {
        let mut c = b.clone();
        c[6..8].copy_from_slice(&n.to_le_bytes());
        fix_crc(&mut c);
        assert_eq!(from_bytes::<6>(&c), Err(PersistError::MotorCount(n)), "{n}");
    }

    for f in [0b1000u8, 0x80, 0xFF] {
        let mut c = b.clone();
        c[8] = f;
        fix_crc(&mut c);
        assert_eq!(from_bytes::<6>(&c), Err(PersistError::Flags(f)), "{f:#04x}");
    }

    // A blob for another motor count is refused as such, whatever its length.
    let quad = blob(&synthetic::<4>(13, 0b111));
    assert_eq!(from_bytes::<6>(&quad), Err(PersistError::MotorCount(4)));

    // Checks run in the documented order: a bad magic hides a bad version.
    let mut c = b.clone();
    c[0] = 0;
    c[4] = 9;
    assert_eq!(from_bytes::<6>(&c), Err(PersistError::Magic));
}

/// A version-1 blob as the version-1 code wrote it: the version-2 layout
/// without the collective motor field (12 bytes shorter, the heading bias at
/// `25 + 36 N`).
fn v1_blob<const N: usize>(cal: &Calibration<N>) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(&MAGIC);
    b.extend_from_slice(&1u16.to_le_bytes());
    b.extend_from_slice(&(N as u16).to_le_bytes());
    b.push(
        u8::from(cal.motor.reference_voltage_v.is_some())
            | (u8::from(cal.field_strength_g.is_some()) << 1)
            | (u8::from(cal.inclination_rad.is_some()) << 2),
    );
    let f = |b: &mut Vec<u8>, v: f32| b.extend_from_slice(&v.to_le_bytes());
    // Per motor, axes x, y, z, each `[a, b, c]` of `a u^3 + b u^2 + c u`.
    for c in cal.motor.coeffs.iter().flatten().flatten() {
        f(&mut b, *c);
    }
    f(&mut b, cal.motor.reference_voltage_v.unwrap_or(0.0));
    for v in cal.hard_iron_g.to_array() {
        f(&mut b, v);
    }
    f(&mut b, cal.yaw_bias_rad);
    f(&mut b, cal.field_strength_g.unwrap_or(0.0));
    f(&mut b, cal.inclination_rad.unwrap_or(0.0));
    b.extend_from_slice(&[0; 4]);
    fix_crc(&mut b);
    assert_eq!(b.len(), persist::blob_len_v1(N));
    b
}

/// A firmware update keeps the calibration: a version-1 blob restores, with
/// no collective motor field learned, from a flash page too; its
/// truncations, bit flips in its checksum and bad values are refused as
/// those of version 2.
#[test]
fn a_version_1_blob_restores() {
    fn check<const N: usize>(seed: u64, optional: u8) {
        let cal = Calibration {
            motor_collective_g: Vec3::ZERO,
            soft_iron: SoftIron::IDENTITY,
            ..synthetic::<N>(seed, optional)
        };
        let v1 = v1_blob(&cal);
        assert_eq!(from_bytes::<N>(&v1).as_ref(), Ok(&cal), "N = {N}");
        let mut page = v1.clone();
        page.resize(MAX_LEN, 0xFF);
        assert_eq!(from_bytes::<N>(&page).as_ref(), Ok(&cal), "N = {N}: page");
        let restored = CompassPipeline::<N>::with_calibration(PipelineConfig::default(), &cal)
            .expect("restores")
            .calibration();
        assert_eq!(restored.hard_iron_g, cal.hard_iron_g);
        // Written back as version 3.
        assert_eq!(from_bytes::<N>(&blob(&cal)).as_ref(), Ok(&cal));
        for k in [8, v1.len() - 1] {
            assert_eq!(
                from_bytes::<N>(&v1[..k]),
                Err(PersistError::Length {
                    expected: v1.len(),
                    actual: k
                })
            );
        }
        let mut c = v1.clone();
        let last = c.len() - 1;
        c[last] ^= 0x10;
        assert_eq!(from_bytes::<N>(&c), Err(PersistError::Checksum));
        let mut c = v1.clone();
        set_f32(&mut c, 13 + 36 * N, f32::NAN);
        fix_crc(&mut c);
        assert_eq!(
            from_bytes::<N>(&c),
            Err(PersistError::Value(CalibrationField::HardIron))
        );
    }
    check::<1>(31, 0b111);
    check::<4>(32, 0b000);
    check::<6>(33, 0b101);
    check::<12>(34, 0b111);
}

/// A version-2 blob as the version-2 code wrote it: the version-3 layout
/// without the soft-iron matrix (24 bytes shorter, the CRC at `49 + 36 N`).
fn v2_blob<const N: usize>(cal: &Calibration<N>) -> Vec<u8> {
    let mut b = blob(cal);
    b.truncate(49 + 36 * N);
    b[4..6].copy_from_slice(&2u16.to_le_bytes());
    b.extend_from_slice(&[0; 4]);
    fix_crc(&mut b);
    assert_eq!(b.len(), persist::blob_len_v2(N));
    b
}

/// A firmware update keeps the calibration: a version-2 blob restores with
/// the soft-iron matrix the identity (nothing learned yet), from a flash
/// page too, and the pipeline takes it; its truncations, a flipped checksum
/// bit and bad values are refused as those of version 3.
#[test]
fn a_version_2_blob_restores_with_no_soft_iron() {
    fn check<const N: usize>(seed: u64, optional: u8) {
        let saved = synthetic::<N>(seed, optional);
        let v2 = v2_blob(&saved);
        let cal = Calibration {
            soft_iron: SoftIron::IDENTITY,
            ..saved
        };
        assert_eq!(from_bytes::<N>(&v2).as_ref(), Ok(&cal), "N = {N}");
        let mut page = v2.clone();
        page.resize(MAX_LEN, 0xFF);
        assert_eq!(from_bytes::<N>(&page).as_ref(), Ok(&cal), "N = {N}: page");
        let restored = CompassPipeline::<N>::with_calibration(PipelineConfig::default(), &cal)
            .expect("restores")
            .calibration();
        assert_eq!(restored.hard_iron_g, cal.hard_iron_g);
        assert_eq!(restored.soft_iron, SoftIron::IDENTITY);
        for k in [8, v2.len() - 1] {
            assert_eq!(
                from_bytes::<N>(&v2[..k]),
                Err(PersistError::Length {
                    expected: v2.len(),
                    actual: k
                })
            );
        }
        let mut c = v2.clone();
        let last = c.len() - 1;
        c[last] ^= 0x10;
        assert_eq!(from_bytes::<N>(&c), Err(PersistError::Checksum));
        let mut c = v2.clone();
        set_f32(&mut c, 13 + 36 * N, f32::NAN);
        fix_crc(&mut c);
        assert_eq!(
            from_bytes::<N>(&c),
            Err(PersistError::Value(CalibrationField::HardIron))
        );
    }
    check::<1>(41, 0b111);
    check::<4>(42, 0b000);
    check::<6>(43, 0b101);
    check::<12>(44, 0b111);
}

/// Offsets of the `f32` fields after the motor coefficients.
struct Layout {
    vref: usize,
    hard_iron: usize,
    motor_collective: usize,
    yaw_bias: usize,
    strength: usize,
    inclination: usize,
    soft_iron: usize,
}

fn layout(n: usize) -> Layout {
    let vref = 9 + 36 * n;
    Layout {
        vref,
        hard_iron: vref + 4,
        motor_collective: vref + 16,
        yaw_bias: vref + 28,
        strength: vref + 32,
        inclination: vref + 36,
        soft_iron: vref + 40,
    }
}

/// Writes `v` at `offset`, fixes the CRC and expects `Value(name)`.
fn assert_value_error<const N: usize>(base: &[u8], offset: usize, v: f32, name: &str) {
    let mut c = base.to_vec();
    set_f32(&mut c, offset, v);
    fix_crc(&mut c);
    assert_eq!(
        from_bytes::<N>(&c),
        Err(PersistError::Value(match name {
            "motor" => CalibrationField::Motor,
            "hard_iron_g" => CalibrationField::HardIron,
            "motor_collective_g" => CalibrationField::MotorCollective,
            "yaw_bias_rad" => CalibrationField::YawBias,
            "field_strength_g" => CalibrationField::FieldStrength,
            "soft_iron" => CalibrationField::SoftIron,
            _ => CalibrationField::Inclination,
        })),
        "N = {N}: {v} at offset {offset} should be refused as {name}"
    );
}

fn bad_values_are_rejected_for<const N: usize>() {
    let base = blob(&synthetic::<N>(14, 0b111));
    let l = layout(N);
    let non_finite = [f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
    for slot in 0..9 * N {
        let offset = 9 + 4 * slot;
        for v in non_finite.into_iter().chain([16.5, -17.0, 1e30]) {
            assert_value_error::<N>(&base, offset, v, "motor");
        }
    }
    for v in non_finite.into_iter().chain([0.0, -12.0, 1000.5, 1e30]) {
        assert_value_error::<N>(&base, l.vref, v, "motor");
    }
    for axis in 0..3 {
        for v in non_finite.into_iter().chain([8.5, -9.0, 1e30]) {
            assert_value_error::<N>(&base, l.hard_iron + 4 * axis, v, "hard_iron_g");
            assert_value_error::<N>(
                &base,
                l.motor_collective + 4 * axis,
                v,
                "motor_collective_g",
            );
        }
    }
    for v in non_finite.into_iter().chain([3.2, -3.2, 100.0]) {
        assert_value_error::<N>(&base, l.yaw_bias, v, "yaw_bias_rad");
    }
    for v in non_finite.into_iter().chain([0.0, -0.0, -0.5, 8.5]) {
        assert_value_error::<N>(&base, l.strength, v, "field_strength_g");
    }
    for v in non_finite.into_iter().chain([1.6, -1.6, 4.0]) {
        assert_value_error::<N>(&base, l.inclination, v, "inclination_rad");
    }
    // A soft-iron entry not finite, or more than 0.3 from the identity's.
    for entry in 0..6 {
        let far = if entry < 3 {
            [1.31, 0.69]
        } else {
            [0.31, -0.31]
        };
        for v in non_finite.into_iter().chain(far) {
            assert_value_error::<N>(&base, l.soft_iron + 4 * entry, v, "soft_iron");
        }
    }
    // The limits themselves are accepted.
    let mut c = base.clone();
    set_f32(&mut c, 9, 16.0);
    set_f32(&mut c, l.vref, 1000.0);
    set_f32(&mut c, l.hard_iron, -8.0);
    set_f32(&mut c, l.yaw_bias, core::f32::consts::PI);
    set_f32(&mut c, l.strength, 8.0);
    set_f32(&mut c, l.inclination, -core::f32::consts::FRAC_PI_2);
    fix_crc(&mut c);
    let cal = from_bytes::<N>(&c).expect("values at the limits");
    assert_eq!(cal.motor.coeffs[0][0][0], 16.0);
    assert_eq!(cal.motor.reference_voltage_v, Some(1000.0));
    assert_eq!(cal.hard_iron_g.x, -8.0);
    assert_eq!(cal.field_strength_g, Some(8.0));
}

#[test]
fn a_bad_value_behind_a_valid_crc_is_rejected_as_a_value_error() {
    bad_values_are_rejected_for::<1>();
    bad_values_are_rejected_for::<6>();
    bad_values_are_rejected_for::<12>();
}

#[test]
fn to_bytes_into_a_short_buffer_is_a_length_error_and_a_long_one_is_fine() {
    let cal = synthetic::<6>(15, 0b111);
    let len = blob_len(6);
    for short in [0, 1, 4, len - 1] {
        let mut buf = vec![0xA5u8; short];
        assert_eq!(
            to_bytes(&cal, &mut buf),
            Err(PersistError::Length {
                expected: len,
                actual: short
            })
        );
        assert!(buf.iter().all(|&x| x == 0xA5), "short buffer was written");
    }
    let mut buf = [0xA5u8; MAX_LEN];
    assert_eq!(to_bytes(&cal, &mut buf), Ok(len));
    assert!(buf[len..].iter().all(|&x| x == 0xA5), "wrote past the blob");
    assert_eq!(from_bytes::<6>(&buf[..len]), Ok(cal));
    assert_eq!(MAX_LEN, persist::blob_len(12));
    let mut twelve = [0u8; MAX_LEN];
    assert_eq!(
        to_bytes(&synthetic::<12>(16, 0b111), &mut twelve),
        Ok(MAX_LEN)
    );
}

/// A pipeline restored from the blob starts with exactly the saved values and
/// then behaves bit for bit like one restored from the calibration in memory.
/// On the first tick after the restart its heading is the saved pipeline's
/// (which takes one learning step on that tick), not a cold start's.
#[test]
fn a_restored_pipeline_continues_with_exactly_the_learned_values() {
    const N: usize = 6;
    let (mut saved, config, mut sim, mut time, mut believed) =
        learn::<N>(Scenario::standard(26), 120.0);
    let cal = saved.calibration();
    assert!(cal.field_strength_g.is_some() && cal.inclination_rad.is_some());
    let mut cold = CompassPipeline::<N>::new(config, cal.motor).expect("config");

    let bytes = to_heapless(&cal);
    let read = from_bytes::<N>(&bytes).expect("blob");
    let mut restored = CompassPipeline::<N>::with_calibration(config, &read).expect("restore");
    let mut in_memory = CompassPipeline::<N>::with_calibration(config, &cal).expect("restore");
    assert_eq!(restored.calibration(), cal);

    let mut first = true;
    let mut ticks_since_restart = 0usize;
    let err = |h: f32, truth: f32| common::angle_err(f64::from(h), f64::from(truth)).to_degrees();
    let (mut sq_restored, mut sq_saved, mut n) = (0.0f64, 0.0f64, 0usize);
    while let Some(SimTick { row, truth }) = sim.step(believed) {
        let tick: Tick<N> = tick_from_row(&row, time.time_us(row.t_s));
        let out = restored.step(&tick);
        assert_eq!(out, in_memory.step(&tick), "t = {:.3} s", row.t_s);
        let continuing = saved.step(&tick);
        if first {
            // Nothing is learned on the first tick: the output is the saved state.
            assert_eq!(out.hard_iron_g, cal.hard_iron_g);
            assert_eq!(out.yaw_bias_rad, cal.yaw_bias_rad);
            assert_eq!(restored.calibration(), cal);
            first = false;
        }
        let h_cold = cold.step(&tick).heading_rad;
        // One second on, the restored pipeline's field filter (transient
        // state, not part of the calibration) has settled like the saved
        // one's: the corrected field is the same. The heading bias may
        // differ by one learning step (the saved estimator's evidence is not
        // part of the calibration).
        ticks_since_restart += 1;
        if ticks_since_restart == 200 {
            let (a, b) = (out.field_g, continuing.field_g);
            let field_deg = (a.cross(b).norm() / (a.norm() * b.norm()))
                .asin()
                .to_degrees();
            let bias_deg = (out.yaw_bias_rad - continuing.yaw_bias_rad).to_degrees();
            let h = out
                .heading_rad
                .expect("heading one second after the restart");
            let h_cold = h_cold.expect("heading");
            let d_cold = common::angle_err(f64::from(h), f64::from(h_cold)).to_degrees();
            println!(
                "after 1 s: restored - saved field {field_deg:.4} deg, heading bias {bias_deg:.3} deg; heading restored - cold {d_cold:.2} deg"
            );
            assert!(
                field_deg < 0.05,
                "restored vs saved field {field_deg:.4} deg"
            );
            assert!(
                bias_deg.abs() < 0.3,
                "restored vs saved heading bias {bias_deg:.3} deg"
            );
            assert!(
                d_cold.abs() > 5.0,
                "restored vs cold heading {d_cold:.2} deg"
            );
        }
        if let (Ok(h), Ok(hs)) = (out.heading_rad, continuing.heading_rad) {
            sq_restored += err(h, truth.yaw_rad).powi(2);
            sq_saved += err(hs, truth.yaw_rad).powi(2);
            n += 1;
        }
        believed = out.heading_rad.ok();
    }
    assert!(!first && n > 10_000, "{n} headings after the restart");
    println!(
        "after the restart: heading RMS restored {:.3} deg, saved pipeline carrying on {:.3} deg, {n} ticks",
        (sq_restored / n as f64).sqrt(),
        (sq_saved / n as f64).sqrt()
    );
}
