//! Simulates a hexacopter flight and reports the raw tilt-compensated heading
//! error against the truth.
//!
//! ```sh
//! cargo run --release --example simulate -- [--seed N]
//! ```

use multirotor_compass::Tilt;
use multirotor_compass::heading::{HeadingConfig, angle_diff, true_heading};
use multirotor_compass::sim::{Scenario, Simulator};

fn main() {
    let mut seed = 1u64;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seed" => seed = args.next().and_then(|s| s.parse().ok()).unwrap_or(seed),
            other => {
                eprintln!("unknown argument {other}");
                std::process::exit(2);
            }
        }
    }
    let scenario = Scenario::standard(seed);
    let decl = scenario.env.declination_told_rad;
    let mut sim = Simulator::new(scenario);
    let mut errs = Vec::new();
    while let Some(tick) = sim.step(None) {
        let r = &tick.row;
        let Ok(tilt) = Tilt::from_euler(r.roll_rad, r.pitch_rad) else {
            continue;
        };
        if let Ok(h) = true_heading(r.mag_g, &tilt, decl, &HeadingConfig::default()) {
            errs.push(angle_diff(h, tick.truth.yaw_rad).to_degrees().abs());
        }
    }
    errs.sort_by(f32::total_cmp);
    let rms = (errs.iter().map(|e| e * e).sum::<f32>() / errs.len().max(1) as f32).sqrt();
    let p95 = errs.get(errs.len() * 95 / 100).copied().unwrap_or(f32::NAN);
    let max = errs.last().copied().unwrap_or(f32::NAN);
    println!(
        "raw heading error over {} ticks: RMS {rms:.2} deg, p95 {p95:.2} deg, max {max:.2} deg",
        errs.len()
    );
}
