//! The topics a trace is made from, collected from the data messages,
//! parameters and information the walk hands on, before any choice is made.

use std::collections::HashMap;
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use super::reader::{Data, Sink};
use crate::frame::Vec3;
use crate::host::import::Timed;
use crate::host::trace::MAX_MOTORS;

/// The topics a trace is made from; every other one is skipped unread.
const TOPICS: [&str; 12] = [
    "vehicle_magnetometer",
    "sensor_mag",
    "vehicle_attitude",
    "sensor_combined",
    "actuator_motors",
    "actuator_outputs",
    "vehicle_gps_position",
    "sensor_gps",
    "actuator_armed",
    "vehicle_status",
    "estimator_selector_status",
    "yaw_estimator_status",
];

/// Where a log has no `yaw_composite_valid`, the variance under which the
/// composite yaw counts as valid, rad^2: (15 deg)^2, the loosest of the gates the autopilots
/// use before trusting it.
const GSF_YAW_MAX_VARIANCE_RAD2: f64 = 0.0685;

pub(super) fn vec3(v: [f64; 3]) -> Vec3 {
    Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

#[derive(Clone, Copy)]
pub(super) struct Gps {
    pub(super) t: f64,
    pub(super) seq: usize,
    pub(super) fix: f64,
    pub(super) vel: [f64; 3],
    pub(super) lat: f64,
    pub(super) lon: f64,
    pub(super) alt: f64,
    pub(super) utc_us: f64,
}

/// What the data messages give, before the choices are made. Times are log
/// seconds; `seq` the message's place in
/// [`Streams::clock`](crate::host::import::Streams::clock).
#[derive(Default)]
pub(super) struct Raw {
    /// `vehicle_magnetometer`: (instance, t, seq, device_id, field).
    pub(super) vm: Vec<(u8, f64, usize, u32, [f64; 3])>,
    /// `sensor_mag`: (t, seq, device_id, field).
    pub(super) sm: Vec<(f64, usize, u32, [f64; 3])>,
    /// `sensor_combined.magnetometer_ga` (PX4 1.5-1.7): (t, seq, field).
    pub(super) sc_mag: Vec<(f64, usize, [f64; 3])>,
    pub(super) att: Vec<(f64, usize, [f64; 3])>,
    pub(super) imu: Vec<Timed<(Vec3, Vec3)>>,
    pub(super) motors: Vec<(f64, usize, Vec<f64>)>,
    pub(super) outputs: Vec<(f64, usize, Vec<f64>)>,
    pub(super) gps: Vec<Gps>,
    pub(super) sensor_gps: Vec<Gps>,
    pub(super) armed: Vec<Timed<bool>>,
    pub(super) status_armed: Vec<Timed<bool>>,
    /// `yaw_estimator_status`: EKF2's Gaussian-sum yaw, `None` where not valid.
    pub(super) gsf_yaw: Vec<Timed<Option<f32>>>,
    pub(super) selected_mag: Option<u32>,
    pub(super) counts: HashMap<String, usize>,
    pub(super) clock: Vec<f64>,
    pub(super) params: Params,
    pub(super) info: HashMap<String, String>,
}

impl Sink for Raw {
    fn param(&mut self, name: &str, v: f64) {
        // The first value is the one in force when logging began.
        self.params.0.entry(name.to_string()).or_insert(v);
    }

    fn info(&mut self, key: &str, v: String) {
        self.info.insert(key.to_string(), v);
    }

    fn data(&mut self, name: &str, multi: u8, d: &Data<'_>) {
        if !TOPICS.contains(&name) {
            return;
        }
        *self.counts.entry(name.to_string()).or_default() += 1;
        let Some(t) = d.num("timestamp").map(|us| us * 1e-6) else {
            return;
        };
        self.clock.push(t);
        let seq = self.clock.len() - 1;
        match name {
            "vehicle_magnetometer" => {
                if let (Some(id), Some(m)) = (d.num("device_id"), d.arr3("magnetometer_ga")) {
                    self.vm.push((multi, t, seq, id as u32, m));
                }
            }
            "sensor_mag" => {
                if let (Some(id), Some(m)) = (d.num("device_id"), d.num3(["x", "y", "z"])) {
                    self.sm.push((t, seq, id as u32, m));
                }
            }
            "vehicle_attitude" if multi == 0 => {
                if let (Some(w), Some(v)) = (d.num("q[0]"), d.num3(["q[1]", "q[2]", "q[3]"])) {
                    self.att.push((t, seq, euler([w, v[0], v[1], v[2]])));
                } else if let Some(e) = d.num3(["roll", "pitch", "yaw"]) {
                    // Releases before the quaternion logged the angles.
                    self.att.push((t, seq, e));
                }
            }
            "sensor_combined" if multi == 0 => {
                let gyro = d.arr3("gyro_rad").or_else(|| d.arr3("gyro_rad_s"));
                if let (Some(g), Some(a)) = (gyro, d.arr3("accelerometer_m_s2")) {
                    self.imu.push(Timed {
                        t,
                        seq,
                        v: (vec3(g), vec3(a)),
                    });
                }
                // PX4 1.5-1.7 carried the calibrated field here, with its own
                // time relative to the message's (i32::MAX = no sample).
                // (Whole microseconds, so that one sample repeated on many
                // messages is seen as one.)
                if let (Some(m), Some(rel), Some(us)) = (
                    d.arr3("magnetometer_ga"),
                    d.num("magnetometer_timestamp_relative"),
                    d.num("timestamp"),
                ) && rel != f64::from(i32::MAX)
                {
                    let tm = (us + rel) * 1e-6;
                    if self.sc_mag.last().is_none_or(|l| l.0 != tm) {
                        self.sc_mag.push((tm, seq, m));
                    }
                }
            }
            "actuator_motors" if multi == 0 => {
                let c: Vec<f64> = (0..MAX_MOTORS)
                    .map_while(|k| d.num(&format!("control[{k}]")))
                    .collect();
                self.motors.push((t, seq, c));
            }
            "actuator_outputs" if multi == 0 => {
                let c: Vec<f64> = (0..16)
                    .map_while(|k| d.num(&format!("output[{k}]")))
                    .collect();
                self.outputs.push((t, seq, c));
            }
            "vehicle_gps_position" | "sensor_gps" if multi == 0 => {
                let lat_lon_alt = match (d.num("latitude_deg"), d.num("longitude_deg")) {
                    // 1.15 and later: degrees and metres as doubles.
                    (Some(la), Some(lo)) => d.num("altitude_msl_m").map(|al| (la, lo, al)),
                    // Before: 1e-7 degrees and millimetres as integers.
                    _ => d
                        .num3(["lat", "lon", "alt"])
                        .map(|[la, lo, al]| (la * 1e-7, lo * 1e-7, al * 1e-3)),
                };
                let (Some(fix), Some(vel), Some((lat, lon, alt))) = (
                    d.num("fix_type"),
                    d.num3(["vel_n_m_s", "vel_e_m_s", "vel_d_m_s"]),
                    lat_lon_alt,
                ) else {
                    return;
                };
                let g = Gps {
                    t,
                    seq,
                    fix,
                    vel,
                    lat,
                    lon,
                    alt,
                    utc_us: d.num("time_utc_usec").unwrap_or(0.0),
                };
                if name == "sensor_gps" {
                    self.sensor_gps.push(g);
                } else {
                    self.gps.push(g);
                }
            }
            "actuator_armed" => {
                if let Some(a) = d.num("armed") {
                    self.armed.push(Timed {
                        t,
                        seq,
                        v: a != 0.0,
                    });
                }
            }
            // ARMING_STATE_ARMED is 2 in every release.
            "vehicle_status" => {
                if let Some(s) = d.num("arming_state") {
                    let armed = s == 2.0;
                    if self.status_armed.last().is_none_or(|l| l.v != armed) {
                        self.status_armed.push(Timed { t, seq, v: armed });
                    }
                }
            }
            "yaw_estimator_status" if multi == 0 => {
                if let Some(y) = d.num("yaw_composite") {
                    let valid = match d.num("yaw_composite_valid") {
                        Some(v) => v != 0.0,
                        None => d
                            .num("yaw_variance")
                            .is_some_and(|v| v <= GSF_YAW_MAX_VARIANCE_RAD2),
                    };
                    self.gsf_yaw.push(Timed {
                        t,
                        seq,
                        v: valid.then_some(y as f32),
                    });
                }
            }
            "estimator_selector_status" if self.selected_mag.is_none() => {
                self.selected_mag = d.num("mag_device_id").map(|v| v as u32).filter(|&v| v != 0);
            }
            _ => {}
        }
    }
}

/// Euler angles (roll, pitch, yaw), rad, of a body-to-NED quaternion `[w, x, y, z]`.
fn euler(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

#[derive(Default)]
pub(super) struct Params(HashMap<String, f64>);

impl Params {
    pub(super) fn get(&self, k: &str) -> Option<f64> {
        self.0.get(k).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_to_euler() {
        let h = 0.3f64;
        let e = euler([(h / 2.0).cos(), 0.0, 0.0, (h / 2.0).sin()]);
        assert!((e[2] - h).abs() < 1e-12 && e[0].abs() < 1e-12);
    }
}
