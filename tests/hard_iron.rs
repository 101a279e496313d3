//! The hard-iron estimator (paper eq. 16–19) against the simulator.
//!
//! Motor interference is compensated as a fitted model would leave it: 95 % of
//! the true motor field is removed, the other 5 % stays in the samples (and
//! its part at hover throttle is a constant the estimator cannot tell from
//! hard iron, about 0.2–0.8 % of |B|). Errors are `|s_hat - s| / |B'|`.
//!
//! Run with `--nocapture` to see the figures each test measures.

use multirotor_compass::Vec3;
use multirotor_compass::hard_iron::{HardIronConfig, HardIronEstimator, HardIronUpdate};
use multirotor_compass::sim::{Scenario, Script, Segment, SimTick, Simulator};

/// Fraction of the motor interference a fitted model removes.
const MOTOR_COMPENSATION: f32 = 0.95;

/// One sample of a run.
struct Point {
    t_s: f64,
    /// `s_hat - s`, gauss.
    err_g: Vec3,
    /// `|B'|`, gauss.
    field_g: f32,
}

impl Point {
    fn rel(&self) -> f32 {
        self.err_g.norm() / self.field_g
    }
}

fn sample(tick: &SimTick) -> Vec3 {
    tick.row.mag_g - tick.truth.motor_g * MOTOR_COMPENSATION
}

/// Flies `scenario` open loop through `est`; `tamper` may replace or drop a
/// sample (by tick index), `seen` gets what the estimator returned for it.
fn fly_with(
    scenario: Scenario,
    est: &mut HardIronEstimator,
    mut tamper: impl FnMut(usize, Vec3) -> Option<Vec3>,
    mut seen: impl FnMut(usize, HardIronUpdate),
) -> Vec<Point> {
    let mut sim = Simulator::new(scenario);
    let mut out = Vec::new();
    let mut last_t: Option<f64> = None;
    let mut i = 0;
    while let Some(tick) = sim.step(None) {
        // A sample the tamper drops is lost: the next one's interval, taken
        // from the time stamps as firmware does, spans the gap.
        if let Some(b) = tamper(i, sample(&tick)) {
            if let Some(t0) = last_t {
                seen(i, est.update(b, (tick.row.t_s - t0) as f32, true));
            }
            last_t = Some(tick.row.t_s);
        }
        out.push(Point {
            t_s: tick.row.t_s,
            err_g: est.offset_g() - tick.truth.hard_iron_g,
            field_g: tick.truth.earth_body_g.norm(),
        });
        i += 1;
    }
    out
}

fn fly(scenario: Scenario) -> (HardIronEstimator, Vec<Point>) {
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let run = fly_with(scenario, &mut est, |_, b| Some(b), |_, _| {});
    (est, run)
}

/// First time after which the relative error stays at or below `frac`.
fn settle_time(run: &[Point], frac: f32) -> Option<f64> {
    let mut since = None;
    for p in run {
        if p.rel() <= frac {
            since.get_or_insert(p.t_s);
        } else {
            since = None;
        }
    }
    since
}

fn rel_at(run: &[Point], t_s: f64) -> f32 {
    run.iter()
        .find(|p| p.t_s >= t_s)
        .or(run.last())
        .map_or(f32::INFINITY, Point::rel)
}

fn worst_after(run: &[Point], t_s: f64) -> f32 {
    run.iter()
        .filter(|p| p.t_s >= t_s)
        .map(Point::rel)
        .fold(0.0, f32::max)
}

/// min / median / max.
fn stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2], v[v.len() - 1])
}

#[test]
fn paper_case_within_5_percent_in_7_s_and_2_percent_after_30_s() {
    let mut t5 = Vec::new();
    let mut after30 = Vec::new();
    for seed in 0..10 {
        let (_, run) = fly(Scenario::paper_hard_iron(seed));
        let t = settle_time(&run, 0.05).unwrap_or(f64::INFINITY);
        let late = worst_after(&run, 30.0);
        assert!(t <= 7.0, "seed {seed}: within 5 % only from {t} s");
        assert!(late <= 0.02, "seed {seed}: {late} of |B| after 30 s");
        t5.push(t);
        after30.push(f64::from(late));
    }
    println!(
        "paper case, time to stay within 5 % (s), min/median/max: {:?}",
        stats(t5)
    );
    println!(
        "paper case, worst error after 30 s (of |B|): {:?}",
        stats(after30)
    );
}

#[test]
fn twenty_random_vehicles_within_2_percent_in_60_s() {
    let mut t2 = Vec::new();
    let mut at60 = Vec::new();
    let mut last = Vec::new();
    let mut excursion = Vec::new();
    for seed in 0..20 {
        let (est, run) = fly(Scenario::standard(seed));
        let e60 = rel_at(&run, 60.0);
        let end = rel_at(&run, f64::INFINITY);
        let worst = worst_after(&run, 60.0);
        assert!(e60 <= 0.02, "seed {seed}: {e60} of |B| at 60 s");
        assert!(end <= 0.02, "seed {seed}: {end} of |B| at the end");
        // Manoeuvres move the residual motor field (differential thrust),
        // which the estimate follows for a moment; it must stay bounded.
        assert!(worst <= 0.05, "seed {seed}: {worst} of |B| after 60 s");
        assert!(est.status().converged, "seed {seed}");
        let f = est.field_strength_g().unwrap();
        assert!(
            (f - run[0].field_g).abs() < 0.02 * f,
            "seed {seed}: |B| {f}"
        );
        t2.push(settle_time(&run, 0.02).unwrap_or(f64::INFINITY));
        at60.push(f64::from(e60));
        last.push(f64::from(end));
        excursion.push(f64::from(worst));
    }
    println!("standard, time to stay within 2 % (s): {:?}", stats(t2));
    println!("standard, error at 60 s (of |B|): {:?}", stats(at60));
    println!("standard, error at the end (of |B|): {:?}", stats(last));
    println!(
        "standard, worst error after 60 s (of |B|): {:?}",
        stats(excursion)
    );
}

#[test]
fn yaw_only_learns_x_and_y_and_z_does_not_run_away() {
    let mut horiz = Vec::new();
    let mut z_run = Vec::new();
    for seed in 0..10 {
        let (est, run) = fly(Scenario::standard(seed).with_script(Script::YawOnly));
        let p = run.last().unwrap();
        let h = (p.err_g.x * p.err_g.x + p.err_g.y * p.err_g.y).sqrt() / p.field_g;
        assert!(h <= 0.02, "seed {seed}: horizontal error {h} of |B|");
        let z0 = run[0].err_g.z.abs();
        let grown = run
            .iter()
            .map(|q| (q.err_g.z.abs() - z0) / q.field_g)
            .fold(f32::MIN, f32::max);
        assert!(grown <= 0.01, "seed {seed}: z error grew by {grown} of |B|");
        // The vertical axis was never observed, and the estimator says so.
        let st = est.status();
        assert!(!st.converged, "seed {seed}");
        assert!(st.excitation.z < 0.01, "seed {seed}: {:?}", st.excitation);
        horiz.push(f64::from(h));
        z_run.push(f64::from(grown));
    }
    println!(
        "yaw only, horizontal error at the end (of |B|): {:?}",
        stats(horiz)
    );
    println!(
        "yaw only, growth of the z error (of |B|): {:?}",
        stats(z_run)
    );
}

#[test]
fn an_hour_of_hover_does_not_move_the_offset() {
    // From cold: nothing to learn from.
    let (est, run) = fly(Scenario::standard(3).with_script(Script::Hover { duration_s: 3600.0 }));
    let moved = est.offset_g().norm() / run[0].field_g;
    assert!(moved < 0.005, "moved {moved} of |B|");
    println!("hour of hover from cold: offset moved {moved} of |B|");

    // After a flight, with anchors and excitation in place.
    let base = Scenario::standard(4);
    let mut segments = base.segments();
    let flight_s: f64 = segments.iter().map(|s| s.duration_s).sum();
    segments.push(Segment::hover(3600.0));
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let mut at_landing = None;
    let mut sim = Simulator::new(base.with_script(Script::Segments(segments)));
    let mut last_t: Option<f64> = None;
    let mut field = 0.5;
    while let Some(tick) = sim.step(None) {
        if let Some(t0) = last_t {
            est.update(sample(&tick), (tick.row.t_s - t0) as f32, true);
        }
        last_t = Some(tick.row.t_s);
        field = tick.truth.earth_body_g.norm();
        if at_landing.is_none() && tick.row.t_s >= flight_s + 5.0 {
            at_landing = Some(est.offset_g());
        }
    }
    assert!(est.status().converged);
    let moved = (est.offset_g() - at_landing.unwrap()).norm() / field;
    assert!(moved < 0.005, "moved {moved} of |B| in the hour");
    println!("hour of hover after a flight: offset moved {moved} of |B|");
}

#[test]
fn a_5_gauss_spike_moves_the_offset_by_less_than_0_1_percent() {
    let seed = 6;
    let (_, clean) = fly(Scenario::standard(seed));
    // One spike while still learning fast, one after convergence.
    let spikes = [
        (200 * 25, Vec3::new(5.0, 0.0, 0.0)),
        (200 * 100, Vec3::new(0.0, -3.0, 4.0)),
    ];
    for (spike_tick, dir) in spikes {
        let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
        let mut result = None;
        let run = fly_with(
            Scenario::standard(seed),
            &mut est,
            |i, b| {
                if i == spike_tick {
                    Some(b + dir)
                } else {
                    Some(b)
                }
            },
            |i, r| {
                if i == spike_tick {
                    result = Some(r);
                }
            },
        );
        assert_eq!(result, Some(HardIronUpdate::RejectedSpike));
        assert_eq!(est.status().rejected_spikes, 1);
        // Against the same flight with that one sample lost: the spike must
        // have had no effect of its own.
        let mut lost = HardIronEstimator::new(HardIronConfig::default()).unwrap();
        let without = fly_with(
            Scenario::standard(seed),
            &mut lost,
            |i, b| (i != spike_tick).then_some(b),
            |_, _| {},
        );
        let worst = without
            .iter()
            .zip(&run)
            .map(|(a, b)| (a.err_g - b.err_g).norm() / a.field_g)
            .fold(0.0, f32::max);
        assert!(worst < 0.001, "spike at tick {spike_tick}: {worst} of |B|");
        // Against the clean flight, right after the spike.
        let soon = (spike_tick..spike_tick + 200)
            .map(|i| (clean[i].err_g - run[i].err_g).norm() / clean[i].field_g)
            .fold(0.0, f32::max);
        assert!(
            soon < 0.001,
            "spike at tick {spike_tick}: {soon} of |B| within 1 s"
        );
        println!(
            "5 G spike at tick {spike_tick}: {worst} of |B| against the flight without that \
             sample, {soon} of |B| against the clean flight over the next second"
        );
    }
}

#[test]
fn nan_inf_and_zero_samples_leave_the_state_unchanged() {
    let bad = [
        Vec3::new(f32::NAN, 0.2, 0.4),
        Vec3::new(0.1, f32::INFINITY, 0.4),
        Vec3::new(0.1, 0.2, f32::NEG_INFINITY),
        Vec3::ZERO,
        Vec3::new(3e19, 3e19, 3e19),
    ];
    let mut est = HardIronEstimator::new(HardIronConfig::default()).unwrap();
    let mut sim = Simulator::new(Scenario::standard(8));
    let mut last_t: Option<f64> = None;
    let mut i = 0usize;
    let mut checked = 0;
    while let Some(tick) = sim.step(None) {
        if let Some(t0) = last_t {
            let dt = (tick.row.t_s - t0) as f32;
            // Every 7 s, one of each bad sample and a bad tick interval.
            if i.is_multiple_of(1400) {
                for b in bad {
                    let before = est;
                    assert_eq!(
                        est.update(b, dt, true),
                        HardIronUpdate::RejectedInvalid,
                        "{b:?}"
                    );
                    assert_eq!(est, before);
                    checked += 1;
                }
                for bad_dt in [0.0, -dt, f32::NAN] {
                    let before = est;
                    assert_eq!(
                        est.update(sample(&tick), bad_dt, true),
                        HardIronUpdate::RejectedInvalid
                    );
                    assert_eq!(est, before);
                }
            }
            est.update(sample(&tick), dt, true);
        }
        last_t = Some(tick.row.t_s);
        i += 1;
    }
    assert!(checked > 100);
    // And the flight was learned regardless.
    assert!(est.status().converged);
    assert!(est.offset_g().is_finite());
}
