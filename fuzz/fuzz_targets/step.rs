//! Arbitrary bytes decoded into a start calibration and a sequence of
//! `Tick<6>`, driven through one `CompassPipeline`: every output must be
//! finite, the heading in (-pi, pi], the field age finite and not negative,
//! the calibration finite, and a rejected tick must leave the calibration
//! unchanged.
//!
//! Ticks come with or without a compass sample, and a sample with or without
//! an age, so the gyro-carried heading between samples is driven as well as
//! the samples themselves.
//!
//! The decoder draws each number either from a plausible range (so the
//! fuzzer reaches the estimators) or as raw `f32` bits (NaN, infinities,
//! subnormals, huge), chosen by a tag byte.

#![no_main]

use core::f32::consts::PI;

use libfuzzer_sys::fuzz_target;
use multirotor_compass::{
    Attitude, Calibration, CompassPipeline, GnssVelocity, MotorModel, Output, PipelineConfig,
    SoftIron, Status, Tick, Vec3,
};

const N: usize = 6;
const MAX_TICKS: usize = 4096;

struct Bytes<'a> {
    data: &'a [u8],
}

impl Bytes<'_> {
    fn take<const L: usize>(&mut self) -> Option<[u8; L]> {
        let (head, rest) = self.data.split_first_chunk::<L>()?;
        self.data = rest;
        Some(*head)
    }
    fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|[b]| b)
    }
    fn u16(&mut self) -> Option<u16> {
        self.take().map(u16::from_le_bytes)
    }
    fn u32(&mut self) -> Option<u32> {
        self.take().map(u32::from_le_bytes)
    }
    fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_le_bytes)
    }
    /// A value in [lo, hi] for tags below 0xC0, raw `f32` bits otherwise.
    fn f32(&mut self, lo: f32, hi: f32) -> Option<f32> {
        let tag = self.u8()?;
        if tag < 0xC0 {
            let v = f32::from(self.u16()?) / f32::from(u16::MAX);
            Some(lo + (hi - lo) * v)
        } else {
            self.u32().map(f32::from_bits)
        }
    }
    fn vec3(&mut self, lo: f32, hi: f32) -> Option<Vec3> {
        Some(Vec3::new(
            self.f32(lo, hi)?,
            self.f32(lo, hi)?,
            self.f32(lo, hi)?,
        ))
    }

    fn calibration(&mut self) -> Option<Calibration<N>> {
        let flags = self.u8()?;
        if flags & 1 == 0 {
            return Some(Calibration::empty());
        }
        let mut motor = MotorModel::<N>::zero();
        for m in motor.coeffs.iter_mut() {
            for axis in m.iter_mut() {
                for c in axis.iter_mut() {
                    *c = self.f32(-0.05, 0.05)?;
                }
            }
        }
        motor.reference_voltage_v = if flags & 2 != 0 {
            Some(self.f32(18.0, 26.0)?)
        } else {
            None
        };
        Some(Calibration {
            motor,
            hard_iron_g: self.vec3(-0.4, 0.4)?,
            motor_collective_g: if flags & 16 != 0 {
                self.vec3(-0.2, 0.2)?
            } else {
                Vec3::ZERO
            },
            yaw_bias_rad: self.f32(-3.0, 3.0)?,
            field_strength_g: if flags & 4 != 0 {
                Some(self.f32(0.3, 0.7)?)
            } else {
                None
            },
            inclination_rad: if flags & 8 != 0 {
                Some(self.f32(-1.2, 1.2)?)
            } else {
                None
            },
            soft_iron: if flags & 32 != 0 {
                SoftIron {
                    xx: self.f32(0.8, 1.2)?,
                    yy: self.f32(0.8, 1.2)?,
                    zz: self.f32(0.8, 1.2)?,
                    xy: self.f32(-0.2, 0.2)?,
                    xz: self.f32(-0.2, 0.2)?,
                    yz: self.f32(-0.2, 0.2)?,
                }
            } else {
                SoftIron::IDENTITY
            },
        })
    }

    fn tick(&mut self, now: &mut u64) -> Option<Tick<N>> {
        // Bits 0-2: how time moves; bit 3: no compass sample on this tick;
        // bit 4: the sample's age follows (bit 5: as raw `u32` microseconds).
        let time = self.u8()?;
        *now = match time % 8 {
            0..=5 => now.saturating_add(u64::from(self.u16()?) * 4),
            6 => now.saturating_sub(u64::from(self.u32()?)),
            _ => self.u64()?,
        };
        let field_g = if time & 8 == 0 {
            Some(self.vec3(-0.9, 0.9)?)
        } else {
            None
        };
        let field_age_us = match (time & 16 != 0, time & 32 != 0) {
            (false, _) => 0,
            (true, false) => u32::from(self.u16()?) * 4,
            (true, true) => self.u32()?,
        };
        let attitude = match self.u8()? % 4 {
            0 | 1 => Attitude::Euler {
                roll: self.f32(-0.6, 0.6)?,
                pitch: self.f32(-0.6, 0.6)?,
            },
            2 => Attitude::Quaternion([
                self.f32(-1.0, 1.0)?,
                self.f32(-1.0, 1.0)?,
                self.f32(-1.0, 1.0)?,
                self.f32(-1.0, 1.0)?,
            ]),
            _ => Attitude::Down(self.vec3(-1.0, 1.0)?),
        };
        let mut motors = [0.0f32; N];
        for m in motors.iter_mut() {
            *m = self.f32(0.0, 1.0)?;
        }
        let opt = self.u8()?;
        let supply_v = if opt & 1 != 0 {
            Some(self.f32(18.0, 26.0)?)
        } else {
            None
        };
        let gnss = if opt & 2 != 0 {
            Some(GnssVelocity {
                north_m_s: self.f32(-10.0, 10.0)?,
                east_m_s: self.f32(-10.0, 10.0)?,
                down_m_s: Some(self.f32(-2.0, 2.0)?),
                speed_accuracy_m_s: if opt & 4 != 0 {
                    Some(self.f32(0.0, 1.0)?)
                } else {
                    None
                },
            })
        } else {
            None
        };
        let forward_only = (opt & 8 != 0).then_some(opt & 16 != 0);
        let gyro_rad_s = if opt & 32 != 0 {
            Some(self.vec3(-1.0, 1.0)?)
        } else {
            None
        };
        let accel_m_s2 = if opt & 64 != 0 {
            Some(self.vec3(-12.0, 12.0)?)
        } else {
            None
        };
        Some(Tick {
            time_us: *now,
            field_g,
            field_age_us,
            attitude,
            motors,
            supply_v,
            gnss,
            forward_only,
            gyro_rad_s,
            accel_m_s2,
        })
    }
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
        && c.motor_collective_g.is_finite()
        && c.yaw_bias_rad.is_finite()
        && c.field_strength_g.is_none_or(f32::is_finite)
        && c.inclination_rad.is_none_or(f32::is_finite)
}

fn check_output(out: &Output) {
    assert!(
        out.field_g.is_finite(),
        "non-finite field {:?}",
        out.field_g
    );
    assert!(
        out.hard_iron_g.is_finite(),
        "non-finite hard iron {:?}",
        out.hard_iron_g
    );
    assert!(
        out.motor_collective_g.is_finite(),
        "non-finite learned motor field {:?}",
        out.motor_collective_g
    );
    assert!(
        out.yaw_bias_rad.is_finite(),
        "non-finite bias {}",
        out.yaw_bias_rad
    );
    if let Some(age) = out.field_age_s {
        assert!(age.is_finite() && age >= 0.0, "field age {age}");
    }
    if let Ok(h) = out.heading_rad {
        assert!(h.is_finite() && h > -PI && h <= PI, "heading {h}");
    }
}

fuzz_target!(|data: &[u8]| {
    let mut bytes = Bytes { data };
    let Some(cal) = bytes.calibration() else {
        return;
    };
    let config = PipelineConfig::default();
    let mut p = CompassPipeline::<N>::with_calibration(config, &cal).unwrap_or_else(|_| {
        CompassPipeline::new(config, MotorModel::zero()).expect("default config")
    });
    let mut now = 1_000_000u64;
    for _ in 0..MAX_TICKS {
        let Some(tick) = bytes.tick(&mut now) else {
            break;
        };
        let before = p.calibration();
        let out = p.step(&tick);
        check_output(&out);
        let after = p.calibration();
        assert!(cal_is_finite(&after), "non-finite calibration {after:?}");
        if out.status.contains(Status::REJECTED) {
            assert!(out.heading_rad.is_err(), "rejected tick with a heading");
            assert_eq!(after, before, "a rejected tick changed the calibration");
        }
    }
});
