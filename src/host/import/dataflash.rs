//! ArduPilot DataFlash logs.
//!
//! The parser is this module's own, so that it can say where a log is damaged
//! and where it ends short (see the parent module's docs for what it skips).
//! A record is `A3 95`, a type byte and the fields its `FMT` record defines;
//! the `FMT` record (type 128) is 89 bytes and defines itself.

use std::collections::HashMap;
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use super::le;
use super::{
    AttSample, GnssSample, Header, ImportError, ImportOptions, Imported, MagSample, Streams, Timed,
    assemble, civil_from_days, wrap_rad,
};
use crate::frame::Vec3;
use crate::host::trace::TraceMeta;

/// The record header's two sync bytes.
const HEAD: [u8; 2] = [0xA3, 0x95];
/// The FMT record's type and its length.
const FMT_TYPE: u8 = 0x80;
const FMT_LEN: usize = 89;

/// The size of one field of a format character (ArduPilot's
/// `LogStructure.h`), or `None` for a character no ArduPilot release defines.
fn field_size(c: u8) -> Option<usize> {
    Some(match c {
        b'b' | b'B' | b'M' => 1,
        b'h' | b'H' | b'c' | b'C' => 2,
        b'i' | b'I' | b'e' | b'E' | b'f' | b'L' | b'n' => 4,
        b'q' | b'Q' | b'd' => 8,
        b'N' => 16,
        b'a' | b'Z' => 64,
        _ => return None,
    })
}

/// One message type, as its FMT record defines it.
#[derive(Debug, PartialEq)]
struct Format {
    name: String,
    /// Whole record length, header included.
    len: usize,
    /// (label, format character, offset in the payload).
    fields: Vec<(String, u8, usize)>,
}

impl Format {
    /// Parses an FMT record's payload (86 bytes: type, length, name[4],
    /// format[16], labels[64]); `Err` says why it is refused.
    fn parse(p: &[u8]) -> Result<(u8, Self), String> {
        let (Some(&ty), Some(&len)) = (p.first(), p.get(1)) else {
            return Err("short FMT record".into());
        };
        let name = le::text(le::bytes(p, 2, 4).unwrap_or_default());
        let chars = le::bytes(p, 6, 16).unwrap_or_default();
        let chars = &chars[..chars.iter().position(|&c| c == 0).unwrap_or(chars.len())];
        let labels = le::text(le::bytes(p, 22, 64).unwrap_or_default());
        if name.is_empty() || !name.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'_') {
            let name: String = name
                .chars()
                .map(|c| if c.is_ascii_graphic() { c } else { '?' })
                .collect();
            return Err(format!("type {ty}: name \"{name}\" is not a message name"));
        }
        let mut fields = Vec::with_capacity(chars.len());
        let mut off = 0usize;
        let mut labels = labels.split(',');
        for (i, &c) in chars.iter().enumerate() {
            let size = field_size(c).ok_or_else(|| {
                format!(
                    "{name}: format character {:?} is not one ArduPilot defines",
                    c as char
                )
            })?;
            let label = labels
                .next()
                .map_or_else(|| format!("field_{i}"), str::to_string);
            fields.push((label, c, off));
            off += size;
        }
        // ArduPilot's own readers trust the length, and some releases
        // declare more than the fields take (3.4's BAR3: 33 bytes for 29):
        // only a length too short for the fields is refused.
        if off + 3 > len as usize {
            return Err(format!(
                "{name}: length {len} where its fields take {}",
                off + 3
            ));
        }
        Ok((
            ty,
            Self {
                name,
                len: len as usize,
                fields,
            },
        ))
    }
}

/// One decoded record: its format and payload.
struct Entry<'a> {
    fmt: &'a Format,
    payload: &'a [u8],
}

impl Entry<'_> {
    fn field(&self, label: &str) -> Option<(u8, usize)> {
        self.fmt
            .fields
            .iter()
            .find(|f| f.0 == label)
            .map(|f| (f.1, f.2))
    }

    /// A numeric field, scaled as its format character says (`c`, `C`, `e`,
    /// `E` are hundredths; `L` is left in 1e-7 degrees).
    fn num(&self, label: &str) -> Option<f64> {
        let (c, at) = self.field(label)?;
        let b = self.payload;
        let arr = |n: usize| le::bytes(b, at, n);
        let v = match c {
            b'b' => *b.get(at)? as i8 as f64,
            b'B' | b'M' => *b.get(at)? as f64,
            b'h' | b'c' => i16::from_le_bytes(arr(2)?.try_into().ok()?) as f64,
            b'H' | b'C' => u16::from_le_bytes(arr(2)?.try_into().ok()?) as f64,
            b'i' | b'e' | b'L' => i32::from_le_bytes(arr(4)?.try_into().ok()?) as f64,
            b'I' | b'E' => u32::from_le_bytes(arr(4)?.try_into().ok()?) as f64,
            b'q' => i64::from_le_bytes(arr(8)?.try_into().ok()?) as f64,
            b'Q' => le::u64(b, at)? as f64,
            b'f' => f32::from_le_bytes(arr(4)?.try_into().ok()?) as f64,
            b'd' => f64::from_le_bytes(arr(8)?.try_into().ok()?),
            _ => return None,
        };
        Some(if matches!(c, b'c' | b'C' | b'e' | b'E') {
            v / 100.0
        } else {
            v
        })
    }

    fn text(&self, label: &str) -> Option<String> {
        let (c, at) = self.field(label)?;
        let n = match c {
            b'n' => 4,
            b'N' => 16,
            b'Z' => 64,
            _ => return None,
        };
        Some(le::text(le::bytes(self.payload, at, n)?))
    }

    fn num3(&self, names: [&str; 3]) -> Option<[f64; 3]> {
        Some([
            self.num(names[0])?,
            self.num(names[1])?,
            self.num(names[2])?,
        ])
    }

    /// The message's boot time in microseconds: a leading `Q` field, or a
    /// leading `I` field labelled `TimeMS`/`TimeUS` (ms); an old `GPS`
    /// (whose `TimeMS` is the GPS time of week) has its boot time in `T`.
    fn time_us(&self) -> Option<f64> {
        let (label, c, _) = self.fmt.fields.first()?;
        match c {
            b'Q' => self.num(label),
            b'I' if label == "TimeMS" || label == "TimeUS" => {
                if self.fmt.name == "GPS" && label == "TimeMS" {
                    self.num("T").map(|ms| ms * 1e3)
                } else {
                    self.num(label).map(|ms| ms * 1e3)
                }
            }
            _ if self.fmt.name == "GPS" => self.num("T").map(|ms| ms * 1e3),
            _ => None,
        }
    }
}

/// Where the log was damaged, for the note.
#[derive(Default)]
struct Damage {
    stretches: usize,
    bytes: usize,
    first_at: Option<usize>,
    refused_formats: Vec<String>,
}

impl Damage {
    fn skipped(&mut self, at: usize, n: usize) {
        self.stretches += 1;
        self.bytes += n;
        self.first_at.get_or_insert(at);
    }
}

/// Walks the records of a log, calling `f` on each one of a type in `wanted`.
/// Returns the damage found and, for a log cut short, the byte where its last
/// (partial) record starts.
fn walk(
    bytes: &[u8],
    wanted: &[&str],
    mut f: impl FnMut(&Entry<'_>),
) -> (Damage, Option<(usize, usize, usize)>) {
    let mut formats: HashMap<u8, Format> = HashMap::new();
    let mut damage = Damage::default();
    let mut truncated = None;
    let n = bytes.len();
    let mut p = 0usize;
    // A record header at `q`: the two sync bytes and a known type.
    let header_at = |formats: &HashMap<u8, Format>, q: usize| {
        bytes.get(q..q + 2) == Some(&HEAD[..])
            && bytes
                .get(q + 2)
                .is_some_and(|t| *t == FMT_TYPE || formats.contains_key(t))
    };
    // Past damage at `from`: the next header of a known type (or the end),
    // the bytes between counted as skipped.
    let resync = |from: usize, formats: &HashMap<u8, Format>, damage: &mut Damage| {
        let next = (from + 1..n).find(|&q| header_at(formats, q)).unwrap_or(n);
        damage.skipped(from, next - from);
        next
    };
    // Only padding (zeros, or erased flash) from `q` on.
    let padding_from = |q: usize| {
        bytes
            .get(q..)
            .is_some_and(|r| r.iter().all(|&b| b == 0) || r.iter().all(|&b| b == 0xFF))
    };
    while p < n {
        if !header_at(&formats, p) {
            if padding_from(p) {
                break;
            }
            if n - p < 3 && HEAD.starts_with(&bytes[p..]) {
                // The log ends inside a record's header.
                truncated = Some((p, n - p, 0));
                break;
            }
            // Resynchronise at the next header of a known type.
            p = resync(p, &formats, &mut damage);
            continue;
        }
        let ty = bytes[p + 2];
        let len = if ty == FMT_TYPE {
            FMT_LEN
        } else {
            formats.get(&ty).map_or(3, |f| f.len)
        };
        if p + len > n {
            truncated = Some((p, n - p, len));
            break;
        }
        let next = p + len;
        // A record must be followed by the next one's header (or the end, or
        // padding): one that is not was misframed by damage.
        // (A header cut short by the end of the log is the truncation the
        // next turn reports.)
        // An FMT record is often followed by the first record of the type
        // it defines.
        let defines_next = ty == FMT_TYPE
            && bytes.get(next..next + 2) == Some(&HEAD[..])
            && bytes.get(next + 2) == bytes.get(p + 3);
        if next + 3 <= n && !defines_next && !header_at(&formats, next) && !padding_from(next) {
            // Either this record's type byte is damaged (its length is
            // wrong, and a record of another length would end at a header),
            // or the next record's header is: then this one is good and the
            // damage starts after it.
            let misframed = formats
                .values()
                .map(|f| f.len)
                .chain([FMT_LEN])
                .any(|l| l != len && header_at(&formats, p + l));
            if misframed {
                p = resync(p, &formats, &mut damage);
                continue;
            }
        }
        let payload = &bytes[p + 3..next];
        if ty == FMT_TYPE {
            match Format::parse(payload) {
                Ok((t, fmt)) => match formats.get(&t) {
                    None => {
                        formats.insert(t, fmt);
                    }
                    Some(old) if *old == fmt => {}
                    Some(old) => damage.refused_formats.push(format!(
                        "byte {p}: a second, different definition of type {t} ({} after {}) ignored",
                        fmt.name, old.name
                    )),
                },
                Err(why) => damage.refused_formats.push(format!("byte {p}: {why}")),
            }
        } else if let Some(fmt) = formats.get(&ty)
            && wanted.contains(&fmt.name.as_str())
        {
            f(&Entry { fmt, payload });
        }
        p = next;
    }
    (damage, truncated)
}

/// A parameter table: the first value each name is logged with (the one in
/// force when logging began).
#[derive(Default)]
struct Params(HashMap<String, f64>);

impl Params {
    fn get(&self, name: &str) -> Option<f64> {
        self.0.get(name).copied()
    }
    fn or(&self, name: &str, default: f64) -> f64 {
        self.get(name).unwrap_or(default)
    }
}

/// The compass calibration ArduPilot applied to one instance before logging.
struct CompassCal {
    /// Soft-iron matrix `M` (diagonals and off-diagonals).
    m: [[f64; 3]; 3],
    /// Its inverse.
    m_inv: [[f64; 3]; 3],
    /// `COMPASS_SCALE*`, 1 when unset.
    scale: f64,
    /// `COMPASS_OFS*`, mG.
    ofs: [f64; 3],
}

fn inverse(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let [[a, b, c], [d, e, f], [g, h, i]] = *m;
    let det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g);
    if !det.is_finite() || det.abs() < 1e-6 {
        return None;
    }
    let k = 1.0 / det;
    Some([
        [
            (e * i - f * h) * k,
            (c * h - b * i) * k,
            (b * f - c * e) * k,
        ],
        [
            (f * g - d * i) * k,
            (a * i - c * g) * k,
            (c * d - a * f) * k,
        ],
        [
            (d * h - e * g) * k,
            (b * g - a * h) * k,
            (a * e - b * d) * k,
        ],
    ])
}

fn mul(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    m.map(|r| r[0] * v[0] + r[1] * v[1] + r[2] * v[2])
}

impl CompassCal {
    fn of(p: &Params, instance: usize) -> Result<Self, ImportError> {
        let s = match instance {
            0 => "",
            1 => "2",
            _ => "3",
        };
        let get = |k: &str, d: f64| p.or(&format!("COMPASS_{k}"), d);
        let mut dia = [
            get(&format!("DIA{s}_X"), 1.0),
            get(&format!("DIA{s}_Y"), 1.0),
            get(&format!("DIA{s}_Z"), 1.0),
        ];
        // ArduPilot takes all-zero diagonals as "not calibrated": identity.
        if dia.iter().all(|&d| d == 0.0) {
            dia = [1.0; 3];
        }
        let odi = [
            get(&format!("ODI{s}_X"), 0.0),
            get(&format!("ODI{s}_Y"), 0.0),
            get(&format!("ODI{s}_Z"), 0.0),
        ];
        let m = [
            [dia[0], odi[0], odi[1]],
            [odi[0], dia[1], odi[2]],
            [odi[1], odi[2], dia[2]],
        ];
        let m_inv = inverse(&m).ok_or_else(|| {
            ImportError::new(format!(
                "COMPASS_DIA{s}/ODI{s}: the soft-iron matrix is singular, the raw field cannot be recovered"
            ))
        })?;
        let scale = match get(&format!("SCALE{s}"), 1.0) {
            x if x > 0.0 && x.is_finite() => x,
            _ => 1.0,
        };
        let ofs = [
            get(&format!("OFS{s}_X"), 0.0),
            get(&format!("OFS{s}_Y"), 0.0),
            get(&format!("OFS{s}_Z"), 0.0),
        ];
        Ok(Self {
            m,
            m_inv,
            scale,
            ofs,
        })
    }

    /// The raw field, mG, from the logged one: ArduPilot computed
    /// `logged = M (scale raw + ofs) + motor`, so undo it in reverse order.
    fn raw(&self, logged: [f64; 3], ofs: [f64; 3], motor: [f64; 3]) -> [f64; 3] {
        let v = mul(
            &self.m_inv,
            [
                logged[0] - motor[0],
                logged[1] - motor[1],
                logged[2] - motor[2],
            ],
        );
        [0, 1, 2].map(|i| (v[i] - ofs[i]) / self.scale)
    }
}

/// Motor count from the frame: `FRAME_CLASS` (3.5 and later), else the
/// `Frame: QUAD` message older firmware writes.
fn frame_motors(p: &Params, frame_msg: Option<&str>) -> Option<(usize, String)> {
    if let Some(c) = p.get("FRAME_CLASS") {
        let n = match c as i64 {
            1 => 4,
            2 | 5 => 6,
            3 | 4 => 8,
            7 => 3,
            12 => 12,
            14 => 10,
            _ => return None,
        };
        return Some((n, format!("FRAME_CLASS={c}")));
    }
    let name = frame_msg?.trim().to_ascii_uppercase();
    let n = match name.as_str() {
        "QUAD" => 4,
        "HEXA" | "Y6" => 6,
        "OCTA" | "OCTA_QUAD" => 8,
        "TRI" => 3,
        _ => return None,
    };
    Some((n, format!("Frame: {name}")))
}

/// The output channel (1-based) of each motor: where `SERVOn_FUNCTION` (3.5
/// and later) names motor K (33..40 for motors 1..8, 82..85 for 9..12),
/// else channel K.
fn motor_channels(p: &Params, n_motors: usize) -> (Vec<usize>, bool) {
    let function = |k: usize| if k <= 8 { 32 + k } else { 73 + k };
    let servo: Vec<(usize, f64)> = (1..=32)
        .filter_map(|c| p.get(&format!("SERVO{c}_FUNCTION")).map(|f| (c, f)))
        .collect();
    if servo.is_empty() {
        return ((1..=n_motors).collect(), false);
    }
    let chans = (1..=n_motors)
        .map(|k| {
            servo
                .iter()
                .find(|s| s.1 as usize == function(k))
                .map_or(k, |s| s.0)
        })
        .collect();
    (chans, true)
}

/// The GPS week and time of week as a UTC date.
fn gps_date(week: f64, ms: f64) -> Option<(i32, u32, u32)> {
    if !(week > 0.0 && ms >= 0.0) {
        return None;
    }
    // GPS time runs ahead of UTC by the leap seconds since 1980.
    let gps_s = week * 604_800.0 + ms * 1e-3;
    let unix = gps_s + 315_964_800.0;
    let leap = if unix >= 1_483_228_800.0 {
        18.0
    } else if unix >= 1_435_708_800.0 {
        17.0
    } else if unix >= 1_341_100_800.0 {
        16.0
    } else {
        15.0
    };
    civil_from_days(((unix - leap) / 86_400.0).floor() as i64)
}

struct MagRecord {
    t: f64,
    seq: usize,
    logged: [f64; 3],
    ofs: [f64; 3],
    motor: [f64; 3],
}

/// An RCOU channel, as each era spells it: `C1` (3.4 and later), `Ch1`
/// (3.3), `Chan1` (3.2).
fn rcou_channel(e: &Entry<'_>, k: usize) -> Option<f64> {
    e.num(&format!("C{k}"))
        .or_else(|| e.num(&format!("Ch{k}")))
        .or_else(|| e.num(&format!("Chan{k}")))
}

/// The messages this reader decodes; every other one is skipped unread.
const WANTED: [&str; 12] = [
    "PARM", "MSG", "MAG", "MAG2", "MAG3", "ATT", "IMU", "RCOU", "GPS", "EV", "ARM", "FMT",
];

pub(super) fn read(bytes: &[u8], opts: &ImportOptions) -> Result<Imported, ImportError> {
    // A log starts with a record header; one whose first bytes are damaged
    // is still read if a format record follows soon.
    let start = if bytes.starts_with(&HEAD) {
        0
    } else {
        bytes
            .windows(3)
            .take(4096)
            .position(|w| w == [HEAD[0], HEAD[1], FMT_TYPE])
            .ok_or_else(|| {
                ImportError::new(
                    "not an ArduPilot DataFlash log (it does not start with the A3 95 record header)",
                )
            })?
    };

    let mut params = Params::default();
    let mut firmware: Option<String> = None;
    let mut frame_msg: Option<String> = None;
    // Per instance 0..2: MAG, MAG2, MAG3 (or MAG with I on 4.1 and later).
    let mut mags: [Vec<MagRecord>; 3] = Default::default();
    let mut streams = Streams {
        check_backwards: true,
        ..Streams::default()
    };
    let mut rcou: Vec<(f64, usize, Vec<f64>)> = Vec::new();
    let mut first_fix: Option<(f64, f64)> = None;
    let mut last_t = 0.0f64;
    let mut last_seq = super::NO_TIME;
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut bad_pwm = 0usize;

    let (damage, truncated) = walk(&bytes[start..], &WANTED, |e| {
        let name = e.fmt.name.as_str();
        *seen.entry(name.to_string()).or_default() += 1;
        // Old firmware logs some messages (EV, PARM) without a boot time:
        // they take the time of the message before them.
        // A GPS record's time is its own, and lends none: it was written
        // when the fix arrived, not in the flow of the loop.
        // A message with no time takes the time of the one before it, and
        // its place in the file for the time check: a borrowed time that
        // damage made absurd is then dropped like the original.
        let (t, seq) = match e.time_us() {
            Some(us) => {
                let t = us * 1e-6;
                let seq = streams.tick(t);
                if name != "GPS" {
                    (last_t, last_seq) = (t, seq);
                }
                (t, seq)
            }
            None => (last_t, last_seq),
        };
        match name {
            "PARM" => {
                if let (Some(n), Some(v)) = (e.text("Name"), e.num("Value")) {
                    params.0.entry(n).or_insert(v);
                }
            }
            "MSG" => {
                if let Some(m) = e.text("Message") {
                    if let Some(fr) = m.strip_prefix("Frame:") {
                        frame_msg.get_or_insert_with(|| fr.trim().to_string());
                    } else if firmware.is_none()
                        && (m.contains("Copter") || m.contains("ArduPilot") || m.contains("Plane"))
                    {
                        firmware = Some(m);
                    }
                }
            }
            "MAG" | "MAG2" | "MAG3" => {
                let instance = match (name, e.num("I")) {
                    ("MAG", Some(i)) => i as usize,
                    ("MAG", None) => 0,
                    ("MAG2", _) => 1,
                    _ => 2,
                };
                let Some(slot) = mags.get_mut(instance) else {
                    return;
                };
                let (Some(logged), Some(ofs)) = (
                    e.num3(["MagX", "MagY", "MagZ"]),
                    e.num3(["OfsX", "OfsY", "OfsZ"]),
                ) else {
                    return;
                };
                let motor = e
                    .num3(["MOfsX", "MOfsY", "MOfsZ"])
                    .or_else(|| e.num3(["MOX", "MOY", "MOZ"]))
                    .unwrap_or([0.0; 3]);
                slot.push(MagRecord {
                    t,
                    seq,
                    logged,
                    ofs,
                    motor,
                });
            }
            "ATT" => {
                if let (Some(r), Some(p), Some(y)) = (e.num("Roll"), e.num("Pitch"), e.num("Yaw")) {
                    streams.att.push(Timed {
                        t,
                        seq,
                        v: AttSample {
                            roll: r.to_radians() as f32,
                            pitch: p.to_radians() as f32,
                            yaw: wrap_rad(y.to_radians()),
                        },
                    });
                }
            }
            "IMU" => {
                if e.num("I").is_some_and(|i| i != 0.0) {
                    return;
                }
                if let (Some(g), Some(a)) = (
                    e.num3(["GyrX", "GyrY", "GyrZ"]),
                    e.num3(["AccX", "AccY", "AccZ"]),
                ) {
                    let v = |x: [f64; 3]| Vec3::new(x[0] as f32, x[1] as f32, x[2] as f32);
                    streams.imu.push(Timed {
                        t,
                        seq,
                        v: (v(g), v(a)),
                    });
                }
            }
            "RCOU" => {
                let pwm: Vec<f64> = (1..=14).map_while(|k| rcou_channel(e, k)).collect();
                rcou.push((t, seq, pwm));
            }
            "GPS" => {
                if e.num("I").is_some_and(|i| i != 0.0) || e.time_us().is_none() {
                    return;
                }
                if e.num("Status").is_none_or(|s| s < 3.0) {
                    return;
                }
                let (Some(spd), Some(crs), Some(vz), Some(lat), Some(lon), Some(alt)) = (
                    e.num("Spd"),
                    e.num("GCrs"),
                    e.num("VZ"),
                    e.num("Lat"),
                    e.num("Lng"),
                    e.num("Alt"),
                ) else {
                    return;
                };
                if first_fix.is_none() {
                    let week = e.num("GWk").or_else(|| e.num("Week"));
                    let ms = e.num("GMS").or_else(|| e.num("TimeMS"));
                    if let (Some(w), Some(ms)) = (week, ms) {
                        first_fix = Some((w, ms));
                    }
                }
                let c = crs.to_radians();
                streams.gnss.push(Timed {
                    t,
                    seq,
                    v: GnssSample {
                        vel_ned: [(spd * c.cos()) as f32, (spd * c.sin()) as f32, vz as f32],
                        lat_deg: lat * 1e-7,
                        lon_deg: lon * 1e-7,
                        alt_m: alt as f32,
                    },
                });
            }
            "EV" => match e.num("Id").map(|v| v as i64) {
                Some(10) => streams.armed.push(Timed { t, seq, v: true }),
                Some(11) => streams.armed.push(Timed { t, seq, v: false }),
                _ => {}
            },
            // 4.x writes an ARM record beside the EV events; either serves.
            "ARM" => {
                if seen.get("EV").is_none_or(|&n| n == 0)
                    && let Some(s) = e.num("ArmState")
                {
                    streams.armed.push(Timed {
                        t,
                        seq,
                        v: s != 0.0,
                    });
                }
            }
            _ => {}
        }
    });
    if damage.stretches > 0 {
        streams.note(
            "note_damage",
            format!(
                "the log is damaged: {} stretch(es), {} bytes in all, skipped up to the next record header, the first at byte {}",
                damage.stretches,
                damage.bytes,
                damage.first_at.unwrap_or(0) + start
            ),
        );
    }
    if start > 0 {
        streams.note(
            "note_damage_start",
            format!("the first {start} bytes are not DataFlash records and were skipped"),
        );
    }
    for r in &damage.refused_formats {
        streams.note(
            "note_format_refused",
            format!("format definition refused at {r}"),
        );
    }
    if let Some((at, have, need)) = truncated {
        streams.note(
            "note_truncated",
            if need > 0 {
                format!(
                    "the log is truncated: it ends part way through a record at byte {} ({have} of its {need} bytes); the records before are kept",
                    at + start
                )
            } else {
                format!(
                    "the log is truncated: it ends part way through a record at byte {} ({have} bytes of it); the records before are kept",
                    at + start
                )
            },
        );
    }

    // Whatever is missing may be what the damage cost: every error says so.
    let hint = if damage.stretches > 0 || !damage.refused_formats.is_empty() {
        format!(
            " (the log is damaged: {} stretch(es) skipped, {} format definition(s) refused)",
            damage.stretches,
            damage.refused_formats.len()
        )
    } else {
        String::new()
    };
    let build = || -> Result<Imported, ImportError> {
        let count = |n: &str| seen.get(n).copied().unwrap_or(0);
        if seen.is_empty() {
            return Err(ImportError::new(format!(
                "no readable DataFlash record ({} damaged stretches)",
                damage.stretches
            )));
        }
        for need in ["ATT", "RCOU"] {
            if count(need) == 0 {
                return Err(ImportError::new(format!(
                    "no {need} messages in the log: a trace needs {}",
                    if need == "ATT" {
                        "the attitude"
                    } else {
                        "the motor outputs"
                    }
                )));
            }
        }
        let names = ["MAG", "MAG2", "MAG3"];
        let available: Vec<usize> = (0..3).filter(|&i| !mags[i].is_empty()).collect();
        if available.is_empty() {
            return Err(ImportError::new("no MAG messages in the log"));
        }
        let primary = params.get("COMPASS_PRIMARY").map(|p| p as usize);
        let instance = match opts.mag {
            Some(i) => {
                if !available.contains(&i) {
                    return Err(ImportError::new(format!(
                        "compass {i} asked for ({}), the log has {}",
                        names.get(i).copied().unwrap_or("no such instance"),
                        available
                            .iter()
                            .map(|&i| format!("{i} ({})", names[i]))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )));
                }
                i
            }
            None => primary
                .filter(|p| available.contains(p))
                .unwrap_or(available[0]),
        };
        let cal = CompassCal::of(&params, instance)?;
        for r in &mags[instance] {
            let raw = cal.raw(r.logged, r.ofs, r.motor);
            let g =
                |v: [f64; 3]| Vec3::new(v[0] as f32 * 1e-3, v[1] as f32 * 1e-3, v[2] as f32 * 1e-3);
            streams.mag.push(Timed {
                t: r.t,
                seq: r.seq,
                v: MagSample {
                    raw: g(raw),
                    ap: Some(g(r.logged)),
                },
            });
        }

        // Motors: the frame's count, PWM range from MOT_PWM_* or the throttle channel.
        let (n_motors, motors_from) = match (
            opts.motors,
            frame_motors(&params, frame_msg.as_deref()),
        ) {
            (Some(n), _) => (n, "given".to_string()),
            (None, Some((n, from))) => (n, from),
            (None, None) => {
                return Err(ImportError::new(
                    "the motor count is not in the log (no FRAME_CLASS parameter, no Frame message): give it",
                ));
            }
        };
        if !(1..=crate::host::trace::MAX_MOTORS).contains(&n_motors) {
            return Err(ImportError::new(format!(
                "{n_motors} motors: a trace has 1 to {}",
                crate::host::trace::MAX_MOTORS
            )));
        }
        let (lo, hi, range_from) = match (params.get("MOT_PWM_MIN"), params.get("MOT_PWM_MAX")) {
            (Some(a), Some(b)) if a > 0.0 && b > a => (a, b, "MOT_PWM_MIN/MAX"),
            _ => match (params.get("RC3_MIN"), params.get("RC3_MAX")) {
                (Some(a), Some(b)) if b > a => (a, b, "RC3_MIN/MAX"),
                _ => {
                    return Err(ImportError::new(
                        "no PWM range for the motors: neither MOT_PWM_MIN/MAX nor RC3_MIN/MAX is logged",
                    ));
                }
            },
        };
        let (chans, by_function) = motor_channels(&params, n_motors);
        let widest = rcou.iter().map(|r| r.2.len()).max().unwrap_or(0);
        for (t, seq, pwm) in &rcou {
            let Some(m) = chans
                .iter()
                .map(|&c| pwm.get(c - 1).copied())
                .collect::<Option<Vec<f64>>>()
            else {
                continue;
            };
            // No servo output is outside 0..3000 us: such a value is damage.
            if m.iter().any(|p| !(0.0..=3000.0).contains(p)) {
                bad_pwm += 1;
                continue;
            }
            let m = m
                .iter()
                .map(|&p| ((p - lo) / (hi - lo)).clamp(0.0, 1.0) as f32)
                .collect();
            streams.motors.push(Timed {
                t: *t,
                seq: *seq,
                v: m,
            });
        }
        for _ in 0..bad_pwm {
            streams.drops.add("motor PWM outside 0..3000 us");
        }
        if streams.motors.is_empty() && bad_pwm == 0 {
            return Err(ImportError::new(format!(
                "RCOU messages carry {widest} output channels, fewer than the {n_motors} motors need (channels {chans:?})"
            )));
        }

        let mut meta = TraceMeta::default();
        let x = &mut meta.extra;
        x.push((
            "vehicle".into(),
            format!("ArduPilot, {n_motors} motors ({motors_from})"),
        ));
        if let Some(fw) = &firmware {
            x.push(("firmware".into(), fw.clone()));
        }
        let dec = params.or("COMPASS_DEC", 0.0);
        let autodec = params.or("COMPASS_AUTODEC", 0.0) != 0.0;
        x.push((
        "declination_source".into(),
        if opts.declination_rad.is_some() {
            "given to the importer".into()
        } else if dec == 0.0 && autodec {
            "COMPASS_DEC is 0 with COMPASS_AUTODEC=1: the autopilot set its declination at run time \
             from its own table and did not log it; 0 written (give the World Magnetic Model's value \
             at the first fix instead)"
                .to_string()
        } else {
            "COMPASS_DEC parameter (what the autopilot applied)".into()
        },
    ));
        let compasses: Vec<String> = available
            .iter()
            .map(|&i| format!("{i}={}", names[i]))
            .collect();
        x.push((
            "compasses".into(),
            format!(
                "{} (COMPASS_PRIMARY={})",
                compasses.join(" "),
                primary.map_or("not logged".into(), |p| p.to_string())
            ),
        ));
        let [[d0, o0, o1], [_, d1, o2], [_, _, d2]] = cal.m;
        x.push((
        "mag_source".into(),
        format!(
            "{} (instance {instance}{}); raw = (inv(DIA/ODI) * (MagXYZ - MOfs) - Ofs) / scale, mGauss/1000",
            names[instance],
            if opts.mag.is_some() {
                ", chosen"
            } else {
                ", the estimator's"
            }
        ),
    ));
        x.push((
        "mag_cal_in_log".into(),
        format!(
            "COMPASS_OFS=({},{},{}) mG, DIA=({d0},{d1},{d2}), ODI=({o0},{o1},{o2}), SCALE={}, COMPASS_MOTCT={}",
            cal.ofs[0],
            cal.ofs[1],
            cal.ofs[2],
            cal.scale,
            params.or("COMPASS_MOTCT", 0.0)
        ),
    ));
        let chan_list = chans
            .iter()
            .map(|c| format!("C{c}"))
            .collect::<Vec<_>>()
            .join(",");
        x.push((
        "motor_source".into(),
        format!(
            "RCOU {chan_list} ({}) PWM us, m=(pwm-{lo})/({hi}-{lo}) from {range_from}, clipped to 0..1; ArduPilot motor numbering",
            if by_function {
                "motor outputs by SERVOn_FUNCTION"
            } else {
                "motor K on output K"
            }
        ),
    ));
        x.push(("ref_yaw_source".into(), "ATT.Yaw".into()));
        x.push((
            "gnss_source".into(),
            "GPS Status>=3: vel_n,vel_e from Spd,GCrs; vel_d = VZ".into(),
        ));
        let hard_iron = Vec3::new(
            (-cal.ofs[0] * 1e-3) as f32,
            (-cal.ofs[1] * 1e-3) as f32,
            (-cal.ofs[2] * 1e-3) as f32,
        );
        assemble(
            streams,
            opts,
            n_motors,
            meta,
            Header {
                declination_rad: dec,
                date: first_fix.and_then(|(w, ms)| gps_date(w, ms)),
                hard_iron_g: hard_iron,
                cal_applied: false,
                soft_iron: Some(cal.m),
            },
        )
    };
    build().map_err(|e| ImportError::new(format!("{}{hint}", e.message)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soft_iron_undone() {
        let mut p = Params::default();
        for (k, v) in [
            ("COMPASS_DIA_X", 0.99),
            ("COMPASS_DIA_Y", 1.01),
            ("COMPASS_DIA_Z", 1.0),
            ("COMPASS_ODI_X", 0.02),
            ("COMPASS_ODI_Y", -0.01),
            ("COMPASS_ODI_Z", 0.005),
        ] {
            p.0.insert(k.into(), v);
        }
        let cal = CompassCal::of(&p, 0).unwrap();
        let raw = [200.0, -50.0, 400.0];
        let ofs = [-90.0, 110.0, 210.0];
        let with_ofs = [0, 1, 2].map(|i| raw[i] + ofs[i]);
        let logged = mul(&cal.m, with_ofs);
        let back = cal.raw(logged, ofs, [0.0; 3]);
        for i in 0..3 {
            assert!((back[i] - raw[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn formats_checked() {
        let mut p = std::vec![0u8; 86];
        p[0] = 0x81;
        p[1] = 3 + 8 + 2;
        p[2..5].copy_from_slice(b"ATT");
        p[6..8].copy_from_slice(b"Qc");
        p[22..34].copy_from_slice(b"TimeUS,Roll\0");
        let (t, f) = Format::parse(&p).unwrap();
        assert_eq!((t, f.len, f.fields.len()), (0x81, 13, 2));
        // A length too short for the fields, a character no release has, a
        // name that is not one: refused.
        p[1] = 12;
        assert!(Format::parse(&p).is_err());
        p[1] = 13;
        p[7] = b'x';
        assert!(Format::parse(&p).is_err());
        p[7] = b'c';
        p[2] = 0xFE;
        assert!(Format::parse(&p).is_err());
    }

    #[test]
    fn servo_functions_map_motors() {
        let mut p = Params::default();
        for (c, f) in [(1, 33.0), (2, 34.0), (3, 35.0), (4, 36.0)] {
            p.0.insert(format!("SERVO{c}_FUNCTION"), f);
        }
        assert_eq!(motor_channels(&p, 4).0, std::vec![1, 2, 3, 4]);
        p.0.insert("SERVO1_FUNCTION".into(), 0.0);
        p.0.insert("SERVO9_FUNCTION".into(), 33.0);
        assert_eq!(motor_channels(&p, 4).0, std::vec![9, 2, 3, 4]);
        assert_eq!(motor_channels(&Params::default(), 2).0, std::vec![1, 2]);
    }

    #[test]
    fn gps_dates() {
        // 2015-02-11 is GPS week 1831.
        assert_eq!(gps_date(1831.0, 298_636_000.0), Some((2015, 2, 11)));
        assert_eq!(gps_date(0.0, 0.0), None);
    }
}
