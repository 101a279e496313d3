//! A standard closed-loop flight with sensor glitches injected on the way in:
//! NaN magnetometer rows, a 200 ms GNSS dropout, one 20 m/s GNSS outlier, one
//! 5 G magnetometer spike and a repeated time stamp. Each glitch tick must be
//! rejected or flagged as the pipeline documents, nothing non-finite may come
//! out, and the heading over the last 40 % of the flight may be at most 1.2
//! times worse than on the same flight without the glitches.
//!
//! The GNSS glitches are placed on GNSS ticks inside forward-and-back runs
//! (`forward_only`), where the heading-bias estimator is listening, so they would
//! hurt if they got through.

use multirotor_compass::Vec3;
use multirotor_compass::host::evaluate::{FlightRecord, fit_motor_model, fly, fly_with};
use multirotor_compass::host::sim::{Scenario, Steering};
use multirotor_compass::{Calibration, NoHeading, Output, PipelineConfig, Status, Tick, TickError};

const N: usize = 6;
const SEEDS: u64 = 20;
const MAX_RATIO: f64 = 1.2;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Glitch {
    NanField,
    GnssDropped,
    GnssOutlier,
    Spike,
    RepeatedTime,
}

/// Injects the glitches into one flight and logs which tick got which.
#[derive(Default)]
struct Injector {
    log: Vec<(usize, Glitch)>,
    prev_time_us: u64,
    dropout_until_us: Option<u64>,
    outlier_done: bool,
    spike_done: bool,
    repeat_done: bool,
    nan_done: [bool; 3],
    nan_again: bool,
}

const NAN_AT_S: [f64; 3] = [30.0, 110.0, 140.0];
const DROPOUT_AFTER_S: f64 = 90.0;
const DROPOUT_US: u64 = 200_000;
const OUTLIER_AFTER_S: f64 = 118.0;
const SPIKE_AT_S: f64 = 125.0;
const REPEAT_AT_S: f64 = 150.0;

impl Injector {
    fn inject(&mut self, i: usize, t: &mut Tick<N>) {
        let now_us = t.time_us;
        let now_s = now_us as f64 * 1e-6;
        let in_run = t.gnss.is_some() && t.forward_only == Some(true);
        let mut glitch = None;

        if self.nan_again {
            self.nan_again = false;
            glitch = Some(Glitch::NanField);
        }
        for (k, &at) in NAN_AT_S.iter().enumerate() {
            if glitch.is_none() && !self.nan_done[k] && now_s >= at {
                self.nan_done[k] = true;
                // The last one lasts two rows, as a sensor that hangs does.
                self.nan_again = k + 1 == NAN_AT_S.len();
                glitch = Some(Glitch::NanField);
            }
        }
        if glitch == Some(Glitch::NanField) {
            t.field_g = t.field_g.map(|f| Vec3::new(f32::NAN, f.y, f32::NAN));
        }

        if glitch.is_none() {
            match self.dropout_until_us {
                None if in_run && now_s >= DROPOUT_AFTER_S => {
                    self.dropout_until_us = Some(now_us + DROPOUT_US);
                }
                _ => {}
            }
            if self.dropout_until_us.is_some_and(|end| now_us < end) {
                if t.gnss.is_some() {
                    glitch = Some(Glitch::GnssDropped);
                }
                t.gnss = None;
            }
        }
        if glitch.is_none() && !self.outlier_done && in_run && now_s >= OUTLIER_AFTER_S {
            self.outlier_done = true;
            if let Some(g) = t.gnss.as_mut() {
                g.north_m_s += 20.0;
            }
            glitch = Some(Glitch::GnssOutlier);
        }
        if glitch.is_none() && !self.spike_done && now_s >= SPIKE_AT_S {
            self.spike_done = true;
            *t.field_g.as_mut().unwrap() += Vec3::new(5.0, 0.0, 0.0);
            glitch = Some(Glitch::Spike);
        }
        if glitch.is_none() && !self.repeat_done && now_s >= REPEAT_AT_S {
            self.repeat_done = true;
            t.time_us = self.prev_time_us;
            glitch = Some(Glitch::RepeatedTime);
        }
        if let Some(g) = glitch {
            self.log.push((i, g));
        }
        self.prev_time_us = now_us;
    }
}

/// Nothing learned moved on this tick: the estimates are the previous output's.
fn assert_nothing_learned(prev: &Output, out: &Output, what: &str) {
    assert_eq!(out.hard_iron_g, prev.hard_iron_g, "{what}: hard iron moved");
    assert_eq!(out.yaw_bias_rad, prev.yaw_bias_rad, "{what}: bias moved");
    assert!(!out.status.contains(Status::HARD_IRON_LEARNED), "{what}");
    assert!(!out.status.contains(Status::YAW_BIAS_LEARNED), "{what}");
}

fn check_glitch_ticks(rec: &FlightRecord<6>, log: &[(usize, Glitch)], seed: u64) {
    for &(i, g) in log {
        let out = &rec.outputs[i];
        let prev = &rec.outputs[i - 1];
        let what = format!("seed {seed}, tick {i} ({:.2} s), {g:?}", rec.t_s[i]);
        match g {
            Glitch::NanField | Glitch::RepeatedTime => {
                let e = if g == Glitch::NanField {
                    TickError::NonFiniteField
                } else {
                    TickError::TimeNotIncreasing
                };
                assert_eq!(out.heading_rad, Err(NoHeading::Rejected(e)), "{what}");
                assert!(out.status.contains(Status::REJECTED), "{what}");
                // A rejected tick reports the last good corrected field.
                assert_eq!(out.field_g, prev.field_g, "{what}");
                assert_nothing_learned(prev, out, &what);
            }
            Glitch::Spike => {
                assert_eq!(out.heading_rad, Err(NoHeading::Spike), "{what}");
                assert!(out.status.contains(Status::SPIKE), "{what}");
                assert!(!out.status.contains(Status::REJECTED), "{what}");
                assert_nothing_learned(prev, out, &what);
            }
            Glitch::GnssOutlier => {
                assert!(out.heading_rad.is_ok(), "{what}: {:?}", out.heading_rad);
                assert_eq!(out.yaw_bias_rad, prev.yaw_bias_rad, "{what}: bias moved");
                assert!(!out.status.contains(Status::YAW_BIAS_LEARNED), "{what}");
            }
            Glitch::GnssDropped => {
                // A dropout is just no GNSS: the heading goes on, the bias waits.
                assert!(out.heading_rad.is_ok(), "{what}: {:?}", out.heading_rad);
                assert!(!out.status.contains(Status::REJECTED), "{what}");
                assert_eq!(out.yaw_bias_rad, prev.yaw_bias_rad, "{what}: bias moved");
            }
        }
    }
    // The ticks after each glitch are back to normal.
    for &(i, g) in log {
        if g == Glitch::GnssDropped {
            continue;
        }
        let next = (i + 1..i + 5).find(|j| !log.iter().any(|(k, _)| k == j));
        let next = next
            .and_then(|j| rec.outputs.get(j))
            .expect("a tick after the glitch");
        assert!(
            next.heading_rad.is_ok() && !next.status.contains(Status::REJECTED),
            "seed {seed}: tick after {g:?} at {i}: {:?}",
            next.heading_rad
        );
    }
}

#[test]
fn glitches_are_rejected_and_cost_at_most_a_fifth_of_the_heading_accuracy() {
    let mut failures = Vec::new();
    let mut worst: f64 = 0.0;
    for seed in 0..SEEDS {
        let scenario = Scenario::standard(seed).with_steering(Steering::ClosedLoop);
        let model = fit_motor_model::<N>(&scenario.vehicle, seed ^ 0xF17)
            .unwrap_or_else(|e| panic!("seed {seed}: motor fit: {e}"))
            .model;
        let clean = fly(&scenario, &model);
        let mut inj = Injector::default();
        let cal = Calibration {
            motor: model,
            ..Calibration::empty()
        };
        let glitched = fly_with(&scenario, &cal, PipelineConfig::default(), |i, t| {
            inj.inject(i, t)
        });
        assert!(!clean.non_finite, "seed {seed}: non-finite output (clean)");
        assert!(!glitched.non_finite, "seed {seed}: non-finite output");
        assert_eq!(glitched.outputs.len(), clean.outputs.len());

        let count = |g: Glitch| inj.log.iter().filter(|(_, k)| *k == g).count();
        assert_eq!(count(Glitch::NanField), 4, "seed {seed}: {:?}", inj.log);
        assert_eq!(count(Glitch::GnssDropped), 1, "seed {seed}: {:?}", inj.log);
        assert_eq!(count(Glitch::GnssOutlier), 1, "seed {seed}: {:?}", inj.log);
        assert_eq!(count(Glitch::Spike), 1, "seed {seed}: {:?}", inj.log);
        assert_eq!(count(Glitch::RepeatedTime), 1, "seed {seed}: {:?}", inj.log);
        check_glitch_ticks(&glitched, &inj.log, seed);

        let c = clean.final_stats(0.4);
        let g = glitched.final_stats(0.4);
        let ratio = g.rms / c.rms;
        worst = worst.max(ratio);
        println!(
            "seed {seed:2}: heading RMS clean {:.3} deg, glitched {:.3} deg, ratio {ratio:.3}; glitches at {:?}",
            c.rms,
            g.rms,
            inj.log
                .iter()
                .map(|(i, k)| format!("{:?}@{:.2}s", k, glitched.t_s[*i]))
                .collect::<Vec<_>>()
        );
        assert!(c.count > 0 && c.rms > 0.0 && g.rms > 0.0, "seed {seed}");
        if ratio.is_nan() || ratio > MAX_RATIO {
            failures.push(format!("seed {seed}: ratio {ratio:.3}"));
        }
    }
    println!("worst ratio {worst:.3} (bound {MAX_RATIO})");
    assert!(failures.is_empty(), "{failures:#?}");
}
