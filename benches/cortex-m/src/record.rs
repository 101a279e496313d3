//! Layout of the tick tables the build script writes and the firmware reads.
//!
//! Shared by `build.rs` (host) and the firmware, so the two cannot disagree.
//! Every field is little-endian; the flight table has one [`FLIGHT_LEN`]-byte
//! record per IMU tick, the GNSS table one [`GNSS_LEN`]-byte record per GNSS
//! sample (the flight record's [`GNSS`] flag says "take the next one"), the
//! ramp table one [`RAMP_LEN`]-byte record per tick of the ground test.

/// Motors of the simulated vehicle (a hexacopter).
pub const MOTORS: usize = 6;

/// Flight record: `time_us: u32, flags: u32, mag_g: [f32; 3], roll_rad,
/// pitch_rad, motors: [f32; 6], gyro_rad_s: [f32; 3], accel_m_s2: [f32; 3],
/// supply_v: f32, down: [f32; 3]` (the body-frame down vector of that roll
/// and pitch, computed on the host so that decoding costs no trigonometry).
pub const FLIGHT_LEN: usize = 8 + 4 * (3 + 2 + MOTORS + 3 + 3 + 1 + 3);
/// GNSS record: `north, east, down: f32`, m/s.
pub const GNSS_LEN: usize = 12;
/// Ramp record: `time_us: u32, mag_g: [f32; 3], motors: [f32; 6], supply_v: f32`.
pub const RAMP_LEN: usize = 4 + 4 * (3 + MOTORS + 1);

/// A new GNSS sample arrives on this tick.
pub const GNSS: u32 = 1 << 0;
/// `forward_only` is known on this tick ...
pub const FWD_KNOWN: u32 = 1 << 1;
/// ... and this is its value.
pub const FWD_ONLY: u32 = 1 << 2;
/// The gyro field is valid.
pub const GYRO: u32 = 1 << 3;
/// The accelerometer field is valid.
pub const ACCEL: u32 = 1 << 4;
/// The supply voltage field is valid.
pub const SUPPLY: u32 = 1 << 5;
/// A compass sample arrives on this tick (`mag_g` is valid).
pub const MAG: u32 = 1 << 6;
