//! The simulated flight and ground ramp that `build.rs` embedded, decoded
//! into the pipeline's ticks (outside any timed region).

use multirotor_compass::GnssVelocity;
use multirotor_compass::Tick;
use multirotor_compass::{Attitude, Vec3};

use crate::record::{self, MOTORS};

include!(concat!(env!("OUT_DIR"), "/consts.rs"));

static FLIGHT: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/flight.bin"));
static GNSS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/gnss.bin"));
static RAMP: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/ramp.bin"));

fn f32_at(b: &[u8], i: usize) -> f32 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(i..i + 4) {
        w.copy_from_slice(s);
    }
    f32::from_le_bytes(w)
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(i..i + 4) {
        w.copy_from_slice(s);
    }
    u32::from_le_bytes(w)
}

fn vec_at(b: &[u8], i: usize) -> Vec3 {
    Vec3::new(f32_at(b, i), f32_at(b, i + 4), f32_at(b, i + 8))
}

fn motors_at(b: &[u8], i: usize) -> [f32; MOTORS] {
    let mut m = [0.0; MOTORS];
    for (k, u) in m.iter_mut().enumerate() {
        *u = f32_at(b, i + 4 * k);
    }
    m
}

/// How the attitude reaches the pipeline, from a record's roll, pitch (rad)
/// and down vector.
pub type AttitudeAs = fn(f32, f32, Vec3) -> Attitude;

/// Roll and pitch, as the trace has them.
pub fn euler(roll: f32, pitch: f32, _down: Vec3) -> Attitude {
    Attitude::Euler { roll, pitch }
}

/// The body-frame down vector: the pipeline does no trigonometry.
pub fn down(_roll: f32, _pitch: f32, down: Vec3) -> Attitude {
    Attitude::Down(down)
}

/// The raw fields of one flight record.
pub struct Row {
    pub time_us: u32,
    pub flags: u32,
    pub mag_g: Vec3,
    pub roll: f32,
    pub pitch: f32,
}

fn row(b: &[u8]) -> Row {
    Row {
        time_us: u32_at(b, 0),
        flags: u32_at(b, 4),
        mag_g: vec_at(b, 8),
        roll: f32_at(b, 20),
        pitch: f32_at(b, 24),
    }
}

/// The flight, tick by tick.
pub struct Flight {
    attitude: AttitudeAs,
    records: core::slice::ChunksExact<'static, u8>,
    gnss: core::slice::ChunksExact<'static, u8>,
}

impl Flight {
    pub fn new(attitude: AttitudeAs) -> Self {
        Self {
            attitude,
            records: FLIGHT.chunks_exact(record::FLIGHT_LEN),
            gnss: GNSS.chunks_exact(record::GNSS_LEN),
        }
    }

    /// The raw rows only.
    pub fn rows(self) -> impl Iterator<Item = Row> {
        self.records.map(row)
    }
}

impl Iterator for Flight {
    type Item = Tick<MOTORS>;

    fn next(&mut self) -> Option<Tick<MOTORS>> {
        let b = self.records.next()?;
        let r = row(b);
        let has = |flag: u32| r.flags & flag != 0;
        let gnss = if has(record::GNSS) {
            self.gnss.next().map(|g| GnssVelocity {
                north_m_s: f32_at(g, 0),
                east_m_s: f32_at(g, 4),
                down_m_s: Some(f32_at(g, 8)),
                speed_accuracy_m_s: None,
            })
        } else {
            None
        };
        let off = 28 + 4 * MOTORS;
        let attitude = (self.attitude)(r.roll, r.pitch, vec_at(b, off + 28));
        Some(Tick {
            time_us: u64::from(r.time_us),
            field_g: has(record::MAG).then_some(r.mag_g),
            field_age_us: 0,
            attitude,
            motors: motors_at(b, 28),
            supply_v: has(record::SUPPLY).then(|| f32_at(b, off + 24)),
            gnss,
            forward_only: has(record::FWD_KNOWN).then(|| has(record::FWD_ONLY)),
            gyro_rad_s: has(record::GYRO).then(|| vec_at(b, off)),
            accel_m_s2: has(record::ACCEL).then(|| vec_at(b, off + 12)),
        })
    }
}

/// One tick of the ground ramp.
pub struct RampSample {
    pub time_us: u64,
    pub field_g: Vec3,
    pub motors: [f32; MOTORS],
    pub supply_v: Option<f32>,
}

/// The start of the ground ramp (baseline and first motor).
pub fn ramp() -> impl Iterator<Item = RampSample> {
    RAMP.chunks_exact(record::RAMP_LEN).map(|b| {
        let v = f32_at(b, 16 + 4 * MOTORS);
        RampSample {
            time_us: u64::from(u32_at(b, 0)),
            field_g: vec_at(b, 4),
            motors: motors_at(b, 16),
            supply_v: (v > 0.0).then_some(v),
        }
    })
}
