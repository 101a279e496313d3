//! Acceptance of the whole pipeline on simulated flights: 20 seeds of each
//! scenario, closed loop (the autopilot steers with the pipeline's heading)
//! and open loop (a recorded log replayed), scored over the last 40 % of the
//! flight against the simulator's truth.

use multirotor_compass::host::evaluate::{FlightRecord, fit_motor_model, fly};
use multirotor_compass::host::sim::{Scenario, Steering};

const SEEDS: u64 = 20;

struct Bound {
    rms_deg: f64,
    p95_deg: Option<f64>,
    /// Flights allowed beyond `rms_deg`/`p95_deg` (0 for the acceptance bound).
    exceedances: usize,
    /// No flight may go beyond this RMS, deg, whatever `exceedances` allows.
    ceiling_rms_deg: f64,
}

impl Bound {
    const fn strict(rms_deg: f64, p95_deg: Option<f64>) -> Self {
        Self {
            rms_deg,
            p95_deg,
            exceedances: 0,
            ceiling_rms_deg: rms_deg,
        }
    }
}

fn accept<const N: usize>(name: &str, make: fn(u64) -> Scenario, bound: Bound) {
    let mut failures: Vec<String> = Vec::new();
    let mut hard_failures: Vec<String> = Vec::new();
    let mut worst_rms: f64 = 0.0;
    let mut worst_p95: f64 = 0.0;
    for seed in 0..SEEDS {
        let base = make(seed);
        let model = fit_motor_model::<N>(&base.vehicle, seed ^ 0xF17)
            .unwrap_or_else(|e| panic!("{name} seed {seed}: motor fit failed: {e}"))
            .model;
        for steering in [Steering::ClosedLoop, Steering::OpenLoop] {
            let rec: FlightRecord<N> = fly(&base.clone().with_steering(steering), &model);
            assert!(
                !rec.non_finite,
                "{name} seed {seed} {steering:?}: non-finite output"
            );
            let s = rec.final_stats(0.4);
            let raw = rec.stage_stats(0, 0.6 * rec.duration_s);
            println!(
                "{name:<13} seed {seed:2} {steering:?}: RMS {:.2} p95 {:.2} max {:.2} deg (raw RMS {:.1}); {} ticks without heading",
                s.rms,
                s.p95,
                s.max,
                raw.rms,
                rec.missing_headings()
            );
            worst_rms = worst_rms.max(s.rms);
            worst_p95 = worst_p95.max(s.p95);
            let line = format!(
                "seed {seed} {steering:?}: RMS {:.2} p95 {:.2}",
                s.rms, s.p95
            );
            // The stage chain must really be doing the work, and never beyond the ceiling.
            if !(s.count > 0 && raw.rms > s.rms && s.rms <= bound.ceiling_rms_deg) {
                hard_failures.push(line.clone());
            }
            if !(s.rms <= bound.rms_deg && bound.p95_deg.is_none_or(|p| s.p95 <= p)) {
                failures.push(line);
            }
        }
    }
    println!("{name}: worst RMS {worst_rms:.2} deg, worst p95 {worst_p95:.2} deg");
    assert!(hard_failures.is_empty(), "{name}: {hard_failures:#?}");
    assert!(
        failures.len() <= bound.exceedances,
        "{name}: {} flights out of bounds: {failures:#?}",
        failures.len()
    );
}

/// The acceptance bound: every flight within 1.0 deg RMS and 2.0 deg p95.
///
/// Measured: worst 0.87 deg RMS, 1.77 deg p95. What is left is mostly the
/// simulated AHRS's tilt error (0.3 deg, wandering with a 2 s correlation
/// time): it biases the heading by `tan(inclination)` times itself (about
/// 0.5-0.7 deg RMS with a perfect heading bias) and, leaked as `g` times
/// itself into the levelled specific force, leaves the heading-bias estimate
/// up to 0.6 deg off (see the `yaw_bias` module docs).
#[test]
fn standard_hexacopter() {
    accept::<6>(
        "standard",
        Scenario::standard,
        Bound::strict(1.0, Some(2.0)),
    );
}

#[test]
fn windy_with_gusts() {
    accept::<6>("windy", Scenario::windy, Bound::strict(2.0, None));
}

#[test]
fn battery_sag() {
    accept::<6>(
        "battery-sag",
        Scenario::battery_sag,
        Bound::strict(2.0, None),
    );
}

#[test]
fn agricultural_hexacopter() {
    accept::<6>(
        "agricultural",
        Scenario::agricultural,
        Bound::strict(2.0, None),
    );
}

#[test]
fn quadcopter() {
    accept::<4>("quad", Scenario::quad, Bound::strict(2.0, None));
}

#[test]
fn octocopter() {
    accept::<8>("octo", Scenario::octo, Bound::strict(2.0, None));
}

#[test]
fn identical_output_on_a_second_run() {
    let base = Scenario::standard(7).with_steering(Steering::ClosedLoop);
    let model = fit_motor_model::<6>(&base.vehicle, 7).expect("fit").model;
    let a = fly(&base, &model);
    let b = fly(&base, &model);
    assert_eq!(a.outputs.len(), b.outputs.len());
    assert!(
        a.outputs == b.outputs,
        "outputs differ between two identical runs"
    );
}
