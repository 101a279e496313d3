//! Flies the crate's simulator on the host and writes what the firmware replays:
//! the standard flight of a hexacopter (every IMU tick), its GNSS samples, the
//! start of its ground ramp, and the calibration firmware would boot with.
//! Also puts `memory.x` where the linker finds it.

#[path = "src/record.rs"]
#[allow(dead_code)]
mod record;

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::PathBuf;

use multirotor_compass::motor_fit::{MotorFit, MotorFitConfig};
use multirotor_compass::sim::{Scenario, Simulator};
use multirotor_compass::trace::TraceRow;

/// Seed of the simulated flight; any seed gives a representative flight.
const SEED: u64 = 7;
/// Ramp ticks replayed on the target to time `MotorFit::push`: the start
/// baseline and the first motor's ramp.
const RAMP_TICKS: usize = 5_000;

fn put_f32s(out: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// Microseconds from the first row, plus one (the pipeline's time base).
fn time_us(row: &TraceRow, t0: f64) -> u32 {
    let us = ((row.t_s - t0) * 1e6).round() as u64 + 1;
    u32::try_from(us).expect("flight shorter than 71 minutes")
}

fn motors(row: &TraceRow) -> [f32; record::MOTORS] {
    let mut m = [0.0; record::MOTORS];
    for (d, s) in m.iter_mut().zip(&row.motors) {
        *d = *s;
    }
    m
}

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=src/record.rs");
    println!("cargo:rerun-if-changed=build.rs");

    let scenario = Scenario::standard(SEED);
    let vehicle = scenario.vehicle.clone();
    let flight = Simulator::run(scenario);
    let t0 = flight.rows.first().map_or(0.0, |r| r.t_s);
    let mut ticks = Vec::with_capacity(flight.rows.len() * record::FLIGHT_LEN);
    let mut gnss = Vec::new();
    for row in &flight.rows {
        let mut flags = 0;
        if let (true, Some(v)) = (row.gnss, row.vel_ned_m_s) {
            flags |= record::GNSS;
            put_f32s(&mut gnss, &v);
        }
        if let Some(f) = row.fwd_only {
            flags |= record::FWD_KNOWN | if f { record::FWD_ONLY } else { 0 };
        }
        let gyro = row
            .gyro_rad_s
            .inspect(|_| flags |= record::GYRO)
            .unwrap_or_default();
        let accel = row
            .acc_m_s2
            .inspect(|_| flags |= record::ACCEL)
            .unwrap_or_default();
        let supply = row
            .supply_v
            .inspect(|_| flags |= record::SUPPLY)
            .unwrap_or_default();
        ticks.extend_from_slice(&time_us(row, t0).to_le_bytes());
        ticks.extend_from_slice(&flags.to_le_bytes());
        put_f32s(
            &mut ticks,
            &[
                row.mag_g.x,
                row.mag_g.y,
                row.mag_g.z,
                row.roll_rad,
                row.pitch_rad,
            ],
        );
        put_f32s(&mut ticks, &motors(row));
        put_f32s(
            &mut ticks,
            &[gyro.x, gyro.y, gyro.z, accel.x, accel.y, accel.z, supply],
        );
    }
    assert_eq!(ticks.len(), flight.rows.len() * record::FLIGHT_LEN);

    let ramp_trace = Simulator::run(Scenario::motor_ramp(vehicle, SEED));
    let r0 = ramp_trace.rows.first().map_or(0.0, |r| r.t_s);
    // The motor model firmware would have fitted on the ground.
    let mut fit =
        MotorFit::<{ record::MOTORS }>::new(MotorFitConfig::default()).expect("default fit config");
    for row in &ramp_trace.rows {
        fit.push(
            u64::from(time_us(row, r0)),
            row.mag_g,
            &motors(row),
            row.supply_v,
        )
        .expect("the simulated ramp starts with a baseline");
    }
    let model = fit.solve().expect("the simulated ramp fits").model;
    let mut ramp = Vec::with_capacity(RAMP_TICKS * record::RAMP_LEN);
    for row in ramp_trace.rows.iter().take(RAMP_TICKS) {
        ramp.extend_from_slice(&time_us(row, r0).to_le_bytes());
        put_f32s(&mut ramp, &[row.mag_g.x, row.mag_g.y, row.mag_g.z]);
        put_f32s(&mut ramp, &motors(row));
        put_f32s(&mut ramp, &[row.supply_v.unwrap_or_default()]);
    }

    fs::write(out.join("flight.bin"), &ticks).expect("write flight.bin");
    fs::write(out.join("gnss.bin"), &gnss).expect("write gnss.bin");
    fs::write(out.join("ramp.bin"), &ramp).expect("write ramp.bin");
    let mut consts = String::new();
    writeln!(consts, "/// Declination the flight's trace gives, rad.").unwrap();
    writeln!(
        consts,
        "pub const DECLINATION_RAD: f32 = {:?};",
        flight.meta.declination_rad as f32
    )
    .unwrap();
    writeln!(
        consts,
        "/// Motor model fitted on the host from the vehicle's simulated ground ramp."
    )
    .unwrap();
    writeln!(
        consts,
        "pub const MOTOR_COEFFS: [[[f32; 3]; 3]; {}] = {:?};",
        record::MOTORS,
        model.coeffs
    )
    .unwrap();
    writeln!(consts, "/// Reference voltage of that model, V.").unwrap();
    writeln!(
        consts,
        "pub const MOTOR_REFERENCE_V: Option<f32> = {:?};",
        model.reference_voltage_v
    )
    .unwrap();
    fs::write(out.join("consts.rs"), consts).expect("write consts.rs");
}
