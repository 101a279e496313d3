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
    pub(super) const ZERO: Self = Self {
        dv: [0.0; 2],
        dpsi: 0.0,
        rot: [1.0, 0.0],
        t_s: 0.0,
        missing_s: 0.0,
    };

    /// One tick: the levelled velocity change `(x, y)` and the yaw change
    /// `dpsi` over `dt_s`. The increment is turned by the yaw change at the
    /// middle of the tick and the running rotation by the whole change,
    /// both to second order: the error is third order in the tick's turn.
    fn add(&mut self, x: f32, y: f32, dpsi: f32, dt_s: f32) {
        let [c, s] = self.rot;
        let half = 0.5 * dpsi;
        let (cm, sm) = (c - s * half, s + c * half);
        self.dv[0] += cm * x - sm * y;
        self.dv[1] += sm * x + cm * y;
        let h = 0.5 * dpsi * dpsi;
        self.rot = [c - s * dpsi - c * h, s + c * dpsi - s * h];
        self.dpsi += dpsi;
        self.t_s += dt_s;
    }

    /// `next`, which starts where this ends, appended.
    fn append(&mut self, next: &Interval) {
        let [c, s] = self.rot;
        self.dv[0] += c * next.dv[0] - s * next.dv[1];
        self.dv[1] += s * next.dv[0] + c * next.dv[1];
        let [nc, ns] = next.rot;
        self.rot = [c * nc - s * ns, s * nc + c * ns];
        self.dpsi += next.dpsi;
        self.t_s += next.t_s;
        self.missing_s += next.missing_s;
    }
}

/// The chunks not yet old enough, oldest first, and the one being filled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Delay {
    head: Interval,
    ring: [Interval; RING],
    first: u8,
    len: u8,
    /// Total time of the chunks in the ring, s.
    held_s: f32,
    /// Yaw turned in the ring and the head, rad.
    ahead_rad: f32,
}

impl Delay {
    pub(super) const ZERO: Self = Self {
        head: Interval::ZERO,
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
        held + self.head.missing_s
    }

    /// The yaw turned since the end of the delayed interval, rad.
    pub(super) fn ahead_rad(&self) -> f32 {
        self.ahead_rad
    }

    /// One integrated tick (`None`: a tick of `dt_s` without IMU data),
    /// then whatever is now `latency_s` old moves on into `live`.
    pub(super) fn push(
        &mut self,
        tick: Option<(f32, f32, f32)>,
        dt_s: f32,
        latency_s: f32,
        live: &mut Interval,
    ) {
        match tick {
            Some((x, y, dpsi)) => {
                self.head.add(x, y, dpsi, dt_s);
                self.ahead_rad += dpsi;
            }
            None => {
                self.head.t_s += dt_s;
                self.head.missing_s += dt_s;
            }
        }
        if self.head.t_s >= CHUNK_S || latency_s <= 0.0 {
            if usize::from(self.len) >= RING {
                self.release(live);
            }
            let slot = (usize::from(self.first) + usize::from(self.len)) % RING;
            if let Some(c) = self.ring.get_mut(slot) {
                *c = self.head;
                self.len += 1;
                self.held_s += self.head.t_s;
            }
            self.head = Interval::ZERO;
        }
        // Half a chunk early on average: a chunk ends between ticks'
        // boundaries, so the realised delay is `latency_s` to a chunk more.
        let due = latency_s - 0.5 * CHUNK_S;
        while let Some(oldest) = self.oldest() {
            if self.held_s - oldest.t_s + self.head.t_s >= due {
                self.release(live);
            } else {
                break;
            }
        }
    }

    fn oldest(&self) -> Option<Interval> {
        if self.len == 0 {
            return None;
        }
        self.ring.get(usize::from(self.first)).copied()
    }

    fn release(&mut self, live: &mut Interval) {
        if let Some(c) = self.oldest() {
            live.append(&c);
            self.ahead_rad -= c.dpsi;
            self.held_s = math::max(self.held_s - c.t_s, 0.0);
            self.first = ((usize::from(self.first) + 1) % RING) as u8;
            self.len -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_join_the_interval_once_they_are_old_enough() {
        let mut d = Delay::ZERO;
        let mut live = Interval::ZERO;
        let dt = 0.0025;
        // 0.5 s of 1 m/s^2 forward, turning at 0.4 rad/s, with 0.2 s of
        // latency: the interval holds the first 0.3 s or so.
        for _ in 0..200 {
            d.push(Some((dt, 0.0, 0.4 * dt)), dt, 0.2, &mut live);
        }
        // Within half a chunk and a tick of the latency.
        let held = 0.5 - live.t_s;
        assert!((held - 0.2).abs() <= 0.5 * CHUNK_S + dt + 1e-4, "{held}");
        // Nothing lost: interval and held turn add up to the whole.
        assert!((live.dpsi + d.ahead_rad() - 0.2).abs() < 1e-5);
        // The interval's velocity change is the arc's chord, in the
        // frame of its start: its direction is half the turn.
        let turn = 0.4 * live.t_s;
        let dir = libm::atan2f(live.dv[1], live.dv[0]);
        assert!((dir - 0.5 * turn).abs() < 1e-4, "{dir} {turn}");
        // No latency: everything joins at once.
        let mut d = Delay::ZERO;
        let mut live = Interval::ZERO;
        d.push(Some((0.1, 0.2, 0.0)), dt, 0.0, &mut live);
        assert_eq!((live.dv, live.t_s, d.ahead_rad()), ([0.1, 0.2], dt, 0.0));
    }

    #[test]
    fn a_full_ring_releases_its_oldest() {
        let mut d = Delay::ZERO;
        let mut live = Interval::ZERO;
        // Chunks of a whole 0.1 s tick each, latency beyond the ring.
        for _ in 0..20 {
            d.push(None, 0.1, 10.0, &mut live);
        }
        assert!(usize::from(d.len) <= RING);
        assert!((live.t_s + d.held_s - 2.0).abs() < 1e-4);
        assert!(live.missing_s > 1.0);
    }
}
