//! The ULog stream: the file's messages walked, format definitions
//! resolved, and what matters handed on to a [`Sink`].
//!
//! The parser is this crate's own, so that damage costs only what it
//! touches (see the `import` module's docs) and is reported with its byte
//! offset. A ULog file is a 16-byte header, then messages of a 3-byte header
//! (`u16` payload size, `u8` type) and the payload: format definitions
//! (`F`), information and parameters (`I`, `M`, `P`, `Q`), subscriptions
//! (`A`), data (`D`), and a few more this reader only steps over.

use std::collections::{HashMap, HashSet};
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use crate::host::import::le;

/// The file's first seven bytes.
pub(super) const MAGIC: &[u8; 7] = b"ULog\x01\x12\x35";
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
pub(super) struct Data<'a> {
    flat: &'a Flat,
    bytes: &'a [u8],
}

impl Data<'_> {
    /// A field by its flattened name, as `f64`, whatever its type.
    pub(super) fn num(&self, name: &str) -> Option<f64> {
        let (_, t, at) = self.flat.fields.iter().find(|f| f.0 == name)?;
        t.read(self.bytes, *at)
    }

    pub(super) fn num3(&self, names: [&str; 3]) -> Option<[f64; 3]> {
        Some([
            self.num(names[0])?,
            self.num(names[1])?,
            self.num(names[2])?,
        ])
    }

    pub(super) fn arr3(&self, base: &str) -> Option<[f64; 3]> {
        self.num3([
            &format!("{base}[0]"),
            &format!("{base}[1]"),
            &format!("{base}[2]"),
        ])
    }
}

/// What the walk over the file found wrong.
#[derive(Default)]
pub(super) struct Damage {
    pub(super) stretches: usize,
    pub(super) bytes: usize,
    pub(super) first_at: Option<usize>,
    pub(super) notes: Vec<String>,
    pub(super) truncated_at: Option<usize>,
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
pub(super) trait Sink {
    fn data(&mut self, topic: &str, multi: u8, d: &Data<'_>);
    fn param(&mut self, name: &str, v: f64);
    fn info(&mut self, key: &str, v: String);
}

/// Walks the messages of a ULog file (after its 16-byte header).
pub(super) fn walk(bytes: &[u8], sink: &mut dyn Sink) -> Damage {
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
