//! Arbitrary bytes into `persist::from_bytes::<6>`; when it accepts, the
//! calibration must be finite, `CompassPipeline::with_calibration` must take
//! it and one step must give finite output.
//!
//! Each input is tried twice: as it is (length, magic, version and checksum
//! checks) and as the body of a blob with a valid header and a recomputed
//! CRC-32/ISO-HDLC (the value checks behind the checksum, which random bytes
//! almost never reach). The first input byte is that blob's flags.

#![no_main]

use core::f32::consts::PI;

use crc::{CRC_32_ISO_HDLC, Crc};
use libfuzzer_sys::fuzz_target;
use multirotor_compass::persist::{self, MAGIC, VERSION, blob_len};
use multirotor_compass::{Attitude, Vec3};
use multirotor_compass::{CompassPipeline, PipelineConfig, Tick};

const N: usize = 6;
const LEN: usize = blob_len(N);
const CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

fn check(bytes: &[u8]) {
    let Ok(cal) = persist::from_bytes::<N>(bytes) else {
        return;
    };
    let finite = cal
        .motor
        .coeffs
        .iter()
        .flatten()
        .flatten()
        .all(|x| x.is_finite())
        && cal.motor.reference_voltage_v.is_none_or(f32::is_finite)
        && cal.hard_iron_g.is_finite()
        && cal.motor_collective_g.is_finite()
        && cal.yaw_bias_rad.is_finite()
        && cal.field_strength_g.is_none_or(f32::is_finite)
        && cal.inclination_rad.is_none_or(f32::is_finite);
    assert!(
        finite,
        "from_bytes accepted a non-finite calibration {cal:?}"
    );
    let mut p = CompassPipeline::<N>::with_calibration(PipelineConfig::default(), &cal)
        .unwrap_or_else(|e| panic!("with_calibration refused {cal:?}: {e:?}"));
    let attitude = Attitude::Euler {
        roll: 0.05,
        pitch: -0.02,
    };
    let out = p.step(
        &Tick::new(1, attitude, [0.5; N])
            .with_field(Vec3::new(0.2, 0.05, 0.4))
            .with_supply_v(22.0),
    );
    assert!(
        out.field_g.is_finite()
            && out.hard_iron_g.is_finite()
            && out.motor_collective_g.is_finite()
            && out.yaw_bias_rad.is_finite(),
        "non-finite output {out:?} from {cal:?}"
    );
    if let Ok(h) = out.heading_rad {
        assert!(
            h.is_finite() && h > -PI && h <= PI,
            "heading {h} from {cal:?}"
        );
    }
}

fuzz_target!(|data: &[u8]| {
    check(data);
    if let Some((&flags, body)) = data.split_first() {
        let mut b = [0u8; LEN];
        b[..4].copy_from_slice(&MAGIC);
        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
        b[6..8].copy_from_slice(&(N as u16).to_le_bytes());
        b[8] = flags;
        let n = body.len().min(LEN - 13);
        b[9..9 + n].copy_from_slice(&body[..n]);
        let crc = CRC.checksum(&b[..LEN - 4]);
        b[LEN - 4..].copy_from_slice(&crc.to_le_bytes());
        check(&b);
    }
});
