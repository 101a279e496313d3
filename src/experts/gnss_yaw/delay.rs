//! The IMU integrated in intervals, and held back by the GNSS latency.
//!
//! A GNSS velocity is `L` old when it arrives (0.05-0.25 s on real
//! receivers). Compared with the IMU integrated up to its arrival, a
//! vehicle whose velocity turns (any circling, and every push that does
//! not start from rest) shows the sample's lag as a turn of the velocity,
//! which the models would read as yaw. So the IMU is integrated into
//! chunks of about [`CHUNK_S`], and a chunk joins the interval the next
//! sample is fused over only once it ended `L` before the present: the
//! models run on a delayed horizon, as in the original, and the yaw turned
//! in the chunks still held is added back for the present's yaw.
//!
//! Within a chunk the tick only adds its body-frame `f dt`, `w dt` and
//! down vector `d dt` to sums (nine multiply-adds); the chunk is levelled
//! once when it closes, with its mean down vector. Summed in the turning
//! body, the specific force is, to first order in the chunk's turn, the
//! velocity change in the body frame of the chunk's middle, and levelled
//! with the mean tilt it is that middle's levelled frame: the chunk joins
//! the interval turned by the yaw up to its middle. What the first order
//! leaves is of the order of the chunk's turn squared (0.04 rad at 1 rad/s:
//! 0.1 %), and of the tilt's change within it squared. The yaw the chunk
//! has turned so far is kept tick by tick with the last chunk's levelling
//! factors (two multiply-adds), for the present's yaw between closes.

use super::MIN_NOSE_HORIZONTAL2;
use crate::frame::Vec3;
use crate::math;

/// Length of a chunk of the delay line, s: the latency's resolution.
pub const CHUNK_S: f32 = 0.04;

/// Largest GNSS latency compensated, s (as the heading-bias stage's).
pub const MAX_LATENCY_S: f32 = 0.3;

/// Chunks held: enough for [`MAX_LATENCY_S`] at [`CHUNK_S`] each, since a
/// chunk closes only once it is at least that long.
const RING: usize = 8;

/// The IMU integrated over an interval, in the frame of the yaw at its
/// start: the levelled velocity change, the yaw change with its `(cos,
/// sin)`, the time and how much of it had no IMU data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Interval {
    pub(super) dv: [f32; 2],
    pub(super) dpsi: f32,
    rot: [f32; 2],
    pub(super) t_s: f32,
    pub(super) missing_s: f32,
}

impl Interval {
    /// All zeros, for the idle state (in `.bss`); [`Interval::ZERO`] is
    /// the empty interval.
    pub(super) const IDLE: Self = Self {
        dv: [0.0; 2],
        dpsi: 0.0,
        rot: [0.0; 2],
        t_s: 0.0,
        missing_s: 0.0,
    };

    pub(super) const ZERO: Self = Self {
        dv: [0.0; 2],
        dpsi: 0.0,
        rot: [1.0, 0.0],
        t_s: 0.0,
        missing_s: 0.0,
    };

    /// `next`, which starts where this ends, appended: its velocity
    /// change, in the frame of its middle, turned by the yaw up to there.
    fn append(&mut self, next: &Interval) {
        let [c0, s0] = self.rot;
        let half = 0.5 * next.dpsi;
        let h = 0.5 * half * half;
        let (c, s) = (c0 * (1.0 - h) - s0 * half, s0 * (1.0 - h) + c0 * half);
        self.dv[0] += c * next.dv[0] - s * next.dv[1];
        self.dv[1] += s * next.dv[0] + c * next.dv[1];
        let [nc, ns] = next.rot;
        self.rot = [c0 * nc - s0 * ns, s0 * nc + c0 * ns];
        self.dpsi += next.dpsi;
        self.t_s += next.t_s;
        self.missing_s += next.missing_s;
    }
}

/// The chunk being filled: body-frame sums of `f dt`, `w dt` and `d dt`,
/// its time and the part of it without IMU data.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Raw {
    f: Vec3,
    w: Vec3,
    d: Vec3,
    t_s: f32,
    missing_s: f32,
    /// The yaw turned so far, rad, from the last chunk's `(d_y, d_z) / c^2`.
    dpsi: f32,
}

impl Raw {
    const ZERO: Self = Self {
        f: Vec3::ZERO,
        w: Vec3::ZERO,
        d: Vec3::ZERO,
        t_s: 0.0,
        missing_s: 0.0,
        dpsi: 0.0,
    };
}

/// The chunks not yet old enough, oldest first, and the one being filled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Delay {
    raw: Raw,
    /// The last closed chunk's `(d_y, d_z) / c^2`, for the raw chunk's yaw.
    yaw_k: [f32; 2],
    ring: [Interval; RING],
    first: u8,
    len: u8,
    /// Total time of the chunks in the ring, s.
    held_s: f32,
    /// Yaw turned in the ring and the raw chunk, rad.
    ahead_rad: f32,
}

/// A chunk is closed by [`Delay::close`] once this old, s: on the next
/// tick the caller allows; past `MAX_RAW_S` it closes on any.
pub(super) const MAX_RAW_S: f32 = 4.0 * CHUNK_S;

impl Delay {
    /// All zeros, for the idle state (in `.bss`); [`Delay::ZERO`] is the
    /// empty delay line.
    pub(super) const IDLE: Self = Self {
        raw: Raw::ZERO,
        yaw_k: [0.0; 2],
        ring: [Interval::IDLE; RING],
        first: 0,
        len: 0,
        held_s: 0.0,
        ahead_rad: 0.0,
    };

    pub(super) const ZERO: Self = Self {
        raw: Raw::ZERO,
        yaw_k: [0.0, 1.0],
        ring: [Interval::ZERO; RING],
        first: 0,
        len: 0,
        held_s: 0.0,
        ahead_rad: 0.0,
    };

    /// IMU time held that had no IMU data, s.
    #[cfg(test)]
    pub(super) fn missing_s(&self) -> f32 {
        let held: f32 = (0..usize::from(self.len))
            .filter_map(|k| self.ring.get((usize::from(self.first) + k) % RING))
            .map(|c| c.missing_s)
            .sum();
        held + self.raw.missing_s
    }

    /// The yaw turned since the end of the delayed interval, rad.
    pub(super) fn ahead_rad(&self) -> f32 {
        self.ahead_rad
    }

    /// One tick of IMU data over `dt_s`: body rates (rad/s), specific force
    /// (m/s^2) and down vector (unit), body FRD; `None` for a tick without.
    pub(super) fn push(&mut self, tick: Option<(Vec3, Vec3, Vec3)>, dt_s: f32) {
        let r = &mut self.raw;
        match tick {
            Some((w, f, d)) => {
                r.w += w * dt_s;
                r.f += f * dt_s;
                r.d += d * dt_s;
                let dpsi = (w.y * self.yaw_k[0] + w.z * self.yaw_k[1]) * dt_s;
                r.dpsi += dpsi;
                self.ahead_rad += dpsi;
            }
            None => r.missing_s += dt_s,
        }
        r.t_s += dt_s;
    }

    /// `true` when the chunk being filled is old enough to close.
    pub(super) fn due(&self) -> bool {
        self.raw.t_s >= CHUNK_S
    }

    /// `true` when it must close now, allowed or not.
    pub(super) fn overdue(&self) -> bool {
        self.raw.t_s >= MAX_RAW_S
    }

    /// Closes the chunk being filled (levels it, as the module docs say),
    /// then moves whatever is now `latency_s` old on into `live`.
    pub(super) fn close(&mut self, latency_s: f32, live: &mut Interval) {
        let r = self.raw;
        self.raw = Raw::ZERO;
        if r.t_s <= 0.0 {
            return;
        }
        let chunk = level(&r).unwrap_or(Interval {
            // No usable tilt in the whole chunk: time without IMU data.
            t_s: r.t_s,
            missing_s: r.t_s,
            ..Interval::ZERO
        });
        if let Some(k) = yaw_factors(&r) {
            self.yaw_k = k;
        }
        // The estimate made tick by tick gives way to the chunk's.
        self.ahead_rad += chunk.dpsi - r.dpsi;
        if usize::from(self.len) >= RING {
            self.release(live);
        }
        let slot = (usize::from(self.first) + usize::from(self.len)) % RING;
        if let Some(c) = self.ring.get_mut(slot) {
            *c = chunk;
            self.len += 1;
            self.held_s += chunk.t_s;
        }
        // Half a chunk early on average: the realised delay is then
        // `latency_s` give or take half a chunk.
        let due = latency_s - 0.5 * CHUNK_S;
        while let Some(t) = self.oldest_t_s() {
            if self.held_s - t >= due {
                self.release(live);
            } else {
                break;
            }
        }
    }

    fn oldest_t_s(&self) -> Option<f32> {
        if self.len == 0 {
            return None;
        }
        self.ring.get(usize::from(self.first)).map(|c| c.t_s)
    }

    fn release(&mut self, live: &mut Interval) {
        if self.len == 0 {
            return;
        }
        if let Some(c) = self.ring.get(usize::from(self.first)) {
            live.append(c);
            self.ahead_rad -= c.dpsi;
            self.held_s = math::max(self.held_s - c.t_s, 0.0);
        }
        self.first = ((usize::from(self.first) + 1) % RING) as u8;
        self.len -= 1;
    }
}

/// `(d_y, d_z) / c^2` of a chunk's mean down vector: the ZYX yaw rate is
/// `w_y d_y + w_z d_z` over `c^2 = d_y^2 + d_z^2` (`c` = cos pitch).
fn yaw_factors(r: &Raw) -> Option<[f32; 2]> {
    let d = r.d;
    let h2 = d.y * d.y + d.z * d.z;
    // The sum is the mean times `t`; NaN fails too.
    let min = MIN_NOSE_HORIZONTAL2 * r.t_s * r.t_s;
    if h2.is_nan() || h2 < min {
        return None;
    }
    // Of the mean: `(d_y / t) / (h2 / t^2)`.
    let inv = r.t_s / h2;
    Some([d.y * inv, d.z * inv])
}

/// A closed chunk: its sums levelled with its mean down vector, the yaw
/// turned. `None` with the nose near vertical.
fn level(r: &Raw) -> Option<Interval> {
    let n2 = r.d.norm_squared();
    if !(n2 > 0.0 && math::is_finite(n2)) {
        return None;
    }
    let d = r.d * (1.0 / math::sqrt(n2));
    let h2 = d.y * d.y + d.z * d.z;
    if h2.is_nan() || h2 < MIN_NOSE_HORIZONTAL2 {
        return None;
    }
    let inv_c = 1.0 / math::sqrt(h2);
    let f = r.f;
    let fd = f.dot(d);
    let x = (f.x - fd * d.x) * inv_c;
    let y = (d.z * f.y - d.y * f.z) * inv_c;
    let dpsi = (r.w.y * d.y + r.w.z * d.z) * (inv_c * inv_c);
    let h = 0.5 * dpsi * dpsi;
    Some(Interval {
        dv: [x, y],
        dpsi,
        rot: [1.0 - h, dpsi * (1.0 - h / 3.0)],
        t_s: r.t_s,
        missing_s: r.missing_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LEVEL: Vec3 = Vec3::new(0.0, 0.0, 1.0);

    #[test]
    fn chunks_join_the_interval_once_they_are_old_enough() {
        let mut d = Delay::ZERO;
        let mut live = Interval::ZERO;
        let dt = 0.0025;
        // 0.5 s of 1 m/s^2 forward, turning at 0.4 rad/s, with 0.2 s of
        // latency, closing on every fourth tick (a 100 Hz compass).
        let (w, f) = (Vec3::new(0.0, 0.0, 0.4), Vec3::new(1.0, 0.0, -9.8));
        for i in 0..200 {
            d.push(Some((w, f, LEVEL)), dt);
            if i % 4 == 3 && d.due() {
                d.close(0.2, &mut live);
            }
        }
        // Within half a chunk and a tick of the latency.
        let held = 0.5 - live.t_s;
        assert!((held - 0.2).abs() <= 0.5 * CHUNK_S + dt + 1e-4, "{held}");
        // Nothing lost: interval and held turn add up to the whole.
        assert!((live.dpsi + d.ahead_rad() - 0.2).abs() < 1e-5);
        // The body turns while it accelerates forward: the interval's
        // velocity change is the arc's chord, in the frame of its start,
        // half the turn to the right, of the arc's length times
        // sinc(turn / 2).
        let turn = 0.4 * live.t_s;
        let dir = libm::atan2f(live.dv[1], live.dv[0]);
        assert!((dir - 0.5 * turn).abs() < 1e-4, "{dir} {turn}");
        let len = libm::hypotf(live.dv[0], live.dv[1]);
        let chord = live.t_s * libm::sinf(0.5 * turn) / (0.5 * turn);
        assert!((len - chord).abs() < 1e-4 * chord, "{len} {chord}");
    }

    #[test]
    fn no_latency_joins_each_chunk_as_it_closes() {
        let mut d = Delay::ZERO;
        let mut live = Interval::ZERO;
        d.push(Some((Vec3::ZERO, Vec3::new(0.1, 0.2, -9.8), LEVEL)), 0.01);
        d.close(0.0, &mut live);
        assert!((live.dv[0] - 1e-3).abs() < 1e-7 && (live.dv[1] - 2e-3).abs() < 1e-7);
        assert_eq!((live.t_s, d.ahead_rad()), (0.01, 0.0));
    }

    #[test]
    fn a_full_ring_releases_its_oldest() {
        let mut d = Delay::ZERO;
        let mut live = Interval::ZERO;
        // Chunks of a whole 0.1 s tick each, latency beyond the ring.
        for _ in 0..20 {
            d.push(None, 0.1);
            d.close(10.0, &mut live);
        }
        assert!(usize::from(d.len) <= RING);
        assert!((live.t_s + d.held_s - 2.0).abs() < 1e-4);
        assert!(live.missing_s > 1.0);
    }
}
