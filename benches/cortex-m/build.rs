//! Flies the crate's simulator on the host and writes what the firmware replays:
//! the first 100 s of the standard flight of a hexacopter (400 Hz IMU, 100 Hz
//! compass), its GNSS samples, the
//! start of its ground ramp, and the motor model fitted from the whole ramp.
//! Also puts `memory.x` where the linker finds it.

#[path = "src/record.rs"]
#[allow(dead_code)]
mod record;

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::PathBuf;

use multirotor_compass::Tick;
use multirotor_compass::host::evaluate::fit_motor_model;
use multirotor_compass::host::replay::{TimeBase, tick_from_row};
use multirotor_compass::host::sim::{Scenario, Simulator};
use multirotor_compass::{Attitude, Vec3};

/// Seed of the simulated flight; any seed gives a representative flight.
const SEED: u64 = 7;
/// Ramp ticks replayed on the target to time `MotorFit::push`: the start
/// baseline and the first motor's ramp.
const RAMP_TICKS: usize = 5_000;
/// Length of the flight replayed, µs.
const FLIGHT_US: u64 = 100_000_000;

const N: usize = record::MOTORS;

fn put_f32s(out: &mut Vec<u8>, v: &[f32]) {
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// The trace as the pipeline's ticks, converted as the host tools convert them.
fn ticks(scenario: Scenario) -> (Vec<Tick<N>>, f32) {
    let trace = Simulator::run(scenario);
    let mut time = TimeBase::default();
    let ticks = trace
        .rows
        .iter()
        .map(|row| tick_from_row::<N>(row, time.time_us(row.t_s)))
        .collect();
    (ticks, trace.meta.declination_rad as f32)
}

fn time_u32(t: &Tick<N>) -> u32 {
    u32::try_from(t.time_us).expect("a flight shorter than 71 minutes")
}

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=src/record.rs");
    println!("cargo:rerun-if-changed=build.rs");

    // The rates firmware meets: a 400 Hz IMU, a 100 Hz compass, 5 Hz GNSS.
    let mut scenario = Scenario::standard(SEED);
    scenario.sensors.imu_rate_hz = 400.0;
    scenario.sensors.mag_rate_hz = Some(100.0);
    // The motor model firmware would have fitted on the ground.
    let model = fit_motor_model::<N>(&scenario.vehicle, SEED)
        .expect("the simulated ramp fits")
        .model;
    let (ramp_ticks, _) = ticks(Scenario::motor_ramp(scenario.vehicle.clone(), SEED));
    let (mut flight, declination_rad) = ticks(scenario);
    // 400 Hz for the whole three minutes would not fit the 4 MiB of code
    // memory: the first 100 s (40 s of it from `WARM_US`) do.
    flight.retain(|t| t.time_us <= FLIGHT_US);

    let mut records = Vec::with_capacity(flight.len() * record::FLIGHT_LEN);
    let mut gnss = Vec::new();
    for t in &flight {
        let mut flags = 0;
        if let Some(g) = t.gnss {
            flags |= record::GNSS;
            put_f32s(
                &mut gnss,
                &[g.north_m_s, g.east_m_s, g.down_m_s.unwrap_or(0.0)],
            );
        }
        if let Some(f) = t.forward_only {
            flags |= record::FWD_KNOWN | if f { record::FWD_ONLY } else { 0 };
        }
        let gyro = t
            .gyro_rad_s
            .inspect(|_| flags |= record::GYRO)
            .unwrap_or_default();
        let accel = t
            .accel_m_s2
            .inspect(|_| flags |= record::ACCEL)
            .unwrap_or_default();
        let supply = t
            .supply_v
            .inspect(|_| flags |= record::SUPPLY)
            .unwrap_or_default();
        let Attitude::Euler { roll, pitch } = t.attitude else {
            panic!("traces carry roll and pitch");
        };
        let Vec3 { x, y, z } = t
            .field_g
            .inspect(|_| flags |= record::MAG)
            .unwrap_or_default();
        records.extend_from_slice(&time_u32(t).to_le_bytes());
        records.extend_from_slice(&flags.to_le_bytes());
        put_f32s(&mut records, &[x, y, z, roll, pitch]);
        put_f32s(&mut records, &t.motors);
        put_f32s(
            &mut records,
            &[gyro.x, gyro.y, gyro.z, accel.x, accel.y, accel.z, supply],
        );
        let (sr, cr) = f64::from(roll).sin_cos();
        let (sp, cp) = f64::from(pitch).sin_cos();
        put_f32s(
            &mut records,
            &[-sp as f32, (sr * cp) as f32, (cr * cp) as f32],
        );
    }
    assert_eq!(records.len(), flight.len() * record::FLIGHT_LEN);

    let mut ramp = Vec::with_capacity(RAMP_TICKS * record::RAMP_LEN);
    for t in ramp_ticks.iter().take(RAMP_TICKS) {
        let Vec3 { x, y, z } = t
            .field_g
            .expect("the ground ramp has the compass on every tick");
        ramp.extend_from_slice(&time_u32(t).to_le_bytes());
        put_f32s(&mut ramp, &[x, y, z]);
        put_f32s(&mut ramp, &t.motors);
        put_f32s(&mut ramp, &[t.supply_v.unwrap_or_default()]);
    }

    fs::write(out.join("flight.bin"), &records).expect("write flight.bin");
    fs::write(out.join("gnss.bin"), &gnss).expect("write gnss.bin");
    fs::write(out.join("ramp.bin"), &ramp).expect("write ramp.bin");
    let mut consts = String::new();
    writeln!(consts, "/// Declination the flight's trace gives, rad.").unwrap();
    writeln!(
        consts,
        "pub const DECLINATION_RAD: f32 = {:?};",
        declination_rad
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
