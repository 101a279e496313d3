//! Heading-bias estimator (eq. 22–30) on seeded simulated flights, in closed
//! loop (the autopilot steers with the corrected heading, as in firmware) and
//! open loop (a replayed log: the recording autopilot believed its own wrong
//! heading all flight).
//!
//! The heading fed in is the chain the pipeline builds: the raw field with
//! the true hard iron and motor interference removed, tilt-compensated, plus
//! the declination the trace states; the estimator sees the bias `rho` only.

mod common;

use multirotor_compass::experts::frame::{Tilt, wrap_pi};
use multirotor_compass::experts::heading::{HeadingConfig, true_heading};
use multirotor_compass::experts::yaw_bias::{
    GnssVelocity, YawBiasConfig, YawBiasEstimator, YawBiasInput, YawBiasSkip, YawBiasStatus,
    course_error, course_rad,
};
use multirotor_compass::host::sim::{Scenario, Script, Segment, Simulator, Steering};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// What a flight did to the estimator.
struct Flight {
    /// `rho_hat - rho` at the end, rad.
    final_err: f64,
    /// Largest `|rho_hat - rho|` after the first vote, rad.
    max_err: f64,
    /// The true bias, rad.
    rho: f64,
    /// `rho_hat` per tick, rad.
    bias: Vec<f32>,
    /// `forward_only` per tick.
    forward_only: Vec<Option<bool>>,
    status: YawBiasStatus,
}

/// How to feed the ticks.
#[derive(Clone, Copy)]
struct Feed {
    steering: Steering,
    accel: bool,
}

const CLOSED: Feed = Feed {
    steering: Steering::ClosedLoop,
    accel: true,
};

/// Flies `scenario`, building each tick's input and letting `tamper` change it.
fn fly_with(
    scenario: Scenario,
    feed: Feed,
    est: &mut YawBiasEstimator,
    mut tamper: impl FnMut(f64, &mut YawBiasInput),
) -> Flight {
    let mut sim = Simulator::new(scenario.with_steering(feed.steering));
    let decl = sim.meta().declination_rad as f32;
    let dt0 = 1.0 / sim.scenario().sensors.imu_rate_hz as f64;
    let mut believed: Option<f32> = None;
    let mut last_t: Option<f64> = None;
    let mut rho = 0.0;
    let (mut bias, mut fwd) = (Vec::new(), Vec::new());
    let mut max_err: f64 = 0.0;
    let start_bias = est.bias_rad();
    while let Some(tick) = sim.step(believed) {
        let row = &tick.row;
        rho = tick.truth.heading_bias_rad as f64;
        let tilt = Tilt::from_euler(row.roll_rad, row.pitch_rad).unwrap();
        let field = row.mag_g.unwrap() - tick.truth.hard_iron_g - tick.truth.motor_g;
        let psi_m = true_heading(field, &tilt, decl, &HeadingConfig::default()).unwrap();
        let dt = last_t.map_or(dt0, |t| row.t_s - t);
        last_t = Some(row.t_s);
        let gnss = row.gnss_velocity();
        let mut input = YawBiasInput {
            dt_s: dt as f32,
            heading_rad: psi_m,
            tilt,
            gnss,
            forward_only: row.forward_only,
            gyro_rad_s: row.gyro_rad_s,
            accel_m_s2: if feed.accel { row.acc_m_s2 } else { None },
            heading_sin_cos: None,
        };
        tamper(row.t_s, &mut input);
        est.update(&input, true);
        let b = est.bias_rad();
        if b != start_bias || !bias.is_empty() && max_err > 0.0 {
            max_err = max_err.max(common::angle_err(b as f64, rho).abs());
        }
        bias.push(b);
        fwd.push(row.forward_only);
        believed = Some(est.corrected(psi_m));
    }
    Flight {
        final_err: common::angle_err(est.bias_rad() as f64, rho),
        max_err,
        rho,
        bias,
        forward_only: fwd,
        status: est.status(),
    }
}

fn fly(scenario: Scenario, feed: Feed) -> Flight {
    let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
    fly_with(scenario, feed, &mut est, |_, _| {})
}

/// min / median / max of `|x|`, in degrees.
fn spread_deg(errs: &[f64]) -> (f64, f64, f64) {
    let mut a: Vec<f64> = errs.iter().map(|e| e.abs() / DEG).collect();
    a.sort_by(f64::total_cmp);
    (a[0], a[a.len() / 2], a[a.len() - 1])
}

fn report(name: &str, errs: &[f64]) {
    let (lo, med, hi) = spread_deg(errs);
    println!(
        "{name}: |error| min {lo:.3} median {med:.3} max {hi:.3} deg over {}",
        errs.len()
    );
}

fn report_fraction(name: &str, fractions: &[f64]) {
    let mut a = fractions.to_vec();
    a.sort_by(f64::total_cmp);
    let (lo, med, hi) = (a[0], a[a.len() / 2], a[a.len() - 1]);
    println!(
        "{name}: recovered fraction of rho min {lo:.3} median {med:.3} max {hi:.3} over {}",
        a.len()
    );
}

/// Both steering modes, each flight measured by `measure`, reported and returned.
fn both_modes(
    name: &str,
    seeds: impl Iterator<Item = u64> + Clone,
    scenario: impl Fn(u64) -> Scenario,
    accel: bool,
) -> [(Steering, Vec<Flight>); 2] {
    [Steering::ClosedLoop, Steering::OpenLoop].map(|steering| {
        let flights: Vec<Flight> = seeds
            .clone()
            .map(|seed| fly(scenario(seed), Feed { steering, accel }))
            .collect();
        let errs: Vec<f64> = flights.iter().map(|f| f.final_err).collect();
        report(&format!("{name}, {steering:?}"), &errs);
        (steering, flights)
    })
}

/// The `i`-th flight (seed `i + 1`) ends within `bound_deg` of the true bias.
fn assert_final_within(f: &Flight, i: usize, bound_deg: f64, what: &str) {
    assert!(
        f.final_err.abs() < bound_deg * DEG,
        "{what} seed {}: {:.2} deg",
        i + 1,
        f.final_err / DEG
    );
}

#[test]
fn paper_case_two_runs_within_2_deg() {
    for (steering, flights) in both_modes("paper case", 1..=10, Scenario::paper_yaw_bias, true) {
        for (i, f) in flights.iter().enumerate() {
            assert!((f.rho - 30.0 * DEG).abs() < 1e-3, "the paper's 30 deg bias");
            assert_final_within(f, i, 2.0, &format!("{steering:?}"));
            assert!(
                f.status.acceleration_votes >= 20 && f.status.course_votes == 0,
                "{:?}",
                f.status
            );
        }
    }
}

#[test]
fn twenty_random_vehicles_within_1p5_deg_and_95_percent() {
    for (steering, flights) in both_modes("20 vehicles", 1..=20, Scenario::standard, true) {
        for (i, f) in flights.iter().enumerate() {
            let rho = f.rho.abs();
            assert!(
                (10.0 * DEG - 1e-3..=35.0 * DEG + 1e-3).contains(&rho),
                "{}",
                f.rho / DEG
            );
            assert_final_within(f, i, 1.5, &format!("{steering:?}"));
            let recovered = 1.0 + f.final_err / f.rho;
            assert!(
                (0.95..=1.05).contains(&recovered),
                "{steering:?} seed {}: {recovered:.3}",
                i + 1
            );
            assert!(f.status.converged, "{:?}", f.status);
        }
        let rec: Vec<f64> = flights.iter().map(|f| 1.0 + f.final_err / f.rho).collect();
        report_fraction(&format!("20 vehicles, {steering:?}"), &rec);
    }
}

#[test]
fn crosswind_6_m_s_below_3_deg_and_never_diverging() {
    for (steering, flights) in both_modes("6 m/s crosswind", 1..=10, Scenario::windy, true) {
        for (i, f) in flights.iter().enumerate() {
            assert_final_within(f, i, 3.0, &format!("{steering:?}"));
            // Never further from the truth than where it started.
            assert!(
                f.max_err <= f.rho.abs() + 0.5 * DEG,
                "{steering:?} seed {}: max {:.2} deg",
                i + 1,
                f.max_err / DEG
            );
            // Over the second half of the flight it stays within the bound.
            let half = f.bias.len() / 2;
            let late = f.bias[half..]
                .iter()
                .map(|&b| common::angle_err(b as f64, f.rho).abs())
                .fold(0.0, f64::max);
            assert!(
                late < 3.0 * DEG,
                "{steering:?} seed {}: late max {:.2} deg",
                i + 1,
                late / DEG
            );
        }
    }
}

/// A script of nothing but mixed-stick flying: sideways and diagonal runs and turns.
fn mixed_stick_script() -> Script {
    let side = |fwd: f64, right: f64, yaw_deg_s: f64, d: f64| Segment {
        forward_m_s: fwd,
        right_m_s: right,
        yaw_rate_rad_s: yaw_deg_s * DEG,
        ..Segment::hover(d)
    };
    Script::Segments(vec![
        Segment::hover(3.0),
        side(0.0, 5.0, 0.0, 6.0),
        side(0.0, 0.0, 0.0, 4.0),
        side(4.0, 3.0, 20.0, 8.0),
        Segment::turn(120.0 * DEG, 45.0 * DEG),
        side(0.0, -5.0, 0.0, 6.0),
        side(-3.0, 2.0, -15.0, 8.0),
        Segment::hover(3.0),
    ])
}

#[test]
fn mixed_stick_turns_change_nothing() {
    for steering in [Steering::ClosedLoop, Steering::OpenLoop] {
        // Within the standard flight: no tick that reports mixed stick moves rho_hat.
        for seed in 1..=5 {
            let f = fly(
                Scenario::standard(seed),
                Feed {
                    steering,
                    accel: true,
                },
            );
            let mut mixed = 0;
            for k in 1..f.bias.len() {
                if f.forward_only[k] == Some(false) {
                    mixed += 1;
                    assert_eq!(
                        f.bias[k],
                        f.bias[k - 1],
                        "{steering:?} seed {seed} tick {k}"
                    );
                }
            }
            assert!(mixed > 10_000, "{mixed}");
        }
        // A flight of nothing else leaves a restored bias exactly where it was.
        for seed in 1..=3 {
            for accel in [true, false] {
                let sc = Scenario::standard(seed).with_script(mixed_stick_script());
                let mut est = YawBiasEstimator::restore(YawBiasConfig::default(), 0.123).unwrap();
                let f = fly_with(sc, Feed { steering, accel }, &mut est, |_, _| {});
                assert!(
                    f.bias.iter().all(|&b| b == 0.123),
                    "{steering:?} seed {seed}"
                );
                assert_eq!(f.status.acceleration_votes + f.status.course_votes, 0);
            }
        }
    }
}

/// Final estimate of the paper's case with a 20 m/s jump on the first GNSS
/// sample after `glitch_s` and no GNSS for 200 ms from `dropout_s`, minus that of
/// the clean flight, rad; and the outliers counted beyond the clean flight's.
fn glitch_effect(seed: u64, feed: Feed, glitch_s: f64, dropout_s: f64) -> (f64, u16) {
    let clean = fly(Scenario::paper_yaw_bias(seed), feed);
    let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
    let mut glitched = false;
    let tampered = fly_with(
        Scenario::paper_yaw_bias(seed),
        feed,
        &mut est,
        |t, input| {
            if let Some(g) = input.gnss.as_mut()
                && t >= glitch_s
                && !glitched
            {
                g.north_m_s += 20.0;
                glitched = true;
            }
            if (dropout_s..dropout_s + 0.2).contains(&t) {
                input.gnss = None;
            }
        },
    );
    let d = common::angle_err(
        tampered.final_err + tampered.rho,
        clean.final_err + clean.rho,
    );
    (d, tampered.status.outliers - clean.status.outliers)
}

/// Over ten seeds in both modes: an outlier at 5.5 s and a dropout at 15.4 s
/// (early in a push, where the votes are) move the final estimate by less
/// than `bound_deg`, and exactly one outlier more is counted. `also` runs
/// extra checks per seed and mode.
fn glitches_in_pushes(
    accel: bool,
    bound_deg: f64,
    mut also: impl FnMut(u64, Steering),
) -> Vec<f64> {
    let mut diffs = Vec::new();
    for steering in [Steering::ClosedLoop, Steering::OpenLoop] {
        for seed in 1..=10 {
            let (d, extra) = glitch_effect(seed, Feed { steering, accel }, 5.5, 15.4);
            assert_eq!(extra, 1);
            assert!(
                d.abs() < bound_deg * DEG,
                "{steering:?} seed {seed}: {:.3} deg",
                d / DEG
            );
            diffs.push(d);
            also(seed, steering);
        }
    }
    diffs
}

#[test]
fn gnss_outlier_and_dropout_move_it_less_than_0p2_deg() {
    let diffs = glitches_in_pushes(true, 0.2, |_, _| {});
    report("outlier + dropout, change of the final estimate", &diffs);
}

#[test]
fn course_method_alone_loses_only_the_samples_hit() {
    // Without the accelerometer the glitch is rejected just the same, but each
    // hit sample is one of the two or three a run gives the course method.
    let diffs = glitches_in_pushes(false, 1.0, |seed, steering| {
        // The same events while the vehicle cruises (no course votes then).
        let (d, _) = glitch_effect(
            seed,
            Feed {
                steering,
                accel: false,
            },
            8.0,
            18.0,
        );
        assert_eq!(d, 0.0, "{steering:?} seed {seed}");
    });
    report(
        "course only: outlier + dropout in a push, change of the final estimate",
        &diffs,
    );
}

/// A receiver's reported speed accuracy (1 sigma, and often pessimistic)
/// weighs the votes but never silences them: at the 0.1–0.5 m/s of an
/// M8-class receiver the bias is learnt as without one. An absurd accuracy
/// stops the stage, and the status says why.
#[test]
fn reported_speed_accuracy_weighs_never_silences() {
    let mut errs = Vec::new();
    for (k, acc) in [0.1f32, 0.3, 0.5].into_iter().enumerate() {
        for seed in 1..=4 {
            let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
            let f = fly_with(Scenario::standard(seed), CLOSED, &mut est, |t, input| {
                if let Some(g) = input.gnss.as_mut() {
                    // Wandering within the band, as a receiver's figure does.
                    g.speed_accuracy_m_s = Some(acc * (1.0 + 0.2 * (t as f32 * 0.1).sin()));
                }
            });
            println!(
                "speed accuracy {acc} m/s, seed {seed}: {:+.3} deg, {} votes, sigma {:.2} deg",
                f.final_err / DEG,
                f.status.acceleration_votes,
                f.status.sigma_rad.to_degrees()
            );
            assert!(f.status.acceleration_votes > 50, "{:?}", f.status);
            assert_eq!(f.status.blocked, None);
            assert_final_within(&f, k, 1.0, &format!("accuracy {acc} seed {seed}"));
            errs.push(f.final_err);
        }
    }
    report("reported speed accuracy 0.1-0.5 m/s", &errs);
    // A steady figure, however pessimistic, leaves the weights as the
    // configured noise sets them; samples that report worse than the
    // flight's usual weigh less, better ones more (by 2 at most): here 0.2
    // and 0.8 m/s, every other second.
    let mut plain = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
    let (mut steady, mut varying) = (plain, plain);
    let a = fly_with(Scenario::standard(2), CLOSED, &mut plain, |_, _| {});
    let b = fly_with(Scenario::standard(2), CLOSED, &mut steady, |_, input| {
        if let Some(g) = input.gnss.as_mut() {
            g.speed_accuracy_m_s = Some(0.5);
        }
    });
    let c = fly_with(Scenario::standard(2), CLOSED, &mut varying, |t, input| {
        if let Some(g) = input.gnss.as_mut() {
            g.speed_accuracy_m_s = Some(if (t as u64).is_multiple_of(2) {
                0.2
            } else {
                0.8
            });
        }
    });
    let (sa, sb, sc) = (a.status.sigma_rad, b.status.sigma_rad, c.status.sigma_rad);
    println!("sigma: no accuracy {sa:.5}, steady 0.5 m/s {sb:.5}, 0.2/0.8 m/s {sc:.5} rad");
    assert!((sb / sa - 1.0).abs() < 0.05, "steady: {sa} {sb}");
    // The 0.2 m/s samples gain the factor 2 cap, the 0.8 m/s ones lose
    // about half their weight: the information rises by about 1.27, the
    // sigma falls by about 1/sqrt(1.27) = 0.89 where not capped.
    assert!((0.8..=0.99).contains(&(sc / sa)), "varying: {sa} {sc}");
    assert!(
        c.final_err.abs() < 1.0 * DEG,
        "varying: {:.2} deg",
        c.final_err / DEG
    );
    // Absurd: never used, and said so.
    for acc in [20.0f32, -0.1] {
        let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
        let f = fly_with(Scenario::standard(3), CLOSED, &mut est, |_, input| {
            if let Some(g) = input.gnss.as_mut() {
                g.speed_accuracy_m_s = Some(acc);
            }
        });
        assert_eq!(est.bias_rad(), 0.0);
        assert_eq!(f.status.acceleration_votes + f.status.course_votes, 0);
        assert_eq!(f.status.blocked, Some(YawBiasSkip::SpeedAccuracy));
    }
}

#[test]
fn unreported_stick_learns_from_the_accelerometer_only() {
    // A recorded log without the `forward_only` column.
    for steering in [Steering::ClosedLoop, Steering::OpenLoop] {
        for seed in 1..=5 {
            let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
            let f = fly_with(
                Scenario::standard(seed),
                Feed {
                    steering,
                    accel: true,
                },
                &mut est,
                |_, i| i.forward_only = None,
            );
            assert_eq!(f.status.course_votes, 0);
            assert!(
                f.final_err.abs() < 1.5 * DEG,
                "{steering:?} seed {seed}: {:.2}",
                f.final_err / DEG
            );
            let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
            let f = fly_with(
                Scenario::standard(seed),
                Feed {
                    steering,
                    accel: false,
                },
                &mut est,
                |_, i| i.forward_only = None,
            );
            assert_eq!(f.bias.last().copied(), Some(0.0));
        }
    }
}

/// The course error of the first usable sample of each run, with no bias removed,
/// for the paper's case with a bias of `rho_deg`.
fn early_course_errors(rho_deg: f32, seed: u64) -> Vec<f32> {
    let mut sc = Scenario::paper_yaw_bias(seed).with_steering(Steering::OpenLoop);
    sc.env.set_heading_bias(rho_deg.to_radians(), 1.0);
    let mut sim = Simulator::new(sc);
    let decl = sim.meta().declination_rad as f32;
    let mut out = Vec::new();
    let (mut rest_v, mut used) = ([0.0f32; 2], false);
    while let Some(tick) = sim.step(None) {
        let row = &tick.row;
        let (Some(v), true, Some(true)) = (row.vel_ned_m_s, row.gnss, row.forward_only) else {
            continue;
        };
        let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if speed < 0.3 {
            (rest_v, used) = ([v[0], v[1]], false);
            continue;
        }
        let dv = [v[0] - rest_v[0], v[1] - rest_v[1]];
        let dv_norm = (dv[0] * dv[0] + dv[1] * dv[1]).sqrt();
        if used || dv_norm < 0.7 {
            continue;
        }
        used = true;
        let tilt = Tilt::from_euler(row.roll_rad, row.pitch_rad).unwrap();
        let field = row.mag_g.unwrap() - tick.truth.hard_iron_g - tick.truth.motor_g;
        let psi_m = true_heading(field, &tilt, decl, &HeadingConfig::default()).unwrap();
        let course = course_rad(dv[0], dv[1]).unwrap();
        let backward = wrap_pi(course - psi_m).abs() > std::f32::consts::FRAC_PI_2;
        out.push(course_error(psi_m, course, backward));
    }
    out
}

#[test]
fn course_sign_convention_drives_the_estimate_to_rho() {
    for rho_deg in [30.0f32, -30.0, 15.0, -20.0] {
        let mut fracs = Vec::new();
        for seed in 1..=3 {
            let e = early_course_errors(rho_deg, seed);
            // Two forward and two backward runs.
            assert_eq!(e.len(), 4, "{rho_deg} {seed}");
            for &ek in &e {
                // e = wrap(psi_hat - psi_v) with rho_hat = 0 measures rho itself,
                // so rho_hat += k e moves toward rho; the printed e = psi_v - psi_hat
                // would move away.
                assert!(
                    ek * rho_deg > 0.0,
                    "rho {rho_deg} seed {seed}: e {} deg",
                    ek.to_degrees()
                );
                fracs.push((ek / rho_deg.to_radians()) as f64);
            }
        }
        let mean = fracs.iter().sum::<f64>() / fracs.len() as f64;
        println!(
            "rho {rho_deg} deg: first-sample course error / rho, mean {mean:.3} over {}",
            fracs.len()
        );
        // Most of rho, not more (the recording loop has begun to bend the course).
        assert!((0.6..=1.1).contains(&mean), "rho {rho_deg}: {mean:.3}");
        // And the estimator, from zero, ends on the same side with the right size.
        let mut sc = Scenario::paper_yaw_bias(1);
        sc.env.set_heading_bias(rho_deg.to_radians(), 1.0);
        for accel in [false, true] {
            let f = fly(
                sc.clone(),
                Feed {
                    steering: Steering::ClosedLoop,
                    accel,
                },
            );
            assert!(
                f.final_err.abs() < 3.0 * DEG,
                "rho {rho_deg} accel {accel}: {:.2}",
                f.final_err / DEG
            );
        }
    }
}

#[test]
fn course_method_alone_works_in_closed_loop() {
    let [(_, closed), (_, open)] = both_modes(
        "course only, 20 vehicles",
        1..=20,
        Scenario::standard,
        false,
    );
    for (i, f) in closed.iter().enumerate() {
        assert_final_within(f, i, 3.0, "");
        assert!(
            f.status.course_votes >= 8 && f.status.acceleration_votes == 0,
            "{:?}",
            f.status
        );
    }
    let [(_, paper_closed), _] = both_modes(
        "course only, paper case",
        1..=10,
        Scenario::paper_yaw_bias,
        false,
    );
    for (i, f) in paper_closed.iter().enumerate() {
        assert_final_within(f, i, 3.0, "");
    }
    // Gusts bend each run's early course by a few degrees, and a flight has
    // only eight runs: 4 deg here, against the estimator's 3 deg with the
    // accelerometer.
    let [(_, windy_closed), _] = both_modes(
        "course only, 6 m/s crosswind",
        1..=10,
        Scenario::windy,
        false,
    );
    for (i, f) in windy_closed.iter().enumerate() {
        assert_final_within(f, i, 4.0, "");
    }
    // In a replayed log the loop bends the course toward the recording
    // autopilot's wrong heading: most, not all, of the bias is recovered.
    let rec: Vec<f64> = open.iter().map(|f| 1.0 + f.final_err / f.rho).collect();
    for (i, r) in rec.iter().enumerate() {
        assert!((0.5..=1.05).contains(r), "seed {}: recovered {r:.3}", i + 1);
    }
    report_fraction("course only, 20 vehicles, OpenLoop", &rec);
}

#[test]
fn both_methods_together() {
    // `course_with_accel`: in firmware (closed loop) the two agree; in a
    // replayed log the course votes pull toward zero bias, which is why they
    // are off by default.
    let cfg = YawBiasConfig {
        course_with_accel: true,
        ..YawBiasConfig::default()
    };
    for steering in [Steering::ClosedLoop, Steering::OpenLoop] {
        let errs: Vec<f64> = (1..=20)
            .map(|seed| {
                let mut est = YawBiasEstimator::new(cfg).unwrap();
                let f = fly_with(
                    Scenario::standard(seed),
                    Feed {
                        steering,
                        accel: true,
                    },
                    &mut est,
                    |_, _| {},
                );
                assert!(f.status.course_votes > 0 && f.status.acceleration_votes > 0);
                if steering == Steering::ClosedLoop {
                    assert!(
                        f.final_err.abs() < 1.5 * DEG,
                        "seed {seed}: {:.2} deg",
                        f.final_err / DEG
                    );
                }
                f.final_err
            })
            .collect();
        report(&format!("both methods, 20 vehicles, {steering:?}"), &errs);
    }
}

/// Votes that point anywhere (specific force unrelated to the GNSS velocity
/// change, as a recorded log with a broken accelerometer or a wrong latency
/// gives) must not steer the heading, however many there are: the formal
/// sigma shrinks with every vote, the consistency check does not.
#[test]
fn inconsistent_votes_leave_the_applied_bias_alone() {
    let mut est = YawBiasEstimator::new(YawBiasConfig::default()).unwrap();
    let mut state = 0x9E37_79B9u32;
    let mut rnd = move || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        (state as f32 / u32::MAX as f32) * 2.0 - 1.0
    };
    let dt = 0.005;
    let mut v = [0.0f32; 2];
    let mut accel = multirotor_compass::Vec3::new(0.0, 0.0, -9.81);
    for i in 0..(200 * 300) {
        // Every 0.5 s a new, random horizontal push that the velocity does not follow.
        if i % 100 == 0 {
            accel = multirotor_compass::Vec3::new(3.0 * rnd(), 3.0 * rnd(), -9.81);
        }
        let gnss = if i % 40 == 0 {
            v = [v[0] + 1.5 * rnd(), v[1] + 1.5 * rnd()];
            Some(GnssVelocity {
                north_m_s: v[0],
                east_m_s: v[1],
                down_m_s: None,
                speed_accuracy_m_s: None,
            })
        } else {
            None
        };
        let input = YawBiasInput {
            dt_s: dt,
            heading_rad: 0.3,
            tilt: Tilt::LEVEL,
            gnss,
            forward_only: None,
            gyro_rad_s: Some(multirotor_compass::Vec3::ZERO),
            accel_m_s2: Some(accel),
            heading_sin_cos: None,
        };
        est.update(&input, true);
    }
    let st = est.status();
    println!(
        "random votes: {} acceleration votes, consistency {:.2}, sigma {:.2} deg, estimate {:.1} deg, applied {:.2} deg",
        st.acceleration_votes,
        st.consistency,
        st.sigma_rad.to_degrees(),
        st.estimate_rad.to_degrees(),
        st.bias_rad.to_degrees()
    );
    assert!(
        st.acceleration_votes > 50,
        "the votes must really have been cast"
    );
    assert!(
        st.consistency < 0.9,
        "random votes agree? {}",
        st.consistency
    );
    assert!(!st.converged);
    assert!(
        st.bias_rad.abs() < 0.5f32.to_radians(),
        "applied {} deg",
        st.bias_rad.to_degrees()
    );
}

/// A restored bias from somewhere else (saved as 0 where `rho` is 10–35 deg):
/// once this flight's votes alone are converged and contradict it, it is
/// dropped, and the flight ends where a fresh estimator does, instead of
/// 0.2–0.5 deg short of `rho`. A bias within the test's reach (3 combined
/// sigmas, about 16 deg for the 5 deg restore prior) may be kept.
#[test]
fn a_stale_restored_bias_does_not_hold_the_estimate_back() {
    for steering in [Steering::ClosedLoop, Steering::OpenLoop] {
        let feed = Feed {
            steering,
            accel: true,
        };
        let mut diffs = Vec::new();
        for seed in 1..=20 {
            let fresh = fly(Scenario::standard(seed), feed);
            let mut est = YawBiasEstimator::restore(YawBiasConfig::default(), 0.0).unwrap();
            let stale = fly_with(Scenario::standard(seed), feed, &mut est, |_, _| {});
            println!(
                "seed {seed} {steering:?}: rho {:.1} deg, fresh {:+.3} restored {:+.3} deg, dropped {}",
                stale.rho / DEG,
                fresh.final_err / DEG,
                stale.final_err / DEG,
                stale.status.prior_dropped
            );
            let diff = stale.final_err - fresh.final_err;
            diffs.push(diff);
            // The test needs 3 * sqrt(5^2 + sigma_votes^2), about 15-16 deg.
            if stale.rho.abs() >= 17.0 * DEG {
                assert!(
                    stale.status.prior_dropped,
                    "seed {seed}: {:?}",
                    stale.status
                );
            }
            if stale.status.prior_dropped {
                assert!(
                    diff.abs() < 0.1 * DEG,
                    "seed {seed} {steering:?}: {:.3} deg from the fresh estimate",
                    diff / DEG
                );
            }
            assert_final_within(&stale, seed as usize - 1, 1.5, &format!("{steering:?}"));
        }
        report(&format!("restored 0, minus fresh, {steering:?}"), &diffs);
    }
}

/// The receiver's latency is not configured: the default prior (0.1 s)
/// stands for whatever receiver is fitted. At 1, 5 and 10 Hz and 0.05–0.25 s
/// of real latency the estimator learns the latency and the bias, closed and
/// open loop.
#[test]
fn unknown_gnss_latency_is_learned() {
    let (mut worst_bias, mut lat_lo, mut lat_hi) = (0.0f64, f32::MAX, f32::MIN);
    for rate_hz in [1.0f32, 5.0, 10.0] {
        for latency_s in [0.05f32, 0.15, 0.25] {
            let mut errs = Vec::new();
            for seed in 1..=3 {
                for steering in [Steering::ClosedLoop, Steering::OpenLoop] {
                    let mut sc = Scenario::standard(seed);
                    sc.sensors.gnss_rate_hz = rate_hz;
                    sc.sensors.gnss_latency_s = latency_s;
                    let f = fly(
                        sc,
                        Feed {
                            steering,
                            accel: true,
                        },
                    );
                    let what = format!("{rate_hz} Hz, {latency_s} s, seed {seed} {steering:?}");
                    assert!(
                        f.final_err.abs() < 1.0 * DEG,
                        "{what}: {:.2} deg",
                        f.final_err / DEG
                    );
                    // Measured -0.005..+0.023 s over 300 flights; the
                    // simulator delays by up to one 5 ms tick more than asked.
                    let lat_err = f.status.gnss_latency_s - latency_s;
                    assert!(
                        (-0.03..=0.03).contains(&lat_err),
                        "{what}: latency off by {lat_err:.3} s"
                    );
                    assert!(
                        f.status.gnss_latency_sigma_s < 0.02,
                        "{what}: {:?}",
                        f.status
                    );
                    lat_lo = lat_lo.min(lat_err);
                    lat_hi = lat_hi.max(lat_err);
                    worst_bias = worst_bias.max(f.final_err.abs());
                    errs.push(f.final_err);
                }
            }
            report(
                &format!("{rate_hz:4.0} Hz, latency {latency_s:.2} s"),
                &errs,
            );
        }
    }
    println!(
        "worst bias error {:.3} deg; latency error {lat_lo:+.3}..{lat_hi:+.3} s",
        worst_bias / DEG
    );
}

/// The same with the latency taken as configured (`gnss_latency_sigma_s`
/// 0), 0.15 s away from the truth: what learning it removes. Open loop (a
/// replayed log), where the recording autopilot's wrong heading bends the
/// path, so that a shifted window turns `F` against `dv`.
#[test]
fn a_wrong_fixed_latency_biases_the_estimate() {
    let cfg = YawBiasConfig {
        gnss_latency_sigma_s: 0.0,
        ..YawBiasConfig::default()
    };
    let mut errs = Vec::new();
    for seed in 1..=10 {
        let mut sc = Scenario::standard(seed);
        sc.sensors.gnss_latency_s = 0.25;
        let mut est = YawBiasEstimator::new(cfg).unwrap();
        let open = Feed {
            steering: Steering::OpenLoop,
            accel: true,
        };
        let f = fly_with(sc, open, &mut est, |_, _| {});
        assert_eq!(f.status.gnss_latency_s, 0.1);
        errs.push(f.final_err);
    }
    report("fixed 0.1 s latency, 0.25 s real", &errs);
    let (_, med, hi) = spread_deg(&errs);
    assert!(
        (1.0..=6.0).contains(&med) && hi < 8.0,
        "median {med:.2}, max {hi:.2} deg"
    );
}
