//! Motor interference: the ground-ramp fit (eq. 8) against the simulator, and
//! the fitted model (eq. 9) subtracted during simulated flights.
//!
//! Figures are printed with `cargo test --release --test motor -- --nocapture`.

use multirotor_compass::Vec3;
use multirotor_compass::experts::motor::MotorModel;
use multirotor_compass::experts::motor_fit::{
    FitError, MotorFit, MotorFitConfig, MotorFitReport, Rejection, SampleUse,
};
use multirotor_compass::host::sim::{Airframe, Scenario, SimTick, Simulator, Vehicle};
use multirotor_compass::host::trace::TraceRow;

const HEX: usize = 6;

fn time_us(row: &TraceRow) -> u64 {
    (row.t_s * 1.0e6).round() as u64
}

fn commands<const N: usize>(row: &TraceRow) -> [f32; N] {
    row.motors.as_slice().try_into().expect("motor count")
}

/// The ground-ramp rows of `vehicle`, seeded.
fn ramp_rows(vehicle: &Vehicle, seed: u64) -> Vec<TraceRow> {
    Simulator::run(Scenario::motor_ramp(vehicle.clone(), seed)).rows
}

/// Fits the rows, each passed through `edit` first (`None` drops the row).
fn fit_rows<const N: usize>(
    rows: &[TraceRow],
    mut edit: impl FnMut(usize, &TraceRow) -> Option<TraceRow>,
) -> Result<MotorFitReport<N>, FitError> {
    let mut fit = MotorFit::<N>::new(MotorFitConfig::default()).unwrap();
    for (i, row) in rows.iter().enumerate() {
        let Some(r) = edit(i, row) else { continue };
        let used = fit.push(
            time_us(&r),
            r.mag_g.unwrap(),
            &commands::<N>(&r),
            r.supply_v,
        )?;
        if let SampleUse::Rejected(why) = used {
            // Simulated ramps are clean; only edited rows may be refused.
            assert!(r != *row, "row {i} refused: {why:?}");
        }
    }
    fit.solve()
}

/// The flight of `scenario` flown by `vehicle`, open loop.
fn flight(mut scenario: Scenario, vehicle: &Vehicle) -> Vec<SimTick> {
    scenario.vehicle = vehicle.clone();
    let mut sim = Simulator::new(scenario);
    let mut ticks = Vec::new();
    while let Some(t) = sim.step(None) {
        ticks.push(t);
    }
    ticks
}

/// `(RMS of the truth, RMS of truth - model)` over a flight, gauss, with the
/// model evaluated at the row's voltage when `use_voltage`.
fn residual(model: &MotorModel<HEX>, ticks: &[SimTick], use_voltage: bool) -> (f64, f64) {
    let (mut truth2, mut err2) = (0.0f64, 0.0f64);
    for t in ticks {
        let v = if use_voltage { t.row.supply_v } else { None };
        let est = model
            .interference(&commands::<HEX>(&t.row), v)
            .unwrap()
            .field_g;
        let e = t.truth.motor_g - est;
        truth2 += t.truth.motor_g.norm_squared() as f64;
        err2 += e.norm_squared() as f64;
    }
    let n = ticks.len() as f64;
    ((truth2 / n).sqrt(), (err2 / n).sqrt())
}

#[test]
fn fitted_model_removes_95_percent_of_the_interference_in_flight() {
    let mut worst = 0.0f64;
    for seed in 0..20u64 {
        let vehicle = Vehicle::random(Airframe::Hex, 100 + seed);
        let report = fit_rows::<HEX>(&ramp_rows(&vehicle, 200 + seed), |_, r| Some(r.clone()))
            .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        for (k, m) in report.motors.iter().enumerate() {
            // 17 s of ramp at 200 Hz.
            assert!(m.samples > 3390 && m.samples <= 3400, "motor {k}: {m:?}");
            assert!(m.span > 0.99 && m.span <= 1.0, "motor {k}: {m:?}");
            for a in m.axes {
                // The residual is the 3 mG noise plus the cubic's misfit of u^p
                // and the current's 40 ms lag behind the command.
                assert!(
                    a.residual_rms_g > 0.0028 && a.residual_rms_g < 0.0040,
                    "{a:?}"
                );
            }
        }
        let ticks = flight(Scenario::standard(300 + seed), &vehicle);
        let (truth, err) = residual(&report.model, &ticks, true);
        let ratio = err / truth;
        worst = worst.max(ratio);
        eprintln!(
            "seed {seed}: motor interference RMS {:.2} mG, residual {:.3} mG ({:.2} %)",
            truth * 1e3,
            err * 1e3,
            ratio * 100.0
        );
        // A vehicle with no interference would make the ratio meaningless.
        assert!(truth > 0.01, "seed {seed}: {truth}");
        assert!(ratio <= 0.05, "seed {seed}: {:.2} %", ratio * 100.0);
    }
    eprintln!("worst residual over 20 vehicles: {:.2} %", worst * 100.0);
}

/// Random coefficients with magnitudes in [0.005, 0.05] G and random signs.
fn random_cubic(seed: u64) -> [[[f32; 3]; 3]; HEX] {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut c = [[[0.0; 3]; 3]; HEX];
    for v in c.iter_mut().flatten().flatten() {
        let mag = 0.005 + 0.045 * next();
        *v = if next() < 0.5 { -mag } else { mag };
    }
    c
}

/// A noise-free ramp with the timings of the simulator's ground test (5 s
/// baseline, per motor 3 s off, 8 s up, 1 s hold, 8 s down, 5 s baseline) at
/// 200 Hz, the field an exact cubic of the command, plus a 2 mG linear drift.
fn exact_ramp(model: &MotorModel<HEX>) -> Vec<(u64, Vec3, [f32; HEX])> {
    let base = Vec3::new(0.18, -0.07, 0.46);
    let drift = Vec3::new(0.002, -0.001, 0.0015) * (1.0 / 130.0);
    let mut out = Vec::new();
    let n = (130.0 * 200.0) as usize;
    for i in 0..n {
        let t = i as f32 / 200.0;
        let mut u = [0.0f32; HEX];
        let rel = t - 5.0;
        if rel >= 0.0 {
            let k = (rel / 20.0) as usize;
            let local = rel - k as f32 * 20.0 - 3.0;
            if k < HEX && local >= 0.0 {
                u[k] = if local < 8.0 {
                    local / 8.0
                } else if local < 9.0 {
                    1.0
                } else {
                    (1.0 - (local - 9.0) / 8.0).max(0.0)
                };
            }
        }
        let f = base + model.interference(&u, None).unwrap().field_g + drift * t;
        out.push((i as u64 * 5_000, f, u));
    }
    out
}

#[test]
fn exact_cubic_ramp_gives_the_coefficients_within_one_percent() {
    for seed in 1..=5u64 {
        let truth = MotorModel::<HEX> {
            coeffs: random_cubic(seed),
            reference_voltage_v: None,
        };
        let mut fit = MotorFit::<HEX>::new(MotorFitConfig::default()).unwrap();
        for (t, f, u) in exact_ramp(&truth) {
            fit.push(t, f, &u, None).unwrap();
        }
        let r = fit.solve().unwrap();
        let mut worst = 0.0f32;
        for (k, motor) in truth.coeffs.iter().enumerate() {
            for (axis, row) in motor.iter().enumerate() {
                for (i, &c) in row.iter().enumerate() {
                    let got = r.model.coeffs[k][axis][i];
                    let rel = (got - c).abs() / c.abs();
                    worst = worst.max(rel);
                    assert!(
                        rel <= 0.01,
                        "seed {seed} motor {k} axis {axis} [{i}]: {got} vs {c}"
                    );
                }
            }
        }
        eprintln!(
            "seed {seed}: worst relative coefficient error {:.4} %",
            worst * 100.0
        );
        assert_eq!(r.model.reference_voltage_v, None);
        let d = r.drift_g_per_s.unwrap() * 130.0;
        assert!(
            (d - Vec3::new(0.002, -0.001, 0.0015)).norm() < 1e-4,
            "{d:?}"
        );
    }
}

#[test]
fn bad_ramps_give_typed_errors_never_a_panic() {
    let vehicle = Vehicle::random(Airframe::Hex, 7);
    let rows = ramp_rows(&vehicle, 8);
    let running = |r: &TraceRow| r.motors.iter().position(|&u| u > 0.0);

    // Motor 3 never ramped.
    let never = fit_rows::<HEX>(&rows, |_, r| {
        let mut r = r.clone();
        if let Some(u) = r.motors.get_mut(2) {
            *u = 0.0;
        }
        Some(r)
    });
    assert_eq!(never.unwrap_err(), FitError::NeverRamped { motor: 3 });

    // Every row of motor 5 is NaN: each is refused, then motor 5 is missing.
    let mut nan_rows = 0;
    let mut fit = MotorFit::<HEX>::new(MotorFitConfig::default()).unwrap();
    for r in &rows {
        let mut field = r.mag_g.unwrap();
        if running(r) == Some(4) {
            field.y = f32::NAN;
        }
        let used = fit
            .push(time_us(r), field, &commands::<HEX>(r), r.supply_v)
            .unwrap();
        if running(r) == Some(4) {
            assert_eq!(used, SampleUse::Rejected(Rejection::NonFinite));
            nan_rows += 1;
        }
    }
    assert!(nan_rows > 3000);
    assert_eq!(fit.solve().unwrap_err(), FitError::NeverRamped { motor: 5 });

    // Scattered NaN rows, a repeated time and two motors on: refused, and the
    // fit is the same as without those rows.
    let clean = fit_rows::<HEX>(&rows, |_, r| Some(r.clone())).unwrap();
    let mut fit = MotorFit::<HEX>::new(MotorFitConfig::default()).unwrap();
    let mut refused = 0;
    for (i, r) in rows.iter().enumerate() {
        let cmd = commands::<HEX>(r);
        fit.push(time_us(r), r.mag_g.unwrap(), &cmd, r.supply_v)
            .unwrap();
        if i % 97 == 0 && i > 0 {
            let mut bad = vec![
                (time_us(r) + 1, Vec3::new(f32::NAN, 0.0, 0.0), cmd),
                (time_us(r), r.mag_g.unwrap(), cmd),
                (time_us(r) + 1, r.mag_g.unwrap(), [f32::INFINITY; HEX]),
            ];
            if i % 2000 < 97 {
                bad.push((time_us(r) + 1, r.mag_g.unwrap(), [0.5; HEX]));
            }
            for (t, f, c) in bad {
                assert!(matches!(
                    fit.push(t, f, &c, r.supply_v),
                    Ok(SampleUse::Rejected(_))
                ));
                refused += 1;
            }
        }
    }
    assert_eq!(fit.progress().rejected, refused);
    let noisy = fit.solve().unwrap();
    // The two-motors-on rows were also steps, so a little more settling was skipped.
    for (a, b) in noisy.motors.iter().zip(clean.motors.iter()) {
        assert!(a.samples <= b.samples && a.samples + 400 > b.samples);
        for (x, y) in a.axes.iter().zip(b.axes.iter()) {
            assert!(
                (x.full_command_g - y.full_command_g).abs() < 5e-4,
                "{x:?} {y:?}"
            );
        }
    }

    // Motor 4 stuck at 0.6 while it should ramp.
    let stuck = fit_rows::<HEX>(&rows, |_, r| {
        let mut r = r.clone();
        if running(&r) == Some(3) {
            r.motors[3] = 0.6;
        }
        Some(r)
    });
    assert!(
        // What span is left is the 0.02 V noise of the voltage reading.
        matches!(stuck, Err(FitError::SpanTooNarrow { motor: 4, span }) if span < 0.01),
        "{stuck:?}"
    );

    // Motor 6 logged at 4 Hz only: too few samples.
    let few = fit_rows::<HEX>(&rows, |i, r| {
        (running(r) != Some(5) || i % 50 == 0).then(|| r.clone())
    });
    assert!(
        matches!(few, Err(FitError::TooFewSamples { motor: 6, samples }) if samples < 100),
        "{few:?}"
    );

    // The ramp cut before its end baseline.
    let cut = fit_rows::<HEX>(&rows[..rows.len() - 1000], |_, r| Some(r.clone()));
    assert_eq!(cut.unwrap_err(), FitError::NoEndBaseline);

    // Motors started at once: no start baseline.
    let early = fit_rows::<HEX>(&rows[1700..], |_, r| Some(r.clone()));
    assert_eq!(early.unwrap_err(), FitError::NoBaseline);
}

#[test]
fn voltage_aware_model_tracks_battery_sag() {
    let mut rows = Vec::new();
    for seed in 0..5u64 {
        let vehicle = Vehicle::random(Airframe::Hex, 500 + seed);
        let report =
            fit_rows::<HEX>(&ramp_rows(&vehicle, 600 + seed), |_, r| Some(r.clone())).unwrap();
        let v_ref = report.model.reference_voltage_v.unwrap();
        // The simulator's pack is 25.2 V, read with 0.02 V noise.
        assert!((v_ref - 25.2).abs() < 0.01, "{v_ref}");
        let ticks = flight(Scenario::battery_sag(700 + seed), &vehicle);
        let (truth, aware) = residual(&report.model, &ticks, true);
        let (_, paper) = residual(&report.model, &ticks, false);
        eprintln!(
            "sag seed {seed}: interference RMS {:.2} mG, residual voltage-aware {:.3} mG ({:.2} %), paper {:.3} mG ({:.2} %)",
            truth * 1e3,
            aware * 1e3,
            aware / truth * 100.0,
            paper * 1e3,
            paper / truth * 100.0
        );
        rows.push((aware / truth, paper / truth));
        assert!(aware / truth <= 0.05, "seed {seed}");
        assert!(aware < 0.5 * paper, "seed {seed}: {aware} vs {paper}");
    }
    let mean = |f: fn(&(f64, f64)) -> f64| rows.iter().map(f).sum::<f64>() / rows.len() as f64;
    eprintln!(
        "battery sag, mean over 5 vehicles: voltage-aware {:.2} %, paper {:.2} %",
        mean(|r| r.0) * 100.0,
        mean(|r| r.1) * 100.0
    );
}
