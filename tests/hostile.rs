//! The simulator made as hostile as real flights ([`Scenario::hostile`]):
//! soft iron, a misaligned compass at 10–100 Hz and 5–15 ms late (its age
//! not told), GNSS at 1–10 Hz and 0.05–0.25 s late, an AHRS tilt error of
//! 0.5–1 deg; and the same on vehicles flown with no ground ramp, their
//! motor field (5–15 % of |B| at full command) unmodelled.
//!
//! Scored over the last 40 % of the standard flight against the truth, ten
//! vehicles each, at six real sites (the World Magnetic Model's field there
//! with a local anomaly of +-3 % and +-1 deg: from a 0.23 G field with a
//! shallow dip to a steep one at 64 deg north). Measured (`cargo test
//! --release --test hostile -- --nocapture`): heading RMS median 2.65 deg
//! (with the ramp) and 2.63 (without), worst 4.70 and 4.49; the hard iron ends 3–12 %
//! of |B| from the truth (soft iron moves the centre of the best sphere).
//! The bounds are those with some margin, 3.5 deg median and 6.5 worst, and
//! two that must hold whatever the vehicle: better than the raw compass,
//! and the hard iron nearer the truth at the end than leaving it out.
//! Beside them, the recorded flights (`docs/real-flights.md`): 2.2–9.9 deg
//! with no ground calibration on the seven that have one.

use multirotor_compass::host::evaluate::{FlightRecord, fit_motor_model, fly, fly_with};
use multirotor_compass::host::sim::Scenario;
use multirotor_compass::{Calibration, PipelineConfig};

const N: usize = 6;
const SEEDS: u64 = 10;

struct Score {
    raw: f64,
    rms: f64,
    p95: f64,
    hard_iron_pct: f64,
    unlearned_pct: f64,
}

fn score(rec: &FlightRecord<N>, s: &Scenario) -> Score {
    let from = 0.6 * rec.duration_s;
    let fin = rec.final_stats(0.4);
    let field = f64::from(s.env.field_g);
    Score {
        raw: rec.stage_stats(0, from).rms,
        rms: fin.rms,
        p95: fin.p95,
        hard_iron_pct: *rec.hard_iron_error_pct.last().expect("ticks"),
        unlearned_pct: 100.0 * f64::from(s.vehicle.hard_iron_g.norm()) / field,
    }
}

fn check(name: &str, scores: &[(u64, Score)], rms_bound: f64, worst_rms_bound: f64) {
    let mut rms: Vec<f64> = scores.iter().map(|(_, s)| s.rms).collect();
    rms.sort_by(f64::total_cmp);
    let median = rms[rms.len() / 2];
    let worst = rms[rms.len() - 1];
    println!("{name}: heading RMS median {median:.2} deg, worst {worst:.2} deg");
    for (seed, s) in scores {
        assert!(
            s.rms < s.raw,
            "{name} seed {seed}: {:.2} deg, raw compass {:.2}",
            s.rms,
            s.raw
        );
        assert!(
            s.hard_iron_pct < s.unlearned_pct,
            "{name} seed {seed}: hard iron {:.1} % of |B| off, {:.1} % unlearned",
            s.hard_iron_pct,
            s.unlearned_pct
        );
    }
    assert!(median <= rms_bound, "{name}: median {median:.2} deg");
    assert!(worst <= worst_rms_bound, "{name}: worst {worst:.2} deg");
}

fn print(name: &str, seed: u64, s: &Score) {
    println!(
        "{name} seed {seed}: heading RMS {:.2} deg (p95 {:.2}; raw {:.1}), hard iron {:.1} % of |B| off ({:.1} % unlearned)",
        s.rms, s.p95, s.raw, s.hard_iron_pct, s.unlearned_pct
    );
}

#[test]
fn hostile_flights_with_a_ground_ramp() {
    let scores: Vec<(u64, Score)> = (0..SEEDS)
        .map(|seed| {
            let s = Scenario::hostile(seed);
            let model = fit_motor_model::<N>(&s.vehicle, seed ^ 0xF17)
                .expect("motor fit")
                .model;
            let rec = fly::<N>(&s, &model);
            assert!(!rec.non_finite, "seed {seed}");
            let sc = score(&rec, &s);
            print("hostile", seed, &sc);
            (seed, sc)
        })
        .collect();
    check("hostile", &scores, 2.6, 5.0);
}

#[test]
fn hostile_flights_without_a_ground_ramp() {
    let scores: Vec<(u64, Score)> = (0..SEEDS)
        .map(|seed| {
            let s = Scenario::hostile_no_ramp(seed);
            let rec = fly_with::<N>(
                &s,
                &Calibration::empty(),
                PipelineConfig::default(),
                |_, _| {},
            );
            assert!(!rec.non_finite, "seed {seed}");
            let sc = score(&rec, &s);
            print("no ramp", seed, &sc);
            (seed, sc)
        })
        .collect();
    check("no ramp", &scores, 2.6, 5.0);
}
