//! Seeded, deterministic multirotor simulator (host only, `std` feature).
//!
//! One simulator serves the tests, the examples and the benches. It writes
//! [`TraceRow`]s, exactly what a recorded flight or a ground test carries, plus
//! a [`Truth`] that no firmware has.
//!
//! # What it models
//!
//! - **Earth field** of strength `field_g`, inclination and declination, plus a
//!   constant navigation-frame disturbance `nav_disturbance_g`. Together with a
//!   wrong declination in the trace metadata this turns the measured heading
//!   by a constant `rho` ([`Environment::heading_bias_rad`], paper eq. 22).
//! - **Hard iron**: a constant body-frame field.
//! - **Motor interference**, per motor a fixed body-frame direction scaled by
//!   the battery-side current `I = (u s)^p / s`, `s = V / V_nom`, with
//!   `p` in [1.6, 2.2] (deliberately not a cubic), lagging the command with
//!   a 40 ms time constant. Thrust follows `(u s)^2`, so a sagging pack needs
//!   a higher command for the same thrust and draws more battery current.
//! - **Sensors**: magnetometer noise (3 mG), slowly wandering attitude error
//!   (about 0.3 deg), gyro and accelerometer noise and accelerometer bias,
//!   GNSS velocity at 5 Hz with 0.05 m/s noise and 0.1 s latency, battery
//!   voltage, a slow magnetometer drift on the ground test.
//! - **Vehicle**: a point mass with first-order tilt and yaw-rate lag, linear
//!   drag against the air (mean wind plus Ornstein–Uhlenbeck gusts), and an X
//!   mixer (quad, hexa, octo) so that yaw and attitude changes spread the motor
//!   commands apart.
//! - **Autopilot in velocity mode** (the mechanism of paper eq. 23–26): the
//!   pilot's body-frame velocity command is turned into NED with the heading
//!   the autopilot *believes*, a PI loop on the (true) velocity makes a NED
//!   acceleration demand, and that demand is turned back into a tilt with the
//!   believed heading. The vehicle tilts in its real body frame, so a run
//!   from hover first accelerates where the nose really points and only later
//!   along the believed heading. [`Steering::OpenLoop`] believes the raw
//!   compass with only the hard iron removed (what a recorded log shows);
//!   [`Steering::ClosedLoop`] believes whatever the caller passes to
//!   [`Simulator::step`] — the pipeline's own heading in firmware.
//!
//! Everything random comes from one seeded generator: the same scenario gives
//! the same trace bit for bit.

use std::collections::VecDeque;
use std::format;
use std::string::String;
use std::vec;
use std::vec::Vec;

use core::f64::consts::{FRAC_PI_2, PI};

use crate::frame::{Tilt, Vec3, wrap_pi};
use crate::heading::{HeadingConfig, true_heading};
use crate::host::trace::{Trace, TraceKind, TraceMeta, TraceRow};

const G: f64 = 9.80665;

/// A small, fast, seeded generator (SplitMix64 seeding a xorshift64*).
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    /// A generator from a seed; every seed (0 included) gives a good stream.
    pub fn new(seed: u64) -> Self {
        let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        Self {
            state: z | 1,
            spare: None,
        }
    }

    /// Next raw 64 bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.state = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }

    /// A uniformly random unit vector.
    pub fn unit_vector(&mut self) -> [f64; 3] {
        loop {
            let v = [self.normal(), self.normal(), self.normal()];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if n > 1e-6 {
                return [v[0] / n, v[1] / n, v[2] / n];
            }
        }
    }

    /// `+1` or `-1` with equal odds.
    pub fn sign(&mut self) -> f64 {
        if self.next_u64() & 1 == 0 { 1.0 } else { -1.0 }
    }
}

/// Motor layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Airframe {
    /// Four motors, X.
    Quad,
    /// Six motors, X.
    Hex,
    /// Eight motors, X.
    Octo,
}

impl Airframe {
    /// Number of motors.
    pub fn motors(self) -> usize {
        match self {
            Self::Quad => 4,
            Self::Hex => 6,
            Self::Octo => 8,
        }
    }

    /// Per motor: angle of its arm from the nose, clockwise (rad), and spin
    /// (+1 clockwise seen from above). Adjacent motors spin opposite ways.
    pub fn layout(self) -> Vec<(f64, f64)> {
        let n = self.motors();
        (0..n)
            .map(|i| {
                let angle = PI / n as f64 + 2.0 * PI * i as f64 / n as f64;
                let spin = if i % 2 == 0 { 1.0 } else { -1.0 };
                (angle, spin)
            })
            .collect()
    }
}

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

/// The vehicle: what is fixed to the body.
#[derive(Clone, Debug, PartialEq)]
pub struct Vehicle {
    /// Motor layout.
    pub airframe: Airframe,
    /// Body-frame static interference (hard iron + sensor offset), gauss.
    pub hard_iron_g: Vec3,
    /// Per motor: interference at full current (u = 1, nominal voltage), body frame, gauss.
    pub motor_field_g: Vec<Vec3>,
    /// Exponent `p` of the current law `I = (u s)^p / s`.
    pub current_exponent: f32,
    /// Mass, kg (sets nothing but the thrust scale: thrust-to-weight is fixed at 3).
    pub mass_kg: f32,
}

impl Vehicle {
    /// A random vehicle: hard iron of 0.1–0.6 |B| in a random direction, motor
    /// interference summing to about 0.05–0.15 |B| at hover, `p` in [1.6, 2.2].
    pub fn random(airframe: Airframe, seed: u64) -> Self {
        Self::random_with(airframe, seed, 0.1..0.6, 0.05..0.15, 0.5)
    }

    /// A random vehicle with chosen ranges (fractions of `field_g`).
    pub fn random_with(
        airframe: Airframe,
        seed: u64,
        hard_iron_frac: core::ops::Range<f64>,
        motor_frac_at_hover: core::ops::Range<f64>,
        field_g: f64,
    ) -> Self {
        let mut rng = Rng::new(seed ^ 0x05EE_D0F7_EC1E);
        let n = airframe.motors();
        let hi = rng.range(hard_iron_frac.start, hard_iron_frac.end) * field_g;
        let hd = rng.unit_vector();
        let p = rng.range(1.6, 2.2);
        // Hover command with thrust-to-weight 3 is sqrt(1/3); current there is hover_u^p.
        let hover_i = (1.0f64 / 3.0).sqrt().powf(p);
        let total_at_hover =
            rng.range(motor_frac_at_hover.start, motor_frac_at_hover.end) * field_g;
        // Motors near the compass (on one side of the mast) dominate: a common
        // direction plus a per-motor spread, so that the sum does not cancel.
        let common = rng.unit_vector();
        let raw: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                let d = rng.unit_vector();
                let w = rng.range(0.3, 1.0);
                [
                    w * (0.7 * common[0] + 0.5 * d[0]),
                    w * (0.7 * common[1] + 0.5 * d[1]),
                    w * (0.7 * common[2] + 0.5 * d[2]),
                ]
            })
            .collect();
        let sum = raw
            .iter()
            .fold([0.0; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]]);
        let sum_norm = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2])
            .sqrt()
            .max(1e-9);
        let k = total_at_hover / (sum_norm * hover_i);
        Self {
            airframe,
            hard_iron_g: v3([hi * hd[0], hi * hd[1], hi * hd[2]]),
            motor_field_g: raw
                .iter()
                .map(|v| v3([k * v[0], k * v[1], k * v[2]]))
                .collect(),
            current_exponent: p as f32,
            mass_kg: match airframe {
                Airframe::Quad => 1.5,
                Airframe::Hex => 3.0,
                Airframe::Octo => 5.0,
            },
        }
    }
}

/// The world around the vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct Environment {
    /// |Earth field|, gauss.
    pub field_g: f32,
    /// Inclination (dip), rad, positive down (northern hemisphere).
    pub inclination_rad: f32,
    /// Actual declination, rad (true = magnetic + declination).
    pub declination_rad: f32,
    /// Declination written in the trace metadata (what the pipeline is told).
    pub declination_told_rad: f32,
    /// Constant navigation-frame disturbance (NED), gauss.
    pub nav_disturbance_g: Vec3,
    /// Where and when the vehicle flies, when at a real site: the trace rows
    /// carry the position and its metadata the date, so that the pipeline can
    /// ask the World Magnetic Model (see [`Environment::at_site`]).
    pub site: Option<(
        crate::earth_field::GeoPosition,
        crate::earth_field::CalendarDate,
    )>,
    /// Mean wind, NED (north, east), m/s.
    pub wind_ned_m_s: [f32; 2],
    /// Gust strength (standard deviation per horizontal axis), m/s.
    pub gust_m_s: f32,
}

impl Default for Environment {
    fn default() -> Self {
        Self {
            field_g: 0.5,
            inclination_rad: 60f32.to_radians(),
            declination_rad: 0.0,
            declination_told_rad: 0.0,
            nav_disturbance_g: Vec3::ZERO,
            site: None,
            wind_ned_m_s: [0.0, 0.0],
            gust_m_s: 0.0,
        }
    }
}

impl Environment {
    /// Places the vehicle at `position` on `date`: the field is the World
    /// Magnetic Model's there, with a local anomaly drawn from `rng` (strength
    /// within +-3 %, inclination and declination within +-1 deg of the
    /// model); the declination the pipeline is told is the model's. `false`
    /// (and nothing changed) where the model gives no field.
    pub fn at_site(
        &mut self,
        position: crate::earth_field::GeoPosition,
        date: crate::earth_field::CalendarDate,
        rng: &mut Rng,
    ) -> bool {
        let Ok(f) = crate::earth_field::EarthField::at(position, date) else {
            return false;
        };
        let deg = |d: f64| d.to_radians() as f32;
        self.field_g = f.strength_g * rng.range(0.97, 1.03) as f32;
        self.inclination_rad = f.inclination_rad + deg(rng.range(-1.0, 1.0));
        self.declination_rad = f.declination_rad + deg(rng.range(-1.0, 1.0));
        self.declination_told_rad = f.declination_rad;
        self.site = Some((position, date));
        true
    }

    /// The Earth field in NED (true north), gauss.
    pub fn earth_field_ned(&self) -> Vec3 {
        let (si, ci) = (self.inclination_rad as f64).sin_cos();
        let (sd, cd) = (self.declination_rad as f64).sin_cos();
        let b = self.field_g as f64;
        v3([b * ci * cd, b * ci * sd, b * si])
    }

    /// Earth plus navigation-frame disturbance, NED, gauss: what the compass sees after body-frame effects.
    pub fn total_field_ned(&self) -> Vec3 {
        self.earth_field_ned() + self.nav_disturbance_g
    }

    /// The heading bias `rho` = measured true heading − true heading (eq. 22),
    /// with the told declination applied.
    pub fn heading_bias_rad(&self) -> f32 {
        let b = self.total_field_ned();
        wrap_pi(self.declination_told_rad - libm::atan2f(b.y, b.x))
    }

    /// Sets `nav_disturbance_g` so that the heading bias is `rho_rad`, turning
    /// the horizontal field by `-rho_rad` and scaling it by `scale`.
    pub fn set_heading_bias(&mut self, rho_rad: f32, scale: f32) {
        self.nav_disturbance_g = Vec3::ZERO;
        let b = self.earth_field_ned();
        let az = (b.y as f64).atan2(b.x as f64) - rho_rad as f64
            + (self.declination_told_rad - self.declination_rad) as f64;
        let h = ((b.x * b.x + b.y * b.y) as f64).sqrt() * scale as f64;
        let target = v3([h * az.cos(), h * az.sin(), b.z as f64]);
        self.nav_disturbance_g = target - b;
    }
}

/// Sensor models and rates.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensors {
    /// IMU (and magnetometer) rate, Hz: one trace row per tick.
    pub imu_rate_hz: f32,
    /// Magnetometer white noise per axis, gauss.
    pub mag_noise_g: f32,
    /// Attitude error (slow wander plus white), rad, standard deviation.
    pub attitude_noise_rad: f32,
    /// GNSS velocity rate, Hz.
    pub gnss_rate_hz: f32,
    /// GNSS velocity noise per horizontal axis, m/s.
    pub gnss_noise_m_s: f32,
    /// GNSS latency, s.
    pub gnss_latency_s: f32,
    /// Accelerometer white noise per axis, m/s^2.
    pub accel_noise_m_s2: f32,
    /// Accelerometer constant bias bound per axis, m/s^2.
    pub accel_bias_m_s2: f32,
    /// Gyro white noise per axis, rad/s.
    pub gyro_noise_rad_s: f32,
    /// Nominal battery voltage, V (6S).
    pub supply_nominal_v: f32,
    /// Fraction of the voltage lost, linearly, over the flight.
    pub supply_sag: f32,
    /// Magnetometer drift over the whole run, gauss (random direction).
    pub mag_drift_g: f32,
    /// Compass rate, Hz; `None`: a sample on every IMU tick. A slower
    /// compass leaves the `mag_*` columns empty between its samples.
    pub mag_rate_hz: Option<f32>,
    /// How long before the tick that delivers it each compass sample was
    /// measured, s (conversion and bus time); rounded down to whole IMU
    /// ticks.
    pub mag_delay_s: f32,
    /// Soft iron: the matrix the compass sees the external (Earth) field
    /// through, row-major; identity when `None`.
    pub mag_soft_iron: Option<[[f32; 3]; 3]>,
    /// The compass's mounting error against the IMU: roll, pitch and yaw of
    /// its axes, rad (aerospace order); it turns everything the compass
    /// measures.
    pub mag_misalignment_rad: [f32; 3],
}

impl Default for Sensors {
    fn default() -> Self {
        Self {
            imu_rate_hz: 200.0,
            mag_noise_g: 0.003,
            attitude_noise_rad: 0.3f32.to_radians(),
            gnss_rate_hz: 5.0,
            gnss_noise_m_s: 0.05,
            gnss_latency_s: 0.1,
            accel_noise_m_s2: 0.05,
            accel_bias_m_s2: 0.05,
            gyro_noise_rad_s: 0.005,
            supply_nominal_v: 25.2,
            supply_sag: 0.0,
            mag_drift_g: 0.0,
            mag_rate_hz: None,
            mag_delay_s: 0.0,
            mag_soft_iron: None,
            mag_misalignment_rad: [0.0; 3],
        }
    }
}

/// Whose heading the simulated autopilot steers with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Steering {
    /// Its own raw compass, hard iron removed: motor interference and heading
    /// bias uncorrected all flight (what a recorded log looks like).
    OpenLoop,
    /// The heading passed to [`Simulator::step`] (the pipeline's, in firmware).
    ClosedLoop,
}

/// What the pilot flies.
#[derive(Clone, Debug, PartialEq)]
pub enum Script {
    /// About 175 s: hover, yaw turns both ways, +-15 deg roll/pitch manoeuvres,
    /// four forward-and-back runs (`forward_only`) at four headings, mixed-stick
    /// turns, hover.
    Standard,
    /// [`Script::Standard`] with a climb and a descent at 3 m/s after each
    /// of its four turns (and 3 s of hover before the run), about 200 s: the
    /// collective changes with the climb rate, as in every real flight, so
    /// that an in-flight motor learner has something to learn from.
    StandardClimbs,
    /// Hover 1 s, then yaw at 30 deg/s for 59 s (the paper's Fig. 6 case).
    PaperHardIron,
    /// Nose north, two forward-and-back runs (the paper's Fig. 8 case), about 45 s.
    PaperYawBias,
    /// Hover without any rotation command.
    Hover {
        /// Duration, s.
        duration_s: f64,
    },
    /// Level yaw turns only, 90 s.
    YawOnly,
    /// The ground test of paper Fig. 2: still and level, each motor ramped up
    /// and down slowly while the others stay stopped, baselines at both ends.
    MotorRamp,
    /// Explicit segments.
    Segments(Vec<Segment>),
}

/// One piece of a flight script.
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Duration, s.
    pub duration_s: f64,
    /// Pilot forward velocity command, m/s (body frame).
    pub forward_m_s: f64,
    /// Pilot right velocity command, m/s (body frame).
    pub right_m_s: f64,
    /// Pilot yaw-rate command, rad/s (clockwise positive).
    pub yaw_rate_rad_s: f64,
    /// Reported `forward_only` flag.
    pub forward_only: bool,
    /// Roll/pitch manoeuvre amplitude, rad: when non-zero the tilt follows a
    /// sine pattern (attitude mode) instead of the velocity loop.
    pub wobble_rad: f64,
    /// Pilot climb-rate command, m/s (up positive). The vertical loop
    /// accelerates at up to 3 m/s^2, so the collective thrust, and with it
    /// the motor currents, change while the climb rate does.
    pub climb_m_s: f64,
}

impl Segment {
    /// Hover (no command) for `duration_s`.
    pub fn hover(duration_s: f64) -> Self {
        Self {
            duration_s,
            forward_m_s: 0.0,
            right_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
            forward_only: false,
            wobble_rad: 0.0,
            climb_m_s: 0.0,
        }
    }

    /// Climb (`speed` > 0) or descend at `speed_m_s` for `duration_s`.
    pub fn climb(speed_m_s: f64, duration_s: f64) -> Self {
        Self {
            climb_m_s: speed_m_s,
            ..Self::hover(duration_s)
        }
    }

    /// Turn by `angle_rad` at `rate_rad_s` (positive rate).
    pub fn turn(angle_rad: f64, rate_rad_s: f64) -> Self {
        Self {
            yaw_rate_rad_s: rate_rad_s.abs() * angle_rad.signum(),
            ..Self::hover(angle_rad.abs() / rate_rad_s.abs().max(1e-3))
        }
    }

    /// The opening of the standard flight (43 s): hover, a full yaw turn each
    /// way at 30 deg/s, then 14 s of +-15 deg roll and pitch manoeuvres with a
    /// slow yaw, and a short hover.
    pub fn opening() -> Vec<Self> {
        let deg = |d: f64| d.to_radians();
        vec![
            Self::hover(8.0),
            Self::turn(deg(360.0), deg(30.0)),
            Self::hover(4.0),
            Self::turn(deg(-360.0), deg(30.0)),
            Self::hover(2.0),
            Self {
                wobble_rad: deg(15.0),
                yaw_rate_rad_s: deg(10.0),
                ..Self::hover(14.0)
            },
            Self::hover(3.0),
        ]
    }

    /// Forward (`speed` > 0) or backward run with the pitch stick alone.
    pub fn run(speed_m_s: f64, duration_s: f64) -> Self {
        Self {
            forward_m_s: speed_m_s,
            forward_only: true,
            ..Self::hover(duration_s)
        }
    }
}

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
        let mut si = [[0.0f32; 3]; 3];
        for (i, row) in si.iter_mut().enumerate() {
            row[i] = (1.0 + rng.sign() * rng.range(0.0, 0.05)) as f32;
        }
        for (i, j) in [(0, 1), (0, 2), (1, 2)] {
            let c = (rng.sign() * rng.range(0.0, 0.03)) as f32;
            si[i][j] = c;
            si[j][i] = c;
        }
        s.sensors.mag_soft_iron = Some(si);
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

    /// The flight segments of this scenario's script (empty for the ground test).
    pub fn segments(&self) -> Vec<Segment> {
        let deg = |d: f64| d.to_radians();
        match &self.script {
            Script::Segments(s) => s.clone(),
            Script::MotorRamp => Vec::new(),
            Script::Hover { duration_s } => vec![Segment::hover(*duration_s)],
            Script::PaperHardIron => vec![
                Segment::hover(1.0),
                Segment::turn(deg(30.0 * 59.0), deg(30.0)),
            ],
            Script::PaperYawBias => {
                let mut v = vec![Segment::hover(5.0)];
                for _ in 0..2 {
                    v.extend([
                        Segment::run(5.0, 6.0),
                        Segment::run(0.0, 4.0),
                        Segment::run(-5.0, 6.0),
                        Segment::run(0.0, 4.0),
                    ]);
                }
                v.push(Segment::hover(2.0));
                v
            }
            Script::YawOnly => vec![
                Segment::hover(2.0),
                Segment::turn(deg(720.0), deg(30.0)),
                Segment::hover(2.0),
                Segment::turn(deg(-720.0), deg(45.0)),
                Segment::hover(2.0),
                Segment::turn(deg(540.0), deg(20.0)),
                Segment::hover(2.0),
            ],
            Script::Standard | Script::StandardClimbs => {
                let climbs = self.script == Script::StandardClimbs;
                let mut rng = Rng::new(self.seed ^ 0x5C21);
                let mut v = Segment::opening();
                for _ in 0..4 {
                    let turn = rng.range(60.0, 150.0) * rng.sign();
                    v.push(Segment::turn(deg(turn), deg(45.0)));
                    if climbs {
                        v.extend([Segment::climb(3.0, 2.0), Segment::climb(-3.0, 2.0)]);
                    }
                    v.extend([
                        Segment::hover(3.0),
                        Segment::run(5.0, 6.0),
                        Segment::run(0.0, 4.0),
                        Segment::run(-5.0, 6.0),
                        Segment::run(0.0, 4.0),
                    ]);
                }
                v.extend([
                    Segment {
                        forward_m_s: 4.0,
                        right_m_s: 1.0,
                        yaw_rate_rad_s: deg(20.0),
                        ..Segment::hover(15.0)
                    },
                    Segment::hover(10.0),
                ]);
                v
            }
        }
    }
}

/// What the simulator knows and firmware does not.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    /// True heading, rad, (-pi, pi].
    pub yaw_rad: f32,
    /// Body-frame static interference, gauss.
    pub hard_iron_g: Vec3,
    /// Motor interference on this tick, gauss.
    pub motor_g: Vec3,
    /// Heading bias `rho`, rad.
    pub heading_bias_rad: f32,
    /// Earth plus navigation-frame field in the body frame, gauss (noise-free).
    pub earth_body_g: Vec3,
    /// Battery voltage, V.
    pub supply_v: f32,
    /// Heading the autopilot believed on this tick, rad.
    pub believed_yaw_rad: f32,
    /// Age of the compass sample this tick delivers, s; `None` without one.
    pub mag_age_s: Option<f32>,
}

/// One simulated tick: the trace row and the truth behind it.
#[derive(Clone, Debug, PartialEq)]
pub struct SimTick {
    /// What firmware sees (and the reference columns).
    pub row: TraceRow,
    /// The truth.
    pub truth: Truth,
}

/// The simulator. See the module docs.
#[derive(Clone, Debug)]
pub struct Simulator {
    sc: Scenario,
    rng: Rng,
    segments: Vec<Segment>,
    dt: f64,
    tick: u64,
    n_ticks: u64,
    t_end: f64,
    // Vehicle state.
    roll: f64,
    pitch: f64,
    yaw: f64,
    yaw_rate: f64,
    roll_rate: f64,
    pitch_rate: f64,
    vel: [f64; 3],
    vel_int: [f64; 2],
    motor_cur: Vec<f64>,
    gust: [f64; 2],
    att_err: [f64; 2],
    accel_bias: [f64; 3],
    drift_dir: [f64; 3],
    believed: f64,
    // GNSS.
    vel_history: VecDeque<(f64, [f64; 3])>,
    next_gnss_t: f64,
    // Compass: the recent true samples, and when the next is due.
    mag_history: VecDeque<(f64, [f64; 3])>,
    next_mag_t: f64,
    // Ground test schedule: per motor (start, end) of its ramp.
    ramp_start_s: f64,
    ramp_motor_s: f64,
}

/// Ground test timings: baseline, per-motor (off gap, ramp up, hold, ramp down), baseline.
const RAMP_BASELINE_S: f64 = 5.0;
const RAMP_GAP_S: f64 = 3.0;
const RAMP_UP_S: f64 = 8.0;
const RAMP_HOLD_S: f64 = 1.0;

impl Simulator {
    /// A simulator at the start of `scenario`.
    pub fn new(scenario: Scenario) -> Self {
        let mut rng = Rng::new(scenario.seed);
        let segments = scenario.segments();
        let n = scenario.vehicle.airframe.motors();
        let dt = 1.0 / scenario.sensors.imu_rate_hz.max(1.0) as f64;
        let ramp_motor_s = RAMP_GAP_S + 2.0 * RAMP_UP_S + RAMP_HOLD_S;
        let t_end = if scenario.script == Script::MotorRamp {
            2.0 * RAMP_BASELINE_S + n as f64 * ramp_motor_s
        } else {
            segments.iter().map(|s| s.duration_s).sum()
        };
        let ab = scenario.sensors.accel_bias_m_s2 as f64;
        let accel_bias = [rng.range(-ab, ab), rng.range(-ab, ab), rng.range(-ab, ab)];
        let drift_dir = rng.unit_vector();
        let yaw = scenario.initial_yaw_rad;
        Self {
            rng,
            segments,
            dt,
            tick: 0,
            n_ticks: (t_end / dt).round() as u64,
            t_end,
            roll: 0.0,
            pitch: 0.0,
            yaw,
            yaw_rate: 0.0,
            roll_rate: 0.0,
            pitch_rate: 0.0,
            vel: [0.0; 3],
            vel_int: [0.0; 2],
            motor_cur: vec![0.0; n],
            gust: [0.0; 2],
            att_err: [0.0; 2],
            accel_bias,
            drift_dir,
            believed: yaw,
            vel_history: VecDeque::new(),
            next_gnss_t: 0.0,
            mag_history: VecDeque::new(),
            next_mag_t: 0.0,
            ramp_start_s: RAMP_BASELINE_S,
            ramp_motor_s,
            sc: scenario,
        }
    }

    /// Number of motors.
    pub fn motors(&self) -> usize {
        self.sc.vehicle.airframe.motors()
    }

    /// Length of the simulation, s.
    pub fn duration_s(&self) -> f64 {
        self.t_end
    }

    /// The scenario being simulated.
    pub fn scenario(&self) -> &Scenario {
        &self.sc
    }

    /// The trace metadata of this simulation.
    pub fn meta(&self) -> TraceMeta {
        let mut meta = self.meta_without_site();
        if let Some((_, d)) = self.sc.env.site {
            meta.extra.push((
                String::from("date"),
                format!("{:04}-{:02}-{:02}", d.year, d.month, d.day),
            ));
        }
        meta
    }

    fn meta_without_site(&self) -> TraceMeta {
        let kind = if self.sc.script == Script::MotorRamp {
            TraceKind::MotorRamp
        } else {
            TraceKind::Flight
        };
        TraceMeta {
            kind,
            declination_rad: self.sc.env.declination_told_rad as f64,
            motors: Some(self.motors()),
            extra: vec![
                (
                    String::from("source"),
                    String::from("multirotor-compass simulator"),
                ),
                (String::from("scenario"), self.sc.name.clone()),
                (String::from("seed"), format!("{}", self.sc.seed)),
                (
                    String::from("steering"),
                    String::from(match self.sc.steering {
                        Steering::OpenLoop => "open-loop",
                        Steering::ClosedLoop => "closed-loop",
                    }),
                ),
            ],
        }
    }

    /// Simulates a whole scenario in open loop.
    pub fn run(scenario: Scenario) -> Trace {
        let mut sim = Self::new(scenario.with_steering(Steering::OpenLoop));
        let meta = sim.meta();
        let mut rows = Vec::with_capacity(sim.n_ticks as usize);
        while let Some(t) = sim.step(None) {
            rows.push(t.row);
        }
        Trace { meta, rows }
    }

    fn segment_at(&self, t: f64) -> Segment {
        let mut acc = 0.0;
        for s in &self.segments {
            acc += s.duration_s;
            if t < acc {
                return s.clone();
            }
        }
        Segment::hover(1.0)
    }

    /// Motor commands of the ground test at time `t`.
    fn ramp_commands(&self, t: f64) -> Vec<f64> {
        let n = self.motors();
        let mut u = vec![0.0; n];
        let rel = t - self.ramp_start_s;
        if rel >= 0.0 {
            let k = (rel / self.ramp_motor_s) as usize;
            let local = rel - k as f64 * self.ramp_motor_s - RAMP_GAP_S;
            if k < n && local >= 0.0 {
                let up = RAMP_UP_S;
                let v = if local < up {
                    local / up
                } else if local < up + RAMP_HOLD_S {
                    1.0
                } else {
                    (1.0 - (local - up - RAMP_HOLD_S) / up).max(0.0)
                };
                u[k] = v;
            }
        }
        u
    }

    /// One tick; see the module docs for `believed_heading_rad`. `None` once the script is over.
    pub fn step(&mut self, believed_heading_rad: Option<f32>) -> Option<SimTick> {
        if self.tick >= self.n_ticks {
            return None;
        }
        let dt = self.dt;
        let t = self.tick as f64 * dt;
        self.tick += 1;
        let supply_nom = self.sc.sensors.supply_nominal_v as f64;
        let supply =
            supply_nom * (1.0 - self.sc.sensors.supply_sag as f64 * t / self.t_end.max(1e-9));
        let s = supply / supply_nom;
        let ground = self.sc.script == Script::MotorRamp;

        // Autopilot and dynamics.
        let mut forward_only = None;
        let commands: Vec<f64>;
        let mut accel_ned = [0.0; 3];
        if ground {
            commands = self.ramp_commands(t);
            self.vel = [0.0; 3];
        } else {
            let seg = self.segment_at(t);
            forward_only = Some(seg.forward_only);
            let (roll_d, pitch_d) = if seg.wobble_rad > 0.0 {
                let w = seg.wobble_rad;
                (
                    (2.0 * PI * 0.25 * t).sin() * w,
                    (2.0 * PI * 0.17 * t + 1.0).sin() * w,
                )
            } else {
                self.velocity_loop(&seg, dt)
            };
            // Tilt and yaw-rate lag (first order).
            let tau_att = 0.12;
            let roll_rate = (roll_d - self.roll) / tau_att;
            let pitch_rate = (pitch_d - self.pitch) / tau_att;
            let yaw_acc = (seg.yaw_rate_rad_s - self.yaw_rate) / 0.25;
            // Mixer: thrust for altitude hold plus differential torques.
            let thrust_to_weight = 3.0;
            let tilt_cos = (self.roll.cos() * self.pitch.cos()).max(0.5);
            // Vertical loop: climb-rate error to an upward acceleration.
            let up_acc = (1.5 * (seg.climb_m_s + self.vel[2])).clamp(-3.0, 3.0);
            // Fraction of the maximum thrust.
            let collective = ((G + up_acc) / G / tilt_cos) / thrust_to_weight;
            let m_roll = 0.15 * roll_rate.clamp(-3.0, 3.0) / 3.0;
            let m_pitch = 0.15 * pitch_rate.clamp(-3.0, 3.0) / 3.0;
            let m_yaw = (0.08 * yaw_acc / 2.0 + 0.05 * self.yaw_rate).clamp(-0.15, 0.15);
            commands = self
                .sc
                .vehicle
                .airframe
                .layout()
                .iter()
                .map(|&(angle, spin)| {
                    let (sa, ca) = angle.sin_cos();
                    // Roll right needs the left motors (y < 0) up; pitch up needs the front (x > 0) up.
                    let frac = collective * (1.0 - m_roll * sa + m_pitch * ca + m_yaw * spin);
                    (frac.max(0.0).sqrt() / s).clamp(0.0, 1.0)
                })
                .collect();
            self.roll_rate = roll_rate;
            self.pitch_rate = pitch_rate;
            self.roll += roll_rate * dt;
            self.pitch = (self.pitch + pitch_rate * dt).clamp(-1.4, 1.4);
            self.yaw_rate += yaw_acc * dt;
            self.yaw = wrap_pi_f64(self.yaw + self.yaw_rate * dt);
            // Translation: thrust holds altitude; drag against the air.
            let (sr, cr) = self.roll.sin_cos();
            let (sp, cp) = self.pitch.sin_cos();
            let (sy, cy) = self.yaw.sin_cos();
            let thrust = (G + up_acc) / (cr * cp).max(0.5);
            // R * (0, 0, -thrust): the body -z axis in NED.
            let up_body = [cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr];
            self.gust_step(dt);
            let air = [
                self.vel[0] - self.sc.env.wind_ned_m_s[0] as f64 - self.gust[0],
                self.vel[1] - self.sc.env.wind_ned_m_s[1] as f64 - self.gust[1],
            ];
            let drag = 0.3;
            accel_ned = [
                -thrust * up_body[0] - drag * air[0],
                -thrust * up_body[1] - drag * air[1],
                -up_acc,
            ];
            self.vel[0] += accel_ned[0] * dt;
            self.vel[1] += accel_ned[1] * dt;
            self.vel[2] += accel_ned[2] * dt;
        }
        // Motor currents lag the commands.
        let p = self.sc.vehicle.current_exponent as f64;
        let alpha = dt / (0.04 + dt);
        for (c, &u) in self.motor_cur.iter_mut().zip(&commands) {
            let target = (u * s).powf(p) / s;
            *c += alpha * (target - *c);
        }
        let motor_g = self
            .sc
            .vehicle
            .motor_field_g
            .iter()
            .zip(&self.motor_cur)
            .fold([0.0; 3], |a, (f, &i)| {
                [
                    a[0] + f.x as f64 * i,
                    a[1] + f.y as f64 * i,
                    a[2] + f.z as f64 * i,
                ]
            });

        // Field in the body frame.
        let r = rot(self.roll, self.pitch, self.yaw);
        let b_n = self.sc.env.total_field_ned();
        let earth_body = mul_t(&r, [b_n.x as f64, b_n.y as f64, b_n.z as f64]);
        let hi = self.sc.vehicle.hard_iron_g;
        let drift = self.sc.sensors.mag_drift_g as f64 * (t / self.t_end.max(1e-9));
        let sig_m = self.sc.sensors.mag_noise_g as f64;
        let seen = match self.sc.sensors.mag_soft_iron {
            Some(a) => {
                let m = a.map(|row| row.map(f64::from));
                mul(&m, earth_body)
            }
            None => earth_body,
        };
        let mut mag = [0.0; 3];
        for (k, m) in mag.iter_mut().enumerate() {
            *m = seen[k] + f64::from(hi.get(k).unwrap_or(0.0)) + motor_g[k];
        }
        let [mr, mp, my] = self.sc.sensors.mag_misalignment_rad.map(f64::from);
        let misaligned = (mr != 0.0 || mp != 0.0 || my != 0.0).then(|| rot(mr, mp, my));
        // What the compass's own axes see of a body-frame vector.
        let in_compass = |v: [f64; 3]| misaligned.map_or(v, |m| mul_t(&m, v));
        mag = in_compass(mag);
        for (k, m) in mag.iter_mut().enumerate() {
            *m += drift * self.drift_dir[k] + sig_m * self.rng.normal();
        }

        // The compass delivers a sample measured `mag_delay_s` ago, at its
        // own rate.
        let delay = f64::from(self.sc.sensors.mag_delay_s.max(0.0));
        self.mag_history.push_back((t, mag));
        while self
            .mag_history
            .get(1)
            .is_some_and(|&(t1, _)| t1 <= t - delay + 1e-9)
        {
            self.mag_history.pop_front();
        }
        let due = match self.sc.sensors.mag_rate_hz {
            None => true,
            Some(hz) => {
                let due = t + 1e-9 >= self.next_mag_t;
                if due {
                    self.next_mag_t += 1.0 / f64::from(hz.max(0.1));
                }
                due
            }
        };
        let delivered = self
            .mag_history
            .front()
            .filter(|&&(t0, _)| due && t0 <= t - delay + 1e-9)
            .map(|&(t0, m)| (m, (t - t0) as f32));

        // Attitude as the AHRS reports it.
        let sig_a = self.sc.sensors.attitude_noise_rad as f64;
        let wander = (-dt / 2.0f64).exp();
        for e in self.att_err.iter_mut() {
            *e = wander * *e + (1.0 - wander * wander).sqrt() * 0.9 * sig_a * self.rng.normal();
        }
        let roll_m = self.roll + self.att_err[0] + 0.3 * sig_a * self.rng.normal();
        let pitch_m = self.pitch + self.att_err[1] + 0.3 * sig_a * self.rng.normal();

        // What the autopilot believes (for the next tick's velocity loop).
        let raw_belief = Tilt::from_euler(roll_m as f32, pitch_m as f32)
            .ok()
            .and_then(|tilt| {
                true_heading(
                    v3(mag) - hi,
                    &tilt,
                    self.sc.env.declination_told_rad,
                    &HeadingConfig::default(),
                )
                .ok()
            })
            .map(|h| h as f64)
            .unwrap_or(self.believed);
        self.believed = match (self.sc.steering, believed_heading_rad) {
            (Steering::ClosedLoop, Some(h)) if h.is_finite() => h as f64,
            _ => raw_belief,
        };

        // IMU: body rates and specific force.
        // Euler rates to body rates (Z-Y-X).
        let (sr, cr) = self.roll.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        let gyro_body = [
            self.roll_rate - self.yaw_rate * sp,
            self.pitch_rate * cr + self.yaw_rate * sr * cp,
            -self.pitch_rate * sr + self.yaw_rate * cr * cp,
        ];
        let sig_g = self.sc.sensors.gyro_noise_rad_s as f64;
        let gyro = [
            gyro_body[0] + sig_g * self.rng.normal(),
            gyro_body[1] + sig_g * self.rng.normal(),
            gyro_body[2] + sig_g * self.rng.normal(),
        ];
        let f_ned = [accel_ned[0], accel_ned[1], accel_ned[2] - G];
        let f_body = mul_t(&r, f_ned);
        let sig_acc = self.sc.sensors.accel_noise_m_s2 as f64;
        let mut acc = [0.0; 3];
        for (k, a) in acc.iter_mut().enumerate() {
            *a = f_body[k] + self.accel_bias[k] + sig_acc * self.rng.normal();
        }

        // GNSS: delayed, noisy, at its own rate.
        self.vel_history.push_back((t, self.vel));
        let latency = self.sc.sensors.gnss_latency_s as f64;
        while self.vel_history.len() > 2 && self.vel_history[1].0 <= t - latency {
            self.vel_history.pop_front();
        }
        let mut gnss = false;
        let mut vel_out = None;
        if !ground && t + 1e-9 >= self.next_gnss_t {
            self.next_gnss_t += 1.0 / self.sc.sensors.gnss_rate_hz.max(0.1) as f64;
            let old = self.vel_history.front().map(|h| h.1).unwrap_or(self.vel);
            let sig_v = self.sc.sensors.gnss_noise_m_s as f64;
            gnss = true;
            vel_out = Some([
                (old[0] + sig_v * self.rng.normal()) as f32,
                (old[1] + sig_v * self.rng.normal()) as f32,
                (old[2] + 2.0 * sig_v * self.rng.normal()) as f32,
            ]);
        }

        let truth = Truth {
            yaw_rad: wrap_pi(self.yaw as f32),
            hard_iron_g: v3(in_compass([hi.x as f64, hi.y as f64, hi.z as f64])),
            motor_g: v3(in_compass(motor_g)),
            heading_bias_rad: self.sc.env.heading_bias_rad(),
            earth_body_g: v3(earth_body),
            supply_v: supply as f32,
            believed_yaw_rad: wrap_pi(self.believed as f32),
            mag_age_s: delivered.map(|(_, age)| age),
        };
        let site = self
            .sc
            .env
            .site
            .filter(|_| gnss)
            .map(|(position, _)| position);
        let row = TraceRow {
            t_s: t,
            mag_g: delivered.map(|(m, _)| v3(m)),
            roll_rad: roll_m as f32,
            pitch_rad: pitch_m as f32,
            gyro_rad_s: Some(v3(gyro)),
            acc_m_s2: Some(v3(acc)),
            motors: commands.iter().map(|&u| u as f32).collect(),
            gnss,
            vel_ned_m_s: vel_out,
            forward_only,
            supply_v: Some((supply + 0.02 * self.rng.normal()) as f32),
            true_yaw_rad: Some(truth.yaw_rad),
            true_hard_iron_g: Some(truth.hard_iron_g),
            true_motor_g: Some(truth.motor_g),
            // The site (the few hundred metres flown do not matter to the
            // field model), on the rows with a GNSS sample.
            lat_deg: site.map(|p| f64::from(p.latitude_deg)),
            lon_deg: site.map(|p| f64::from(p.longitude_deg)),
            alt_m: site.map(|p| p.altitude_m),
            ..TraceRow::default()
        };
        Some(SimTick { row, truth })
    }

    /// The velocity-mode autopilot (eq. 23–26 in this crate's convention):
    /// pilot body command -> NED target with the believed heading -> PI ->
    /// NED acceleration demand -> tilt with the believed heading.
    fn velocity_loop(&mut self, seg: &Segment, dt: f64) -> (f64, f64) {
        let (sb, cb) = self.believed.sin_cos();
        let target = [
            seg.forward_m_s * cb - seg.right_m_s * sb,
            seg.forward_m_s * sb + seg.right_m_s * cb,
        ];
        let (kp, ki) = (1.2, 0.25);
        let max_acc = G * 25f64.to_radians().tan();
        let mut demand = [0.0; 2];
        for k in 0..2 {
            let err = target[k] - self.vel[k];
            self.vel_int[k] = (self.vel_int[k] + err * dt).clamp(-4.0, 4.0);
            demand[k] = kp * err + ki * self.vel_int[k];
        }
        let norm = (demand[0] * demand[0] + demand[1] * demand[1]).sqrt();
        if norm > max_acc {
            demand = [demand[0] * max_acc / norm, demand[1] * max_acc / norm];
        }
        // Into the believed body axes; forward acceleration needs nose-down pitch.
        let fwd = demand[0] * cb + demand[1] * sb;
        let right = -demand[0] * sb + demand[1] * cb;
        let pitch = -(fwd / G).atan();
        let roll = (right * pitch.cos() / G).atan();
        (
            roll.clamp(-FRAC_PI_2 * 0.5, FRAC_PI_2 * 0.5),
            pitch.clamp(-FRAC_PI_2 * 0.5, FRAC_PI_2 * 0.5),
        )
    }

    fn gust_step(&mut self, dt: f64) {
        let sigma = self.sc.env.gust_m_s as f64;
        if sigma <= 0.0 {
            return;
        }
        let tau = 3.0;
        let a = (-dt / tau).exp();
        let b = sigma * (1.0 - a * a).sqrt();
        for g in self.gust.iter_mut() {
            *g = a * *g + b * self.rng.normal();
        }
    }
}

fn wrap_pi_f64(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

fn v3(a: [f64; 3]) -> Vec3 {
    Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32)
}

/// Body-to-NED rotation `Rz(yaw) Ry(pitch) Rx(roll)`, row-major.
pub fn rot(roll: f64, pitch: f64, yaw: f64) -> [[f64; 3]; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// `M v`.
pub fn mul(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// `R^T v`: a NED vector seen in the body frame.
pub fn mul_t(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic() {
        let a = Simulator::run(Scenario::paper_yaw_bias(3));
        let b = Simulator::run(Scenario::paper_yaw_bias(3));
        assert_eq!(a, b);
        let c = Simulator::run(Scenario::paper_yaw_bias(4));
        assert_ne!(a.rows, c.rows);
    }

    #[test]
    fn heading_bias_is_what_was_asked() {
        let mut env = Environment {
            declination_rad: 0.2,
            declination_told_rad: 0.2,
            ..Environment::default()
        };
        env.set_heading_bias(0.5, 1.0);
        assert!((env.heading_bias_rad() - 0.5).abs() < 1e-5);
        // A wrong told declination adds to it.
        env.declination_told_rad = 0.3;
        assert!((env.heading_bias_rad() - 0.6).abs() < 1e-5);
    }
}
