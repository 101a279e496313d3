//! The gyro gate (`pipeline::gate`): a compass sample that turns against the
//! gyro is held out, so a field the body does not carry cannot carry the
//! heading away, and clean flights hold nothing.
//!
//! Quad flights of the standard script with a fault the simulator makes
//! ([`Scenario::field_flown_past`]: a horizontal field of 0.2-0.35 |B| that
//! comes and goes over 0.9-5 s at 100-130 s; [`Scenario::stuck_compass`]: a
//! driver repeating its last reading for 1-3 s), against the same flight
//! without it. Measured (`cargo test --release --test gyro_gate --
//! --nocapture`), the worst departure over twelve vehicles:
//!
//! | fault | gate off | gate on |
//! |---|---|---|
//! | a field flown past | 33.8 deg | 13.8 deg |
//! | the compass stuck | 52.6 deg | 2.0 deg |
//!
//! The gate's floor is 15 deg: a field that turns the heading by less
//! passes, as it always did. Within 2 deg of the undisturbed flight again
//! 0.1 s after the field has gone and the compass has recovered: the
//! learners took nothing in.

use multirotor_compass::experts::motor::MotorModel;
use multirotor_compass::host::evaluate::{FlightRecord, fit_motor_model, fly_with};
use multirotor_compass::host::sim::Scenario;
use multirotor_compass::{Calibration, PipelineConfig, Status};

const N: usize = 4;
const SEEDS: u64 = 12;

/// The default configuration, or the same with the gate off (no hold at all).
fn config(gate: bool) -> PipelineConfig {
    let mut c = PipelineConfig::DEFAULT;
    if !gate {
        c.disturbance.gyro_hold_max_s = 0.0;
    }
    c
}

fn calibration(s: &Scenario, seed: u64) -> Calibration<N> {
    let motor = fit_motor_model::<N>(&s.vehicle, seed)
        .map(|r| r.model)
        .unwrap_or(MotorModel::zero());
    Calibration {
        motor,
        ..Calibration::empty()
    }
}

/// Worst departure from the same flight without the fault (the control),
/// deg, and the last time it was more than 2 deg, over all seeds; and the
/// gate's verdicts on the fault's own samples.
fn departure(faulty: impl Fn(u64) -> Scenario, gate: bool) -> (f64, f64) {
    let mut worst = (0.0f64, 0.0f64);
    for seed in 0..SEEDS {
        let s = faulty(seed);
        let mut clean = s.clone();
        clean.env.passing_field = None;
        clean.sensors.mag_stuck_s = None;
        let cal = calibration(&s, seed);
        let control = fly_with(&clean, &cal, config(gate), |_, _| {});
        let rec = fly_with(&s, &cal, config(gate), |_, _| {});
        assert!(!rec.non_finite, "seed {seed}");
        let n = rec.t_s.len().min(control.t_s.len());
        for i in 0..n {
            let t = rec.t_s[i];
            if let (Some(a), Some(b)) = (rec.stage_error_deg[3][i], control.stage_error_deg[3][i]) {
                let d = (a - b).abs();
                worst.0 = worst.0.max(d);
                if d > 2.0 {
                    worst.1 = worst.1.max(t - fault_end(&s));
                }
            }
        }
    }
    worst
}

/// When the scenario's fault ends, flight time, s.
fn fault_end(s: &Scenario) -> f64 {
    let passing = s
        .env
        .passing_field
        .map_or(0.0, |p| p.at_s + p.hold_s + 2.0 * p.ramp_s);
    let stuck = s.sensors.mag_stuck_s.map_or(0.0, |(from, len)| from + len);
    passing.max(stuck)
}

#[test]
fn a_field_flown_past_turns_the_heading_no_more_than_the_gate() {
    let (off, _) = departure(Scenario::field_flown_past, false);
    let (on, after) = departure(Scenario::field_flown_past, true);
    println!(
        "a field flown past: {off:.1} deg with the gate off, {on:.1} on (over 2 deg until {after:.1} s after it)"
    );
    // The fault is big enough to matter without the gate.
    assert!(off > 25.0, "{off:.1} deg without the gate");
    assert!(on < 16.0, "{on:.1} deg with the gate");
    assert!(after < 1.0, "over 2 deg until {after:.1} s after it");
}

#[test]
fn a_stuck_compass_is_held_out_and_leaves_nothing_behind() {
    let (off, _) = departure(Scenario::stuck_compass, false);
    let (on, after) = departure(Scenario::stuck_compass, true);
    println!(
        "a compass stuck for 1-3 s: {off:.1} deg with the gate off, {on:.1} on (over 2 deg until {after:.1} s after it)"
    );
    assert!(off > 30.0, "{off:.1} deg without the gate");
    assert!(on < 16.0, "{on:.1} deg with the gate");
    // Within 2 deg of the control again 2 s after the compass recovered:
    // the learners took nothing in.
    assert!(after < 2.0, "over 2 deg until {after:.1} s after it");
}

fn held_fraction<const M: usize>(rec: &FlightRecord<M>) -> f64 {
    let held = rec
        .outputs
        .iter()
        .filter(|o| o.status.contains(Status::COMPASS_HELD))
        .count();
    let fresh = rec
        .outputs
        .iter()
        .filter(|o| {
            o.status.contains(Status::FIELD_FRESH) || o.status.contains(Status::COMPASS_HELD)
        })
        .count();
    held as f64 / fresh.max(1) as f64
}

#[test]
fn clean_flights_hold_nothing_and_hostile_ones_next_to_nothing() {
    let mut worst_hostile: f64 = 0.0;
    for seed in 0..10 {
        let s = Scenario::standard(seed);
        let rec = fly_with::<6>(
            &s,
            &Calibration {
                motor: fit_motor_model::<6>(&s.vehicle, seed)
                    .map(|r| r.model)
                    .unwrap_or(MotorModel::zero()),
                ..Calibration::empty()
            },
            PipelineConfig::DEFAULT,
            |_, _| {},
        );
        assert_eq!(held_fraction(&rec), 0.0, "standard seed {seed}");
        let s = Scenario::hostile(seed);
        let rec = fly_with::<6>(
            &s,
            &Calibration::empty(),
            PipelineConfig::DEFAULT,
            |_, _| {},
        );
        worst_hostile = worst_hostile.max(held_fraction(&rec));
    }
    println!(
        "hostile flights: at most {:.3} % of samples held",
        100.0 * worst_hostile
    );
    assert!(worst_hostile < 0.005, "{:.3} % held", 100.0 * worst_hostile);
}
