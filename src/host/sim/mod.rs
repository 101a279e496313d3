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

// The simulator itself is here; beside it are what it simulates
// (`vehicle`), what is flown and who steers (`script`), the ready-made
// set-ups (`scenario`), its random generator (`rng`) and its rotation
// helpers (`math`).
mod math;
mod rng;
mod scenario;
mod script;
mod vehicle;

pub use math::{mul, mul_t, rot};
pub use rng::Rng;
pub use scenario::{SITES, Scenario};
pub use script::{Script, Segment, Steering};
pub use vehicle::{Airframe, Environment, PassingField, Sensors, Vehicle};

use std::collections::VecDeque;
use std::format;
use std::string::String;
use std::vec;
use std::vec::Vec;

use core::f64::consts::{FRAC_PI_2, PI};

use crate::frame::{Tilt, Vec3, wrap_pi};
use crate::heading::{HeadingConfig, true_heading};
use crate::host::trace::{Trace, TraceKind, TraceMeta, TraceRow};

use math::{v3, wrap_pi_f64};

const G: f64 = 9.80665;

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
    /// The last reading delivered (what a stuck driver repeats).
    last_mag: Option<[f64; 3]>,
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
            last_mag: None,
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
        let passing = self.sc.env.passing_field.map_or(Vec3::ZERO, |p| p.at(t));
        let b_n = self.sc.env.total_field_ned() + passing;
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
        // A stuck driver hands the last reading on again, as if new.
        let stuck = self
            .sc
            .sensors
            .mag_stuck_s
            .is_some_and(|(from, len)| t >= from && t < from + len);
        let delivered = match (delivered, self.last_mag) {
            (Some((_, age)), Some(last)) if stuck => Some((last, age)),
            (d, _) => d,
        };
        if let Some((m, _)) = delivered {
            self.last_mag = Some(m);
        }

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
}
