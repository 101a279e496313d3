//! The pipeline's side of the GNSS yaw ([`crate::gnss_yaw`]): what it is
//! fed on each tick, when its fusion's parts run, and the compass check.

use super::*;
use crate::gnss_yaw::GnssYaw;
use tick::Checked;

impl<const N: usize> CompassPipeline<N> {
    /// Feeds the GNSS yaw estimator one accepted tick: its IMU data over the
    /// interval since the last (`None` on a new time base: the bank starts
    /// over) and its GNSS sample while `flying`. Its work between samples
    /// (closing an IMU chunk, a part of a queued fusion) stays off the
    /// dearest ticks, a GNSS sample's and the two the heading-bias stage
    /// has deferred work on; the fusion's parts also off the ticks without
    /// a compass sample, which carry the hard-iron solve's parts (the
    /// estimator takes one itself when none came for a few ticks).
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
        let deferred = self.yaw_bias.has_deferred_work();
        match &checked.gnss {
            Some(gnss) => g.hold_gnss(gnss, flying),
            None if !deferred => {
                g.advance_when(sampled);
            }
            None => {}
        }
        // The compass is judged on the ticks with a fresh heading that are
        // not the dearest (on those too once it has waited 50 ms: a caller
        // whose every other tick brings GNSS); the others' time is carried
        // to the next judged.
        self.compass_judged = sampled
            && checked.gnss.is_none()
            && (!deferred || self.compass_check.deferred_s() >= 0.05);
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
            if self.compass_judged {
                self.compass_check.update(heading_rad.ok(), gnss_yaw, dt);
            } else {
                self.compass_check.defer(dt);
            }
        }
        status.set(Status::COMPASS_INCONSISTENT, self.compass_check.is_raised());
        gnss_yaw
    }
}
