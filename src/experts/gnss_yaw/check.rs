//! [`CompassCheck`]: does the corrected compass heading agree with the GNSS
//! yaw? A flag with hysteresis in time and in size.
//!
//! On each tick with both a heading `psi_c` and a trustworthy GNSS yaw
//! `psi_g` (sigma `s_g`), with the compass's configured sigma `s_c`:
//!
//! ```text
//! d = wrap(psi_c - psi_g),   s^2 = s_c^2 + s_g^2
//! d^2 > (k_raise s)^2   disagreement: its clock runs, the other stops
//! d^2 < (k_clear s)^2   agreement: the clearing clock runs, the other stops
//! otherwise             both hold
//! ```
//!
//! A tick with no heading or no trustworthy GNSS yaw counts as agreement:
//! the flag says the compass was *shown* wrong, and without evidence it
//! falls back after `clear_after_s`. The flag rises once disagreement has
//! lasted `raise_after_s` and falls once the clearing clock reaches
//! `clear_after_s`. Squares throughout: no root on the tick.

use super::{CompassCheckConfig, GnssYaw};
use crate::frame::wrap_pi;
use crate::math;

/// The compass-against-GNSS-yaw check. Plain data; see the module docs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompassCheck {
    config: CompassCheckConfig,
    disagree_s: f32,
    agree_s: f32,
    /// Time of ticks not judged, carried to the next judged one, s.
    deferred_s: f32,
    raised: bool,
}

impl CompassCheck {
    /// A check that never judged; all zeros, for `const` contexts (it
    /// clears at once until built with [`CompassCheck::new`]).
    pub const fn idle() -> Self {
        Self {
            config: CompassCheckConfig::ZERO,
            disagree_s: 0.0,
            agree_s: 0.0,
            deferred_s: 0.0,
            raised: false,
        }
    }

    /// A check with the given settings (validated by the caller with
    /// [`CompassCheckConfig::validate`]; an invalid one gives a check
    /// that may never raise, never a panic).
    pub const fn new(config: CompassCheckConfig) -> Self {
        Self {
            config,
            ..Self::idle()
        }
    }

    /// The settings in force.
    pub fn config(&self) -> &CompassCheckConfig {
        &self.config
    }

    /// Judges one tick of `dt_s` seconds: the compass heading (rad, as the
    /// pipeline outputs it) and the GNSS yaw, each `None` when there is
    /// none or it is not trustworthy. Returns the flag.
    pub fn update(&mut self, heading_rad: Option<f32>, gnss: Option<GnssYaw>, dt_s: f32) -> bool {
        // A non-finite or negative interval advances neither clock.
        let dt = if dt_s > 0.0 && dt_s < 1e6 { dt_s } else { 0.0 } + self.deferred_s;
        self.deferred_s = 0.0;
        let c = &self.config;
        let verdict = match (heading_rad, gnss) {
            (Some(h), Some(g)) => {
                let d = wrap_pi(h - g.yaw_rad);
                let s2 = c.compass_sigma_rad * c.compass_sigma_rad + g.sigma_rad * g.sigma_rad;
                let d2 = d * d;
                if d2 > c.raise_sigmas * c.raise_sigmas * s2 {
                    Some(true)
                } else if d2 < c.clear_sigmas * c.clear_sigmas * s2 {
                    Some(false)
                } else {
                    // NaN lands here too: it holds both clocks.
                    None
                }
            }
            _ => Some(false),
        };
        match verdict {
            Some(true) => {
                self.disagree_s += dt;
                self.agree_s = 0.0;
            }
            Some(false) => {
                self.agree_s += dt;
                self.disagree_s = 0.0;
            }
            None => {}
        }
        if self.disagree_s >= c.raise_after_s && self.disagree_s > 0.0 {
            self.raised = true;
        } else if self.agree_s >= c.clear_after_s {
            self.raised = false;
        }
        self.raised
    }

    /// A tick of `dt_s` not judged (the caller's dearest): its time counts
    /// with the next judged tick's.
    pub fn defer(&mut self, dt_s: f32) {
        if dt_s > 0.0 && dt_s < 1e6 {
            self.deferred_s = math::min(self.deferred_s + dt_s, 1e6);
        }
    }

    /// Time carried from ticks not judged, s.
    pub fn deferred_s(&self) -> f32 {
        self.deferred_s
    }

    /// The flag as of the last update.
    pub fn is_raised(&self) -> bool {
        self.raised
    }

    /// How long the current disagreement has lasted, s (0 when none).
    pub fn disagreement_s(&self) -> f32 {
        self.disagree_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(yaw: f32) -> Option<GnssYaw> {
        Some(GnssYaw {
            yaw_rad: yaw,
            sigma_rad: 0.05,
        })
    }

    #[test]
    fn raises_after_lasting_disagreement_and_clears_with_hysteresis() {
        let mut c = CompassCheck::new(CompassCheckConfig::DEFAULT);
        // Combined sigma 0.0707 rad: 3 sigma is 0.21 rad, 2 sigma 0.14.
        let dt = 0.01;
        for i in 0..299 {
            assert!(!c.update(Some(0.3), g(0.0), dt), "raised early at {i}");
        }
        assert!(c.update(Some(0.3), g(0.0), 0.02));
        // A short return into agreement does not clear it...
        for _ in 0..200 {
            assert!(c.update(Some(0.0), g(0.0), dt));
        }
        // ...and the band between 2 and 3 sigma holds the clearing clock
        // where it stood, however long.
        for _ in 0..1000 {
            assert!(c.update(Some(0.17), g(0.0), dt));
        }
        for _ in 0..99 {
            assert!(c.update(Some(0.05), g(0.0), dt));
        }
        assert!(!c.update(Some(0.05), g(0.0), 0.02));
    }

    #[test]
    fn disagreement_across_pi_is_measured_the_short_way() {
        let mut c = CompassCheck::new(CompassCheckConfig::DEFAULT);
        for _ in 0..1000 {
            // 0.04 rad apart across the wrap: agreement.
            assert!(!c.update(Some(3.12), g(-3.12), 0.01));
        }
        for _ in 0..400 {
            c.update(Some(2.8), g(-3.0), 0.01);
        }
        assert!(c.is_raised());
    }

    #[test]
    fn no_evidence_clears_and_bad_intervals_do_nothing() {
        let mut c = CompassCheck::new(CompassCheckConfig::DEFAULT);
        for _ in 0..400 {
            c.update(Some(1.0), g(0.0), 0.01);
        }
        assert!(c.is_raised());
        for dt in [f32::NAN, -1.0, f32::INFINITY] {
            assert!(c.update(None, None, dt));
        }
        assert!(c.update(Some(f32::NAN), g(0.0), 0.01));
        for _ in 0..301 {
            c.update(None, g(0.0), 0.01);
        }
        assert!(!c.is_raised());
    }
}
