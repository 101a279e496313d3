//! Fits the motor-interference model (paper eq. 8–9) to a ground-ramp trace
//! and writes the calibration file.
//!
//! ```sh
//! cargo run --release --example fit -- RAMP.csv CALIBRATION
//! ```
//!
//! `RAMP.csv` is a compass trace of kind `motor-ramp` (see the trace format):
//! vehicle still and level, all motors stopped, then each motor ramped up
//! and down alone, then all stopped again. The per-motor table is printed and
//! the calibration file (format `multirotor-compass-calibration-1`, see
//! `multirotor_compass::host::calibration_file`) is written to `CALIBRATION`. Any
//! error ends the program with a message and a non-zero exit status.

#[macro_use]
#[path = "support/console.rs"]
mod console;

use std::collections::BTreeMap;
use std::io::Write;
use std::process::ExitCode;

use console::Say;

use multirotor_compass::experts::motor_fit::{MotorFit, MotorFitConfig, MotorFitReport, SampleUse};
use multirotor_compass::host::calibration_file;
use multirotor_compass::host::trace::{Trace, TraceKind, read_trace_file};

const USAGE: &str = "usage: fit RAMP.csv CALIBRATION";

fn main() -> ExitCode {
    console::run_tool("fit", tool)
}

/// The tool on its arguments (without the program name): the exit status.
pub fn tool(args: Vec<String>, out: &mut dyn Write, err: &mut dyn Write) -> u8 {
    let (mut say, mut err) = (Say::new(out), Say::new(err));
    if args.iter().any(|a| a == "--help" || a == "-h") {
        say!(say, "{USAGE}");
        return 0;
    }
    let [ramp, cal] = args.as_slice() else {
        say!(err, "{USAGE}");
        return 2;
    };
    match run(ramp, cal, &mut say) {
        Ok(()) => 0,
        Err(e) => {
            say!(err, "fit: {e}");
            1
        }
    }
}

fn run(ramp: &str, out: &str, say: &mut Say) -> Result<(), String> {
    console::check_writable(out)?;
    let trace = read_trace_file(ramp).map_err(|e| format!("{ramp}: {e}"))?;
    if trace.meta.kind != TraceKind::MotorRamp {
        return Err(format!(
            "{ramp}: not a ground ramp (its metadata lacks `# kind=motor-ramp`)"
        ));
    }
    let motors = trace
        .rows
        .first()
        .map(|r| r.motors.len())
        .ok_or_else(|| format!("{ramp}: no data rows"))?;
    let json = match motors {
        1 => fit::<1>(&trace, say),
        2 => fit::<2>(&trace, say),
        3 => fit::<3>(&trace, say),
        4 => fit::<4>(&trace, say),
        5 => fit::<5>(&trace, say),
        6 => fit::<6>(&trace, say),
        7 => fit::<7>(&trace, say),
        8 => fit::<8>(&trace, say),
        9 => fit::<9>(&trace, say),
        10 => fit::<10>(&trace, say),
        11 => fit::<11>(&trace, say),
        12 => fit::<12>(&trace, say),
        n => Err(format!("{n} motors: this tool handles 1 to 12")),
    }
    .map_err(|e| format!("{ramp}: {e}"))?;
    console::write_file(out, |w| w.write_all(json.as_bytes()))?;
    say!(say, "calibration written to {out}");
    Ok(())
}

/// Fits an `N`-motor ramp; returns the calibration file's text.
fn fit<const N: usize>(trace: &Trace, say: &mut Say) -> Result<String, String> {
    let mut fit = MotorFit::<N>::new(MotorFitConfig::default()).map_err(|e| e.to_string())?;
    let t0 = trace
        .rows
        .iter()
        .map(|r| r.t_s)
        .find(|t| t.is_finite())
        .unwrap_or(0.0);
    let mut uses: BTreeMap<String, usize> = BTreeMap::new();
    for (i, row) in trace.rows.iter().enumerate() {
        // A row without a compass sample has nothing to fit.
        let Some(field) = row.mag_g else {
            *uses.entry("no compass sample".to_string()).or_default() += 1;
            continue;
        };
        let commands: [f32; N] = row.motors.as_slice().try_into().map_err(|_| {
            format!(
                "data row {}: {} motors, expected {N}",
                i + 1,
                row.motors.len()
            )
        })?;
        let rel = row.t_s - t0;
        let key = if rel.is_finite() && rel >= 0.0 {
            let time_us = (rel * 1.0e6).round() as u64;
            let used = fit
                .push(time_us, field, &commands, row.supply_v)
                .map_err(|e| format!("data row {} (t = {} s): {e}", i + 1, row.t_s))?;
            match used {
                SampleUse::Motor { .. } => "motor ramp".to_string(),
                SampleUse::StartBaseline => "start baseline".to_string(),
                SampleUse::TrailingBaseline => "motors off after a ramp".to_string(),
                SampleUse::Settling => "settling after a step".to_string(),
                SampleUse::Rejected(why) => format!("rejected: {why:?}"),
            }
        } else {
            "rejected: time not usable".to_string()
        };
        *uses.entry(key).or_default() += 1;
    }
    let report = fit.solve().map_err(|e| e.to_string())?;
    print_report(say, &report, &uses, trace.rows.len());
    Ok(calibration_file::to_json(&report))
}

fn print_report<const N: usize>(
    say: &mut Say,
    r: &MotorFitReport<N>,
    uses: &BTreeMap<String, usize>,
    rows: usize,
) {
    say!(say, "{rows} rows, {N} motors");
    for (what, n) in uses {
        say!(say, "  {n:>7}  {what}");
    }
    let b = r.baseline_g;
    say!(
        say,
        "baseline field: ({:.4}, {:.4}, {:.4}) G, |B| = {:.4} G",
        b.x,
        b.y,
        b.z,
        b.norm()
    );
    match r.drift_g_per_s {
        Some(d) => say!(
            say,
            "sensor drift: ({:.3}, {:.3}, {:.3}) mG/min",
            d.x * 6e4,
            d.y * 6e4,
            d.z * 6e4
        ),
        None => say!(say, "sensor drift: not measured (no end baseline)"),
    }
    match r.model.reference_voltage_v {
        Some(v) => say!(say, "reference voltage: {v:.2} V (voltage-aware model)"),
        None => say!(
            say,
            "reference voltage: none (the paper's command-only model)"
        ),
    }
    say!(say, "");
    say!(
        say,
        "motor axis  {:>11} {:>11} {:>11}  {:>8} {:>6}  {:>9} {:>7}",
        "a (G)",
        "b (G)",
        "c (G)",
        "rms (mG)",
        "R^2",
        "full (mG)",
        "full %"
    );
    for (k, m) in r.motors.iter().enumerate() {
        for (axis, a) in ["x", "y", "z"].iter().zip(m.axes.iter()) {
            say!(
                say,
                "{:>5} {:>4}  {:>11.6} {:>11.6} {:>11.6}  {:>8.3} {:>6.3}  {:>9.2} {:>7.2}",
                k + 1,
                axis,
                a.coeffs[0],
                a.coeffs[1],
                a.coeffs[2],
                a.residual_rms_g * 1e3,
                a.r_squared,
                a.full_command_g * 1e3,
                a.full_command_percent
            );
        }
        say!(
            say,
            "{:>5}  all  {} samples, command span {:.3}, condition {:.0}, |full| {:.2} mG",
            k + 1,
            m.samples,
            m.span,
            m.condition,
            m.full_command_g * 1e3
        );
    }
}
