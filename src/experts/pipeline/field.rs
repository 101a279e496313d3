//! The compass sample: the motor field removed (eq. 8–9), turned to the
//! tick's time by the gyro, its interval and age, and the gyro-aided field
//! filter the heading is computed from.

use super::tick::Checked;
use super::*;

impl<const N: usize> CompassPipeline<N> {
    /// The gyro-aided field filter (see [`PipelineConfig::field_filter_tau_s`]):
    /// turns the filtered field with the body rate over `dt_s`, then blends in
    /// `measured` with weight `dt / tau`. Restarts from the measurement on the
    /// first tick, after a gap, and whenever there is no gyro reading.
    pub(super) fn propagate_field(
        &mut self,
        measured: Option<Vec3>,
        gyro: Option<Vec3>,
        dt_s: Option<f32>,
        gap: bool,
    ) -> Vec3 {
        let tau = self.config.field_filter_tau_s;
        // The rotation since the filter was last turned: this tick's and
        // the carried ticks' before it.
        let turn = core::mem::replace(&mut self.filter_turn, Vec3::ZERO);
        let next = match (self.filtered_field, gyro, dt_s) {
            (Some(f), Some(w), Some(dt)) if tau > 0.0 && !gap => {
                let turned = f - (w * dt + turn).cross(f);
                match measured {
                    Some(m) => turned + (m - turned) * math::min(dt / tau, 1.0),
                    None => turned,
                }
            }
            _ => measured.unwrap_or(self.last_field),
        };
        // A non-finite product (an absurd gyro rate) restarts the filter.
        let next = if next.is_finite() {
            next
        } else {
            measured.unwrap_or(self.last_field)
        };
        self.filtered_field = Some(next);
        if measured.is_some() {
            self.note_filter_correction(self.motor_term);
        }
        next
    }

    /// The tick's compass sample with the motor field removed (eq. 8–9),
    /// carried forward to the tick's time by the gyro, and its interval
    /// since the previous sample. `None` without a sample, or when the
    /// sample is not newer than the last one used (then dropped and flagged
    /// [`Status::INPUT_DROPPED`]).
    pub(super) fn take_sample(
        &mut self,
        tick: &Tick<N>,
        checked: &Checked,
        status: &mut Status,
    ) -> Option<FieldSample> {
        let raw = tick.field_g?;
        let measured_us = tick.time_us.saturating_sub(u64::from(tick.field_age_us));
        let age_s = micros_to_s(tick.time_us - measured_us);
        let prev = self.last_field_time_us;
        // Not newer than the last sample, or older than a tick may be.
        if prev.is_some_and(|p| measured_us <= p) || age_s > self.config.max_dt_s {
            status.set(Status::INPUT_DROPPED, true);
            return None;
        }
        self.last_field_time_us = Some(measured_us);
        let motor_term = motor_term(&tick.motors, &self.config.motor_shape);
        // Soft iron about the offset applied now (`crate::soft_iron`): the
        // hard-iron stage learns from the corrected field.
        let mut motor_free = self.soft_iron.corrected(
            raw - checked.motor_field_g,
            self.hard_iron.correction_at(motor_term),
        );
        if let Some(w) = checked.gyro
            && tick.field_age_us > 0
        {
            // The Earth's part turns with the body (`db/dt = -w x b`); the
            // body-fixed hard iron and motor field do not. A turn beyond
            // AGE_TURN_MAX_RAD (an absurd rate: first order no longer holds,
            // and 3e22 rad/s turned a sample to 1e21 G, whose squared norm
            // made the learned inclination NaN) leaves the sample as it was
            // measured.
            let earth = self.hard_iron.corrected(motor_free, motor_term);
            let turn = w * age_s;
            let turned = motor_free - turn.cross(earth);
            if turn.norm_squared() <= AGE_TURN_MAX_RAD * AGE_TURN_MAX_RAD && turned.is_finite() {
                motor_free = turned;
            }
        }
        let max_dt = self.config.max_dt_s;
        let dt = prev.map(|p| micros_to_s(measured_us - p));
        Some(FieldSample {
            motor_free,
            motor_term,
            dt_s: dt.map(|d| math::min(d, max_dt)),
            gap: dt.is_some_and(|d| d > max_dt),
            age_s,
        })
    }

    /// Ages the field behind the heading by the tick's interval.
    pub(super) fn age_field(&mut self, elapsed_s: Option<f32>) {
        if let (Some(a), Some(e)) = (self.field_age_s, elapsed_s) {
            self.field_age_s = Some(a + e);
        }
    }
}

/// Largest turn of the body over a compass sample's age that the sample is
/// turned by, rad: first order in the turn, and a bound on what a gyro can
/// report in the few milliseconds a sample waits.
const AGE_TURN_MAX_RAD: f32 = 0.2;

/// The motor term `h = mean_i g(u_i)` of the collective motor field, with
/// `g(u) = a u^3 + b u^2 + c u` (`shape = [a, b, c]`) and each command clamped to [0, 1], as
/// the motor model clamps it; 0 with no motors.
fn motor_term<const N: usize>(commands: &[f32; N], shape: &[f32; 3]) -> f32 {
    if N == 0 {
        return 0.0;
    }
    let [a, b, c] = *shape;
    let sum: f32 = commands
        .iter()
        .map(|&u| {
            let u = math::min(math::max(u, 0.0), 1.0);
            u * (c + u * (b + u * a))
        })
        .sum();
    sum * (1.0 / N as f32)
}

/// A compass sample as the learners see it.
pub(super) struct FieldSample {
    /// Motor-compensated field at the tick's time, body FRD, G.
    pub(super) motor_free: Vec3,
    /// The motor term `h` of the collective motor field learned in flight.
    pub(super) motor_term: f32,
    /// Interval since the previous sample's measurement, at most
    /// [`PipelineConfig::max_dt_s`]; `None` for the first.
    pub(super) dt_s: Option<f32>,
    /// That interval exceeded [`PipelineConfig::max_dt_s`].
    pub(super) gap: bool,
    /// Age of the sample at the tick, s.
    pub(super) age_s: f32,
}

#[cfg(test)]
mod tests {
    use super::motor_term;

    #[test]
    fn the_motor_shape_reads_as_the_motor_model_coefficients() {
        // `[a, b, c]` is `a u^3 + b u^2 + c u` in both.
        for shape in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.3, -0.2, 0.7],
        ] {
            for u in [0.0, 0.25, 0.6, 1.0] {
                let model = crate::motor::motor_field(&[shape; 3], u).x;
                let h = motor_term(&[u], &shape);
                assert!(
                    (h - model).abs() < 1e-6,
                    "{shape:?} at {u}: {h} against {model}"
                );
            }
        }
        assert!((motor_term(&[0.5, 1.0], &[1.0, 0.0, 0.0]) - 0.5625).abs() < 1e-6);
    }
}
