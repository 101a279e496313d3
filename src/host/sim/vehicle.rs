//! What is simulated: the vehicle ([`Vehicle`], its [`Airframe`]), the
//! world around it ([`Environment`]) and its [`Sensors`].

use std::vec::Vec;

use core::f64::consts::PI;

use crate::frame::{Vec3, wrap_pi};

use super::Rng;
use super::math::v3;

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
    /// A field flown past (a steel structure, a vehicle, a power line), on
    /// top of the Earth's; `None` for none.
    pub passing_field: Option<PassingField>,
}

/// A navigation-frame field that comes and goes: ramps up over `ramp_s`
/// from `at_s`, holds for `hold_s`, ramps down over `ramp_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PassingField {
    /// Start, flight time, s.
    pub at_s: f64,
    /// Time at full strength, s.
    pub hold_s: f64,
    /// Time to come on, and to go off, s.
    pub ramp_s: f64,
    /// The field at full strength, NED, gauss.
    pub field_ned_g: Vec3,
}

impl PassingField {
    /// The field at flight time `t_s`, NED, gauss.
    pub fn at(&self, t_s: f64) -> Vec3 {
        let into = t_s - self.at_s;
        let ramp = self.ramp_s.max(1e-9);
        let share = if into <= 0.0 {
            0.0
        } else if into < ramp {
            into / ramp
        } else if into < ramp + self.hold_s {
            1.0
        } else {
            (1.0 - (into - ramp - self.hold_s) / ramp).max(0.0)
        };
        self.field_ned_g * share as f32
    }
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
            passing_field: None,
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
    /// A compass driver that returns its last reading again, from `.0` for
    /// `.1` seconds (flight time, s), as a stalled bus or a driver that
    /// reports stale data does; `None` for a working one.
    pub mag_stuck_s: Option<(f64, f64)>,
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
            mag_stuck_s: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
