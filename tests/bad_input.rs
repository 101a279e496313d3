//! Bad input through `CompassPipeline::step`: every case is rejected or
//! flagged as documented, never panics, never puts a NaN in the output, and
//! never corrupts the learned state.
//!
//! The state check is strict: a pipeline that saw the bad tick and a clone
//! that did not must give bit-identical output on the next good tick, and
//! their calibrations must be equal. Where a bad *optional* input is dropped,
//! the tick must behave exactly as if that input had been absent.

use multirotor_compass::GnssVelocity;
use multirotor_compass::host::evaluate::fit_motor_model;
use multirotor_compass::host::replay::{TimeBase, tick_from_row};
use multirotor_compass::host::sim::{Scenario, Simulator, Steering};
use multirotor_compass::{Attitude, AttitudeError, Vec3};
use multirotor_compass::{
    CompassPipeline, NoHeading, Output, PipelineConfig, Status, Tick, TickError,
};

const N: usize = 6;

/// A pipeline warmed up on 60 s of a simulated flight, and the next ticks of that flight.
fn warm() -> (CompassPipeline<N>, Vec<Tick<N>>) {
    let scenario = Scenario::standard(11).with_steering(Steering::ClosedLoop);
    let model = fit_motor_model::<N>(&scenario.vehicle, 11)
        .expect("fit")
        .model;
    let config = PipelineConfig {
        declination_rad: Some(scenario.env.declination_told_rad),
        ..PipelineConfig::default()
    };
    let mut p = CompassPipeline::new(config, model).expect("config");
    let mut sim = Simulator::new(scenario);
    let mut time = TimeBase::default();
    let mut believed = None;
    let mut ticks = Vec::new();
    while let Some(st) = sim.step(believed) {
        let tick = tick_from_row::<N>(&st.row, time.time_us(st.row.t_s));
        if st.row.t_s < 60.0 {
            believed = p.step(&tick).heading_rad.ok();
        } else {
            ticks.push(tick);
            if ticks.len() > 400 {
                break;
            }
        }
    }
    (p, ticks)
}

fn assert_finite(out: &Output, what: &str) {
    assert!(out.field_g.is_finite(), "{what}: field {:?}", out.field_g);
    assert!(
        out.hard_iron_g.is_finite(),
        "{what}: hard iron {:?}",
        out.hard_iron_g
    );
    assert!(
        out.yaw_bias_rad.is_finite(),
        "{what}: yaw bias {}",
        out.yaw_bias_rad
    );
    if let Ok(h) = out.heading_rad {
        assert!(
            h.is_finite() && h > -core::f32::consts::PI && h <= core::f32::consts::PI,
            "{what}: heading {h}"
        );
    }
}

/// The bad tick is rejected whole with `expected`, and leaves no trace at all.
fn assert_rejected(bad: impl Fn(&mut Tick<N>), expected: TickError, what: &str) {
    let (mut p, ticks) = warm();
    let mut t = ticks[0];
    bad(&mut t);
    let mut control = p.clone();
    let before = p.calibration();
    let out = p.step(&t);
    assert_finite(&out, what);
    assert_eq!(
        out.heading_rad,
        Err(NoHeading::Rejected(expected)),
        "{what}"
    );
    assert!(out.status.contains(Status::REJECTED), "{what}");
    assert_eq!(p.calibration(), before, "{what}: calibration changed");
    // The next good tick gives exactly what it gives without the bad one.
    let next = ticks[1];
    assert_eq!(
        p.step(&next),
        control.step(&next),
        "{what}: state disturbed"
    );
}

/// A bad optional input is dropped: the tick behaves as if it were absent.
fn assert_dropped(bad: impl Fn(&mut Tick<N>), absent: impl Fn(&mut Tick<N>), what: &str) {
    let (mut p, ticks) = warm();
    // Find a tick that carries GNSS so that the GNSS cases mean something.
    let i = ticks
        .iter()
        .position(|t| t.gnss.is_some())
        .expect("a GNSS tick");
    for t in &ticks[..i] {
        p.step(t);
    }
    let mut control = p.clone();
    let (mut t_bad, mut t_absent) = (ticks[i], ticks[i]);
    bad(&mut t_bad);
    absent(&mut t_absent);
    let out = p.step(&t_bad);
    let expected = control.step(&t_absent);
    assert_finite(&out, what);
    assert!(
        out.status.contains(Status::INPUT_DROPPED),
        "{what}: not flagged"
    );
    assert_eq!(out.heading_rad, expected.heading_rad, "{what}");
    assert_eq!(p.calibration(), control.calibration(), "{what}");
    let next = ticks[i + 1];
    assert_eq!(p.step(&next), control.step(&next), "{what}: state differs");
}

#[test]
fn non_finite_field_is_rejected() {
    for (k, v) in [(0, f32::NAN), (1, f32::INFINITY), (2, f32::NEG_INFINITY)] {
        assert_rejected(
            |t| match k {
                0 => t.field_g.as_mut().unwrap().x = v,
                1 => t.field_g.as_mut().unwrap().y = v,
                _ => t.field_g.as_mut().unwrap().z = v,
            },
            TickError::NonFiniteField,
            "non-finite field",
        );
    }
}

#[test]
fn zero_and_absurd_fields_are_rejected() {
    assert_rejected(
        |t| t.field_g = Some(Vec3::ZERO),
        TickError::FieldOutOfRange,
        "zero field",
    );
    assert_rejected(
        |t| t.field_g = Some(Vec3::new(1e30, 0.0, 0.0)),
        TickError::FieldOutOfRange,
        "1e30 G",
    );
    assert_rejected(
        |t| t.field_g.as_mut().unwrap().z = 9.0,
        TickError::FieldOutOfRange,
        "9 G",
    );
}

#[test]
fn time_that_repeats_or_goes_backwards_is_rejected() {
    let (mut p, ticks) = warm();
    let last = ticks[0];
    p.step(&last);
    for (dt, what) in [
        (0i64, "repeated"),
        (-1, "1 us backwards"),
        (-10_000_000, "10 s backwards"),
    ] {
        let mut control = p.clone();
        let before = p.calibration();
        let mut t = ticks[1];
        t.time_us = (last.time_us as i64 + dt).max(0) as u64;
        let out = p.step(&t);
        assert_finite(&out, what);
        assert_eq!(
            out.heading_rad,
            Err(NoHeading::Rejected(TickError::TimeNotIncreasing)),
            "{what}"
        );
        assert_eq!(p.calibration(), before, "{what}");
        assert_eq!(
            p.step(&ticks[2]),
            control.step(&ticks[2]),
            "{what}: state disturbed"
        );
    }
}

#[test]
fn bad_attitude_is_rejected() {
    let nf = TickError::Attitude(AttitudeError::NonFinite);
    assert_rejected(
        |t| {
            t.attitude = Attitude::Euler {
                roll: f32::NAN,
                pitch: 0.0,
            }
        },
        nf,
        "NaN roll",
    );
    assert_rejected(
        |t| {
            t.attitude = Attitude::Euler {
                roll: 0.0,
                pitch: f32::INFINITY,
            }
        },
        nf,
        "Inf pitch",
    );
    assert_rejected(
        |t| {
            t.attitude = Attitude::Euler {
                roll: 0.0,
                pitch: 2.0,
            }
        },
        TickError::Attitude(AttitudeError::OutOfRange),
        "pitch beyond 90 deg",
    );
    assert_rejected(
        |t| {
            t.attitude = Attitude::Euler {
                roll: 7.0,
                pitch: 0.0,
            }
        },
        TickError::Attitude(AttitudeError::OutOfRange),
        "roll beyond a turn",
    );
    assert_rejected(
        |t| t.attitude = Attitude::Quaternion([0.0; 4]),
        TickError::Attitude(AttitudeError::NotUnit),
        "zero quaternion",
    );
    assert_rejected(
        |t| t.attitude = Attitude::Quaternion([f32::NAN, 0.0, 0.0, 1.0]),
        nf,
        "NaN quaternion",
    );
    assert_rejected(
        |t| t.attitude = Attitude::Down(Vec3::ZERO),
        TickError::Attitude(AttitudeError::NotUnit),
        "zero down vector",
    );
}

#[test]
fn non_finite_motor_command_is_rejected() {
    for (i, v) in [
        (0usize, f32::NAN),
        (5, f32::INFINITY),
        (2, f32::NEG_INFINITY),
    ] {
        let (p, ticks) = warm();
        let mut t = ticks[0];
        t.motors[i] = v;
        let mut p2 = p.clone();
        let out = p2.step(&t);
        assert_finite(&out, "motor");
        assert!(
            matches!(
                out.heading_rad,
                Err(NoHeading::Rejected(TickError::Motor(_)))
            ),
            "motor {i} = {v}: {:?}",
            out.heading_rad
        );
        assert_eq!(p2.calibration(), p.calibration());
    }
}

#[test]
fn motor_command_out_of_range_is_clamped_and_flagged() {
    let (mut p, ticks) = warm();
    let mut control = p.clone();
    let (mut high, mut one) = (ticks[0], ticks[0]);
    high.motors[1] = 1.7;
    one.motors[1] = 1.0;
    let out = p.step(&high);
    let expected = control.step(&one);
    assert_finite(&out, "high command");
    assert!(out.status.contains(Status::MOTOR_CLAMPED));
    assert!(!expected.status.contains(Status::MOTOR_CLAMPED));
    assert_eq!(out.heading_rad, expected.heading_rad, "1.7 must act as 1.0");

    let (mut p, ticks) = warm();
    let mut t = ticks[0];
    t.motors[3] = -0.4;
    let out = p.step(&t);
    assert_finite(&out, "negative command");
    assert!(out.status.contains(Status::MOTOR_CLAMPED));
    assert!(out.heading_rad.is_ok());
}

#[test]
fn non_finite_optional_inputs_are_dropped() {
    let nan_gnss = GnssVelocity {
        north_m_s: f32::NAN,
        east_m_s: 1.0,
        down_m_s: None,
        speed_accuracy_m_s: None,
    };
    assert_dropped(|t| t.gnss = Some(nan_gnss), |t| t.gnss = None, "NaN GNSS");
    assert_dropped(
        |t| {
            t.gnss = t.gnss.map(|g| GnssVelocity {
                speed_accuracy_m_s: Some(f32::INFINITY),
                ..g
            })
        },
        |t| t.gnss = None,
        "Inf speed accuracy",
    );
    assert_dropped(
        |t| t.gyro_rad_s = Some(Vec3::new(f32::NAN, 0.0, 0.0)),
        |t| t.gyro_rad_s = None,
        "NaN gyro",
    );
    assert_dropped(
        |t| t.accel_m_s2 = Some(Vec3::new(0.0, f32::INFINITY, -9.8)),
        |t| t.accel_m_s2 = None,
        "Inf accelerometer",
    );
    assert_dropped(
        |t| t.supply_v = Some(f32::NAN),
        |t| t.supply_v = None,
        "NaN voltage",
    );
}

#[test]
fn a_spike_is_rejected_and_learns_nothing() {
    let (mut p, ticks) = warm();
    let before = p.calibration();
    let mut t = ticks[0];
    *t.field_g.as_mut().unwrap() += Vec3::new(5.0, 0.0, 0.0);
    let out = p.step(&t);
    assert_finite(&out, "spike");
    assert!(out.status.contains(Status::SPIKE), "{:?}", out.status);
    assert_eq!(out.heading_rad, Err(NoHeading::Spike));
    let after = p.calibration();
    let field = before.field_strength_g.expect("learned field strength");
    let moved = (after.hard_iron_g - before.hard_iron_g).norm();
    assert!(
        moved < 0.001 * field,
        "hard iron moved {moved} G on a spike"
    );
    assert_eq!(after.yaw_bias_rad, before.yaw_bias_rad);
}

#[test]
fn a_long_gap_is_flagged_and_harmless() {
    // Beyond `max_time_jump_s` (1 s) a gap is taken as one only once a few
    // ticks agree on it: the first are rejected as a jump, then the clock
    // moves on, flagged as a gap.
    let (mut p, ticks) = warm();
    let before = p.calibration();
    let resync = usize::from(multirotor_compass::experts::clock::RESYNC_TICKS);
    let mut out = p.step(&ticks[0]);
    for (i, t) in ticks[1..=resync].iter().enumerate() {
        let mut t = *t;
        t.time_us += 10_000_000;
        out = p.step(&t);
        assert_finite(&out, "10 s gap");
        if i + 1 < resync {
            assert_eq!(
                out.heading_rad,
                Err(NoHeading::Rejected(TickError::TimeJump))
            );
        }
    }
    assert!(out.status.contains(Status::TIME_GAP));
    assert!(out.heading_rad.is_ok(), "{:?}", out.heading_rad);
    let after = p.calibration();
    let field = before.field_strength_g.expect("learned field strength");
    assert!((after.hard_iron_g - before.hard_iron_g).norm() < 0.005 * field);
    assert!((after.yaw_bias_rad - before.yaw_bias_rad).abs() < 0.2f32.to_radians());
}

#[test]
fn a_gnss_outlier_moves_the_bias_less_than_a_fifth_of_a_degree() {
    let (mut p, ticks) = warm();
    let i = ticks
        .iter()
        .position(|t| t.gnss.is_some())
        .expect("a GNSS tick");
    for t in &ticks[..i] {
        p.step(t);
    }
    let before = p.calibration().yaw_bias_rad;
    let mut t = ticks[i];
    t.gnss = t.gnss.map(|g| GnssVelocity {
        north_m_s: g.north_m_s + 20.0,
        ..g
    });
    let out = p.step(&t);
    assert_finite(&out, "GNSS outlier");
    for t in &ticks[i + 1..] {
        assert_finite(&p.step(t), "after the outlier");
    }
    // The flight itself may teach the estimator a little in these ticks;
    // compare with the same ticks without the outlier.
    let (mut q, _) = warm();
    for t in &ticks {
        q.step(t);
    }
    let with = p.calibration().yaw_bias_rad;
    let without = q.calibration().yaw_bias_rad;
    assert!(
        (with - without).abs() < 0.2f32.to_radians(),
        "outlier moved the bias by {:.3} deg (from {:.3})",
        (with - without).to_degrees(),
        before.to_degrees()
    );
}

#[test]
fn an_aged_sample_with_an_absurd_gyro_rate_is_not_turned_by_it() {
    // A finite but absurd rate (3e22 rad/s) on the tick of a sample 2 ms
    // old: turned by it, the sample became 1e21 G, and the learned
    // inclination NaN. It is used as measured instead.
    let (mut p, ticks) = warm();
    for (i, t) in ticks.iter().enumerate() {
        let mut t = *t;
        if i % 7 == 3 && t.field_g.is_some() {
            t = t
                .with_field_age_us(2000)
                .with_gyro(Vec3::new(3e22, -3e22, 3e22));
        }
        let out = p.step(&t);
        assert_finite(&out, "absurd gyro on an aged sample");
        // The field as measured, not turned to 1e21 G.
        assert!(out.field_g.norm() < 8.0, "tick {i}: {:?}", out.field_g);
    }
    let cal = p.calibration();
    assert!(cal.hard_iron_g.is_finite(), "{:?}", cal.hard_iron_g);
    assert!(
        cal.inclination_rad.is_none_or(f32::is_finite),
        "{:?}",
        cal.inclination_rad
    );
}

#[test]
fn one_far_future_time_costs_one_tick() {
    // A glitched time stamp a million years ahead (a trace's 1e30 s maps to
    // u64::MAX): rejected, and the next tick on the old base is accepted as
    // if it had never come.
    for glitch in [u64::MAX, ticksish_ahead(2_000_000)] {
        let (mut p, ticks) = warm();
        p.step(&ticks[0]);
        let mut control = p.clone();
        let before = p.calibration();
        let mut t = ticks[1];
        t.time_us = glitch;
        let out = p.step(&t);
        assert_finite(&out, "far future");
        assert_eq!(
            out.heading_rad,
            Err(NoHeading::Rejected(TickError::TimeJump))
        );
        assert_eq!(p.calibration(), before);
        for t in &ticks[2..40] {
            assert_eq!(p.step(t), control.step(t), "state disturbed");
        }
    }
}

/// A time stamp 2 s after warm-up's last tick, in µs.
fn ticksish_ahead(us: u64) -> u64 {
    let (_, ticks) = warm();
    ticks[0].time_us + us
}

/// The pipeline on `ticks` with every time stamp from `from` on moved by
/// `shift` µs (wrapping), against a control that sees the times unmoved:
/// the ticks without a heading after the move, and the largest heading
/// difference from the control 1 s after it.
fn shifted(shift: u64, from: usize) -> (usize, f32) {
    let (mut p, ticks) = warm();
    let mut control = p.clone();
    let mut before = p.calibration();
    let mut lost = 0;
    let mut worst: f32 = 0.0;
    let t0 = ticks[from].time_us;
    for (i, t) in ticks.iter().enumerate() {
        let good = control.step(t);
        let mut moved = *t;
        if i >= from {
            moved.time_us = t.time_us.wrapping_add(shift);
        }
        if i == from {
            before = p.calibration();
        }
        let out = p.step(&moved);
        assert_finite(&out, "new time base");
        if i == from + usize::from(multirotor_compass::experts::clock::RESYNC_TICKS) {
            // Nothing learned is lost (the resync tick may finish a solve).
            let cal = p.calibration();
            let field = before.field_strength_g.expect("learned field strength");
            assert!((cal.hard_iron_g - before.hard_iron_g).norm() < 1e-3 * field);
            assert!((cal.yaw_bias_rad - before.yaw_bias_rad).abs() < 0.2f32.to_radians());
        }
        if i >= from && out.heading_rad.is_err() {
            lost += 1;
        }
        if t.time_us >= t0 + 1_000_000
            && let (Ok(a), Ok(b)) = (out.heading_rad, good.heading_rad)
        {
            worst = worst.max(multirotor_compass::experts::frame::wrap_pi(a - b).abs());
        }
    }
    (lost, worst.to_degrees())
}

#[test]
fn a_counter_wrap_and_a_driver_restart_cost_a_few_ticks() {
    // A u32 microsecond counter wrapping (time back to near zero), a driver
    // restarting its clock, a stall of 30 s: each new time base is taken
    // after RESYNC_TICKS ticks, and the heading goes on as the control's.
    let (_, ticks) = warm();
    let t = ticks[100].time_us;
    for (shift, what) in [
        ((1u64 << 32).wrapping_sub(t) + 7, "u32 wrap"),
        (0u64.wrapping_sub(t - 1_000), "driver restart"),
        (30_000_000, "30 s stall"),
    ] {
        let (lost, worst) = shifted(shift, 100);
        println!("{what}: {lost} ticks without a heading, then within {worst:.3} deg");
        assert!(
            lost <= usize::from(multirotor_compass::experts::clock::RESYNC_TICKS) + 1,
            "{what}: {lost} ticks lost"
        );
        assert!(worst < 1.0, "{what}: {worst} deg from the control");
    }
}
