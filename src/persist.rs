//! Versioned, checksummed calibration bytes for flash.
//!
//! [`Calibration`] to and from a byte blob that firmware writes to flash and
//! reads back at start-up. Every field is little-endian.
//!
//! | offset | size | content |
//! |---|---|---|
//! | 0 | 4 | magic `b"MCAL"` |
//! | 4 | 2 | format version, [`VERSION`] |
//! | 6 | 2 | motor count `N` |
//! | 8 | 1 | flags: bit 0 reference voltage present, bit 1 field strength present, bit 2 inclination present; other bits zero |
//! | 9 | 36 N | per motor, axes x, y, z, each `[a, b, c]`: nine `f32` |
//! | 9 + 36 N | 4 | reference voltage, V (`f32`, zero when absent) |
//! | 13 + 36 N | 12 | hard iron x, y, z, gauss |
//! | 25 + 36 N | 12 | collective motor field learned in flight x, y, z, gauss at motor term 1 |
//! | 37 + 36 N | 4 | heading bias, rad |
//! | 41 + 36 N | 4 | field strength, gauss (zero when absent) |
//! | 45 + 36 N | 4 | inclination, rad (zero when absent) |
//! | 49 + 36 N | 24 | soft-iron matrix `W`: xx, yy, zz, xy, xz, yz |
//! | 73 + 36 N | 4 | CRC-32 (ISO-HDLC, the zlib/PNG one) of every byte before it |
//!
//! The blob's length follows from its header: the version and the motor
//! count. [`from_bytes`] reads a blob from the start of a longer buffer (a
//! whole flash page: [`MAX_LEN`] bytes, or the page itself) and ignores what
//! follows it.
//!
//! # Versions 2 and 1
//!
//! Version 2 (before the soft iron) is the same without the soft-iron
//! matrix: 24 bytes shorter, [`blob_len_v2`]`(N)`, with the CRC at `49 + 36
//! N`. [`from_bytes`] reads it with `W` the identity (nothing learned yet),
//! so that a firmware update keeps the rest of the calibration; [`to_bytes`]
//! writes version 3.
//!
//! Version 1 (before the collective motor field) is the same without the
//! collective motor field: 12 bytes shorter, [`blob_len_v1`]`(N)`, with the
//! heading bias at `25 + 36 N`. [`from_bytes`] reads it too, with the
//! collective motor field zero (nothing learned in flight yet) and `W` the
//! identity.
//!
//! # Checks
//!
//! [`from_bytes`] trusts nothing: header length, magic, version, motor
//! count, the blob's length for them, flags, checksum and then every value
//! (finite and in range; the soft-iron matrix within `soft_iron::MAX_ENTRY` of the identity) are checked, in that order, and the first failure
//! is returned as a [`PersistError`]. A blob that passes gives a calibration
//! the pipeline accepts.
//!
//! The CRC comes from the `crc` crate (table-less variant: a blob is checked
//! once per boot, so 1 KiB of table in flash would buy nothing).

use crc::{CRC_32_ISO_HDLC, Crc, NoTable};

use crate::error::CalibrationField;
use crate::frame::Vec3;
use crate::motor::MotorModel;
use crate::pipeline::Calibration;
use crate::soft_iron::SoftIron;

/// Blob magic.
pub const MAGIC: [u8; 4] = *b"MCAL";
/// Format version written. [`from_bytes`] reads it and versions 2 and 1.
pub const VERSION: u16 = 3;
/// Length of the blob for `n` motors, bytes.
pub const fn blob_len(n: usize) -> usize {
    77 + 36 * n
}
/// Length of a version-2 blob for `n` motors, bytes (read, never written).
pub const fn blob_len_v2(n: usize) -> usize {
    53 + 36 * n
}
/// Length of a version-1 blob for `n` motors, bytes (read, never written).
pub const fn blob_len_v1(n: usize) -> usize {
    41 + 36 * n
}
/// Most motors that [`to_heapless`] encodes (and that [`MAX_LEN`] holds).
pub const MAX_MOTORS: usize = 12;
/// Length of the longest blob ([`MAX_MOTORS`] motors), bytes: size a flash
/// buffer with it.
pub const MAX_LEN: usize = blob_len(MAX_MOTORS);
/// Bytes before the flags: magic, version, motor count.
const HEADER_LEN: usize = 8;

/// Largest absolute hard-iron component accepted, gauss (a compass chip's full scale).
pub const MAX_HARD_IRON_G: f32 = 8.0;

const CRC: Crc<u32, NoTable> = Crc::<u32, NoTable>::new(&CRC_32_ISO_HDLC);

/// Why a blob was refused, or could not be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum PersistError {
    /// The buffer is shorter than the blob: its header (reading), or the
    /// blob for its version and motor count (reading), or the blob to write
    /// (writing).
    Length {
        /// Bytes expected.
        expected: usize,
        /// Bytes given.
        actual: usize,
    },
    /// The first four bytes are not [`MAGIC`].
    Magic,
    /// A format version this code does not read.
    Version(u16),
    /// The blob is for another motor count.
    MotorCount(u16),
    /// Reserved flag bits are set.
    Flags(u8),
    /// The checksum does not match.
    Checksum,
    /// A value is NaN, infinite or out of range.
    Value(CalibrationField),
}

impl core::fmt::Display for PersistError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Length { expected, actual } => {
                write!(f, "calibration blob is {actual} bytes, expected {expected}")
            }
            Self::Magic => f.write_str("not a calibration blob (bad magic)"),
            Self::Version(v) => write!(f, "calibration format version {v} is not supported"),
            Self::MotorCount(n) => write!(f, "calibration is for {n} motors"),
            Self::Flags(b) => write!(f, "calibration flags {b:#04x} has reserved bits set"),
            Self::Checksum => f.write_str("calibration checksum mismatch"),
            Self::Value(field) => write!(f, "calibration value `{field}` is invalid"),
        }
    }
}

impl core::error::Error for PersistError {}

/// Writes `cal` into the start of `out`; returns the number of bytes written.
pub fn to_bytes<const N: usize>(
    cal: &Calibration<N>,
    out: &mut [u8],
) -> Result<usize, PersistError> {
    let len = blob_len(N);
    let Some(buf) = out.get_mut(..len) else {
        return Err(PersistError::Length {
            expected: len,
            actual: out.len(),
        });
    };
    let mut w = Writer { buf, pos: 0 };
    w.bytes(&MAGIC);
    w.bytes(&VERSION.to_le_bytes());
    w.bytes(&(N as u16).to_le_bytes());
    let flags = u8::from(cal.motor.reference_voltage_v.is_some())
        | (u8::from(cal.field_strength_g.is_some()) << 1)
        | (u8::from(cal.inclination_rad.is_some()) << 2);
    w.bytes(&[flags]);
    for motor in &cal.motor.coeffs {
        for axis in motor {
            for &c in axis {
                w.f32(c);
            }
        }
    }
    w.f32(cal.motor.reference_voltage_v.unwrap_or(0.0));
    w.vec3(cal.hard_iron_g);
    w.vec3(cal.motor_collective_g);
    w.f32(cal.yaw_bias_rad);
    w.f32(cal.field_strength_g.unwrap_or(0.0));
    w.f32(cal.inclination_rad.unwrap_or(0.0));
    for v in cal.soft_iron.to_array() {
        w.f32(v);
    }
    let crc = CRC.checksum(w.buf.get(..w.pos).unwrap_or(&[]));
    w.bytes(&crc.to_le_bytes());
    Ok(len)
}

/// The blob as a fixed-capacity (heapless, stack) vector of [`MAX_LEN`]
/// bytes, for callers that prefer a value to a buffer. A motor count above
/// [`MAX_MOTORS`] does not compile.
pub fn to_heapless<const N: usize>(cal: &Calibration<N>) -> heapless::Vec<u8, MAX_LEN> {
    const {
        assert!(
            N <= MAX_MOTORS,
            "persist::to_heapless: more motors than persist::MAX_MOTORS; use to_bytes with a buffer of blob_len(N)"
        );
    }
    let mut v = heapless::Vec::new();
    // Cannot fail: blob_len(N) <= MAX_LEN for N <= MAX_MOTORS.
    if v.resize(blob_len(N), 0).is_ok() {
        let _ = to_bytes(cal, &mut v);
    }
    v
}

/// Reads and checks the blob at the start of `bytes`; whatever follows it
/// (the rest of a flash page) is ignored. Reads versions 3, 2 and 1 (see the
/// module docs). See the module docs for what is checked.
pub fn from_bytes<const N: usize>(bytes: &[u8]) -> Result<Calibration<N>, PersistError> {
    if bytes.len() < HEADER_LEN {
        return Err(PersistError::Length {
            expected: blob_len(N),
            actual: bytes.len(),
        });
    }
    let mut r = Reader { buf: bytes, pos: 0 };
    if r.array::<4>() != MAGIC {
        return Err(PersistError::Magic);
    }
    let version = u16::from_le_bytes(r.array());
    let len = match version {
        VERSION => blob_len(N),
        2 => blob_len_v2(N),
        1 => blob_len_v1(N),
        _ => return Err(PersistError::Version(version)),
    };
    let n = u16::from_le_bytes(r.array());
    if usize::from(n) != N {
        return Err(PersistError::MotorCount(n));
    }
    let Some(bytes) = bytes.get(..len) else {
        return Err(PersistError::Length {
            expected: len,
            actual: bytes.len(),
        });
    };
    let mut r = Reader {
        buf: bytes,
        pos: HEADER_LEN,
    };
    let [flags] = r.array::<1>();
    if flags & !0b111 != 0 {
        return Err(PersistError::Flags(flags));
    }
    let Some((body, crc_bytes)) = bytes.split_at_checked(len - 4) else {
        return Err(PersistError::Length {
            expected: len,
            actual: bytes.len(),
        });
    };
    let crc: [u8; 4] = crc_bytes.try_into().map_err(|_| PersistError::Checksum)?;
    if CRC.checksum(body) != u32::from_le_bytes(crc) {
        return Err(PersistError::Checksum);
    }
    let mut motor = MotorModel::<N>::zero();
    for m in motor.coeffs.iter_mut() {
        for axis in m.iter_mut() {
            for c in axis.iter_mut() {
                *c = r.f32();
            }
        }
    }
    let vref = r.f32();
    motor.reference_voltage_v = (flags & 1 != 0).then_some(vref);
    motor
        .validate()
        .map_err(|_| PersistError::Value(CalibrationField::Motor))?;
    let hard_iron_g = r.vec3();
    // Version 1 has none: nothing learned in flight.
    let motor_collective_g = if version == 1 { Vec3::ZERO } else { r.vec3() };
    let yaw_bias_rad = r.f32();
    let strength = r.f32();
    let incl = r.f32();
    // Versions 2 and 1 have none: the identity.
    let soft_iron = if version < 3 {
        SoftIron::IDENTITY
    } else {
        SoftIron::from_array(core::array::from_fn(|_| r.f32()))
    };
    if !(hard_iron_g.is_finite()
        && hard_iron_g.x.abs() <= MAX_HARD_IRON_G
        && hard_iron_g.y.abs() <= MAX_HARD_IRON_G
        && hard_iron_g.z.abs() <= MAX_HARD_IRON_G)
    {
        return Err(PersistError::Value(CalibrationField::HardIron));
    }
    if !(motor_collective_g.is_finite()
        && motor_collective_g.x.abs() <= MAX_HARD_IRON_G
        && motor_collective_g.y.abs() <= MAX_HARD_IRON_G
        && motor_collective_g.z.abs() <= MAX_HARD_IRON_G)
    {
        return Err(PersistError::Value(CalibrationField::MotorCollective));
    }
    if !(yaw_bias_rad.is_finite() && yaw_bias_rad.abs() <= core::f32::consts::PI) {
        return Err(PersistError::Value(CalibrationField::YawBias));
    }
    let field_strength_g = if flags & 2 != 0 {
        if !(strength.is_finite() && strength > 0.0 && strength <= MAX_HARD_IRON_G) {
            return Err(PersistError::Value(CalibrationField::FieldStrength));
        }
        Some(strength)
    } else {
        None
    };
    let inclination_rad = if flags & 4 != 0 {
        if !(incl.is_finite() && incl.abs() <= core::f32::consts::FRAC_PI_2) {
            return Err(PersistError::Value(CalibrationField::Inclination));
        }
        Some(incl)
    } else {
        None
    };
    if !soft_iron.is_valid() {
        return Err(PersistError::Value(CalibrationField::SoftIron));
    }
    Ok(Calibration {
        motor,
        hard_iron_g,
        motor_collective_g,
        soft_iron,
        yaw_bias_rad,
        field_strength_g,
        inclination_rad,
    })
}

struct Writer<'a> {
    buf: &'a mut [u8],
    pos: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) {
        if let Some(dst) = self.buf.get_mut(self.pos..self.pos + b.len()) {
            dst.copy_from_slice(b);
        }
        self.pos += b.len();
    }
    fn f32(&mut self, v: f32) {
        self.bytes(&v.to_le_bytes());
    }
    fn vec3(&mut self, v: Vec3) {
        self.f32(v.x);
        self.f32(v.y);
        self.f32(v.z);
    }
}

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    /// The next `L` bytes; zeros past the end (the length was checked first).
    fn array<const L: usize>(&mut self) -> [u8; L] {
        let mut out = [0u8; L];
        if let Some(src) = self.buf.get(self.pos..self.pos + L) {
            out.copy_from_slice(src);
        }
        self.pos += L;
        out
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.array())
    }
    fn vec3(&mut self) -> Vec3 {
        Vec3::new(self.f32(), self.f32(), self.f32())
    }
}
