//! Pipeline behaviours beyond accuracy: the navigation-frame disturbance
//! detector, the warm restart from a saved calibration, irregular ticks and
//! the trig-free attitude forms.

use multirotor_compass::experts::frame::Tilt;
use multirotor_compass::host::evaluate::{fit_motor_model, fly, fly_with};
use multirotor_compass::host::sim::{Scenario, Steering};
use multirotor_compass::persist;
use multirotor_compass::{Attitude, Vec3};
use multirotor_compass::{Calibration, PipelineConfig, Status};

const N: usize = 6;

fn scenario(seed: u64) -> (Scenario, Calibration<N>) {
    let s = Scenario::standard(seed).with_steering(Steering::ClosedLoop);
    let model = fit_motor_model::<N>(&s.vehicle, seed).expect("fit").model;
    (
        s,
        Calibration {
            motor: model,
            ..Calibration::empty()
        },
    )
}

/// A World Magnetic Model field for the wrong site (Singapore's, 17 deg of
/// upward inclination, for a flight at Zurich, 63 deg down) is found out by
/// the hard-iron estimator, which drops its inclination prior instead of
/// forcing the vertical offset 1.2 |B| away (26 deg of heading error when it
/// did), and the disturbance check does not take the model's error for a
/// disturbance. The right site's model raises no alarm.
#[test]
fn a_model_for_the_wrong_site_is_found_out_and_does_no_harm() {
    use multirotor_compass::experts::earth_field::{CalendarDate, GeoPosition};
    let (mut s, cal) = scenario(3);
    let date = CalendarDate {
        year: 2026,
        month: 6,
        day: 1,
    };
    let at = |lat: f32, lon: f32| GeoPosition {
        latitude_deg: lat,
        longitude_deg: lon,
        altitude_m: 400.0,
    };
    let mut rng = multirotor_compass::host::sim::Rng::new(9);
    assert!(s.env.at_site(at(47.4, 8.5), date, &mut rng));
    let run = |s: &Scenario| {
        let rec = fly_with(s, &cal, PipelineConfig::default(), |_, _| {});
        let flagged = rec
            .outputs
            .iter()
            .filter(|o| o.status.contains(Status::DEGRADED))
            .count();
        let conflict = rec
            .final_diagnostics
            .expect("diagnostics")
            .hard_iron
            .inclination_conflict;
        (flagged, conflict, rec.final_stats(0.4).rms)
    };
    let (right, right_conflict, right_rms) = run(&s);
    // The field stays Zurich's; the model handed in is Singapore's.
    s.env.site = Some((at(1.35, 103.8), date));
    let (wrong, wrong_conflict, wrong_rms) = run(&s);
    println!(
        "right model: {right} ticks flagged, conflict {right_conflict}, RMS {right_rms:.2} deg; \
         wrong model: {wrong} ticks flagged, conflict {wrong_conflict}, RMS {wrong_rms:.2} deg"
    );
    assert_eq!(right, 0, "false alarms with the right model");
    assert!(!right_conflict);
    assert!(wrong_conflict, "the wrong model was not found out");
    assert_eq!(wrong, 0, "the wrong model taken for a disturbance");
    assert!(wrong_rms < right_rms + 0.5, "{wrong_rms:.2} deg");
}

/// A 15 s disturbance of 0.15 G (30 % of the Earth field) late in the flight
/// is detected on almost every tick, freezes both learners, and there are no
/// false alarms on the undisturbed converged part.
#[test]
fn a_navigation_frame_disturbance_is_flagged_and_freezes_learning() {
    let (s, cal) = scenario(2);
    let rate = s.sensors.imu_rate_hz as usize;
    let (start, end) = (120 * rate, 135 * rate);
    let rec = fly_with(&s, &cal, PipelineConfig::default(), |i, tick| {
        if (start..end).contains(&i) {
            *tick.field_g.as_mut().unwrap() += Vec3::new(0.09, -0.06, 0.1);
        }
    });
    assert!(!rec.non_finite);
    let degraded = |r: core::ops::Range<usize>| {
        let n = r.len();
        let k = rec.outputs[r]
            .iter()
            .filter(|o| o.status.contains(Status::DEGRADED))
            .count();
        k as f64 / n as f64
    };
    let inside = degraded(start + 1..end);
    let before = degraded(90 * rate..start);
    let after = degraded(end + rate..rec.outputs.len());
    println!(
        "degraded: {:.1} % inside, {:.2} % before, {:.2} % after",
        100.0 * inside,
        100.0 * before,
        100.0 * after
    );
    assert!(
        inside > 0.99,
        "only {:.1} % of disturbed ticks flagged",
        100.0 * inside
    );
    assert!(
        before < 0.01 && after < 0.01,
        "false alarms: {before:.3} before, {after:.3} after"
    );
    // Frozen: the estimates at the end of the window equal those at its start.
    let (a, b) = (&rec.outputs[start - 1], &rec.outputs[end - 1]);
    let field = s.env.field_g;
    let moved = (b.hard_iron_g - a.hard_iron_g).norm();
    assert!(
        moved < 0.002 * field,
        "hard iron moved {moved} G during the disturbance"
    );
    assert!(
        (b.yaw_bias_rad - a.yaw_bias_rad).abs() < 0.1f32.to_radians(),
        "heading bias moved {:.3} deg during the disturbance",
        (b.yaw_bias_rad - a.yaw_bias_rad).to_degrees()
    );
}

/// What one flight learned, saved as bytes and restored, gives a good heading
/// from the first seconds of the next flight, where a cold start does not.
#[test]
fn a_warm_restart_from_saved_bytes_gives_a_good_heading_at_once() {
    let (s, cal) = scenario(5);
    let first = fly(&s, &cal.motor);
    let learned = first.final_calibration.expect("calibration");
    let mut buf = [0u8; persist::MAX_LEN];
    let n = persist::to_bytes(&learned, &mut buf).expect("fits");
    let restored = persist::from_bytes::<N>(&buf[..n]).expect("valid blob");
    assert_eq!(restored, learned);

    // Same vehicle, same place, another day: another seed for the flight.
    let mut next = Scenario::standard(5).with_steering(Steering::ClosedLoop);
    next.seed = 500;
    let warm = fly_with(&next, &restored, PipelineConfig::default(), |_, _| {});
    let cold = fly(&next, &cal.motor);
    let early = |r: &multirotor_compass::host::evaluate::FlightRecord<N>| r.stage_stats(3, 0.0);
    let (w, c) = (early(&warm), early(&cold));
    // The first 30 s only.
    let first_30 = |r: &multirotor_compass::host::evaluate::FlightRecord<N>| {
        multirotor_compass::host::replay::ErrorStats::of(
            r.t_s
                .iter()
                .zip(&r.stage_error_deg[3])
                .filter(|(t, _)| **t < 30.0)
                .filter_map(|(_, e)| *e),
        )
    };
    let (w30, c30) = (first_30(&warm), first_30(&cold));
    println!(
        "first 30 s: warm RMS {:.2} deg, cold RMS {:.2} deg; whole flight warm {:.2}, cold {:.2}",
        w30.rms, c30.rms, w.rms, c.rms
    );
    assert!(
        w30.rms < 1.5,
        "warm start RMS {:.2} deg in the first 30 s",
        w30.rms
    );
    assert!(
        c30.rms > 3.0 * w30.rms,
        "the cold start should be far worse ({:.2})",
        c30.rms
    );
}

/// Dropping a third of the ticks at random (irregular spacing, as a busy
/// scheduler or a 10 Hz log gives) still converges.
#[test]
fn irregular_ticks_still_converge() {
    let (s, cal) = scenario(7);
    let mut state = 0x1234_5678u64;
    let mut keep = Vec::new();
    let rec = fly_with(&s, &cal, PipelineConfig::default(), |_, tick| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        // Marking a dropped tick as a repeat of time zero makes the pipeline reject it untouched.
        let drop = state.is_multiple_of(3);
        keep.push(!drop);
        if drop {
            tick.time_us = 0;
        }
    });
    assert!(!rec.non_finite);
    let s40 = rec.final_stats(0.4);
    println!("irregular ticks: RMS {:.2} p95 {:.2} deg", s40.rms, s40.p95);
    assert!(s40.rms < 1.5, "RMS {:.2}", s40.rms);
}

/// The three attitude forms give the same heading for the same tilt.
#[test]
fn attitude_forms_agree() {
    let (roll, pitch) = (0.3f32, -0.2f32);
    let euler = Attitude::Euler { roll, pitch };
    let tilt = Tilt::from_euler(roll, pitch).unwrap();
    let down = Attitude::Down(tilt.down());
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (0.8f32 / 2.0).sin_cos();
    let quat = Attitude::Quaternion([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]);
    let field = Vec3::new(0.2, 0.1, 0.4);
    let cfg = multirotor_compass::experts::heading::HeadingConfig::default();
    let h = |a: Attitude| {
        multirotor_compass::experts::heading::magnetic_heading(field, &a.tilt().unwrap(), &cfg)
            .unwrap()
    };
    // With `fast-math` the Euler form's sine and cosine and every `atan2`
    // are micromath's (about 1e-3 and 3e-3 rad, see the `math` module).
    let tol = if cfg!(feature = "fast-math") {
        1e-2
    } else {
        1e-5
    };
    assert!((h(euler) - h(down)).abs() < tol);
    assert!((h(euler) - h(quat)).abs() < tol);
}

/// Each prior of the heading-bias stage does what its documentation says,
/// through the pipeline: a new pipeline (nothing saved) starts with
/// `initial_sigma_rad`, one restored from a calibration with
/// `restore_sigma_rad`, and the latency prior is the latency in use until
/// the flight teaches another.
#[test]
fn heading_bias_priors_reach_the_pipeline() {
    use multirotor_compass::CompassPipeline;
    use multirotor_compass::experts::yaw_bias::YawBiasConfig;
    let (s, cal) = scenario(5);
    let with = |yaw_bias: YawBiasConfig| PipelineConfig {
        declination_rad: Some(s.env.declination_told_rad),
        yaw_bias,
        ..PipelineConfig::default()
    };
    let d = YawBiasConfig::default();
    for (initial, restore) in [(0.52, 0.087), (0.2, 0.3), (1.0, 0.01)] {
        let cfg = with(YawBiasConfig {
            initial_sigma_rad: initial,
            restore_sigma_rad: restore,
            gnss_latency_s: 0.2,
            ..d
        });
        let fresh = CompassPipeline::<N>::new(cfg, cal.motor).unwrap();
        let st = fresh.diagnostics().yaw_bias;
        assert!((st.sigma_rad / initial - 1.0).abs() < 1e-4, "new: {st:?}");
        assert!((st.gnss_latency_s - 0.2).abs() < 1e-6, "{st:?}");
        let warm = Calibration {
            yaw_bias_rad: 0.3,
            ..cal
        };
        let restored = CompassPipeline::<N>::with_calibration(cfg, &warm).unwrap();
        let st = restored.diagnostics().yaw_bias;
        assert!(
            (st.sigma_rad / restore - 1.0).abs() < 1e-4,
            "restored: {st:?}"
        );
        assert!((st.bias_rad - 0.3).abs() < 1e-6, "{st:?}");
    }
}

/// A receiver that reports an absurd speed accuracy, or a flight without an
/// accelerometer or a stick report, leaves the stage unable to learn: the
/// status says so rather than leaving it silent.
#[test]
fn a_blocked_heading_bias_stage_says_so() {
    use multirotor_compass::experts::yaw_bias::YawBiasSkip;
    let (s, cal) = scenario(3);
    for (what, expect) in [
        ("absurd accuracy", Some(YawBiasSkip::SpeedAccuracy)),
        ("no accelerometer", Some(YawBiasSkip::NoAccelerometer)),
        ("realistic accuracy", None),
    ] {
        let rec = fly_with(
            &s,
            &cal,
            PipelineConfig::default(),
            |_, tick| match expect {
                Some(YawBiasSkip::SpeedAccuracy) => {
                    if let Some(g) = tick.gnss.as_mut() {
                        g.speed_accuracy_m_s = Some(50.0);
                    }
                }
                Some(_) => {
                    tick.accel_m_s2 = None;
                    tick.forward_only = None;
                }
                None => {
                    if let Some(g) = tick.gnss.as_mut() {
                        g.speed_accuracy_m_s = Some(0.3);
                    }
                }
            },
        );
        let blocked = rec
            .outputs
            .iter()
            .skip(rec.outputs.len() / 2)
            .filter(|o| o.status.contains(Status::YAW_BIAS_BLOCKED))
            .count();
        let half = rec.outputs.len() - rec.outputs.len() / 2;
        println!("{what}: blocked on {blocked} of {half} ticks");
        if expect.is_some() {
            assert_eq!(blocked, half, "{what}");
            assert!(rec.outputs.iter().all(|o| o.yaw_bias_rad == 0.0), "{what}");
        } else {
            assert_eq!(blocked, 0, "{what}");
            let last = rec.yaw_bias_error_deg.last().copied().unwrap();
            assert!(last.abs() < 1.0, "{what}: {last:.2} deg");
        }
    }
}

/// Another vehicle's saved calibration (its hard iron is not this one's):
/// the flight contradicts it, the hard-iron estimator drops it and says so,
/// and the flight ends as a cold start's does.
#[test]
fn another_vehicles_calibration_is_dropped() {
    let (a, a_cal) = scenario(5);
    let learned = fly(&a, &a_cal.motor)
        .final_calibration
        .expect("calibration");
    for seed in [6, 7, 8] {
        let (b, b_cal) = scenario(seed);
        let wrong = Calibration {
            motor: b_cal.motor,
            ..learned
        };
        let warm = fly_with(&b, &wrong, PipelineConfig::default(), |_, _| {});
        let cold = fly(&b, &b_cal.motor);
        let dropped = warm
            .final_diagnostics
            .is_some_and(|d| d.hard_iron.calibration_dropped);
        let last = |r: &multirotor_compass::host::evaluate::FlightRecord<N>| {
            *r.hard_iron_error_pct.last().expect("ticks")
        };
        let (w, c) = (warm.final_stats(0.25), cold.final_stats(0.25));
        println!(
            "seed {seed}: restored {:.1} % of |B| off, ends {:.2} % (cold {:.2} %), last quarter's heading RMS {:.2} deg (cold {:.2}), dropped {dropped}",
            warm.hard_iron_error_pct[0],
            last(&warm),
            last(&cold),
            w.rms,
            c.rms
        );
        // Before the calibration could be dropped they ended 33-64 % of |B|
        // off, the heading 13-82 deg RMS: with 64 % off, the disturbance
        // check took every turn for a disturbance and froze the learning.
        assert!(dropped, "seed {seed}");
        assert!(last(&warm) <= last(&cold) + 1.0, "seed {seed}");
        assert!(w.rms <= c.rms + 0.5, "seed {seed}");
    }
}
