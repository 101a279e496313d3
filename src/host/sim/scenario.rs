//! The ready-made set-ups: [`Scenario`] and its constructors, one per kind
//! of flight the tests, examples and benches run.

use std::string::String;
use std::vec;

use core::f64::consts::PI;

use crate::frame::Vec3;

use super::{
    Airframe, Environment, PassingField, Rng, Script, Segment, Sensors, Steering, Vehicle,
};

/// Flying sites of [`Scenario::hostile`], latitude and longitude, deg: from
/// a shallow dip near the equator to 75 deg.
pub const SITES: [(f32, f32); 6] = [
    (47.4, 8.5),    // Zurich
    (39.7, -105.0), // Denver
    (-33.9, 151.2), // Sydney
    (1.35, 103.8),  // Singapore
    (64.1, -21.9),  // Reykjavik
    (-23.5, -46.6), // Sao Paulo
];

/// A complete simulation set-up.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Seed of every random choice made while simulating.
    pub seed: u64,
    /// Name written to the trace metadata.
    pub name: String,
    /// The vehicle.
    pub vehicle: Vehicle,
    /// The world.
    pub env: Environment,
    /// Sensors.
    pub sensors: Sensors,
    /// What is flown.
    pub script: Script,
    /// Whose heading the autopilot believes.
    pub steering: Steering,
    /// Initial true heading, rad.
    pub initial_yaw_rad: f64,
}

impl Scenario {
    fn base(name: &str, seed: u64, airframe: Airframe) -> Self {
        let mut rng = Rng::new(seed ^ 0xB1A5);
        let mut env = Environment::default();
        env.declination_rad = rng.range(-0.3, 0.3) as f32;
        env.declination_told_rad = env.declination_rad;
        let rho = (rng.sign() * rng.range(10.0, 35.0)).to_radians();
        env.set_heading_bias(rho as f32, rng.range(0.9, 1.1) as f32);
        Self {
            seed,
            name: String::from(name),
            vehicle: Vehicle::random(airframe, seed),
            env,
            sensors: Sensors::default(),
            script: Script::Standard,
            steering: Steering::OpenLoop,
            initial_yaw_rad: rng.range(-PI, PI),
        }
    }

    /// Random hexacopter, heading bias +-(10..35) deg, the standard script.
    pub fn standard(seed: u64) -> Self {
        Self::base("standard", seed, Airframe::Hex)
    }

    /// The standard flight with the errors real flights have and the other
    /// scenarios leave out, drawn per seed: soft iron (scale +-5 %, cross
    /// terms +-3 %), the compass turned 1-3 deg from the IMU, a compass at
    /// 10-100 Hz whose samples are 5-15 ms old, GNSS at 1-10 Hz and
    /// 0.05-0.25 s late, an AHRS tilt error of 0.5-1 deg.
    pub fn hostile(seed: u64) -> Self {
        let mut s = Self::base("hostile", seed, Airframe::Hex);
        let mut rng = Rng::new(seed ^ 0x0405_711E);
        s.sensors.mag_soft_iron = Some(soft_iron(&mut rng, 0.05, 0.03));
        let axis = rng.unit_vector();
        let angle = rng.range(1.0, 3.0).to_radians();
        s.sensors.mag_misalignment_rad = axis.map(|a| (a * angle) as f32);
        s.sensors.mag_rate_hz = Some(rng.range(10.0, 100.0) as f32);
        s.sensors.mag_delay_s = rng.range(0.005, 0.015) as f32;
        s.sensors.gnss_rate_hz = [1.0, 2.0, 5.0, 10.0][(rng.range(0.0, 3.999)) as usize];
        s.sensors.gnss_latency_s = rng.range(0.05, 0.25) as f32;
        s.sensors.attitude_noise_rad = rng.range(0.5, 1.0).to_radians() as f32;
        let (lat, lon) = SITES[(rng.range(0.0, SITES.len() as f64 - 1e-9)) as usize];
        let placed = s.env.at_site(
            crate::earth_field::GeoPosition {
                latitude_deg: lat,
                longitude_deg: lon,
                altitude_m: 300.0,
            },
            crate::earth_field::CalendarDate {
                year: 2026,
                month: 6,
                day: 1,
            },
            &mut rng,
        );
        debug_assert!(placed, "every site is inside the model");
        s
    }

    /// The standard flight with soft iron alone: scale within +-`scale` and
    /// cross terms within +-`cross` per entry (symmetric), nothing else
    /// unusual.
    pub fn soft_iron_only(seed: u64, scale: f64, cross: f64) -> Self {
        let mut s = Self::base("soft-iron", seed, Airframe::Hex);
        let mut rng = Rng::new(seed ^ 0x50F7_1205);
        s.sensors.mag_soft_iron = Some(soft_iron(&mut rng, scale, cross));
        s
    }

    /// Soft iron at its worst beside what could pass for it: scale +-10 %,
    /// cross terms +-5 %, on a vehicle with no ground ramp (its motor field,
    /// 5-15 % of |B| at full command, unmodelled), an AHRS tilt error of
    /// 0.5-1 deg and the compass 1-3 deg off the IMU, flown through many
    /// turns at 10-20 deg of tilt ([`Script::TiltedTurns`]).
    pub fn soft_iron_rich(seed: u64) -> Self {
        let mut s = Self::base("soft-iron-rich", seed, Airframe::Hex)
            .with_script(Script::TiltedTurns)
            .with_motor_field_for_no_ramp(seed);
        let mut rng = Rng::new(seed ^ 0x50F7_121C);
        s.sensors.mag_soft_iron = Some(soft_iron(&mut rng, 0.10, 0.05));
        let axis = rng.unit_vector();
        let angle = rng.range(1.0, 3.0).to_radians();
        s.sensors.mag_misalignment_rad = axis.map(|a| (a * angle) as f32);
        s.sensors.attitude_noise_rad = rng.range(0.5, 1.0).to_radians() as f32;
        s
    }

    /// [`Scenario::hostile`] on a vehicle that never had a ground ramp: its
    /// motors add 5-15 % of |B| at full command (about a third of that at
    /// hover), which the pipeline, flown without a motor model, does not
    /// know.
    pub fn hostile_no_ramp(seed: u64) -> Self {
        let mut s = Self::hostile(seed).with_motor_field_for_no_ramp(seed);
        s.name = String::from("hostile-no-ramp");
        s
    }

    /// [`Scenario::standard`] flown with its climbs
    /// ([`Script::StandardClimbs`]) on a vehicle that never had a ground
    /// ramp: its motors add 5-15 % of |B| at full command, unmodelled.
    pub fn standard_no_ramp(seed: u64) -> Self {
        let mut s = Self::standard(seed)
            .with_script(Script::StandardClimbs)
            .with_motor_field_for_no_ramp(seed);
        s.name = String::from("standard-no-ramp");
        s
    }

    /// The same scenario with a motor field of 5-15 % of |B| at full
    /// command (about a third of that at hover), drawn from `seed`.
    fn with_motor_field_for_no_ramp(mut self, seed: u64) -> Self {
        let mut rng = Rng::new(seed ^ 0x0_4A3B);
        let full = rng.range(0.05, 0.15);
        let p = f64::from(self.vehicle.current_exponent);
        let hover = full * (1.0f64 / 3.0).sqrt().powf(p);
        let field = f64::from(self.env.field_g);
        let fresh =
            Vehicle::random_with(Airframe::Hex, seed, 0.1..0.6, hover..hover * 1.0001, field);
        self.vehicle.motor_field_g = fresh.motor_field_g;
        self.vehicle.current_exponent = fresh.current_exponent;
        self
    }

    /// Standard, with a 6 m/s wind from a random direction and 1.5 m/s gusts.
    pub fn windy(seed: u64) -> Self {
        let mut s = Self::base("windy", seed, Airframe::Hex);
        let dir = Rng::new(seed ^ 0x3140).range(-PI, PI);
        s.env.wind_ned_m_s = [(6.0 * dir.cos()) as f32, (6.0 * dir.sin()) as f32];
        s.env.gust_m_s = 1.5;
        s
    }

    /// Standard, with the battery losing 10 % of its voltage over the flight.
    pub fn battery_sag(seed: u64) -> Self {
        let mut s = Self::base("battery-sag", seed, Airframe::Hex);
        s.sensors.supply_sag = 0.10;
        s
    }

    /// A 15 kg agricultural hexacopter whose motors bend the field by
    /// 0.3–0.4 |B| at hover.
    pub fn agricultural(seed: u64) -> Self {
        let mut s = Self::base("agricultural", seed, Airframe::Hex);
        s.vehicle = Vehicle::random_with(Airframe::Hex, seed, 0.1..0.6, 0.3..0.4, 0.5);
        s.vehicle.mass_kg = 15.0;
        s
    }

    /// Standard script on a random quadcopter.
    pub fn quad(seed: u64) -> Self {
        Self::base("quad", seed, Airframe::Quad)
    }

    /// Standard script on a random octocopter.
    pub fn octo(seed: u64) -> Self {
        Self::base("octo", seed, Airframe::Octo)
    }

    /// The paper's hard-iron case: 0.28 G along body x in a 0.5 G field,
    /// yawing at 30 deg/s.
    pub fn paper_hard_iron(seed: u64) -> Self {
        let mut s = Self::base("paper-hard-iron", seed, Airframe::Hex);
        s.vehicle.hard_iron_g = Vec3::new(0.28, 0.0, 0.0);
        s.env.field_g = 0.5;
        s.script = Script::PaperHardIron;
        s
    }

    /// The paper's heading-bias case: 30 deg bias, nose north, two forward-and-back runs.
    pub fn paper_yaw_bias(seed: u64) -> Self {
        let mut s = Self::base("paper-yaw-bias", seed, Airframe::Hex);
        s.env.set_heading_bias(30f32.to_radians(), 1.0);
        s.initial_yaw_rad = 0.0;
        s.script = Script::PaperYawBias;
        s
    }

    /// A quadcopter's standard flight past a field it does not carry (a
    /// structure, a vehicle, a power line): at 100-130 s a horizontal
    /// navigation-frame field of 0.2-0.35 of the Earth's strength, in a
    /// random direction, comes on over 0.2-1 s, holds for 0.5-3 s and goes
    /// again as fast.
    pub fn field_flown_past(seed: u64) -> Self {
        let mut s = Self::base("field-flown-past", seed, Airframe::Quad);
        let mut rng = Rng::new(seed ^ 0xF1E1D);
        let size = rng.range(0.2, 0.35) * f64::from(s.env.field_g);
        let dir = rng.range(-PI, PI);
        s.env.passing_field = Some(PassingField {
            at_s: rng.range(100.0, 130.0),
            hold_s: rng.range(0.5, 3.0),
            ramp_s: rng.range(0.2, 1.0),
            field_ned_g: Vec3::new((size * dir.cos()) as f32, (size * dir.sin()) as f32, 0.0),
        });
        s
    }

    /// A quadcopter's standard flight whose compass driver repeats its last
    /// reading for 1-3 s at 100-130 s.
    pub fn stuck_compass(seed: u64) -> Self {
        let mut s = Self::base("stuck-compass", seed, Airframe::Quad);
        let mut rng = Rng::new(seed ^ 0x57CC);
        s.sensors.mag_stuck_s = Some((rng.range(100.0, 130.0), rng.range(1.0, 3.0)));
        s
    }

    /// Take-off, then 20 s of hover at one heading with 4 deg of yaw
    /// wiggle, as a pilot holding a heading gives: the start of many real
    /// flights, and one that shows a learner nothing of its lateral offset.
    /// Little hard iron (5 % of |B|, a compass on a mast), an unmodelled
    /// motor field that follows the throttle (no ground ramp), and a compass
    /// whose gain is 0.7-1.3 of the true strength, the same on all axes and
    /// up to 10 % apart per axis; the standard scenario's heading bias.
    pub fn take_off_one_heading(seed: u64) -> Self {
        let mut s = Self::standard_no_ramp(seed);
        s.name = String::from("take-off-one-heading");
        let field = s.env.field_g;
        let hi = s.vehicle.hard_iron_g;
        s.vehicle.hard_iron_g = hi * (0.05 * field / hi.norm().max(1e-6));
        let mut rng = Rng::new(seed ^ 0x0_0ED1);
        let gain = rng.range(0.7, 1.3) as f32;
        let axis = |rng: &mut Rng| gain * rng.range(0.9, 1.1) as f32;
        let (gx, gy, gz) = (axis(&mut rng), axis(&mut rng), axis(&mut rng));
        s.sensors.mag_soft_iron = Some([[gx, 0.0, 0.0], [0.0, gy, 0.0], [0.0, 0.0, gz]]);
        let deg = |d: f64| d.to_radians();
        let mut segments = vec![Segment::hover(2.0), Segment::climb(2.0, 4.0)];
        for _ in 0..20 {
            segments.push(Segment::turn(deg(4.0), deg(8.0)));
            segments.push(Segment::turn(deg(-4.0), deg(8.0)));
        }
        segments.push(Segment::hover(4.0));
        s.script = Script::Segments(segments);
        s
    }

    /// An internal compass with a large offset (0.3 G in a random direction)
    /// seeing a weak field (its gain 0.7 of a 0.5 G Earth field, x up to 5 %
    /// apart), flown slowly with many level turns ([`Script::YawOnly`]), no
    /// ground ramp.
    pub fn large_offset_weak_field(seed: u64) -> Self {
        let mut s = Self::standard_no_ramp(seed).with_script(Script::YawOnly);
        s.name = String::from("large-offset-weak-field");
        s.env.field_g = 0.5;
        let mut rng = Rng::new(seed ^ 0x0_B1A5);
        let d = rng.unit_vector();
        s.vehicle.hard_iron_g = Vec3::new(d[0] as f32, d[1] as f32, d[2] as f32) * 0.3;
        let g = 0.7 * rng.range(0.95, 1.05) as f32;
        s.sensors.mag_soft_iron = Some([[g, 0.0, 0.0], [0.0, 0.7, 0.0], [0.0, 0.0, 0.7]]);
        s
    }

    /// The ground test of `vehicle` (paper Fig. 2), with 2 mG of sensor drift.
    pub fn motor_ramp(vehicle: Vehicle, seed: u64) -> Self {
        let mut s = Self::base("motor-ramp", seed, vehicle.airframe);
        s.vehicle = vehicle;
        s.script = Script::MotorRamp;
        s.sensors.mag_drift_g = 0.002;
        s
    }

    /// The same scenario steered another way.
    pub fn with_steering(mut self, steering: Steering) -> Self {
        self.steering = steering;
        self
    }

    /// The same scenario with another script.
    pub fn with_script(mut self, script: Script) -> Self {
        self.script = script;
        self
    }
}

/// A symmetric soft-iron matrix: each diagonal entry 1 +- up to `scale`,
/// each cross term +- up to `cross`, drawn from `rng`.
fn soft_iron(rng: &mut Rng, scale: f64, cross: f64) -> [[f32; 3]; 3] {
    let mut si = [[0.0f32; 3]; 3];
    for (i, row) in si.iter_mut().enumerate() {
        row[i] = (1.0 + rng.sign() * rng.range(0.0, scale)) as f32;
    }
    for (i, j) in [(0, 1), (0, 2), (1, 2)] {
        let c = (rng.sign() * rng.range(0.0, cross)) as f32;
        si[i][j] = c;
        si[j][i] = c;
    }
    si
}
