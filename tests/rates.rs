//! Sensors at their own rates: a 400 Hz IMU with a compass at 25–100 Hz,
//! its samples 0–20 ms old when they arrive, against the same flights with
//! a fresh compass sample on every tick.
//!
//! * The heading comes on every tick once the first sample is in, and its
//!   `field_age_s` never exceeds the compass interval plus the delay.
//! * Over the last 40 % of the standard flight the heading RMS is within
//!   0.3 deg of the every-tick flight, and the hard iron ends within 1 % of
//!   |B| of the truth, when the driver hands in each sample's age.
//! * Without the age, a 20 ms delay costs more; the figures are printed.

mod common;

use multirotor_compass::experts::motor::MotorModel;
use multirotor_compass::host::evaluate::fit_motor_model;
use multirotor_compass::host::replay::{TimeBase, tick_from_row};
use multirotor_compass::host::sim::{Scenario, Simulator};
use multirotor_compass::{CompassPipeline, NoHeading, PipelineConfig};

const N: usize = 6;
const IMU_HZ: f32 = 400.0;

struct Flight {
    rms_deg: f64,
    hard_iron_pct: f64,
    /// Ticks after the first compass sample without a heading.
    missing: usize,
    /// Largest `field_age_s` seen, s.
    max_age_s: f32,
}

fn scenario(seed: u64, rate_hz: Option<f32>, delay_s: f32) -> Scenario {
    let mut s = Scenario::standard(seed);
    s.sensors.imu_rate_hz = IMU_HZ;
    s.sensors.mag_rate_hz = rate_hz;
    s.sensors.mag_delay_s = delay_s;
    s
}

fn fly(s: Scenario, model: &MotorModel<N>, tell_age: bool) -> Flight {
    let config = PipelineConfig {
        declination_rad: Some(s.env.declination_told_rad),
        ..PipelineConfig::default()
    };
    let field = f64::from(s.env.field_g);
    let mut p = CompassPipeline::<N>::new(config, *model).expect("config");
    let mut sim = Simulator::new(s);
    let from = 0.6 * sim.duration_s();
    let mut time = TimeBase::default();
    let (mut believed, mut seen) = (None, false);
    let (mut sq, mut n, mut missing, mut max_age) = (0.0f64, 0usize, 0usize, 0.0f32);
    let mut hard_iron_pct = 0.0;
    while let Some(st) = sim.step(believed) {
        let mut tick = tick_from_row::<N>(&st.row, time.time_us(st.row.t_s));
        if tell_age {
            tick.field_age_us = st.truth.mag_age_s.map_or(0, |a| (a * 1e6).round() as u32);
        }
        seen |= tick.field_g.is_some();
        let out = p.step(&tick);
        believed = out.heading_rad.ok();
        if let Some(a) = out.field_age_s {
            max_age = max_age.max(a);
        }
        match out.heading_rad {
            Ok(h) if st.row.t_s >= from => {
                let e = common::angle_err(f64::from(h), f64::from(st.truth.yaw_rad)).to_degrees();
                sq += e * e;
                n += 1;
            }
            Err(NoHeading::NoField) if seen => missing += 1,
            _ => {}
        }
        hard_iron_pct = 100.0 * f64::from((out.hard_iron_g - st.truth.hard_iron_g).norm()) / field;
    }
    Flight {
        rms_deg: (sq / n.max(1) as f64).sqrt(),
        hard_iron_pct,
        missing,
        max_age_s: max_age,
    }
}

#[test]
fn a_slow_late_compass_gives_a_heading_every_tick_and_loses_little() {
    for seed in 0..3u64 {
        let model = fit_motor_model::<N>(&scenario(seed, None, 0.0).vehicle, seed ^ 0xF17)
            .expect("motor fit")
            .model;
        let base = fly(scenario(seed, None, 0.0), &model, true);
        println!(
            "seed {seed}: every tick: RMS {:.2} deg, hard iron {:.2} %",
            base.rms_deg, base.hard_iron_pct
        );
        for rate in [100.0f32, 50.0, 25.0] {
            for delay in [0.0f32, 0.01, 0.02] {
                let f = fly(scenario(seed, Some(rate), delay), &model, true);
                println!(
                    "seed {seed}: {rate:3} Hz, {:2.0} ms late: RMS {:.2} deg, hard iron {:.2} %, oldest field {:.1} ms",
                    1e3 * delay,
                    f.rms_deg,
                    f.hard_iron_pct,
                    1e3 * f.max_age_s
                );
                assert_eq!(f.missing, 0, "seed {seed} {rate} Hz {delay} s");
                let interval = 1.0 / rate + delay + 1.5 / IMU_HZ;
                assert!(
                    f.max_age_s <= interval,
                    "seed {seed} {rate} Hz {delay} s: field {} s old",
                    f.max_age_s
                );
                assert!(
                    f.rms_deg <= base.rms_deg + 0.3,
                    "seed {seed} {rate} Hz {delay} s: RMS {:.2} against {:.2}",
                    f.rms_deg,
                    base.rms_deg
                );
                assert!(
                    f.hard_iron_pct <= base.hard_iron_pct.max(0.5) + 1.0,
                    "seed {seed} {rate} Hz {delay} s: hard iron {:.2} % against {:.2} %",
                    f.hard_iron_pct,
                    base.hard_iron_pct
                );
            }
        }
        // Not told the age, the 20 ms are not undone: printed, not bounded.
        let blind = fly(scenario(seed, Some(50.0), 0.02), &model, false);
        println!(
            "seed {seed}: 50 Hz, 20 ms late, age not given: RMS {:.2} deg, hard iron {:.2} %",
            blind.rms_deg, blind.hard_iron_pct
        );
    }
}
