//! PX4 ULog files, read with the `px4-ulog` crate.

use std::collections::HashMap;
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use px4_ulog::full_parser::FlattenedFieldType as Ty;
use px4_ulog::stream_parser::model::{DataMessage, InfoMessage};
use px4_ulog::stream_parser::{LogParser, ParameterMessage};

use super::{
    AttSample, GnssSample, Header, ImportError, ImportOptions, MagSample, Px4Mag, Streams,
    assemble, civil_from_days, finish, wrap_rad,
};
use crate::frame::Vec3;
use crate::host::trace::{MAX_MOTORS, Trace, TraceMeta};

/// The topics a trace is made from; every other one is skipped unread.
const TOPICS: [&str; 10] = [
    "vehicle_magnetometer",
    "sensor_mag",
    "vehicle_attitude",
    "sensor_combined",
    "actuator_motors",
    "actuator_outputs",
    "vehicle_gps_position",
    "sensor_gps",
    "actuator_armed",
    "estimator_selector_status",
];

/// A field of a data message as `f64`, by its flattened name (`x`,
/// `control[3]`), whatever its numeric type.
fn num(d: &DataMessage, name: &str) -> Option<f64> {
    let field = d
        .flattened_format
        .field_iter()
        .find(|f| f.flattened_field_name == name)?;
    let b = d.data.get(field.offset as usize..)?;
    let a = |n: usize| b.get(..n);
    Some(match field.field_type {
        Ty::Int8 => *b.first()? as i8 as f64,
        Ty::UInt8 | Ty::Bool | Ty::Char => *b.first()? as f64,
        Ty::Int16 => i16::from_le_bytes(a(2)?.try_into().ok()?) as f64,
        Ty::UInt16 => u16::from_le_bytes(a(2)?.try_into().ok()?) as f64,
        Ty::Int32 => i32::from_le_bytes(a(4)?.try_into().ok()?) as f64,
        Ty::UInt32 => u32::from_le_bytes(a(4)?.try_into().ok()?) as f64,
        Ty::Int64 => i64::from_le_bytes(a(8)?.try_into().ok()?) as f64,
        Ty::UInt64 => u64::from_le_bytes(a(8)?.try_into().ok()?) as f64,
        Ty::Float => f32::from_le_bytes(a(4)?.try_into().ok()?) as f64,
        Ty::Double => f64::from_le_bytes(a(8)?.try_into().ok()?),
    })
}

fn num3(d: &DataMessage, names: [&str; 3]) -> Option<[f64; 3]> {
    Some([num(d, names[0])?, num(d, names[1])?, num(d, names[2])?])
}

fn arr3(d: &DataMessage, base: &str) -> Option<[f64; 3]> {
    num3(
        d,
        [
            &format!("{base}[0]"),
            &format!("{base}[1]"),
            &format!("{base}[2]"),
        ],
    )
}

fn vec3(v: [f64; 3]) -> Vec3 {
    Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

#[derive(Clone, Copy)]
struct Gps {
    t: f64,
    fix: f64,
    vel: [f64; 3],
    lat: f64,
    lon: f64,
    alt: f64,
    utc_us: f64,
}

/// What the data messages give, before the choices are made.
#[derive(Default)]
struct Raw {
    /// `vehicle_magnetometer`: (instance, t, device_id, field).
    vm: Vec<(u8, f64, u32, [f64; 3])>,
    /// `sensor_mag`: (t, device_id, field).
    sm: Vec<(f64, u32, [f64; 3])>,
    att: Vec<(f64, [f64; 4])>,
    imu: Vec<(f64, Vec3, Vec3)>,
    motors: Vec<(f64, Vec<f64>)>,
    outputs: Vec<(f64, Vec<f64>)>,
    gps: Vec<Gps>,
    sensor_gps: Vec<Gps>,
    armed: Vec<(f64, bool)>,
    selected_mag: Option<u32>,
    counts: HashMap<String, usize>,
}

impl Raw {
    fn take(&mut self, d: &DataMessage) {
        let name = d.flattened_format.message_name();
        if !TOPICS.contains(&name) {
            return;
        }
        *self.counts.entry(name.to_string()).or_default() += 1;
        let Some(t) = num(d, "timestamp").map(|us| us * 1e-6) else {
            return;
        };
        let multi = d.multi_id.value();
        match name {
            "vehicle_magnetometer" => {
                if let (Some(id), Some(m)) = (num(d, "device_id"), arr3(d, "magnetometer_ga")) {
                    self.vm.push((multi, t, id as u32, m));
                }
            }
            "sensor_mag" => {
                if let (Some(id), Some(m)) = (num(d, "device_id"), num3(d, ["x", "y", "z"])) {
                    self.sm.push((t, id as u32, m));
                }
            }
            "vehicle_attitude" if multi == 0 => {
                if let (Some(w), Some(v)) = (num(d, "q[0]"), num3(d, ["q[1]", "q[2]", "q[3]"])) {
                    self.att.push((t, [w, v[0], v[1], v[2]]));
                }
            }
            "sensor_combined" if multi == 0 => {
                if let (Some(g), Some(a)) = (arr3(d, "gyro_rad"), arr3(d, "accelerometer_m_s2")) {
                    self.imu.push((t, vec3(g), vec3(a)));
                }
            }
            "actuator_motors" if multi == 0 => {
                let c: Vec<f64> = (0..MAX_MOTORS)
                    .map_while(|k| num(d, &format!("control[{k}]")))
                    .collect();
                self.motors.push((t, c));
            }
            "actuator_outputs" if multi == 0 => {
                let c: Vec<f64> = (0..16)
                    .map_while(|k| num(d, &format!("output[{k}]")))
                    .collect();
                self.outputs.push((t, c));
            }
            "vehicle_gps_position" | "sensor_gps" if multi == 0 => {
                let lat_lon_alt = match (num(d, "latitude_deg"), num(d, "longitude_deg")) {
                    // 1.15 and later: degrees and metres as doubles.
                    (Some(la), Some(lo)) => num(d, "altitude_msl_m").map(|al| (la, lo, al)),
                    // Before: 1e-7 degrees and millimetres as integers.
                    _ => num3(d, ["lat", "lon", "alt"])
                        .map(|[la, lo, al]| (la * 1e-7, lo * 1e-7, al * 1e-3)),
                };
                let (Some(fix), Some(vel), Some((lat, lon, alt))) = (
                    num(d, "fix_type"),
                    num3(d, ["vel_n_m_s", "vel_e_m_s", "vel_d_m_s"]),
                    lat_lon_alt,
                ) else {
                    return;
                };
                let g = Gps {
                    t,
                    fix,
                    vel,
                    lat,
                    lon,
                    alt,
                    utc_us: num(d, "time_utc_usec").unwrap_or(0.0),
                };
                if name == "sensor_gps" {
                    self.sensor_gps.push(g);
                } else {
                    self.gps.push(g);
                }
            }
            "actuator_armed" => {
                if let Some(a) = num(d, "armed") {
                    self.armed.push((t, a != 0.0));
                }
            }
            "estimator_selector_status" if self.selected_mag.is_none() => {
                self.selected_mag = num(d, "mag_device_id")
                    .map(|v| v as u32)
                    .filter(|&v| v != 0);
            }
            _ => {}
        }
    }
}

/// PX4's rotation enum (`src/lib/conversion/rotation.h`) as roll, pitch, yaw
/// in degrees, for the values whose definition is the same across releases.
fn rotation_deg(r: i64) -> Option<[f64; 3]> {
    const TABLE: [[f64; 3]; 26] = [
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 45.0],
        [0.0, 0.0, 90.0],
        [0.0, 0.0, 135.0],
        [0.0, 0.0, 180.0],
        [0.0, 0.0, 225.0],
        [0.0, 0.0, 270.0],
        [0.0, 0.0, 315.0],
        [180.0, 0.0, 0.0],
        [180.0, 0.0, 45.0],
        [180.0, 0.0, 90.0],
        [180.0, 0.0, 135.0],
        [0.0, 180.0, 0.0],
        [180.0, 0.0, 225.0],
        [180.0, 0.0, 270.0],
        [180.0, 0.0, 315.0],
        [90.0, 0.0, 0.0],
        [90.0, 0.0, 45.0],
        [90.0, 0.0, 90.0],
        [90.0, 0.0, 135.0],
        [270.0, 0.0, 0.0],
        [270.0, 0.0, 45.0],
        [270.0, 0.0, 90.0],
        [270.0, 0.0, 135.0],
        [0.0, 270.0, 0.0],
        [0.0, 90.0, 0.0],
    ];
    usize::try_from(r).ok().and_then(|i| TABLE.get(i).copied())
}

type Mat = [[f64; 3]; 3];

/// `Rz(yaw) Ry(pitch) Rx(roll)`, angles in degrees: sensor to body.
fn dcm(e: [f64; 3]) -> Mat {
    let [r, p, y] = e.map(f64::to_radians);
    let (sr, cr, sp, cp, sy, cy) = (r.sin(), r.cos(), p.sin(), p.cos(), y.sin(), y.cos());
    [
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ]
}

fn mat_mul(a: &Mat, b: &Mat) -> Mat {
    let mut c = [[0.0; 3]; 3];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn apply(m: &Mat, v: [f64; 3]) -> [f64; 3] {
    m.map(|r| r[0] * v[0] + r[1] * v[1] + r[2] * v[2])
}

/// Euler angles (roll, pitch, yaw), rad, of a body-to-NED quaternion `[w, x, y, z]`.
fn euler(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// The calibration PX4 holds for one device: `CAL_MAGn_*` whose `ID` matches.
struct MagCal {
    index: usize,
    rot: Mat,
    rot_from: String,
    off: [f64; 3],
    scale: Mat,
}

fn mag_cal(p: &Params, device: u32) -> Result<Option<MagCal>, ImportError> {
    let Some(n) = (0..4).find(|n| p.get(&format!("CAL_MAG{n}_ID")) == Some(device as f64)) else {
        return Ok(None);
    };
    let g = |k: &str, d: f64| p.get(&format!("CAL_MAG{n}_{k}")).unwrap_or(d);
    let rot_param = g("ROT", -1.0) as i64;
    let (rot, rot_from) = if rot_param < 0 {
        // An internal compass turns with the board.
        let board = p.get("SENS_BOARD_ROT").unwrap_or(0.0) as i64;
        let r = rotation_deg(board).ok_or_else(|| {
            ImportError::new(format!(
                "SENS_BOARD_ROT={board}: a rotation this importer does not know; \
                 import the calibrated field instead"
            ))
        })?;
        let off = [
            p.get("SENS_BOARD_X_OFF").unwrap_or(0.0),
            p.get("SENS_BOARD_Y_OFF").unwrap_or(0.0),
            p.get("SENS_BOARD_Z_OFF").unwrap_or(0.0),
        ];
        (
            mat_mul(&dcm(off), &dcm(r)),
            format!(
                "internal (CAL_MAG{n}_ROT=-1): SENS_BOARD_ROT={board} with SENS_BOARD_X/Y/Z_OFF=({},{},{}) deg",
                off[0], off[1], off[2]
            ),
        )
    } else {
        let r = rotation_deg(rot_param).ok_or_else(|| {
            ImportError::new(format!(
                "CAL_MAG{n}_ROT={rot_param}: a rotation this importer does not know; \
                 import the calibrated field instead"
            ))
        })?;
        (dcm(r), format!("CAL_MAG{n}_ROT={rot_param}"))
    };
    let (sx, sy, sz) = (g("XSCALE", 1.0), g("YSCALE", 1.0), g("ZSCALE", 1.0));
    let (oxy, oxz, oyz) = (g("XODIAG", 0.0), g("YODIAG", 0.0), g("ZODIAG", 0.0));
    Ok(Some(MagCal {
        index: n,
        rot,
        rot_from,
        off: [g("XOFF", 0.0), g("YOFF", 0.0), g("ZOFF", 0.0)],
        scale: [[sx, oxy, oxz], [oxy, sy, oyz], [oxz, oyz, sz]],
    }))
}

#[derive(Default)]
struct Params(HashMap<String, f64>);

impl Params {
    fn get(&self, k: &str) -> Option<f64> {
        self.0.get(k).copied()
    }
}

/// Feeds the parser as `px4-ulog`'s own file reader does: the header byte by
/// byte until the flag bits say where appended sections start, then the
/// primary section and each appended one.
fn feed(parser: &mut LogParser, bytes: &[u8]) -> Result<Option<String>, ImportError> {
    let mut pos = 0;
    let parse_err =
        |e: &dyn core::fmt::Display, in_data: bool| -> Result<Option<String>, ImportError> {
            if in_data {
                Ok(Some(format!(
                    "the log is damaged part way ({e}); the rows before are kept"
                )))
            } else {
                Err(ImportError::new(format!("not a readable ULog file: {e}")))
            }
        };
    while pos < bytes.len() && pos < 4096 && !parser.header_complete() {
        if let Err(e) = parser.consume_bytes(&bytes[pos..pos + 1]) {
            return parse_err(&e, parser.in_data());
        }
        pos += 1;
    }
    let mut sections: Vec<usize> = parser
        .appended_offsets()
        .iter()
        .filter(|&&o| o != 0)
        .filter_map(|&o| usize::try_from(o).ok())
        .filter(|&o| o >= pos && o <= bytes.len())
        .collect();
    sections.sort_unstable();
    let mut bounds = Vec::new();
    let first_end = sections.first().copied().unwrap_or(bytes.len());
    bounds.push((pos, first_end));
    for (i, &s) in sections.iter().enumerate() {
        bounds.push((s, sections.get(i + 1).copied().unwrap_or(bytes.len())));
    }
    for (i, (a, b)) in bounds.into_iter().enumerate() {
        if i > 0 {
            parser.clear_leftover();
        }
        if let Err(e) = parser.consume_bytes(&bytes[a..b]) {
            return parse_err(&e, parser.in_data());
        }
    }
    if parser.has_leftover() {
        return Ok(Some(
            "the log ends part way through a record (truncated); the rows before are kept".into(),
        ));
    }
    Ok(None)
}

pub(super) fn read(bytes: &[u8], opts: &ImportOptions) -> Result<Trace, ImportError> {
    if bytes.len() < 16 || &bytes[..7] != b"ULog\x01\x12\x35" {
        return Err(ImportError::new(
            "not a PX4 ULog file (it does not start with the ULog magic bytes)",
        ));
    }
    let mut raw = Raw::default();
    let mut params = Params::default();
    let mut info: HashMap<String, String> = HashMap::new();
    let damage = {
        let mut on_data = |d: &DataMessage| raw.take(d);
        let mut on_param = |p: &ParameterMessage| {
            let (k, v) = match p {
                ParameterMessage::Float(k, v, _) => (*k, *v as f64),
                ParameterMessage::Int32(k, v, _) => (*k, *v as f64),
            };
            params.0.entry(k.to_string()).or_insert(v);
        };
        let mut on_info = |m: &InfoMessage| {
            if m.type_str.starts_with("char") {
                let s = String::from_utf8_lossy(m.value);
                info.insert(m.key.to_string(), s.trim_end_matches('\0').to_string());
            }
        };
        let mut parser = LogParser::default();
        parser.set_data_message_callback(&mut on_data);
        parser.set_parameter_message_callback(&mut on_param);
        parser.set_info_message_callback(&mut on_info);
        feed(&mut parser, bytes)?
    };

    let count = |n: &str| raw.counts.get(n).copied().unwrap_or(0);
    if count("vehicle_attitude") == 0 {
        return Err(ImportError::new(
            "no vehicle_attitude topic in the log: a trace needs the attitude",
        ));
    }
    if count("vehicle_magnetometer") == 0 && count("sensor_mag") == 0 {
        return Err(ImportError::new(
            "no vehicle_magnetometer or sensor_mag topic in the log",
        ));
    }

    // The compass: the vehicle_magnetometer instance, and its device.
    let mut instances: Vec<(u8, u32)> = Vec::new();
    for &(i, _, id, _) in &raw.vm {
        if !instances.iter().any(|e| e.0 == i) {
            instances.push((i, id));
        }
    }
    instances.sort_unstable();
    let listed = instances
        .iter()
        .map(|(i, id)| format!("{i}=device {id}"))
        .collect::<Vec<_>>()
        .join(" ");
    let (instance, device, chosen_by) =
        match opts.mag {
            Some(k) => {
                let &(i, id) = instances.iter().find(|e| e.0 as usize == k).ok_or_else(|| {
                ImportError::new(format!(
                    "compass {k} asked for, the log's vehicle_magnetometer instances are: {}",
                    if listed.is_empty() { "none" } else { &listed }
                ))
            })?;
                (i, id, "chosen")
            }
            None => match raw
                .selected_mag
                .and_then(|d| instances.iter().find(|e| e.1 == d))
            {
                Some(&(i, id)) => (i, id, "the one EKF2 fused (estimator_selector_status)"),
                None => match instances.first() {
                    Some(&(i, id)) => (i, id, "instance 0 (the estimator's choice is not logged)"),
                    None => match raw.sm.first() {
                        Some(&(_, id, _)) => (
                            0,
                            id,
                            "the first sensor_mag device (no vehicle_magnetometer)",
                        ),
                        None => return Err(ImportError::new("no magnetometer samples")),
                    },
                },
            },
        };
    let cal = mag_cal(&params, device)?;
    let have_raw = raw.sm.iter().any(|s| s.1 == device);
    let use_raw = match opts.px4_mag {
        Px4Mag::Raw => have_raw && cal.is_some(),
        Px4Mag::Calibrated => false,
    };
    let mut meta = TraceMeta::default();
    let mut notes: Vec<String> = Vec::new();
    let mut streams = Streams::default();
    let mut hard_iron = Vec3::ZERO;
    let mag_source;
    match (&cal, use_raw) {
        (Some(c), true) => {
            for &(t, id, m) in &raw.sm {
                if id != device {
                    continue;
                }
                let body = apply(&c.rot, m);
                let d = [m[0] - c.off[0], m[1] - c.off[1], m[2] - c.off[2]];
                let ap = apply(&c.rot, apply(&c.scale, d));
                streams.mag.push((
                    t,
                    MagSample {
                        raw: vec3(body),
                        ap: Some(vec3(ap)),
                    },
                ));
            }
            hard_iron = vec3(apply(&c.rot, c.off));
            mag_source = format!(
                "sensor_mag device {device} (vehicle_magnetometer instance {instance}, {chosen_by}), raw, \
                 rotated to body by {}; ap_mag = R * S * (m - CAL_MAG{}_OFF), the ground calibration \
                 as PX4 applies it, without the in-flight bias",
                c.rot_from, c.index
            );
            meta.extra.push((
                "mag_cal_in_log".into(),
                format!(
                    "CAL_MAG{n}_XOFF/YOFF/ZOFF=({},{},{}) G, XSCALE/YSCALE/ZSCALE=({},{},{}), ODIAG=({},{},{})",
                    c.off[0],
                    c.off[1],
                    c.off[2],
                    c.scale[0][0],
                    c.scale[1][1],
                    c.scale[2][2],
                    c.scale[0][1],
                    c.scale[0][2],
                    c.scale[1][2],
                    n = c.index
                ),
            ));
        }
        _ => {
            for &(i, t, _, m) in &raw.vm {
                if i == instance {
                    streams.mag.push((
                        t,
                        MagSample {
                            raw: vec3(m),
                            ap: None,
                        },
                    ));
                }
            }
            if opts.px4_mag == Px4Mag::Raw {
                notes.push(format!(
                    "the raw field could not be used ({}): mag_* is PX4's calibrated field",
                    if !have_raw {
                        format!("no sensor_mag samples of device {device}")
                    } else {
                        format!("no CAL_MAGn_ID parameter for device {device}")
                    }
                ));
            }
            mag_source = format!(
                "vehicle_magnetometer (calibrated by PX4, body FRD, gauss; not raw); instance {instance} \
                 (device_id {device}, {chosen_by})"
            );
        }
    }
    let cal_applied = !use_raw;
    if streams.mag.is_empty() {
        return Err(ImportError::new(format!(
            "no magnetometer samples of device {device}"
        )));
    }

    for &(t, q) in &raw.att {
        let [r, p, y] = euler(q);
        streams.att.push((
            t,
            AttSample {
                roll: r as f32,
                pitch: p as f32,
                yaw: wrap_rad(y),
            },
        ));
    }
    streams.imu = core::mem::take(&mut raw.imu);

    // Motors: actuator_motors (0..1 already), else actuator_outputs in PWM.
    let rotor_count = params
        .get("CA_ROTOR_COUNT")
        .map(|n| n as usize)
        .filter(|&n| n > 0);
    let (n_motors, motor_source) = if !raw.motors.is_empty() {
        let n = opts.motors.or(rotor_count).unwrap_or_else(|| {
            raw.motors
                .iter()
                .map(|m| m.1.iter().take_while(|c| !c.is_nan()).count())
                .max()
                .unwrap_or(0)
        });
        if !(1..=MAX_MOTORS).contains(&n) {
            return Err(ImportError::new(format!(
                "{n} motors in actuator_motors: a trace has 1 to {MAX_MOTORS}"
            )));
        }
        for (t, c) in &raw.motors {
            // NaN is PX4's "stopped"; reversible motors' negative half is
            // below this format's idle floor.
            let m = (0..n)
                .map(|k| match c.get(k) {
                    Some(v) if v.is_finite() => v.clamp(0.0, 1.0) as f32,
                    _ => 0.0,
                })
                .collect();
            streams.motors.push((*t, m));
        }
        (
            n,
            "actuator_motors control[] (already 0..1; NaN = stopped = 0)".to_string(),
        )
    } else if !raw.outputs.is_empty() {
        let n = opts.motors.or(rotor_count).ok_or_else(|| {
            ImportError::new("actuator_outputs without CA_ROTOR_COUNT: give the motor count")
        })?;
        if !(1..=MAX_MOTORS).contains(&n) {
            return Err(ImportError::new(format!(
                "{n} motors: a trace has 1 to {MAX_MOTORS}"
            )));
        }
        let lim = |k: usize, which: &str, d: f64| {
            params
                .get(&format!("PWM_MAIN_{which}{}", k + 1))
                .or_else(|| params.get(&format!("PWM_{which}")))
                .unwrap_or(d)
        };
        let ranges: Vec<(f64, f64)> = (0..n)
            .map(|k| (lim(k, "MIN", 1000.0), lim(k, "MAX", 2000.0)))
            .collect();
        if ranges.iter().any(|(a, b)| b <= a) {
            return Err(ImportError::new("PWM_MAIN_MIN/MAX: an empty PWM range"));
        }
        for (t, c) in &raw.outputs {
            let m = (0..n)
                .map(|k| {
                    let (a, b) = ranges[k];
                    c.get(k)
                        .map_or(0.0, |v| ((v - a) / (b - a)).clamp(0.0, 1.0) as f32)
                })
                .collect();
            streams.motors.push((*t, m));
        }
        (
            n,
            format!(
                "actuator_outputs output[] PWM us, m=(pwm-min)/(max-min) by PWM_MAIN_MINn/MAXn \
                 (1000..2000 where unset): {ranges:?}"
            ),
        )
    } else {
        return Err(ImportError::new(
            "no actuator_motors or actuator_outputs topic in the log: a trace needs the motor commands",
        ));
    };

    let (gps, gnss_source) = if !raw.gps.is_empty() {
        (&raw.gps, "vehicle_gps_position fix>=3")
    } else {
        (&raw.sensor_gps, "sensor_gps fix>=3")
    };
    let mut first_utc = None;
    for g in gps.iter().filter(|g| g.fix >= 3.0) {
        if first_utc.is_none() && g.utc_us > 0.0 {
            first_utc = Some(g.utc_us);
        }
        streams.gnss.push((
            g.t,
            GnssSample {
                vel_ned: [g.vel[0] as f32, g.vel[1] as f32, g.vel[2] as f32],
                lat_deg: g.lat,
                lon_deg: g.lon,
                alt_m: g.alt as f32,
            },
        ));
    }
    streams.armed = core::mem::take(&mut raw.armed);

    let x = &mut meta.extra;
    let sys = info.get("sys_name").map_or("PX4", String::as_str);
    x.push((
        "vehicle".into(),
        format!(
            "{sys} {}, {n_motors} motors{}",
            info.get("ver_hw").map_or("", String::as_str),
            params
                .get("SYS_AUTOSTART")
                .map_or(String::new(), |a| format!(", SYS_AUTOSTART={a}"))
        ),
    ));
    if let Some(v) = info.get("ver_sw") {
        x.push(("firmware".into(), format!("{sys} {v}")));
    }
    let decl_deg = params
        .get("EKF2_MAG_DECL")
        .or_else(|| params.get("ATT_MAG_DECL"));
    x.push((
        "declination_source".into(),
        if opts.declination_rad.is_some() {
            "given to the importer".into()
        } else if decl_deg.is_some() {
            "EKF2_MAG_DECL/ATT_MAG_DECL parameter (auto declination may override onboard)".into()
        } else {
            "no declination parameter in the log: 0 written".to_string()
        },
    ));
    x.push((
        "compasses".into(),
        format!("vehicle_magnetometer instances: {listed}"),
    ));
    x.push(("mag_source".into(), mag_source));
    x.push(("motor_source".into(), motor_source));
    x.push(("ref_yaw_source".into(), "vehicle_attitude".into()));
    x.push(("gnss_source".into(), gnss_source.into()));
    for (i, n) in notes.iter().chain(damage.iter()).enumerate() {
        x.push((format!("note_import_{}", i + 1), n.clone()));
    }
    let rows = assemble(streams, opts, n_motors, &mut meta)?;
    Ok(finish(
        meta,
        rows,
        Header {
            declination_rad: decl_deg.map_or(0.0, f64::to_radians),
            date: first_utc.map(|us| civil_from_days((us * 1e-6 / 86_400.0).floor() as i64)),
            hard_iron_g: hard_iron,
            cal_applied,
        },
        opts,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations() {
        let r = dcm(rotation_deg(2).unwrap());
        let v = apply(&r, [1.0, 0.0, 0.0]);
        // Yaw 90: sensor x points to body y.
        assert!((v[1] - 1.0).abs() < 1e-12 && v[0].abs() < 1e-12);
        assert!(rotation_deg(26).is_none());
        assert!(rotation_deg(-1).is_none());
    }

    #[test]
    fn quaternion_to_euler() {
        let h = 0.3f64;
        let e = euler([(h / 2.0).cos(), 0.0, 0.0, (h / 2.0).sin()]);
        assert!((e[2] - h).abs() < 1e-12 && e[0].abs() < 1e-12);
    }
}
