//! Host cost per call (criterion): the whole `step` and each stage alone.
//!
//! ```sh
//! cargo bench --bench step -- --warm-up-time 0.5 --measurement-time 1
//! ```
//!
//! Every input is a real simulated tick: for each airframe (quad N = 4, hexa
//! N = 6, octo N = 8) the vehicle's motor model is fitted on its simulated
//! ground ramp, its standard flight is simulated, and the rows are turned into
//! ticks with `replay::tick_from_row`, all before anything is timed. The
//! pipeline is then warmed on the first [`WARM_S`] seconds of the flight, so
//! the timed ticks run the converged estimators' steady path.
//!
//! The flights run a 400 Hz IMU, a 100 Hz compass and 5 Hz GNSS.
//!
//! - `step/N/stream`: the rest of the flight tick after tick (a compass
//!   sample on one in four, GNSS on one in 80), restarting from the warm
//!   state when it runs out: the mean per IMU tick.
//! - `step/N/imu-only`, `step/N/compass`, `step/N/gnss`: one tick with no
//!   sample, with a compass sample, with a GNSS sample (and its compass
//!   sample), each on a fresh copy of the pipeline as it was just before
//!   that tick, cycling through 64 such ticks spread over the flight;
//!   copying is not timed.
//! - `stage/...`: each stage alone on the same data (N = 6), and
//!   `MotorFit::push` over the whole ground ramp; `gnss-yaw tick` is the
//!   GNSS yaw estimator as the pipeline steps it, per IMU tick, and beside
//!   it the same predicting every model on every tick (undecimated).

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BatchSize, Bencher, Criterion, criterion_group, criterion_main};
use multirotor_compass::Vec3;
use multirotor_compass::experts::frame::Tilt;
use multirotor_compass::experts::gnss_yaw::GnssYawEstimator;
use multirotor_compass::experts::hard_iron::{HardIronConfig, HardIronEstimator};
use multirotor_compass::experts::heading::{HeadingConfig, magnetic_heading};
use multirotor_compass::experts::motor::MotorModel;
use multirotor_compass::experts::motor_fit::{MotorFit, MotorFitConfig};
use multirotor_compass::experts::yaw_bias::{GnssVelocity, YawBiasEstimator, YawBiasInput};
use multirotor_compass::host::evaluate::fit_motor_model;
use multirotor_compass::host::replay::{TimeBase, tick_from_row};
use multirotor_compass::host::sim::{Scenario, Simulator};
use multirotor_compass::{CompassPipeline, PipelineConfig, Tick};

/// One tick's inputs to the GNSS yaw: interval, gyro, specific force, tilt, GNSS.
type GnssYawIn = (f32, Vec3, Vec3, Tilt, Option<GnssVelocity>);

/// Ticks before this are warm-up, s.
const WARM_S: u64 = 60;
/// (pipeline, tick) pairs per single-tick benchmark.
const PAIRS: usize = 64;
const SEED: u64 = 11;

/// A simulated vehicle: its fitted model, its flight as ticks, its ramp as ticks.
struct Data<const N: usize> {
    config: PipelineConfig,
    model: MotorModel<N>,
    flight: Vec<Tick<N>>,
    ramp: Vec<Tick<N>>,
}

fn ticks<const N: usize>(scenario: Scenario) -> Vec<Tick<N>> {
    let trace = Simulator::run(scenario);
    let mut time = TimeBase::default();
    trace
        .rows
        .iter()
        .map(|row| tick_from_row::<N>(row, time.time_us(row.t_s)))
        .collect()
}

fn data<const N: usize>(mut scenario: Scenario) -> Data<N> {
    // The rates firmware meets: a 400 Hz IMU, a 100 Hz compass, 5 Hz GNSS.
    scenario.sensors.imu_rate_hz = 400.0;
    scenario.sensors.mag_rate_hz = Some(100.0);
    let model = fit_motor_model::<N>(&scenario.vehicle, SEED)
        .expect("simulated ramp fits")
        .model;
    let ramp = ticks::<N>(Scenario::motor_ramp(scenario.vehicle.clone(), SEED));
    let config = PipelineConfig {
        declination_rad: Some(scenario.env.declination_told_rad),
        ..PipelineConfig::default()
    };
    Data {
        config,
        model,
        flight: ticks::<N>(scenario),
        ramp,
    }
}

fn warm_index<const N: usize>(ticks: &[Tick<N>]) -> usize {
    ticks
        .iter()
        .position(|t| t.time_us >= WARM_S * 1_000_000)
        .unwrap_or(0)
}

/// Times `f` on every item after `warm` in turn, starting over from a copy of
/// `warm` whenever the items run out (the copy is not timed).
fn stream<S: Clone, T>(b: &mut Bencher, warm: &S, items: &[T], mut f: impl FnMut(&mut S, &T)) {
    b.iter_custom(|iters| {
        let mut total = Duration::ZERO;
        let mut left = iters as usize;
        while left > 0 {
            let mut s = warm.clone();
            let n = left.min(items.len());
            let start = Instant::now();
            for item in &items[..n] {
                f(black_box(&mut s), black_box(item));
            }
            total += start.elapsed();
            left -= n;
        }
        total
    });
}

/// Times `f` on one (state, item) pair at a time, each on a fresh copy of the
/// state, cycling through `pairs` (the copies are not timed).
fn single<S: Clone, T>(b: &mut Bencher, pairs: &[(S, T)], mut f: impl FnMut(&mut S, &T)) {
    let mut next = 0;
    b.iter_batched_ref(
        || {
            let (s, t) = &pairs[next % pairs.len()];
            next += 1;
            (s.clone(), t)
        },
        |(s, t)| f(s, t),
        BatchSize::SmallInput,
    );
}

fn step_benches<const N: usize>(c: &mut Criterion, d: &Data<N>) {
    let mut p = CompassPipeline::new(d.config, d.model).expect("default config");
    let w = warm_index(&d.flight);
    for t in &d.flight[..w] {
        p.step(t);
    }
    let warm = p.clone();
    let rest = &d.flight[w..];
    // States just before a spread of IMU-only, compass and GNSS ticks.
    let stride = (rest.len() / PAIRS).max(1);
    let (mut imu_only, mut compass, mut gnss) = (Vec::new(), Vec::new(), Vec::new());
    for (i, t) in rest.iter().enumerate() {
        let kind = if t.field_g.is_some() {
            &mut compass
        } else {
            &mut imu_only
        };
        if t.gnss.is_none() && kind.len() < PAIRS && (i / stride) >= kind.len() {
            kind.push((p.clone(), *t));
        }
        if gnss.len() < PAIRS && t.gnss.is_some() && (i / stride) >= gnss.len() {
            gnss.push((p.clone(), *t));
        }
        p.step(t);
    }
    let mut g = c.benchmark_group(format!("step/{N}"));
    g.bench_function("stream", |b| {
        stream(b, &warm, rest, |p, t| {
            black_box(p.step(t));
        })
    });
    g.bench_function("imu-only", |b| {
        single(b, &imu_only, |p, t| {
            black_box(p.step(t));
        })
    });
    g.bench_function("compass", |b| {
        single(b, &compass, |p, t| {
            black_box(p.step(t));
        })
    });
    g.bench_function("gnss", |b| {
        single(b, &gnss, |p, t| {
            black_box(p.step(t));
        })
    });
    g.finish();
}

fn stage_benches(c: &mut Criterion, d: &Data<6>) {
    let w = warm_index(&d.flight);
    let hc = HeadingConfig::default();
    // Per tick: the motor-free field, the tilt, the interval and the inputs
    // the later stages see, from the pipeline's own outputs.
    let mut p = CompassPipeline::new(d.config, d.model).expect("default config");
    let mut hard_iron_in = Vec::new();
    let mut heading_in = Vec::new();
    let mut yaw_in = Vec::new();
    let mut last_us = None;
    for t in &d.flight {
        let out = p.step(t);
        let (Ok(tilt), Ok(m), Some(field)) = (
            t.attitude.tilt(),
            d.model.interference(&t.motors, t.supply_v),
            t.field_g,
        ) else {
            continue;
        };
        let dt_s = last_us.map_or(0.005, |l| (t.time_us - l) as f32 * 1e-6);
        last_us = Some(t.time_us);
        hard_iron_in.push((field - m.field_g, tilt.down(), dt_s));
        heading_in.push((out.field_g, tilt));
        if let Ok(h) = out.heading_rad {
            yaw_in.push(YawBiasInput {
                dt_s,
                heading_rad: h + out.yaw_bias_rad,
                tilt,
                gnss: t.gnss,
                forward_only: t.forward_only,
                gyro_rad_s: t.gyro_rad_s,
                accel_m_s2: t.accel_m_s2,
                heading_sin_cos: None,
            });
        }
    }
    let mut hi = HardIronEstimator::new(HardIronConfig::default()).expect("default config");
    let hw = w.min(hard_iron_in.len());
    for (f, down, dt) in &hard_iron_in[..hw] {
        hi.update(*f, 0.33, *down, None, *dt, true);
    }
    // The GNSS yaw as the pipeline feeds it: every tick integrated, a sample
    // queued on its tick, a part of its fusion on the others.
    let mut gnss_in = Vec::new();
    let mut last_us = None;
    for t in &d.flight {
        let dt_s = last_us.map_or(0.0025, |l| (t.time_us - l) as f32 * 1e-6);
        last_us = Some(t.time_us);
        if let (Ok(tilt), Some(w), Some(f)) = (t.attitude.tilt(), t.gyro_rad_s, t.accel_m_s2) {
            gnss_in.push((dt_s, w, f, tilt, t.gnss));
        }
    }
    let gnss_yaw_tick = |g: &mut GnssYawEstimator, (dt, w, f, tilt, gnss): &GnssYawIn| {
        let _ = g.integrate(*dt, *w, *f, tilt);
        match gnss {
            Some(v) => {
                let _ = g.push_gnss(v, true);
            }
            None => {
                g.advance();
            }
        }
    };
    let mut gy = GnssYawEstimator::new(d.config.gnss_yaw).expect("default config");
    let gw = w.min(gnss_in.len());
    for input in &gnss_in[..gw] {
        gnss_yaw_tick(&mut gy, input);
    }
    let mut yb = YawBiasEstimator::new(d.config.yaw_bias).expect("default config");
    let yw = w.min(yaw_in.len());
    for input in &yaw_in[..yw] {
        yb.update(input, true);
    }

    let mut g = c.benchmark_group("stage/6");
    g.bench_function("motor interference", |b| {
        let model = d.model;
        stream(b, &(), &d.flight, |_, t| {
            black_box(model.interference(&t.motors, t.supply_v).ok());
        })
    });
    g.bench_function("hard-iron update", |b| {
        stream(b, &hi, &hard_iron_in[hw..], |s, (f, down, dt)| {
            black_box(s.update(*f, 0.33, *down, None, *dt, true));
        })
    });
    g.bench_function("magnetic_heading", |b| {
        stream(b, &(), &heading_in, |_, (f, tilt): &(Vec3, Tilt)| {
            black_box(magnetic_heading(*f, tilt, &hc).ok());
        })
    });
    g.bench_function("Tilt::from_euler", |b| {
        stream(b, &(), &d.flight, |_, t| {
            black_box(t.attitude.tilt().ok());
        })
    });
    g.bench_function("yaw-bias update", |b| {
        stream(b, &yb, &yaw_in[yw..], |s, input| {
            black_box(s.update(input, true));
        })
    });
    g.bench_function("gnss-yaw tick", |b| {
        stream(b, &gy, &gnss_in[gw..], |s, input| {
            gnss_yaw_tick(s, input);
            black_box(s.estimate());
        })
    });
    g.bench_function("gnss-yaw tick, predicting every tick", |b| {
        stream(b, &gy, &gnss_in[gw..], |s, input| {
            gnss_yaw_tick(s, input);
            s.predict();
            black_box(s.estimate());
        })
    });
    g.bench_function("MotorFit::push", |b| {
        let fresh = MotorFit::<6>::new(MotorFitConfig::default()).expect("default config");
        stream(b, &fresh, &d.ramp, |fit, t| {
            if let Some(field) = t.field_g {
                black_box(fit.push(t.time_us, field, &t.motors, t.supply_v).ok());
            }
        })
    });
    g.finish();
}

fn benches(c: &mut Criterion) {
    let hexa = data::<6>(Scenario::standard(SEED));
    step_benches(c, &data::<4>(Scenario::quad(SEED)));
    step_benches(c, &hexa);
    step_benches(c, &data::<8>(Scenario::octo(SEED)));
    stage_benches(c, &hexa);
}

criterion_group! {
    name = step;
    // Short by default: these are regression figures, not publication ones.
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(1));
    targets = benches
}
criterion_main!(step);
