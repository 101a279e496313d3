//! The hard-iron estimator against the simulator.
//!
//! Motor interference is compensated as a fitted model would leave it: 95 % of
//! the true motor field is removed, the other 5 % stays in the samples. Errors
//! are `|s_applied - s| / |B'|`. Run with `--nocapture` to see the figures.

use multirotor_compass::Vec3;
use multirotor_compass::experts::frame::Tilt;
use multirotor_compass::experts::hard_iron::{HardIronConfig, HardIronEstimator, HardIronUpdate};
use multirotor_compass::host::sim::{Scenario, Script, SimTick, Simulator};

const MOTOR_COMPENSATION: f32 = 0.95;

struct Point {
    t_s: f64,
    err_g: Vec3,
    field_g: f32,
}

impl Point {
    fn rel(&self) -> f32 {
        self.err_g.norm() / self.field_g
    }
}

fn sample(tick: &SimTick) -> Vec3 {
    tick.row.mag_g.expect("compass sample") - tick.truth.motor_g * MOTOR_COMPENSATION
}

/// The motor term of the pipeline's default shape: the mean squared command.
fn motor_term(tick: &SimTick) -> f32 {
    let u = &tick.row.motors;
    u.iter().map(|c| c * c).sum::<f32>() / u.len().max(1) as f32
}

fn down(tick: &SimTick) -> Vec3 {
    Tilt::from_euler(tick.row.roll_rad, tick.row.pitch_rad)
        .expect("simulated attitude")
        .down()
}

/// Flies `scenario` open loop through `est`, with the true inclination as
/// the model's when `model` (1-sigma 0.3 deg), transforming each sample with
/// `tamper`.
fn fly_with(
    scenario: Scenario,
    est: &mut HardIronEstimator,
    model: bool,
    mut tamper: impl FnMut(usize, Vec3) -> Vec3,
    mut seen: impl FnMut(usize, HardIronUpdate),
) -> Vec<Point> {
    if model {
        est.set_inclination(Some((scenario.env.inclination_rad, 0.005)));
    }
    let mut sim = Simulator::new(scenario);
    let mut out = Vec::new();
    let mut last_t: Option<f64> = None;
    let mut i = 0;
    while let Some(tick) = sim.step(None) {
        // Ticks without a compass sample (a slow compass) have nothing to
        // learn from.
        if tick.row.mag_g.is_none() {
            continue;
        }
        let b = tamper(i, sample(&tick));
        if let Some(t0) = last_t {
            seen(
                i,
                est.update(
                    b,
                    motor_term(&tick),
                    down(&tick),
                    tick.row.gyro_rad_s,
                    (tick.row.t_s - t0) as f32,
                    true,
                ),
            );
            // As the pipeline does: the solve spread over the next samples.
            est.advance();
        }
        last_t = Some(tick.row.t_s);
        out.push(Point {
            t_s: tick.row.t_s,
            err_g: est.offset_g() - tick.truth.hard_iron_g,
            field_g: tick.truth.earth_body_g.norm(),
        });
        i += 1;
    }
    out
}

fn fly(scenario: Scenario, model: bool) -> (HardIronEstimator, Vec<Point>) {
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let run = fly_with(scenario, &mut est, model, |_, b| b, |_, _| {});
    (est, run)
}

fn rel_at(run: &[Point], t_s: f64) -> f32 {
    run.iter()
        .find(|p| p.t_s >= t_s)
        .or(run.last())
        .map_or(f32::INFINITY, Point::rel)
}

fn stats(mut v: Vec<f32>) -> (f32, f32, f32) {
    v.sort_by(f32::total_cmp);
    (v[0], v[v.len() / 2], v[v.len() - 1])
}

#[test]
fn random_vehicles_converge_with_and_without_the_model() {
    for model in [false, true] {
        let mut at60 = Vec::new();
        let mut at120 = Vec::new();
        let mut end = Vec::new();
        let mut honest = true;
        let mut converged = true;
        for seed in 0..10 {
            let (est, run) = fly(Scenario::standard(seed), model);
            at60.push(rel_at(&run, 60.0));
            at120.push(rel_at(&run, 120.0));
            end.push(rel_at(&run, f64::INFINITY));
            converged &= est.is_converged();
            // The covariance is honest: the error is within three of its sigmas.
            let p = run.last().unwrap();
            let s = est.status().sigma_g;
            for (err, sig) in [(p.err_g.x, s.x), (p.err_g.y, s.y), (p.err_g.z, s.z)] {
                honest &= err.abs() <= 3.0 * sig + 0.002 * p.field_g;
            }
        }
        let (at60, end) = (stats(at60), stats(end));
        println!("standard, model {model}: error at 60 s (of |B|) min/median/max {at60:?}");
        println!("standard, model {model}: error at the end (of |B|) {end:?}");
        // Nothing is applied until it stands two of its sigmas clear
        // (HardIronConfig::apply_sigmas): the price on this kind simulator
        // is a slower start (the old estimator, which trusted every block,
        // was within 4 % at 60 s), the gain is on the recorded flights.
        let bound60 = 0.12;
        let at120 = stats(at120);
        println!("standard, model {model}: error at 120 s {at120:?}");
        assert!(at60.2 <= bound60, "model {model}: {at60:?} at 60 s");
        assert!(at120.2 <= 0.07, "model {model}: {at120:?} at 120 s");
        assert!(end.2 <= 0.04, "model {model}: {end:?} at the end");
        assert!(
            converged && honest,
            "model {model}: converged {converged}, honest {honest}"
        );
    }
}

/// The inclination of the field the compass sees (Earth plus the
/// scenario's navigation-frame anomaly): a field model that is right at the
/// site.
fn site_inclination(scenario: &Scenario) -> f32 {
    let b = scenario.env.total_field_ned();
    b.z.atan2((b.x * b.x + b.y * b.y).sqrt())
}

#[test]
fn level_yaw_only_needs_the_model_for_the_vertical_axis() {
    let mut z_model = Vec::new();
    let mut z_default = Vec::new();
    for seed in 0..6 {
        let scenario = Scenario::standard(seed).with_script(Script::YawOnly);
        // At a model site: the field is the model's, known to the model's
        // own 0.21 deg (WMM2025's stated inclination uncertainty), no
        // anomaly added.
        let config = HardIronConfig {
            inclination_sigma_rad: 0.001,
            ..HardIronConfig::default()
        };
        let mut with = HardIronEstimator::new(config).unwrap();
        with.set_inclination(Some((site_inclination(&scenario), 0.21f32.to_radians())));
        let run = fly_with(scenario.clone(), &mut with, false, |_, b| b, |_, _| {});
        let p = run.last().unwrap();
        let h = (p.err_g.x * p.err_g.x + p.err_g.y * p.err_g.y).sqrt() / p.field_g;
        let z = p.err_g.z.abs() / p.field_g;
        assert!(h <= 0.02, "seed {seed}: horizontal error {h} of |B|");
        assert!(
            z <= 0.03,
            "seed {seed}: vertical error {z} of |B| with the model"
        );
        assert!(with.status().inclination_prior);
        z_model.push(z);

        // The default 3 deg on the Earth's inclination (the anomaly turns
        // it by up to 2.5 deg): the vertical is known to about 10 % of |B|,
        // and what is applied of it leaves the axis no worse than unlearned.
        let (_, run) = fly(scenario.clone(), true);
        let p = run.last().unwrap();
        let z_true = run[0].err_g.z.abs() / p.field_g;
        let z = p.err_g.z.abs() / p.field_g;
        assert!(
            z <= z_true + 0.01,
            "seed {seed}: vertical {z} of |B|, unlearned {z_true}"
        );
        z_default.push(z);

        let (without, run) = fly(scenario, false);
        let p = run.last().unwrap();
        // Without the model the vertical axis is unobservable: the estimate
        // says so and stays at its prior (zero) rather than guessing.
        assert!(!without.is_settled(), "seed {seed}");
        assert!(
            without.offset_g().z.abs() / p.field_g <= 0.01,
            "seed {seed}: z moved to {}",
            without.offset_g().z
        );
    }
    println!(
        "yaw only, vertical error with a site model (of |B|) {:?}",
        stats(z_model)
    );
    println!(
        "yaw only, vertical error with the default 3 deg (of |B|) {:?}",
        stats(z_default)
    );
}

#[test]
fn a_local_anomaly_does_not_pull_the_estimate_by_more_than_its_share() {
    for seed in 0..4 {
        // The estimator uses the model's inclination, never its strength: a
        // field 5 % stronger than the model (or a sensor 5 % hot) moves the
        // end estimate by a fraction of a per cent (the noise floors are
        // relative to the field).
        let (_, nominal) = fly(Scenario::standard(seed), true);
        let mut strong = Scenario::standard(seed);
        strong.env.field_g *= 1.05;
        let (_, run) = fly(strong, true);
        let (a, b) = (rel_at(&run, f64::INFINITY), rel_at(&nominal, f64::INFINITY));
        assert!(
            a <= 0.04 && (a - b).abs() <= 0.005,
            "seed {seed}: {a} against {b} of |B|"
        );

        // An inclination 2 deg off the model's, in level flight where tilts
        // cannot tell: the constraint `v = |B'| sin I` with the vertical row
        // `s_z + v` known gives `ds_z = |B'| dI / cos I` (the horizontal
        // strength moves with s_z), of which at most its share may show.
        let mut tilted = Scenario::standard(seed).with_script(Script::YawOnly);
        let told = site_inclination(&tilted);
        tilted.env.inclination_rad += 2f32.to_radians();
        let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
        est.set_inclination(Some((told, 0.005)));
        let run = fly_with(tilted, &mut est, false, |_, b| b, |_, _| {});
        let p = run.last().unwrap();
        let z = p.err_g.z.abs() / p.field_g;
        let share = 2f32.to_radians() / told.cos();
        let unlearned = run[0].err_g.z.abs() / p.field_g;
        assert!(
            z <= (1.2 * share).max(unlearned) + 0.01,
            "seed {seed}: z error {z} of |B|, share {share}, unlearned {unlearned}"
        );
    }
}

#[test]
fn hover_never_moves_the_offset_away_from_the_truth() {
    for seed in [3, 5] {
        let (est, run) = fly(
            Scenario::standard(seed).with_script(Script::Hover { duration_s: 600.0 }),
            true,
        );
        let start = run[0].rel();
        let worst = run.iter().map(Point::rel).fold(0.0, f32::max);
        let end = rel_at(&run, f64::INFINITY);
        println!(
            "seed {seed}: ten minutes of hover from cold: error {start} -> {end} of |B| (worst {worst}), moved {}",
            est.offset_g().norm() / run[0].field_g
        );
        // Sub-degree hover tilts tell a little about the horizontal offset;
        // what is applied of it must never make the offset worse.
        assert!(
            worst <= start + 0.005,
            "seed {seed}: worst {worst} from {start}"
        );
        assert!(end <= start + 1e-4, "seed {seed}: {end} from {start}");
    }
}

#[test]
fn a_restored_calibration_is_kept() {
    for seed in 0..4 {
        let scenario = Scenario::standard(seed);
        let mut sim = Simulator::new(scenario.clone());
        let truth = sim.step(None).unwrap().truth.hard_iron_g;
        let mut est =
            HardIronEstimator::restore(HardIronConfig::default(), truth, Vec3::ZERO, None).unwrap();
        let run = fly_with(scenario, &mut est, true, |_, b| b, |_, _| {});
        let worst = run.iter().map(Point::rel).fold(0.0, f32::max);
        assert!(
            worst <= 0.01,
            "seed {seed}: a correct calibration moved by {worst} of |B|"
        );
        assert!(!est.status().calibration_dropped, "seed {seed}");
    }
}

#[test]
fn spikes_are_rejected_and_bad_input_changes_nothing() {
    let seed = 6;
    let (_, clean) = fly(Scenario::standard(seed), true);
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let mut rejected = 0;
    let run = fly_with(
        Scenario::standard(seed),
        &mut est,
        true,
        |i, b| {
            if i % 997 == 500 {
                b + Vec3::new(5.0, -3.0, 2.0)
            } else {
                b
            }
        },
        |_, u| rejected += usize::from(u == HardIronUpdate::RejectedSpike),
    );
    assert!(rejected >= 30, "{rejected} spikes rejected");
    let (a, b) = (run.last().unwrap(), clean.last().unwrap());
    let diff = (a.err_g - b.err_g).norm() / a.field_g;
    assert!(
        diff < 0.002,
        "spikes moved the end estimate by {diff} of |B|"
    );

    let before = est;
    let d = Vec3::new(0.0, 0.0, 1.0);
    for (f, down, dt) in [
        (Vec3::new(f32::NAN, 0.0, 0.0), d, 0.01),
        (Vec3::ZERO, d, 0.01),
        (Vec3::new(0.2, 0.0, 0.4), Vec3::ZERO, 0.01),
        (
            Vec3::new(0.2, 0.0, 0.4),
            Vec3::new(f32::INFINITY, 0.0, 0.0),
            0.01,
        ),
        (Vec3::new(0.2, 0.0, 0.4), d, 0.0),
        (Vec3::new(0.2, 0.0, 0.4), d, -1.0),
        (Vec3::new(0.2, 0.0, 0.4), d, f32::NAN),
        (Vec3::new(0.2, 0.0, 0.4), d, 2.0),
        (Vec3::new(f32::MAX, f32::MAX, 0.0), d, 0.01),
    ] {
        assert_eq!(
            est.update(f, 0.3, down, None, dt, true),
            HardIronUpdate::RejectedInvalid
        );
        assert_eq!(est, before);
    }
    for h in [f32::NAN, -11.0, f32::INFINITY, 11.0] {
        assert_eq!(
            est.update(Vec3::new(0.2, 0.0, 0.4), h, d, None, 0.01, true),
            HardIronUpdate::RejectedInvalid,
            "motor term {h}"
        );
        assert_eq!(est, before);
    }
    est.set_inclination(Some((f32::NAN, 0.01)));
    assert!(!est.status().inclination_prior);
    for (offset, motor, strength) in [
        (Vec3::new(f32::NAN, 0.0, 0.0), Vec3::ZERO, None),
        (Vec3::ZERO, Vec3::new(0.0, f32::INFINITY, 0.0), None),
        (Vec3::ZERO, Vec3::ZERO, Some(-1.0)),
    ] {
        assert!(
            HardIronEstimator::restore(HardIronConfig::default(), offset, motor, strength).is_err(),
            "{offset:?} {motor:?} {strength:?}"
        );
    }
}

#[test]
fn learn_false_holds_the_offset() {
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let mut sim = Simulator::new(Scenario::standard(2));
    let mut last = None;
    while let Some(tick) = sim.step(None) {
        if let Some(t0) = last {
            let u = est.update(
                sample(&tick),
                motor_term(&tick),
                down(&tick),
                tick.row.gyro_rad_s,
                (tick.row.t_s - t0) as f32,
                false,
            );
            assert!(matches!(
                u,
                HardIronUpdate::Frozen | HardIronUpdate::Idle | HardIronUpdate::RejectedSpike
            ));
        }
        last = Some(tick.row.t_s);
    }
    assert_eq!(est.offset_g(), Vec3::ZERO);
    assert_eq!(est.status().updates, 0);
}

#[test]
#[ignore]
fn debug_hover() {
    let sc = Scenario::standard(3).with_script(Script::Hover { duration_s: 60.0 });
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let mut sim = Simulator::new(sc);
    let mut last = None;
    let mut i = 0;
    while let Some(tick) = sim.step(None) {
        if let Some(t0) = last {
            est.update(
                sample(&tick),
                motor_term(&tick),
                down(&tick),
                tick.row.gyro_rad_s,
                (tick.row.t_s - t0) as f32,
                true,
            );
        }
        last = Some(tick.row.t_s);
        if i % 400 == 0 {
            println!(
                "{:.1} b {:?} d {:?} off {:?} st {:?}",
                tick.row.t_s,
                sample(&tick),
                down(&tick),
                est.offset_g(),
                est.status()
            );
        }
        i += 1;
    }
}

#[test]
fn the_estimators_own_steps_are_not_spikes() {
    // A smooth field never jumps, however far the applied offset moves
    // between two samples: the first turn after a hover takes it from zero
    // to most of a large offset within a few solves. Level flight, 100 Hz,
    // yaw at 1 rad/s after 10 s of hover, a hard iron of 0.7 |B|.
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let earth = Vec3::new(0.1, 0.0, 0.2);
    est.set_inclination(Some((earth.z.atan2(earth.x), 0.005)));
    let hard_iron = Vec3::new(0.1, -0.08, 0.25);
    let (dt, rate) = (0.01_f32, 1.0_f32);
    let mut yaw = 0.0_f32;
    let (mut rejected, mut first_move) = (0, None);
    for i in 0..6000 {
        let t = i as f32 * dt;
        let w = if t < 10.0 { 0.0 } else { rate };
        yaw += w * dt;
        let (s, c) = yaw.sin_cos();
        // The NED field in the body of a level vehicle at heading `yaw`.
        let b = Vec3::new(
            c * earth.x + s * earth.y,
            -s * earth.x + c * earth.y,
            earth.z,
        ) + hard_iron;
        let gyro = Some(Vec3::new(0.0, 0.0, w));
        let u = est.update(b, 0.5, Vec3::new(0.0, 0.0, 1.0), gyro, dt, true);
        rejected += usize::from(u == HardIronUpdate::RejectedSpike);
        est.advance();
        if first_move.is_none() && est.offset_g().norm() > 0.1 {
            first_move = Some(t);
        }
    }
    let err = (est.offset_g() - hard_iron).norm() / earth.norm();
    println!(
        "offset applied from t = {first_move:?} s, {rejected} samples taken for spikes, error {err:.3} |B|"
    );
    assert!(first_move.is_some(), "the offset was never applied");
    assert_eq!(rejected, 0, "a smooth field was taken for spikes");
}

/// The field strength at the first tick and the true offset there.
fn first_truth(scenario: &Scenario) -> (Vec3, f32) {
    let tick = Simulator::new(scenario.clone()).step(None).unwrap();
    (tick.truth.hard_iron_g, tick.truth.earth_body_g.norm())
}

#[test]
fn a_stale_restored_calibration_is_dropped_and_relearned() {
    // A calibration a fifth of |B| off (a new payload, a moved GNSS mast),
    // over six restored sigmas on every axis: a flight with turns
    // contradicts it, and it must end about where a cold start ends.
    let mut ends = Vec::new();
    for seed in 0..4 {
        for scenario in [Scenario::standard(seed), Scenario::hostile(seed)] {
            let name = scenario.name.clone();
            let (truth, field) = first_truth(&scenario);
            let stale = truth + Vec3::new(0.12, -0.12, 0.10) * field;
            let mut est =
                HardIronEstimator::restore(HardIronConfig::default(), stale, Vec3::ZERO, None)
                    .unwrap();
            let run = fly_with(scenario.clone(), &mut est, true, |_, b| b, |_, _| {});
            let (_, cold) = fly(scenario, true);
            let (end, cold_end) = (rel_at(&run, f64::INFINITY), rel_at(&cold, f64::INFINITY));
            println!("{name} seed {seed}: stale 0.2 of |B| ends {end:.4} (cold {cold_end:.4})");
            assert!(est.status().calibration_dropped, "{name} seed {seed}");
            // The calibration goes once the data contradict it, so the
            // flight after that is shorter than a cold start's: the worst
            // end is standard seed 0's, 0.051 against 0.031 from cold.
            assert!(
                end <= cold_end + 0.025,
                "{name} seed {seed}: {end} against {cold_end} from cold"
            );
            ends.push(end);
        }
    }
    let (_, median, worst) = stats(ends);
    println!("stale calibrations end: median {median:.4}, worst {worst:.4} of |B|");
}

#[test]
fn a_restored_calibration_is_kept_on_hostile_flights() {
    // Soft iron, a misaligned and late compass and tilt errors: the data
    // fit the truth less well, and must still not contradict it.
    for seed in 0..8 {
        let scenario = Scenario::hostile(seed);
        let (truth, _) = first_truth(&scenario);
        let mut est =
            HardIronEstimator::restore(HardIronConfig::default(), truth, Vec3::ZERO, None).unwrap();
        let run = fly_with(scenario.clone(), &mut est, true, |_, b| b, |_, _| {});
        let (_, cold) = fly(scenario, true);
        let worst = run.iter().map(Point::rel).fold(0.0, f32::max);
        let (end, cold_end) = (rel_at(&run, f64::INFINITY), rel_at(&cold, f64::INFINITY));
        println!(
            "hostile seed {seed}: restored at the truth, worst {worst:.4}, ends {end:.4} (cold {cold_end:.4})"
        );
        assert!(!est.status().calibration_dropped, "seed {seed}");
        // It moves (0.2-4.9 % of |B|: soft iron puts the best sphere's
        // centre off the true offset), and never ends farther than a cold
        // start does (the closest, seed 5: 0.044 against 0.047).
        assert!(
            end <= cold_end + 0.01,
            "seed {seed}: {end} against {cold_end} from cold"
        );
    }
}
