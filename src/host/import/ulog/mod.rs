//! PX4 ULog files.
//!
//! The parser is this module's own, so that damage costs only what it
//! touches (see the parent module's docs) and is reported with its byte
//! offset. A ULog file is a 16-byte header, then messages of a 3-byte header
//! (`u16` payload size, `u8` type) and the payload: format definitions
//! (`F`), information and parameters (`I`, `M`, `P`, `Q`), subscriptions
//! (`A`), data (`D`), and a few more this reader only steps over.

use std::collections::{HashMap, HashSet};
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use super::le;
use super::{
    AttSample, GnssSample, Header, ImportError, ImportOptions, Imported, MagSample, Px4Mag,
    Streams, Timed, assemble, civil_from_days, wrap_rad,
};
use crate::frame::Vec3;
use crate::host::trace::{MAX_MOTORS, TraceMeta};

/// The file's first seven bytes.
const MAGIC: &[u8; 7] = b"ULog\x01\x12\x35";
/// A sync message's payload.
const SYNC: [u8; 8] = [0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12];

/// A primitive field type of the format definitions.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
    Bool,
    Char,
}

impl Ty {
    fn of(name: &str) -> Option<Self> {
        Some(match name {
            "int8_t" => Self::I8,
            "uint8_t" => Self::U8,
            "int16_t" => Self::I16,
            "uint16_t" => Self::U16,
            "int32_t" => Self::I32,
            "uint32_t" => Self::U32,
            "int64_t" => Self::I64,
            "uint64_t" => Self::U64,
            "float" => Self::F32,
            "double" => Self::F64,
            "bool" => Self::Bool,
            "char" => Self::Char,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 | Self::Bool | Self::Char => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }

    fn read(self, b: &[u8], at: usize) -> Option<f64> {
        let a = |n: usize| le::bytes(b, at, n);
        Some(match self {
            Self::I8 => *b.get(at)? as i8 as f64,
            Self::U8 | Self::Bool | Self::Char => *b.get(at)? as f64,
            Self::I16 => i16::from_le_bytes(a(2)?.try_into().ok()?) as f64,
            Self::U16 => le::u16(b, at)? as f64,
            Self::I32 => i32::from_le_bytes(a(4)?.try_into().ok()?) as f64,
            Self::U32 => u32::from_le_bytes(a(4)?.try_into().ok()?) as f64,
            Self::I64 => i64::from_le_bytes(a(8)?.try_into().ok()?) as f64,
            Self::U64 => le::u64(b, at)? as f64,
            Self::F32 => f32::from_le_bytes(a(4)?.try_into().ok()?) as f64,
            Self::F64 => f64::from_le_bytes(a(8)?.try_into().ok()?),
        })
    }
}

/// One field of a format as defined: type name, array length, field name.
type RawField = (String, Option<usize>, String);

/// A format as defined.
struct RawFormat {
    fields: Vec<RawField>,
}

/// A format resolved to primitive fields: flattened names (`x`, `q[0]`,
/// `esc[1].rpm`), types and offsets; its size, and the size of its
/// trailing padding (which the logger leaves out of data messages).
#[derive(Clone, Default)]
struct Flat {
    fields: Vec<(String, Ty, usize)>,
    size: usize,
    trailing_padding: usize,
}

/// Parses a format message's text, `name:type field;type[n] field;...`.
fn parse_format(text: &str) -> Result<(String, Vec<RawField>), String> {
    let (name, body) = text
        .split_once(':')
        .ok_or_else(|| "no ':' after the message name".to_string())?;
    let ok_ident =
        |s: &str| !s.is_empty() && s.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'_');
    if !ok_ident(name) {
        return Err(format!("{name:?} is not a message name"));
    }
    let mut fields = Vec::new();
    for f in body.split(';').filter(|f| !f.is_empty()) {
        let (ty, field) = f
            .split_once(' ')
            .ok_or_else(|| format!("{name}: field {f:?} has no type"))?;
        let (ty, n) = match ty.split_once('[') {
            Some((t, rest)) => {
                let n = rest
                    .strip_suffix(']')
                    .and_then(|n| n.parse::<usize>().ok())
                    .filter(|&n| n > 0 && n <= 65_535)
                    .ok_or_else(|| format!("{name}: array length in {ty:?}"))?;
                (t, Some(n))
            }
            None => (ty, None),
        };
        if !ok_ident(ty) || !ok_ident(field) {
            return Err(format!("{name}: field {f:?}"));
        }
        fields.push((ty.to_string(), n, field.to_string()));
    }
    if fields.is_empty() {
        return Err(format!("{name}: no fields"));
    }
    Ok((name.to_string(), fields))
}

/// Resolves a format to primitive fields, nested formats included.
fn flatten(name: &str, formats: &HashMap<String, RawFormat>, depth: usize) -> Result<Flat, String> {
    let f = formats
        .get(name)
        .ok_or_else(|| format!("format {name} is not defined"))?;
    if depth > 8 {
        return Err(format!("format {name} nests too deep (or in itself)"));
    }
    let mut out = Flat::default();
    for (ty, n, field) in &f.fields {
        let count = n.unwrap_or(1);
        let padding = field.starts_with("_padding");
        let start = out.size;
        match Ty::of(ty) {
            Some(t) => {
                for i in 0..count {
                    if !padding {
                        let flat = match n {
                            Some(_) => format!("{field}[{i}]"),
                            None => field.clone(),
                        };
                        out.fields.push((flat, t, out.size));
                    }
                    out.size += t.size();
                }
            }
            None => {
                let inner = flatten(ty, formats, depth + 1)?;
                for i in 0..count {
                    let prefix = match n {
                        Some(_) => format!("{field}[{i}]"),
                        None => field.clone(),
                    };
                    for (sub, t, off) in &inner.fields {
                        out.fields
                            .push((format!("{prefix}.{sub}"), *t, out.size + off));
                    }
                    out.size += inner.size;
                }
            }
        }
        out.trailing_padding = if padding { out.size - start } else { 0 };
    }
    Ok(out)
}

/// A subscription: the topic, its instance, and its resolved format.
struct Sub {
    topic: String,
    multi: u8,
    flat: Flat,
}

/// One data message, for the topic readers.
struct Data<'a> {
    flat: &'a Flat,
    bytes: &'a [u8],
}

impl Data<'_> {
    /// A field by its flattened name, as `f64`, whatever its type.
    fn num(&self, name: &str) -> Option<f64> {
        let (_, t, at) = self.flat.fields.iter().find(|f| f.0 == name)?;
        t.read(self.bytes, *at)
    }

    fn num3(&self, names: [&str; 3]) -> Option<[f64; 3]> {
        Some([
            self.num(names[0])?,
            self.num(names[1])?,
            self.num(names[2])?,
        ])
    }

    fn arr3(&self, base: &str) -> Option<[f64; 3]> {
        self.num3([
            &format!("{base}[0]"),
            &format!("{base}[1]"),
            &format!("{base}[2]"),
        ])
    }
}

/// What the walk over the file found wrong.
#[derive(Default)]
struct Damage {
    stretches: usize,
    bytes: usize,
    first_at: Option<usize>,
    notes: Vec<String>,
    truncated_at: Option<usize>,
}

/// Text from the file, for a note: what is not printable shown as `?`, and
/// no longer than 80 characters.
fn shown(s: &str) -> String {
    let mut out: String = s
        .chars()
        .take(80)
        .map(|c| {
            if c.is_control() || c == '\u{FFFD}' {
                '?'
            } else {
                c
            }
        })
        .collect();
    if s.chars().count() > 80 {
        out.push_str("...");
    }
    out
}

/// The message types of the format, and the smallest payload each has.
fn min_size(ty: u8) -> Option<usize> {
    Some(match ty {
        b'B' => 40,
        b'F' => 3,
        b'I' | b'P' => 2,
        b'M' | b'Q' => 3,
        b'A' => 4,
        b'R' | b'O' => 2,
        b'D' => 2,
        b'L' => 9,
        b'C' => 11,
        b'S' => 8,
        _ => return None,
    })
}

/// Everything the walk hands on: data messages, parameters, information.
trait Sink {
    fn data(&mut self, topic: &str, multi: u8, d: &Data<'_>);
    fn param(&mut self, name: &str, v: f64);
    fn info(&mut self, key: &str, v: String);
}

/// Walks the messages of a ULog file (after its 16-byte header).
fn walk(bytes: &[u8], sink: &mut dyn Sink) -> Damage {
    let n = bytes.len();
    let mut damage = Damage::default();
    let mut formats: HashMap<String, RawFormat> = HashMap::new();
    let mut bad_formats: HashSet<String> = HashSet::new();
    let mut subs: HashMap<u16, Sub> = HashMap::new();
    // Subscriptions whose format could not be resolved: their data is
    // stepped over, not taken for damage.
    let mut lost: HashSet<u16> = HashSet::new();
    let mut ends: Vec<usize> = Vec::new();
    let mut p = 16usize;
    // Whether a message that looks whole and sensible starts at `q`: a known
    // type, at least that type's smallest payload, and, for data, the size
    // of its subscription's format.
    let plausible = |subs: &HashMap<u16, Sub>, lost: &HashSet<u16>, q: usize| -> Option<usize> {
        let size = le::u16(bytes, q)? as usize;
        let ty = *bytes.get(q + 2)?;
        if size < min_size(ty)? || q + 3 + size > n {
            return None;
        }
        match ty {
            b'D' => {
                let id = le::u16(bytes, q + 3)?;
                if lost.contains(&id) {
                    return Some(size);
                }
                let s = subs.get(&id)?;
                let data = size - 2;
                (data == s.flat.size || data == s.flat.size - s.flat.trailing_padding)
                    .then_some(size)
            }
            b'S' => (bytes.get(q + 3..q + 11)? == SYNC).then_some(size),
            // A subscription names a topic; a format starts with one.
            b'A' => bytes
                .get(q + 6..q + 3 + size)?
                .iter()
                .all(|&c| c.is_ascii_alphanumeric() || c == b'_')
                .then_some(size),
            // (A damaged character in a format is the format's loss, said as
            // such, not damage to step over.)
            b'F' => bytes
                .get(q + 3..q + 3 + size)?
                .contains(&b':')
                .then_some(size),
            b'R' | b'O' => (size == 2).then_some(size),
            b'I' | b'P' => ((*bytes.get(q + 3)? as usize) < size).then_some(size),
            _ => Some(size),
        }
    };
    while p < n {
        if let Some(&end) = ends.first()
            && p >= end
        {
            // An appended section starts here: the primary data ended
            // before it, whatever was being written at the time.
            p = end;
            ends.remove(0);
        }
        let size = match plausible(&subs, &lost, p) {
            Some(size) => size,
            None => {
                let header = le::u16(bytes, p)
                    .zip(bytes.get(p + 2))
                    .map(|(s, t)| (s as usize, *t));
                let cut_short = match header {
                    // A message of a known type that the end of the file cuts.
                    Some((s, t)) => min_size(t).is_some_and(|m| s >= m) && p + 3 + s > n,
                    None => true,
                };
                if cut_short {
                    damage.truncated_at = Some(p);
                    break;
                }
                // Resynchronise: the next place where a plausible message is
                // followed by another (or by the end of the file).
                let start = p;
                p += 1;
                while p < n {
                    if let Some(s) = plausible(&subs, &lost, p) {
                        let next = p + 3 + s;
                        if next == n || plausible(&subs, &lost, next).is_some() {
                            break;
                        }
                    }
                    p += 1;
                }
                damage.stretches += 1;
                damage.bytes += p - start;
                damage.first_at.get_or_insert(start);
                continue;
            }
        };
        let ty = bytes[p + 2];
        let payload = &bytes[p + 3..p + 3 + size];
        let at = p;
        p += 3 + size;
        match ty {
            b'B' => {
                // Appended data: the offsets (after 8 + 8 flag bytes) where
                // later sections start.
                let incompat = payload.get(8).copied().unwrap_or(0);
                if incompat & 1 != 0 {
                    ends = (0..3)
                        .filter_map(|i| le::u64(payload, 16 + 8 * i))
                        .filter_map(|o| usize::try_from(o).ok())
                        .filter(|&o| o > at && o < n)
                        .collect();
                    ends.sort_unstable();
                }
            }
            b'F' => {
                let text = String::from_utf8_lossy(payload);
                match parse_format(&text) {
                    Ok((name, fields)) => {
                        formats.entry(name).or_insert(RawFormat { fields });
                    }
                    Err(why) => {
                        // The name, when that much is readable, to say which
                        // topics this costs.
                        let name = text.split(':').next().unwrap_or("").to_string();
                        damage.notes.push(format!(
                            "format definition at byte {at} cannot be parsed ({}); \
                             the topics built on it are skipped",
                            shown(&why)
                        ));
                        bad_formats.insert(name);
                    }
                }
            }
            b'I' | b'P' => {
                let k = payload[0] as usize;
                let (Some(key), Some(value)) = (payload.get(1..1 + k), payload.get(1 + k..)) else {
                    continue;
                };
                let key = String::from_utf8_lossy(key);
                let Some((t, name)) = key.split_once(' ') else {
                    continue;
                };
                if ty == b'P' {
                    let v = match t {
                        "float" => Ty::F32.read(value, 0),
                        "int32_t" => Ty::I32.read(value, 0),
                        _ => None,
                    };
                    if let Some(v) = v {
                        sink.param(name, v);
                    }
                } else if t.starts_with("char") {
                    sink.info(name, le::text(value));
                }
            }
            b'A' => {
                let multi = payload[0];
                let id = le::u16(payload, 1).unwrap_or(0);
                let topic = String::from_utf8_lossy(&payload[3..]).to_string();
                match flatten(&topic, &formats, 0) {
                    Ok(flat) => {
                        subs.insert(id, Sub { topic, multi, flat });
                    }
                    Err(why) => {
                        lost.insert(id);
                        if !bad_formats.contains(&topic) {
                            damage.notes.push(format!(
                                "topic {} (subscribed at byte {at}) skipped: {}",
                                shown(&topic),
                                shown(&why)
                            ));
                        }
                    }
                }
            }
            b'R' => {
                if let Some(id) = le::u16(payload, 0) {
                    subs.remove(&id);
                }
            }
            b'D' => {
                let id = le::u16(payload, 0).unwrap_or(0);
                if let Some(s) = subs.get(&id) {
                    sink.data(
                        &s.topic,
                        s.multi,
                        &Data {
                            flat: &s.flat,
                            bytes: &payload[2..],
                        },
                    );
                }
            }
            _ => {}
        }
    }
    damage
}

/// The topics a trace is made from; every other one is skipped unread.
const TOPICS: [&str; 11] = [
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
];

fn vec3(v: [f64; 3]) -> Vec3 {
    Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

#[derive(Clone, Copy)]
struct Gps {
    t: f64,
    seq: usize,
    fix: f64,
    vel: [f64; 3],
    lat: f64,
    lon: f64,
    alt: f64,
    utc_us: f64,
}

/// What the data messages give, before the choices are made. Times are log
/// seconds; `seq` the message's place in [`Streams::clock`].
#[derive(Default)]
struct Raw {
    /// `vehicle_magnetometer`: (instance, t, seq, device_id, field).
    vm: Vec<(u8, f64, usize, u32, [f64; 3])>,
    /// `sensor_mag`: (t, seq, device_id, field).
    sm: Vec<(f64, usize, u32, [f64; 3])>,
    /// `sensor_combined.magnetometer_ga` (PX4 1.5-1.7): (t, seq, field).
    sc_mag: Vec<(f64, usize, [f64; 3])>,
    att: Vec<(f64, usize, [f64; 3])>,
    imu: Vec<Timed<(Vec3, Vec3)>>,
    motors: Vec<(f64, usize, Vec<f64>)>,
    outputs: Vec<(f64, usize, Vec<f64>)>,
    gps: Vec<Gps>,
    sensor_gps: Vec<Gps>,
    armed: Vec<Timed<bool>>,
    status_armed: Vec<Timed<bool>>,
    selected_mag: Option<u32>,
    counts: HashMap<String, usize>,
    clock: Vec<f64>,
    params: Params,
    info: HashMap<String, String>,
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
            "estimator_selector_status" if self.selected_mag.is_none() => {
                self.selected_mag = d.num("mag_device_id").map(|v| v as u32).filter(|&v| v != 0);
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

pub(super) fn read(bytes: &[u8], opts: &ImportOptions) -> Result<Imported, ImportError> {
    if bytes.len() < 16 || !bytes.starts_with(MAGIC) {
        return Err(ImportError::new(
            "not a PX4 ULog file (it does not start with the ULog magic bytes)",
        ));
    }
    let mut raw = Raw::default();
    let damage = walk(bytes, &mut raw);
    let mut streams = Streams {
        // The logger writes every topic's last sample when it starts,
        // however old: a time before its neighbours' is no sign of damage.
        check_backwards: false,
        clock: core::mem::take(&mut raw.clock),
        ..Streams::default()
    };
    if damage.stretches > 0 {
        streams.note(
            "note_damage",
            format!(
                "the log is damaged: {} stretch(es), {} bytes in all, skipped up to the next readable message, the first at byte {}",
                damage.stretches,
                damage.bytes,
                damage.first_at.unwrap_or(0)
            ),
        );
    }
    for n in &damage.notes {
        streams.note("note_format", n.clone());
    }
    if let Some(at) = damage.truncated_at {
        streams.note(
            "note_truncated",
            format!(
                "the log is truncated: it ends part way through a message at byte {at}; the messages before are kept"
            ),
        );
    }
    let hint = damage_hint(&damage);
    build(raw, streams, opts).map_err(|e| ImportError::new(format!("{}{hint}", e.message)))
}

/// The trace from what the walk found (any error gets the damage's note).
fn build(
    mut raw: Raw,
    mut streams: Streams,
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    let params = &raw.params;

    let count = |n: &str| raw.counts.get(n).copied().unwrap_or(0);
    if count("vehicle_attitude") == 0 {
        return Err(ImportError::new(
            "no vehicle_attitude topic in the log: a trace needs the attitude",
        ));
    }
    if count("vehicle_magnetometer") == 0 && count("sensor_mag") == 0 && raw.sc_mag.is_empty() {
        return Err(ImportError::new(
            "no vehicle_magnetometer or sensor_mag topic in the log",
        ));
    }

    // The compass: the vehicle_magnetometer instance, and its device.
    let mut instances: Vec<(u8, u32)> = Vec::new();
    for &(i, _, _, id, _) in &raw.vm {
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
    let mut meta = TraceMeta::default();
    let mut hard_iron = Vec3::ZERO;
    let mut use_raw = false;
    let mag_source;
    if instances.is_empty() && raw.sm.is_empty() {
        // PX4 1.5-1.7: the calibrated field in sensor_combined is all there is.
        if opts.mag.is_some_and(|k| k != 0) {
            return Err(ImportError::new(
                "compass asked for, the log has only sensor_combined's (instance 0)",
            ));
        }
        for &(t, seq, m) in &raw.sc_mag {
            streams.mag.push(Timed {
                t,
                seq,
                v: MagSample {
                    raw: vec3(m),
                    ap: None,
                },
            });
        }
        if opts.px4_mag == Px4Mag::Raw {
            streams.note(
                "note_mag",
                "the raw field could not be used (no sensor_mag in this log): mag_* is PX4's calibrated field",
            );
        }
        mag_source = "sensor_combined.magnetometer_ga (calibrated by PX4, body FRD, gauss; not raw; PX4 1.5-1.7)".to_string();
    } else {
        let (instance, device, chosen_by) = match opts.mag {
            Some(k) => {
                let &(i, id) = instances
                    .iter()
                    .find(|e| e.0 as usize == k)
                    .ok_or_else(|| {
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
                        Some(&(_, _, id, _)) => (
                            0,
                            id,
                            "the first sensor_mag device (no vehicle_magnetometer)",
                        ),
                        None => return Err(ImportError::new("no magnetometer samples")),
                    },
                },
            },
        };
        let cal = mag_cal(params, device)?;
        let have_raw = raw.sm.iter().any(|s| s.2 == device);
        use_raw = match opts.px4_mag {
            Px4Mag::Raw => have_raw && cal.is_some(),
            Px4Mag::Calibrated => false,
        };
        match (&cal, use_raw) {
            (Some(c), true) => {
                for &(t, seq, id, m) in &raw.sm {
                    if id != device {
                        continue;
                    }
                    let body = apply(&c.rot, m);
                    let d = [m[0] - c.off[0], m[1] - c.off[1], m[2] - c.off[2]];
                    let ap = apply(&c.rot, apply(&c.scale, d));
                    streams.mag.push(Timed {
                        t,
                        seq,
                        v: MagSample {
                            raw: vec3(body),
                            ap: Some(vec3(ap)),
                        },
                    });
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
                for &(i, t, seq, _, m) in &raw.vm {
                    if i == instance {
                        streams.mag.push(Timed {
                            t,
                            seq,
                            v: MagSample {
                                raw: vec3(m),
                                ap: None,
                            },
                        });
                    }
                }
                if opts.px4_mag == Px4Mag::Raw {
                    streams.note(
                        "note_mag",
                        format!(
                            "the raw field could not be used ({}): mag_* is PX4's calibrated field",
                            if !have_raw {
                                format!("no sensor_mag samples of device {device}")
                            } else {
                                format!("no CAL_MAGn_ID parameter for device {device}")
                            }
                        ),
                    );
                }
                mag_source = format!(
                    "vehicle_magnetometer (calibrated by PX4, body FRD, gauss; not raw); instance {instance} \
                     (device_id {device}, {chosen_by})"
                );
            }
        }
        if streams.mag.is_empty() {
            return Err(ImportError::new(format!(
                "no magnetometer samples of device {device}"
            )));
        }
    }
    let cal_applied = !use_raw;

    for &(t, seq, [r, p, y]) in &raw.att {
        streams.att.push(Timed {
            t,
            seq,
            v: AttSample {
                roll: r as f32,
                pitch: p as f32,
                yaw: wrap_rad(y),
            },
        });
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
                .map(|m| m.2.iter().take_while(|c| !c.is_nan()).count())
                .max()
                .unwrap_or(0)
        });
        if !(1..=MAX_MOTORS).contains(&n) {
            return Err(ImportError::new(format!(
                "{n} motors in actuator_motors: a trace has 1 to {MAX_MOTORS}"
            )));
        }
        for (t, seq, c) in &raw.motors {
            // A command is -1..1 (NaN = stopped): anything else is damage.
            if c.iter()
                .take(n)
                .any(|v| v.is_finite() && v.abs() > 1.0 + 1e-6)
                || c.iter().take(n).any(|v| v.is_infinite())
            {
                streams.drops.add("motor command outside -1..1");
                continue;
            }
            // NaN is PX4's "stopped"; reversible motors' negative half is
            // below this format's idle floor.
            let m = (0..n)
                .map(|k| match c.get(k) {
                    Some(v) if v.is_finite() => v.clamp(0.0, 1.0) as f32,
                    _ => 0.0,
                })
                .collect();
            streams.motors.push(Timed {
                t: *t,
                seq: *seq,
                v: m,
            });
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
        for (t, seq, c) in &raw.outputs {
            if c.iter().take(n).any(|v| !(0.0..=3000.0).contains(v)) {
                streams.drops.add("motor PWM outside 0..3000 us");
                continue;
            }
            let m = (0..n)
                .map(|k| {
                    let (a, b) = ranges[k];
                    c.get(k)
                        .map_or(0.0, |v| ((v - a) / (b - a)).clamp(0.0, 1.0) as f32)
                })
                .collect();
            streams.motors.push(Timed {
                t: *t,
                seq: *seq,
                v: m,
            });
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
        streams.gnss.push(Timed {
            t: g.t,
            seq: g.seq,
            v: GnssSample {
                vel_ned: [g.vel[0] as f32, g.vel[1] as f32, g.vel[2] as f32],
                lat_deg: g.lat,
                lon_deg: g.lon,
                alt_m: g.alt as f32,
            },
        });
    }
    streams.armed = if raw.armed.is_empty() {
        core::mem::take(&mut raw.status_armed)
    } else {
        core::mem::take(&mut raw.armed)
    };

    let info = &raw.info;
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
    assemble(
        streams,
        opts,
        n_motors,
        meta,
        Header {
            declination_rad: decl_deg.map_or(0.0, f64::to_radians),
            date: first_utc.map(|us| civil_from_days((us * 1e-6 / 86_400.0).floor() as i64)),
            hard_iron_g: hard_iron,
            cal_applied,
        },
    )
}

/// A word on the damage, for an error: what is missing may be what it cost.
fn damage_hint(d: &Damage) -> String {
    if d.notes.is_empty() && d.stretches == 0 {
        String::new()
    } else {
        format!(
            " (the log is damaged: {})",
            d.notes.first().cloned().unwrap_or_else(|| format!(
                "{} stretch(es) skipped, the first at byte {}",
                d.stretches,
                d.first_at.unwrap_or(0)
            ))
        )
    }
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
