//! Soft iron learned in flight (`multirotor_compass::experts::soft_iron`): towards the
//! truth where the flight shows it, nowhere where it does not.
//!
//! Measured (`cargo test --release --test soft_iron -- --nocapture`); the
//! figures are in `docs/accuracy.md`.

use multirotor_compass::SoftIron;
use multirotor_compass::experts::soft_iron::SoftIronConfig;
use multirotor_compass::host::evaluate::{FlightRecord, fly_with};
use multirotor_compass::host::sim::{Scenario, Script, Segment};
use multirotor_compass::{Calibration, PipelineConfig};

const N: usize = 6;

/// The correction that undoes the simulated matrix `A` (the compass reads
/// `A h`): `A^-1`, scaled to trace 3 as the estimator keeps it.
fn truth(s: &Scenario) -> SoftIron {
    let a = s
        .sensors
        .mag_soft_iron
        .expect("soft iron")
        .map(|r| r.map(f64::from));
    let det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    let cof = |i: usize, j: usize| {
        let (r0, r1) = ((i + 1) % 3, (i + 2) % 3);
        let (c0, c1) = ((j + 1) % 3, (j + 2) % 3);
        a[r0][c0] * a[r1][c1] - a[r0][c1] * a[r1][c0]
    };
    // inv[i][j] = cof(j, i) / det; symmetric here.
    let inv = |i: usize, j: usize| cof(j, i) / det;
    let k = 3.0 / (inv(0, 0) + inv(1, 1) + inv(2, 2));
    let e = |i: usize, j: usize| (k * inv(i, j)) as f32;
    SoftIron {
        xx: e(0, 0),
        yy: e(1, 1),
        zz: e(2, 2),
        xy: e(0, 1),
        xz: e(0, 2),
        yz: e(1, 2),
    }
}

/// The horizontal anisotropy `((xx - yy) / 2, xy)`.
fn horizontal(w: &SoftIron) -> (f32, f32) {
    (0.5 * (w.xx - w.yy), w.xy)
}

fn learned(rec: &FlightRecord<N>) -> SoftIron {
    rec.final_calibration.expect("calibration").soft_iron
}

fn fly(s: &Scenario, soft_iron: SoftIronConfig) -> FlightRecord<N> {
    let config = PipelineConfig {
        soft_iron,
        ..PipelineConfig::default()
    };
    let rec = fly_with::<N>(s, &Calibration::empty(), config, |_, _| {});
    assert!(!rec.non_finite, "{}", s.name);
    rec
}

const OFF: SoftIronConfig = SoftIronConfig {
    prior_sigma: 0.0,
    ..SoftIronConfig::DEFAULT
};

#[test]
fn a_rich_flight_learns_the_horizontal_anisotropy() {
    let mut ratios = Vec::new();
    for seed in 0..5 {
        let s = Scenario::soft_iron_rich(seed);
        let t = truth(&s);
        let rec = fly(&s, SoftIronConfig::DEFAULT);
        let w = learned(&rec);
        let (ta, txy) = horizontal(&t);
        let (la, lxy) = horizontal(&w);
        let before = (ta * ta + txy * txy).sqrt();
        let after = ((la - ta).powi(2) + (lxy - txy).powi(2)).sqrt();
        println!(
            "rich seed {seed}: horizontal anisotropy error {after:.4} (identity {before:.4}); learned {w:?}, truth {t:?}"
        );
        // The vertical entries move only as far as the tilts show them.
        for (l, t) in [(w.xz, t.xz), (w.yz, t.yz)] {
            assert!(
                (l - t).abs() <= t.abs() + 0.02,
                "seed {seed}: vertical entry {l} against the truth {t}"
            );
        }
        ratios.push(after / before);
    }
    ratios.sort_by(f32::total_cmp);
    let median = ratios[ratios.len() / 2];
    println!(
        "rich: error / identity's, median {median:.2}, worst {:.2}",
        ratios[ratios.len() - 1]
    );
    // At least halved on the median vehicle, and nearer the truth than the
    // identity on every one.
    assert!(median <= 0.5, "median ratio {median:.2}");
    assert!(ratios.iter().all(|&r| r < 1.0), "{ratios:?}");
}

/// Nothing is learned where the flight shows nothing: a take-off and hover,
/// and a level flight forward and back at one heading.
#[test]
fn a_flight_at_one_heading_leaves_the_identity() {
    let scripts = [
        ("hover", Script::Hover { duration_s: 120.0 }),
        (
            "one heading",
            Script::Segments(
                [Segment::hover(8.0)]
                    .into_iter()
                    .chain((0..6).flat_map(|_| {
                        [
                            Segment::run(5.0, 6.0),
                            Segment::run(0.0, 4.0),
                            Segment::run(-5.0, 6.0),
                            Segment::run(0.0, 4.0),
                        ]
                    }))
                    .collect(),
            ),
        ),
    ];
    for (name, script) in scripts {
        for seed in 0..3 {
            let s = Scenario::soft_iron_rich(seed).with_script(script.clone());
            let w = learned(&fly(&s, SoftIronConfig::DEFAULT));
            println!("{name} seed {seed}: {w:?}");
            let e = w.to_array();
            for (v, i) in e.iter().zip([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]) {
                assert!((v - i).abs() <= 0.005, "{name} seed {seed}: {w:?}");
            }
        }
    }
}

/// The held-out set of the issue: three vehicles with soft iron alone
/// (scale +-5 %, cross terms +-3 %), the standard flight; heading RMS over
/// its last 40 % with the learner off and on, and the same vehicles without
/// soft iron (the floor).
#[test]
fn soft_iron_alone_costs_no_more_than_a_degree() {
    let mut before = Vec::new();
    let mut after = Vec::new();
    for seed in 100..103 {
        let s = Scenario::soft_iron_only(seed, 0.05, 0.03);
        let off = fly(&s, OFF).final_stats(0.4).rms;
        let rec = fly(&s, SoftIronConfig::DEFAULT);
        let on = rec.final_stats(0.4).rms;
        println!(
            "soft iron alone seed {seed}: heading RMS {off:.2} -> {on:.2} deg; learned {:?}, truth {:?}; {:?}",
            learned(&rec),
            truth(&s),
            rec.final_diagnostics.map(|d| d.soft_iron)
        );
        let mut clean = s.clone();
        clean.sensors.mag_soft_iron = None;
        let none = fly(&clean, SoftIronConfig::DEFAULT);
        println!(
            "  without soft iron {:.2} deg; hard iron off by {:.1} % (none {:.1} %)",
            none.final_stats(0.4).rms,
            rec.hard_iron_error_pct.last().unwrap(),
            none.hard_iron_error_pct.last().unwrap()
        );
        assert!(
            on <= off + 0.05,
            "seed {seed}: {on:.2} deg against {off:.2}"
        );
        before.push(off);
        after.push(on);
    }
    before.sort_by(f64::total_cmp);
    after.sort_by(f64::total_cmp);
    println!(
        "soft iron alone: median {:.2} -> {:.2} deg, worst {:.2} -> {:.2}",
        before[1], after[1], before[2], after[2]
    );
    // Better on the median and the worst vehicle, and no vehicle worse.
    assert!(after[1] <= 0.95 * before[1], "median {:.2} deg", after[1]);
    assert!(
        after[2] <= 0.9 * before[2],
        "worst {:.2} against {:.2}",
        after[2],
        before[2]
    );
}

/// The hostile vehicles' compasses run at 10-100 Hz, some on every tick:
/// each flight's turns still reach the soft-iron stage as pairs, and the
/// horizontal anisotropy it applies goes towards the truth's, not away
/// (the stage once never learned where a block had fewer ticks than the
/// hard-iron solve has parts).
#[test]
fn every_compass_rate_feeds_the_soft_iron_stage() {
    let mut closer = 0;
    for seed in 0..10 {
        let s = Scenario::hostile(seed);
        let rec = fly(&s, SoftIronConfig::DEFAULT);
        let d = rec.final_diagnostics.expect("diagnostics").soft_iron;
        let (w, t) = (learned(&rec), truth(&s));
        let off = |a: &SoftIron, b: &SoftIron| {
            ((a.xx - a.yy) / 2.0 - (b.xx - b.yy) / 2.0).hypot(a.xy - b.xy)
        };
        let before = off(&SoftIron::IDENTITY, &t);
        let after = off(&w, &t);
        println!(
            "hostile seed {seed}: {} pairs, {} skipped; anisotropy off by {before:.4} -> {after:.4}",
            d.rows, d.skipped
        );
        assert!(d.rows >= 40, "seed {seed}: {} pairs", d.rows);
        assert!(
            after <= before + 0.002,
            "seed {seed}: {before:.4} -> {after:.4}"
        );
        closer += usize::from(after < 0.8 * before);
    }
    assert!(
        closer >= 7,
        "{closer} of 10 went a fifth of the way or more"
    );
}
