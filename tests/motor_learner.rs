//! The collective motor field learned in flight (`hard_iron`, motor term):
//! vehicles that never had a ground ramp.

use multirotor_compass::evaluate::{FlightRecord, fit_motor_model, fly, fly_with};
use multirotor_compass::pipeline::{Calibration, PipelineConfig};
use multirotor_compass::sim::Scenario;

const N: usize = 6;

fn mean_from(v: &[f64], t: &[f64], from: f64) -> f64 {
    let x: Vec<f64> = v.iter().zip(t).filter(|(_, t)| **t >= from).map(|(v, _)| *v).collect();
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

#[test]
fn explore() {
    for seed in 0..10 {
        let s = Scenario::standard_no_ramp(seed);
        let off = PipelineConfig {
            hard_iron: multirotor_compass::hard_iron::HardIronConfig {
                motor_prior_sigma: 0.0,
                ..Default::default()
            },
            ..PipelineConfig::default()
        };
        let learned: FlightRecord<N> = fly_with(&s, &Calibration::empty(), PipelineConfig::default(), |_, _| {});
        let plain: FlightRecord<N> = fly_with(&s, &Calibration::empty(), off, |_, _| {});
        let model = fit_motor_model::<N>(&s.vehicle, seed ^ 0xF17).expect("fit").model;
        let ramp = fly::<N>(&s, &model);
        let from = 0.6 * learned.duration_s;
        let field = mean_from(&learned.motor_field_pct, &learned.t_s, from);
        let left = mean_from(&learned.motor_residual_pct, &learned.t_s, from);
        let hi = *learned.hard_iron_error_pct.last().unwrap();
        let hi_plain = *plain.hard_iron_error_pct.last().unwrap();
        let d = learned.final_diagnostics.unwrap().hard_iron;
        println!(
            "seed {seed}: motor field {field:.2} % left {left:.2} % | HI {hi:.2} % (off {hi_plain:.2}) | heading {:.2} off {:.2} ramp {:.2} | m {:?} sd {:?} est {:?}",
            learned.final_stats(0.4).rms,
            plain.final_stats(0.4).rms,
            ramp.final_stats(0.4).rms,
            d.motor_field_g, d.motor_sigma_g, d.motor_estimate_g
        );
    }
}
