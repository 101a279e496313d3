//! The GNSS yaw ([`multirotor_compass::experts::gnss_yaw`]) in the pipeline, on the
//! simulator: from any heading, in hover, through a velocity glitch, on the
//! hostile flights, and the compass check on the standard ones.
//!
//! The estimator never sees the compass, so "any initial yaw error" is any
//! true heading. Measured (`cargo test --release --test gnss_yaw --
//! --nocapture`), the bounds beside each being those with some margin:
//!
//! - twelve true headings 30 deg apart, the standard flight: within 5 deg
//!   2.7 s after the first horizontal acceleration (the opening's roll and
//!   pitch manoeuvres at 38.8 s) and for the 60 s after, at most 5.3 deg
//!   off to the end of the flight, a GNSS yaw on every row from then;
//! - hover (120 s) and level yaw turns alone: no GNSS yaw on any row;
//! - one 10 m/s velocity glitch, then two in a row: all three rejected,
//!   the yaw within 0.014 deg of the flight without them;
//! - the ten hostile flights: trustworthy from 41-44 s, on every row
//!   after, 1.7-4.4 deg RMS, at most 10.9 deg off;
//! - the compass check: never raised on the standard flights started from
//!   their calibration; raised 3.0 s after the compass turns by 40 deg.

mod common;

use multirotor_compass::host::evaluate::fit_motor_model;
use multirotor_compass::host::replay::{TimeBase, tick_from_row};
use multirotor_compass::host::sim::{Scenario, Script, SimTick, Simulator, mul, mul_t, rot};
use multirotor_compass::{Calibration, MotorModel};
use multirotor_compass::{CompassPipeline, Output, PipelineConfig, Status, Tick};

const N: usize = 6;
/// Once first trustworthy, the share of rows with a GNSS yaw (all, measured).
const COVERAGE: f64 = 0.95;
/// The hostile flights' GNSS yaw error once trustworthy, deg (4.4 RMS and
/// 10.9 worst measured).
const HOSTILE_RMS_DEG: f64 = 5.0;
const HOSTILE_WORST_DEG: f64 = 13.0;

/// One tick of a flight: time, true yaw, what the pipeline gave.
struct Row {
    t_s: f64,
    truth_rad: f64,
    out: Output,
    /// The largest GNSS velocity change over the last second, m/s.
    accel_m_s2: f64,
}

/// Flies `s` (closed loop when it says so) from `cal`; `inject` may alter
/// each tick (given the simulator's); also the pipeline at the end.
fn fly_from(
    s: &Scenario,
    cal: &Calibration<N>,
    mut inject: impl FnMut(&SimTick, &mut Tick<N>),
) -> (Vec<Row>, CompassPipeline<N>) {
    let config = PipelineConfig {
        declination_rad: Some(s.env.declination_told_rad),
        ..PipelineConfig::default()
    };
    let mut p = CompassPipeline::<N>::with_calibration(config, cal).expect("default config");
    let mut sim = Simulator::new(s.clone());
    let mut time = TimeBase::default();
    let mut believed = None;
    let mut rows = Vec::new();
    // GNSS velocities of the last second.
    let mut recent: std::collections::VecDeque<(f64, [f32; 3])> = Default::default();
    let mut accel = 0.0;
    while let Some(st) = sim.step(believed) {
        let row = &st.row;
        let mut tick = tick_from_row::<N>(row, time.time_us(row.t_s));
        inject(&st, &mut tick);
        let out = p.step(&tick);
        believed = out.heading_rad.ok();
        if let (true, Some(v)) = (row.gnss, row.vel_ned_m_s) {
            while recent.front().is_some_and(|(t0, _)| row.t_s - t0 > 1.0) {
                recent.pop_front();
            }
            accel = recent
                .iter()
                .map(|(_, v0)| f64::from((v[0] - v0[0]).hypot(v[1] - v0[1])))
                .fold(0.0, f64::max);
            recent.push_back((row.t_s, v));
        }
        rows.push(Row {
            t_s: row.t_s,
            truth_rad: f64::from(st.truth.yaw_rad),
            out,
            accel_m_s2: accel,
        });
    }
    (rows, p)
}

/// [`fly_from`] cold, with no motor model.
fn fly(s: &Scenario, inject: impl FnMut(&SimTick, &mut Tick<N>)) -> (Vec<Row>, CompassPipeline<N>) {
    let cal = Calibration {
        motor: MotorModel::zero(),
        ..Calibration::empty()
    };
    fly_from(s, &cal, inject)
}

/// What a vehicle with a good saved calibration starts from: its fitted
/// motor model, the true hard iron and heading bias.
fn warm(s: &Scenario) -> Calibration<N> {
    let fit = fit_motor_model::<N>(&s.vehicle, s.seed ^ 0xF17).expect("motor fit");
    Calibration {
        motor: fit.model,
        hard_iron_g: s.vehicle.hard_iron_g,
        yaw_bias_rad: s.env.heading_bias_rad(),
        ..Calibration::empty()
    }
}

fn err_deg(row: &Row) -> Option<f64> {
    row.out
        .gnss_yaw_rad
        .map(|g| common::angle_err(f64::from(g), row.truth_rad).to_degrees())
}

/// The first time the GNSS velocity changes by more than 1 m/s within
/// a second: the first horizontal acceleration.
fn first_push(rows: &[Row]) -> f64 {
    rows.iter()
        .find(|r| r.accel_m_s2 > 1.0)
        .map(|r| r.t_s)
        .expect("the flight accelerates")
}

/// After the first push: when the GNSS yaw is first within 5 deg and stays
/// within 5 deg whenever given for [`HOLD_S`] after, the worst error from
/// then to the end of the flight, and the share of rows with one.
struct Convergence {
    push_s: f64,
    settled_s: f64,
    worst_after_deg: f64,
    coverage: f64,
}

/// How long the GNSS yaw must stay within 5 deg to count as there, s.
const HOLD_S: f64 = 60.0;
/// Within 5 deg this long after the first push, s (2.7 s measured).
const SETTLE_S: f64 = 5.0;
/// The worst error from then to the end of the flight, deg (5.3 measured:
/// the long hovers at the end carry the yaw on the gyro alone).
const WORST_AFTER_DEG: f64 = 7.0;

fn convergence(rows: &[Row]) -> Convergence {
    let push_s = first_push(rows);
    let within = |from: usize| {
        let t0 = rows[from].t_s;
        rows[from..]
            .iter()
            .take_while(|r| r.t_s <= t0 + HOLD_S)
            .all(|r| err_deg(r).is_none_or(|e| e.abs() <= 5.0))
    };
    let settled = (0..rows.len())
        .find(|&i| rows[i].t_s >= push_s && err_deg(&rows[i]).is_some() && within(i))
        .map_or(f64::INFINITY, |i| rows[i].t_s);
    let after: Vec<&Row> = rows.iter().filter(|r| r.t_s >= settled).collect();
    let worst = after
        .iter()
        .filter_map(|r| err_deg(r))
        .map(f64::abs)
        .fold(0.0, f64::max);
    let given = after
        .iter()
        .filter(|r| r.out.gnss_yaw_rad.is_some())
        .count();
    Convergence {
        push_s,
        settled_s: settled,
        worst_after_deg: worst,
        coverage: given as f64 / after.len().max(1) as f64,
    }
}

#[test]
fn from_any_heading_within_5_deg_soon_after_the_first_push() {
    let mut worst_delay = 0.0f64;
    for k in 0..12 {
        let mut s = Scenario::standard(k);
        s.initial_yaw_rad = (f64::from(k as u8) * 30.0 - 180.0 + 7.0).to_radians();
        let (rows, _) = fly(&s, |_, _| {});
        let c = convergence(&rows);
        let delay = c.settled_s - c.push_s;
        worst_delay = worst_delay.max(delay);
        println!(
            "true heading {:5.0} deg: first push at {:.1} s, within 5 deg (for {HOLD_S} s) {:.1} s later, worst from then {:.2} deg, coverage {:.0} %",
            s.initial_yaw_rad.to_degrees(),
            c.push_s,
            delay,
            c.worst_after_deg,
            100.0 * c.coverage
        );
        assert!(delay <= SETTLE_S, "heading {k}: {delay:.1} s");
        assert!(
            c.worst_after_deg <= WORST_AFTER_DEG,
            "heading {k}: {:.2} deg",
            c.worst_after_deg
        );
        assert!(c.coverage >= 0.9, "heading {k}: {:.2}", c.coverage);
    }
    println!("worst delay {worst_delay:.1} s");
}

#[test]
fn hover_gives_no_gnss_yaw() {
    for seed in 0..4 {
        for script in [Script::Hover { duration_s: 120.0 }, Script::YawOnly] {
            let s = Scenario::standard(seed).with_script(script.clone());
            let (rows, p) = fly(&s, |_, _| {});
            let given = rows.iter().filter(|r| r.out.gnss_yaw_rad.is_some()).count();
            let d = p.diagnostics().gnss_yaw;
            println!(
                "seed {seed} {script:?}: {given} rows with a GNSS yaw, {} samples fused",
                d.fused
            );
            assert!(d.fused > 300, "the bank ran: {d:?}");
            assert_eq!(given, 0, "seed {seed} {script:?}");
        }
    }
}

#[test]
fn a_velocity_glitch_is_rejected_and_not_followed() {
    let s = Scenario::standard(5);
    let (clean, clean_p) = fly(&s, |_, _| {});
    // The GNSS samples that get the glitch: the first after 100 s alone,
    // then the pair in the second from 110 s (5 Hz).
    let mut hit = Vec::new();
    let (glitched, glitched_p) = fly(&s, |st, tick| {
        let t = st.row.t_s;
        if let Some(g) = tick.gnss.as_mut() {
            let first = hit.is_empty() && t > 100.0;
            let pair = (110.0..111.0).contains(&t) && hit.len() < 3;
            if first || pair {
                g.north_m_s += 10.0;
                hit.push(t);
            }
        }
    });
    let rejected =
        glitched_p.diagnostics().gnss_yaw.rejected - clean_p.diagnostics().gnss_yaw.rejected;
    let worst = clean
        .iter()
        .zip(&glitched)
        .filter(|(a, _)| a.t_s > 95.0)
        .map(|(a, b)| match (a.out.gnss_yaw_rad, b.out.gnss_yaw_rad) {
            (Some(x), Some(y)) => common::angle_err(f64::from(x), f64::from(y))
                .to_degrees()
                .abs(),
            (None, None) => 0.0,
            _ => 180.0,
        })
        .fold(0.0, f64::max);
    println!("glitched samples rejected: {rejected}; the GNSS yaw moved by at most {worst:.3} deg");
    assert_eq!(rejected, 3);
    assert!(worst < 0.3, "{worst} deg");
}

#[test]
fn hostile_flights_once_trustworthy() {
    let mut scores = Vec::new();
    for seed in 0..10 {
        let s = Scenario::hostile(seed);
        let (rows, _) = fly(&s, |_, _| {});
        let first = rows
            .iter()
            .position(|r| r.out.gnss_yaw_rad.is_some())
            .unwrap_or_else(|| panic!("seed {seed}: never trustworthy"));
        let after = &rows[first..];
        let errs: Vec<f64> = after.iter().filter_map(err_deg).collect();
        let coverage = errs.len() as f64 / after.len() as f64;
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        let worst = errs.iter().map(|e| e.abs()).fold(0.0, f64::max);
        println!(
            "hostile seed {seed} (compass {:.0} Hz, GNSS {} Hz {:.2} s late): trustworthy from {:.0} s, coverage {:.0} %, RMS {rms:.2} deg, worst {worst:.1} deg",
            s.sensors.mag_rate_hz.unwrap_or(0.0),
            s.sensors.gnss_rate_hz,
            s.sensors.gnss_latency_s,
            rows[first].t_s,
            100.0 * coverage
        );
        scores.push((seed, coverage, rms, worst));
    }
    for (seed, coverage, rms, worst) in scores {
        assert!(coverage >= COVERAGE, "seed {seed}: coverage {coverage:.2}");
        assert!(rms <= HOSTILE_RMS_DEG, "seed {seed}: RMS {rms:.2} deg");
        assert!(
            worst <= HOSTILE_WORST_DEG,
            "seed {seed}: worst {worst:.1} deg"
        );
    }
}

#[test]
fn the_compass_check_stays_down_on_the_standard_flights() {
    // Started from a good calibration, the pipeline's heading is right all
    // flight: the check must never raise. Started cold, it raises while the
    // heading bias is not learned yet (10-35 deg, the stage's first pushes
    // come after the GNSS yaw is trustworthy): printed, not a fault.
    for seed in 0..6 {
        let s = Scenario::standard(seed);
        for (start, cal) in [
            ("warm", warm(&s)),
            (
                "cold",
                Calibration {
                    motor: warm(&s).motor,
                    ..Calibration::empty()
                },
            ),
        ] {
            let (rows, _) = fly_from(&s, &cal, |_, _| {});
            let raised: Vec<&Row> = rows
                .iter()
                .filter(|r| r.out.status.contains(Status::COMPASS_INCONSISTENT))
                .collect();
            let judged = rows
                .iter()
                .filter(|r| r.out.gnss_yaw_rad.is_some() && r.out.heading_rad.is_ok())
                .count();
            let heading_err = |r: &Row| {
                r.out.heading_rad.map_or(f64::NAN, |h| {
                    common::angle_err(f64::from(h), r.truth_rad)
                        .to_degrees()
                        .abs()
                })
            };
            let smallest = raised
                .iter()
                .map(|r| heading_err(r))
                .fold(f64::INFINITY, f64::min);
            println!(
                "standard seed {seed} {start}: raised on {} rows ({:.0}-{:.0} s; the heading then at least {smallest:.1} deg off), {judged} rows judged",
                raised.len(),
                raised.first().map_or(f64::NAN, |r| r.t_s),
                raised.last().map_or(f64::NAN, |r| r.t_s),
            );
            assert!(
                judged > 10_000,
                "seed {seed}: the check had little to judge"
            );
            if start == "warm" {
                assert!(
                    raised.is_empty(),
                    "seed {seed}: raised at {:.1} s",
                    raised[0].t_s
                );
            }
        }
    }
}

/// `b` with the Earth's part `e` of it (body frame) replaced by `e` turned
/// by `a` about the vertical: a navigation-frame disturbance that turns
/// the magnetic heading by `a`, roll, pitch and yaw as the simulator has them.
fn turned(b: &mut multirotor_compass::Vec3, st: &SimTick, a: f64) {
    let r = rot(
        f64::from(st.row.roll_rad),
        f64::from(st.row.pitch_rad),
        f64::from(st.truth.yaw_rad),
    );
    let e = st.truth.earth_body_g;
    let e = [f64::from(e.x), f64::from(e.y), f64::from(e.z)];
    let n = mul(&r, e);
    let (sa, ca) = a.sin_cos();
    let n2 = [ca * n[0] - sa * n[1], sa * n[0] + ca * n[1], n[2]];
    let e2 = mul_t(&r, n2);
    b.x += (e2[0] - e[0]) as f32;
    b.y += (e2[1] - e[1]) as f32;
    b.z += (e2[2] - e[2]) as f32;
}

#[test]
fn the_compass_check_catches_a_compass_turned_by_40_deg_for_30_s() {
    // The standard flight, warm, whose compass reads 40 deg off from 100 to
    // 130 s (steel nearby, a structure): raised within the configured 3 s
    // and a few of the yaw's samples. The heading-bias stage, which nothing
    // freezes on the flag yet, learns part of the 40 deg meanwhile (17-28
    // deg on seed 0) and leaves the heading that far off the other way once
    // the compass is right again: the flag stays up while it is, and is
    // never up while the heading is right.
    for seed in 0..3 {
        let s = Scenario::standard(seed);
        let (rows, _) = fly_from(&s, &warm(&s), |st, tick| {
            if (100.0..130.0).contains(&st.row.t_s)
                && let Some(b) = tick.field_g.as_mut()
            {
                turned(b, st, 40f64.to_radians());
            }
        });
        let raised: Vec<&Row> = rows
            .iter()
            .filter(|r| r.out.status.contains(Status::COMPASS_INCONSISTENT))
            .collect();
        let heading_err = |r: &Row| {
            r.out.heading_rad.map_or(f64::NAN, |h| {
                common::angle_err(f64::from(h), r.truth_rad)
                    .to_degrees()
                    .abs()
            })
        };
        let first = raised.first().map(|r| r.t_s).expect("raised");
        let right = raised.iter().filter(|r| heading_err(r) < 8.0).count();
        let gnss_worst = rows
            .iter()
            .filter(|r| r.t_s >= 100.0)
            .filter_map(err_deg)
            .map(f64::abs)
            .fold(0.0, f64::max);
        println!(
            "seed {seed}: compass turned 100-130 s, flag raised at {first:.1} s, on {} rows, {right} of them with the heading within 8 deg; GNSS yaw within {gnss_worst:.1} deg",
            raised.len()
        );
        // The step is first held out by the gyro gate for up to
        // `gyro_hold_max_s` (the heading carried by the gyro, and right);
        // the flag is raised within 3 s and a few samples of the heading
        // going wrong.
        let hold = f64::from(PipelineConfig::DEFAULT.disturbance.gyro_hold_max_s);
        assert!(
            (103.0..106.0 + hold).contains(&first),
            "seed {seed}: raised at {first} s"
        );
        assert!(
            right * 50 <= raised.len(),
            "seed {seed}: {right} rows raised with a right heading"
        );
        assert!(gnss_worst <= 5.0, "seed {seed}: {gnss_worst:.1} deg");
    }
}
