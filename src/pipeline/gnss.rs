//! The pipeline's side of the GNSS yaw ([`crate::gnss_yaw`]): what it is
//! fed on each tick, when its fusion's parts run, and the compass check.

use super::*;
use crate::gnss_yaw::GnssYaw;
use tick::Checked;

impl<const N: usize> CompassPipeline<N> {
    /// Feeds the GNSS yaw estimator one accepted tick: its IMU data over the
    /// interval since the last (`None` on a new time base: the bank starts
    /// over), its GNSS sample while `flying`, and one part of a queued
    /// fusion on a tick with a compass sample that is neither a GNSS
    /// sample's nor one the heading-bias stage has deferred work on (the
    /// dearest ticks); the estimator takes one itself when none came for a
    /// few ticks.
    pub(super) fn step_gnss_yaw(
        &mut self,
        checked: &Checked,
        elapsed_s: Option<f32>,
        sampled: bool,
        flying: bool,
    ) {
        let g = &mut self.gnss_yaw;
        match (elapsed_s, checked.gyro, checked.accel) {
            (None, ..) => g.lose(),
            // A refused tick is counted in the estimator's status.
            (Some(dt), Some(w), Some(f)) => {
                let _ = g.integrate(dt, w, f, &checked.tilt);
            }
            (Some(dt), ..) => g.skip(dt),
        }
        match &checked.gnss {
            Some(gnss) => {
                let _ = g.push_gnss(gnss, flying);
            }
            None => {
                g.advance_when(sampled && !self.yaw_bias.has_deferred_work());
            }
        }
    }

    /// The GNSS yaw for the output, and the compass check on this output's
    /// heading (not on a rejected tick: no time passed).
    pub(super) fn check_compass(
        &mut self,
        heading_rad: &Result<f32, NoHeading>,
        status: &mut Status,
    ) -> Option<GnssYaw> {
        let gnss_yaw = self.gnss_yaw.trustworthy();
        if !matches!(heading_rad, Err(NoHeading::Rejected(_))) {
            let dt = self.gnss_yaw.tick_s();
            self.compass_check.update(heading_rad.ok(), gnss_yaw, dt);
        }
        status.set(Status::COMPASS_INCONSISTENT, self.compass_check.is_raised());
        gnss_yaw
    }
}
