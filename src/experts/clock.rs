//! The pipeline's time base: which tick times are accepted, and how it
//! re-synchronises after a glitch or a restart.
//!
//! Time is the caller's [`Tick::time_us`](crate::pipeline::Tick::time_us),
//! microseconds from any origin. A tick is accepted when its time is later
//! than the last accepted one by at most the configured jump
//! ([`PipelineConfig::max_time_jump_s`](crate::pipeline::PipelineConfig::max_time_jump_s)).
//! Any other time is rejected, and one that does not increase gets
//! [`TickError::TimeNotIncreasing`](crate::pipeline::TickError::TimeNotIncreasing),
//! one too far ahead
//! [`TickError::TimeJump`](crate::pipeline::TickError::TimeJump).
//!
//! A rejected time is not forgotten: it starts a *candidate* time base.
//! When [`RESYNC_TICKS`] ticks in a row each follow the one before within
//! the jump, the candidate is the clock now (a counter that wrapped, a
//! driver that restarted, a gap longer than the jump), and the clock moves
//! to it: that tick is accepted as the first after a gap, and nothing is
//! learned across it (`TIME_GAP`). A tick that follows the old base again
//! clears the candidate, so one glitched time stamp, in the past or a
//! million years ahead, costs that one tick; a real change of time base
//! costs [`RESYNC_TICKS`] - 1 ticks, a few milliseconds at IMU rates.
//! Nothing learned is lost either way.

/// Consecutive consistent ticks after which a new time base is taken.
pub const RESYNC_TICKS: u8 = 3;

/// What [`Clock::judge`] says of a tick's time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Later than the last accepted tick by at most the jump.
    Accept {
        /// Since the last accepted tick, µs; `None` for the first tick.
        elapsed_us: Option<u64>,
    },
    /// A new time base: accept the tick as the first after a gap.
    Resync,
    /// Not later than the last accepted tick.
    Behind,
    /// Later by more than the jump.
    Ahead,
}

/// The last accepted time and a candidate time base (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Clock {
    last_us: Option<u64>,
    /// The last rejected time and how many consistent ticks led to it.
    candidate: Option<(u64, u8)>,
}

impl Clock {
    /// A clock that has seen no tick.
    pub const fn new() -> Self {
        Self {
            last_us: None,
            candidate: None,
        }
    }

    /// The last accepted tick's time, µs.
    pub fn last_us(&self) -> Option<u64> {
        self.last_us
    }

    /// The verdict on a tick at `time_us`, given the largest accepted step
    /// `jump_us`. Pure: [`Clock::record`] applies it.
    pub fn judge(&self, time_us: u64, jump_us: u64) -> Verdict {
        let follows = |prev: u64| follows(prev, time_us, jump_us);
        match self.last_us {
            None => Verdict::Accept { elapsed_us: None },
            Some(prev) if follows(prev) => Verdict::Accept {
                elapsed_us: Some(time_us - prev),
            },
            Some(prev) => match self.candidate {
                Some((c, n)) if follows(c) && n + 1 >= RESYNC_TICKS => Verdict::Resync,
                _ if time_us <= prev => Verdict::Behind,
                _ => Verdict::Ahead,
            },
        }
    }

    /// Applies `verdict` for a tick at `time_us`.
    pub fn record(&mut self, time_us: u64, jump_us: u64, verdict: Verdict) {
        match verdict {
            Verdict::Accept { .. } | Verdict::Resync => {
                self.last_us = Some(time_us);
                self.candidate = None;
            }
            Verdict::Behind | Verdict::Ahead => {
                let n = match self.candidate {
                    Some((c, n)) if follows(c, time_us, jump_us) => n + 1,
                    _ => 1,
                };
                self.candidate = Some((time_us, n));
            }
        }
    }
}

/// `time_us` is a tick after `prev_us`, by at most `jump_us`.
fn follows(prev_us: u64, time_us: u64, jump_us: u64) -> bool {
    time_us > prev_us && time_us - prev_us <= jump_us
}

#[cfg(test)]
mod tests {
    use super::*;

    const JUMP: u64 = 1_000_000;

    fn feed(clock: &mut Clock, t: u64) -> Verdict {
        let v = clock.judge(t, JUMP);
        clock.record(t, JUMP, v);
        v
    }

    #[test]
    fn a_single_glitch_costs_one_tick() {
        let mut c = Clock::new();
        for t in [10, 2_510, 5_010] {
            assert!(matches!(feed(&mut c, t), Verdict::Accept { .. }));
        }
        assert_eq!(feed(&mut c, u64::MAX / 2), Verdict::Ahead);
        assert_eq!(
            feed(&mut c, 7_510),
            Verdict::Accept {
                elapsed_us: Some(2_500)
            }
        );
        assert_eq!(feed(&mut c, 3), Verdict::Behind);
        assert_eq!(
            feed(&mut c, 10_010),
            Verdict::Accept {
                elapsed_us: Some(2_500)
            }
        );
    }

    #[test]
    fn a_new_base_is_taken_after_consistent_ticks() {
        let mut c = Clock::new();
        feed(&mut c, 4_294_960_000);
        // A u32 counter wrapping: behind, behind, then the new base.
        assert_eq!(feed(&mut c, 2_500), Verdict::Behind);
        assert_eq!(feed(&mut c, 5_000), Verdict::Behind);
        assert_eq!(feed(&mut c, 7_500), Verdict::Resync);
        assert_eq!(
            feed(&mut c, 10_000),
            Verdict::Accept {
                elapsed_us: Some(2_500)
            }
        );
        // Far ahead (a long stall) is taken the same way.
        assert_eq!(feed(&mut c, 60_000_000), Verdict::Ahead);
        assert_eq!(feed(&mut c, 60_002_500), Verdict::Ahead);
        assert_eq!(feed(&mut c, 60_005_000), Verdict::Resync);
    }

    #[test]
    fn inconsistent_candidates_never_resync() {
        let mut c = Clock::new();
        feed(&mut c, 1_000_000_000);
        // Glitches that do not follow each other keep the old base.
        for t in [5, 900, 3, 7_000_000_000, 2] {
            assert!(matches!(feed(&mut c, t), Verdict::Behind | Verdict::Ahead));
        }
        assert!(matches!(
            feed(&mut c, 1_000_002_500),
            Verdict::Accept { .. }
        ));
    }
}
