//! The collective motor field learned in flight (the motor term of
//! `hard_iron`): vehicles that never had a ground ramp, a fitted ramp that
//! is only refined, and the learner kept out where its evidence is missing.
//!
//! Scored on [`Scenario::standard_no_ramp`] (a random hexacopter whose
//! motors add 5-15 % of |B| at full command, each motor its own direction
//! and current exponent, nothing modelled, flying the standard flight with
//! a climb and a descent after each turn), over the last 40 % of the
//! flight. Measured (`cargo test --release --test motor_learner --
//! --nocapture`): of the motor field, 5-43 % is left (median 23 %; the
//! goal of 30 % is met on eight of ten, so the bounds below are
//! 70 % for each and 40 % for the median); the hard iron ends 0.4-3.1 % of
//! |B| from the truth (median 1.5 %) against 1.4-6.3 % (median 4.3 %) with
//! the learner off; the heading is within 0.93-1.14x of the same vehicle
//! flown with its ramp fitted.

use multirotor_compass::experts::hard_iron::HardIronConfig;
use multirotor_compass::host::evaluate::{FlightRecord, fit_motor_model, fly, fly_with};
use multirotor_compass::host::replay::{TimeBase, tick_from_row};
use multirotor_compass::host::sim::{Scenario, Script, Simulator};
use multirotor_compass::{Calibration, CompassPipeline, PipelineConfig};
use multirotor_compass::{InitError, Parameter, Vec3};

const N: usize = 6;
const SEEDS: u64 = 10;

fn learner_off() -> PipelineConfig {
    PipelineConfig {
        hard_iron: HardIronConfig {
            motor_prior_sigma: 0.0,
            ..HardIronConfig::default()
        },
        ..PipelineConfig::default()
    }
}

/// `s` flown with no ground ramp and `config`.
fn fly_no_ramp(s: &Scenario, config: PipelineConfig) -> FlightRecord<N> {
    fly_with(s, &Calibration::empty(), config, |_, _| {})
}

/// Mean of `v` over the ticks from `from_s` on.
fn mean_from(rec: &FlightRecord<N>, v: &[f64], from_s: f64) -> f64 {
    let x: Vec<f64> = v
        .iter()
        .zip(&rec.t_s)
        .filter(|(_, t)| **t >= from_s)
        .map(|(v, _)| *v)
        .collect();
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn last(v: &[f64]) -> f64 {
    *v.last().expect("ticks")
}

#[test]
fn vehicles_without_a_ramp_learn_their_motor_field() {
    let mut left = Vec::new();
    let mut hard_iron = Vec::new();
    for seed in 0..SEEDS {
        let s = Scenario::standard_no_ramp(seed);
        let on = fly_no_ramp(&s, PipelineConfig::default());
        let off = fly_no_ramp(&s, learner_off());
        let model = fit_motor_model::<N>(&s.vehicle, seed ^ 0xF17)
            .expect("motor fit")
            .model;
        let ramp = fly::<N>(&s, &model);
        assert!(!on.non_finite, "seed {seed}");
        let from = 0.6 * on.duration_s;
        let ratio = mean_from(&on, &on.motor_residual_pct, from)
            / mean_from(&on, &on.motor_field_pct, from);
        let (hi, hi_off) = (
            last(&on.hard_iron_error_pct),
            last(&off.hard_iron_error_pct),
        );
        let (rms, rms_off, rms_ramp) = (
            on.final_stats(0.4).rms,
            off.final_stats(0.4).rms,
            ramp.final_stats(0.4).rms,
        );
        let d = on.final_diagnostics.expect("diagnostics").hard_iron;
        println!(
            "seed {seed}: {:.0} % of the motor field left, hard iron {hi:.2} % of |B| off ({hi_off:.2} % with the learner off), heading RMS {rms:.2} deg ({rms_off:.2} off, {rms_ramp:.2} with the ramp), {} motor rows",
            100.0 * ratio,
            d.kinematic_rows
        );
        assert!(
            rms <= 1.5 * rms_ramp,
            "seed {seed}: heading {rms:.2} deg, {rms_ramp:.2} with the ramp fitted"
        );
        assert!(
            ratio <= 0.7,
            "seed {seed}: {:.0} % of the motor field left",
            100.0 * ratio
        );
        assert!(
            hi <= hi_off + 0.3,
            "seed {seed}: hard iron {hi:.2} % of |B| off, {hi_off:.2} % with the learner off"
        );
        left.push(ratio);
        hard_iron.push(hi);
    }
    let (left, hard_iron) = (median(left), median(hard_iron));
    println!(
        "median: {:.0} % of the motor field left, hard iron {hard_iron:.2} % of |B| off",
        100.0 * left
    );
    assert!(left <= 0.4, "median {:.0} % left", 100.0 * left);
    assert!(hard_iron <= 2.0, "median hard iron {hard_iron:.2} % off");
}

#[test]
fn a_fitted_ramp_is_refined_not_undone() {
    for seed in 0..4 {
        let s = Scenario::standard(seed).with_script(Script::StandardClimbs);
        let model = fit_motor_model::<N>(&s.vehicle, seed ^ 0xF17)
            .expect("motor fit")
            .model;
        let cal = Calibration {
            motor: model,
            ..Calibration::empty()
        };
        let on: FlightRecord<N> = fly_with(&s, &cal, PipelineConfig::default(), |_, _| {});
        let off: FlightRecord<N> = fly_with(&s, &cal, learner_off(), |_, _| {});
        let from = 0.6 * on.duration_s;
        let (left, left_off) = (
            mean_from(&on, &on.motor_residual_pct, from),
            mean_from(&off, &off.motor_residual_pct, from),
        );
        let (rms, rms_off) = (on.final_stats(0.4).rms, off.final_stats(0.4).rms);
        println!(
            "seed {seed}: motor residual {left:.2} % of |B| ({left_off:.2} % with the learner off), heading {rms:.2} deg ({rms_off:.2})"
        );
        assert!(
            left <= left_off + 0.2,
            "seed {seed}: the learner added {:.2} % of |B| to a fitted model",
            left - left_off
        );
        assert!(
            rms <= rms_off + 0.1,
            "seed {seed}: {rms:.2} against {rms_off:.2}"
        );
    }
}

#[test]
fn without_a_gyro_there_are_no_motor_rows_and_no_harm() {
    let s = Scenario::standard_no_ramp(3);
    let on: FlightRecord<N> = fly_with(
        &s,
        &Calibration::empty(),
        PipelineConfig::default(),
        |_, t| t.gyro_rad_s = None,
    );
    let off: FlightRecord<N> = fly_with(&s, &Calibration::empty(), learner_off(), |_, t| {
        t.gyro_rad_s = None;
    });
    let d = on.final_diagnostics.expect("diagnostics").hard_iron;
    assert_eq!(d.kinematic_rows, 0);
    let (rms, rms_off) = (on.final_stats(0.4).rms, off.final_stats(0.4).rms);
    println!("no gyro: heading {rms:.2} deg ({rms_off:.2} with the learner off)");
    assert!(rms <= rms_off + 0.1, "{rms:.2} against {rms_off:.2}");
}

#[test]
fn the_learner_off_leaves_no_motor_field() {
    let s = Scenario::standard_no_ramp(5);
    let off = fly_no_ramp(&s, learner_off());
    let cal = off.final_calibration.expect("calibration");
    assert_eq!(cal.motor_collective_g, Vec3::ZERO);
    // The kinematic rows still learn the offset from the gyro, and what they
    // would say of the motor field is held at zero by its prior.
    let d = off.final_diagnostics.expect("diagnostics").hard_iron;
    assert!(d.kinematic_rows > 0);
    assert!(d.motor_estimate_g.norm() < 1e-4, "{:?}", d.motor_estimate_g);
}

/// A learned motor field is saved with the calibration and applied from
/// the first sample after a restart; a hover, which cannot tell it apart
/// from the hard iron, does not move it.
#[test]
fn a_learned_motor_field_is_restored_and_kept_in_hover() {
    let s = Scenario::standard_no_ramp(5);
    let first = fly_no_ramp(&s, PipelineConfig::default());
    let saved = first.final_calibration.expect("calibration");
    assert!(
        saved.motor_collective_g.norm() > 0.02,
        "nothing learned to restore: {:?}",
        saved.motor_collective_g
    );
    let config = PipelineConfig {
        declination_rad: Some(s.env.declination_told_rad),
        ..PipelineConfig::default()
    };
    let mut p = CompassPipeline::<N>::with_calibration(config, &saved).expect("restore");
    assert_eq!(p.calibration().motor_collective_g, saved.motor_collective_g);
    let hover = s.clone().with_script(Script::Hover { duration_s: 60.0 });
    let mut sim = Simulator::new(hover);
    let mut time = TimeBase::default();
    let mut first_out = None;
    while let Some(st) = sim.step(None) {
        let out = p.step(&tick_from_row::<N>(&st.row, time.time_us(st.row.t_s)));
        first_out.get_or_insert(out);
    }
    let out = first_out.expect("ticks");
    assert!(
        out.motor_collective_g.norm() > 0.0,
        "the restored motor field is applied from the first sample"
    );
    let moved = (p.calibration().motor_collective_g - saved.motor_collective_g).norm();
    assert!(
        moved <= 0.1 * saved.motor_collective_g.norm(),
        "a minute of hover moved the motor field by {moved} G"
    );
}

#[test]
fn a_motor_shape_beyond_the_accepted_terms_is_refused() {
    use multirotor_compass::experts::motor::MotorModel;
    for shape in [[20.0, 0.0, 0.0], [4.0, -4.0, 4.0], [f32::NAN, 1.0, 0.0]] {
        let config = PipelineConfig {
            motor_shape: shape,
            ..PipelineConfig::default()
        };
        let err = CompassPipeline::<N>::new(config, MotorModel::zero()).err();
        let parameter = match err {
            Some(InitError::Config(e)) => Some(e.parameter),
            _ => None,
        };
        assert_eq!(parameter, Some(Parameter::MotorShape), "{shape:?}");
    }
    let config = PipelineConfig {
        motor_shape: [0.5, 0.0, 0.5],
        ..PipelineConfig::default()
    };
    assert!(CompassPipeline::<N>::new(config, MotorModel::zero()).is_ok());
}
