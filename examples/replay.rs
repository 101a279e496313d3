//! Replays a flight trace, or an autopilot log, through `CompassPipeline`.
//!
//! ```sh
//! cargo run --release --example replay -- CALIBRATION|none FLIGHT.csv|LOG.ulg|LOG.bin OUT.csv \
//!     [--plot OUT.svg] [--start-from-autopilot] [import options]
//! ```
//!
//! `CALIBRATION` is a file written by the `fit` example, or `none` for no
//! motor model. A `.ulg` or `.bin` log is imported in memory first, with the
//! same options as the `import` example. Writes one output row per input row
//! (see the README) and, on the terminal, the heading against the trace's
//! reference heading (`ref_yaw`, or `true_yaw` for a simulated trace) when it
//! has one: the raw compass, the pipeline and the autopilot's own calibrated
//! field side by side, and the learned hard iron beside the autopilot's.
//!
//! `--start-from-autopilot` restores the trace's `autopilot_hard_iron_g` (the
//! recording autopilot's ground calibration) as the starting hard iron, as
//! firmware restores a saved calibration, and says at the end whether the
//! flight confirmed it, contradicted it (it is then dropped) or neither.

#[path = "support/log_args.rs"]
mod log_args;
#[path = "support/plot.rs"]
mod plot;

use std::process::ExitCode;

use multirotor_compass::host::calibration_file;
use multirotor_compass::host::import::{LogFormat, import_file};
use multirotor_compass::host::replay::{ReplayRun, replay_run, write_outputs};
use multirotor_compass::host::report::{
    FLYING_COMMAND, HardIronComparison, HeadingErrors, all_stats, flying_stats,
};
use multirotor_compass::host::trace::{Trace, read_trace_file};
use multirotor_compass::pipeline::{Calibration, Output};
use multirotor_compass::with_motor_count;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("replay: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let usage = format!(
        "usage: replay CALIBRATION|none FLIGHT.csv|LOG.ulg|LOG.bin OUT.csv [--plot OUT.svg] \
         [--start-from-autopilot] [options]\n\
         options for a log:\n{}",
        log_args::HELP
    );
    let import_opts = log_args::take_import_options(&mut args)?;
    let from_autopilot = take_flag(&mut args, "--start-from-autopilot");
    let (cal_path, flight, out_path) = match args.as_slice() {
        [c, f, o, ..] => (c.as_str(), f.as_str(), o.as_str()),
        _ => return Err(usage),
    };
    let plot_path = match &args[3..] {
        [] => None,
        [flag, p] if flag == "--plot" => Some(p.clone()),
        _ => return Err(usage),
    };
    let trace = if LogFormat::from_path(flight).is_some() {
        import_file(flight, &import_opts).map_err(|e| e.to_string())?
    } else {
        read_trace_file(flight).map_err(|e| format!("{flight}: {e}"))?
    };
    let n = trace.rows.first().map_or(0, |r| r.motors.len());
    let cal_file = if cal_path == "none" {
        None
    } else {
        let text = std::fs::read_to_string(cal_path).map_err(|e| format!("{cal_path}: {e}"))?;
        Some(calibration_file::from_json(&text).map_err(|e| format!("{cal_path}: {e}"))?)
    };
    let outputs = with_motor_count!(n, N => {
        let mut cal = Calibration::<N>::empty();
        if let Some(f) = &cal_file {
            cal.motor = f.motor_model::<N>().map_err(|e| format!("{cal_path}: {e}"))?;
        }
        if from_autopilot {
            cal.hard_iron_g = trace
                .meta
                .autopilot_hard_iron_g()
                .ok_or_else(|| format!("{flight}: no autopilot_hard_iron_g to start from"))?;
        }
        replay_run(&trace, &cal, true).map_err(|e| e.to_string())?
    })
    .ok_or_else(|| format!("{flight}: {n} motors; 1 to 12 are supported"))?;

    let ReplayRun {
        outputs,
        earth_field,
        diagnostics,
        field_strength_g,
    } = outputs;
    let file = std::fs::File::create(out_path).map_err(|e| format!("{out_path}: {e}"))?;
    write_outputs(std::io::BufWriter::new(file), &trace, &outputs)
        .map_err(|e| format!("{out_path}: {e}"))?;
    let given = outputs.iter().filter(|o| o.heading_rad.is_ok()).count();
    println!(
        "{} rows replayed, {given} with a heading, written to {out_path}",
        outputs.len()
    );
    if let Some(last) = outputs.last() {
        let h = last.hard_iron_g;
        println!(
            "final hard iron ({:.4}, {:.4}, {:.4}) G, heading bias {:.2} deg",
            h.x,
            h.y,
            h.z,
            last.yaw_bias_rad.to_degrees()
        );
    }
    if from_autopilot {
        let hi = &diagnostics.hard_iron;
        let zero = trace
            .meta
            .autopilot_hard_iron_g()
            .is_some_and(|h| h.norm_squared() == 0.0);
        println!(
            "the autopilot's hard iron, restored: {}",
            if zero {
                "zero (the trace's field is calibrated already), which is a cold start"
            } else if hi.calibration_dropped {
                "dropped, the flight contradicts it (learned as from cold)"
            } else if hi.calibration_confirmed {
                "kept, the flight confirms it"
            } else {
                "kept, the flight neither confirms nor contradicts it"
            }
        );
    }
    let deg = |r: Option<f32>| {
        r.map_or("unknown".to_string(), |r| {
            format!("{:.1} deg", r.to_degrees())
        })
    };
    let gauss = |g: Option<f32>| g.map_or("unknown".to_string(), |g| format!("{g:.3} G"));
    match earth_field {
        Some(f) => println!(
            "Earth field (World Magnetic Model at {:.4}, {:.4}): {:.3} G, inclination {:.1} deg, declination {:.2} deg",
            f.position.latitude_deg,
            f.position.longitude_deg,
            f.strength_g,
            f.inclination_rad.to_degrees(),
            f.declination_rad.to_degrees()
        ),
        None => println!("Earth field: no model (the trace has no GNSS position or no date)"),
    }
    println!(
        "learned: field strength {} (as this compass sees it), inclination {}",
        gauss(field_strength_g),
        deg(diagnostics.inclination_rad)
    );
    let hi = &diagnostics.hard_iron;
    let (m, e, sd) = (hi.motor_collective_g, hi.motor_estimate_g, hi.motor_sigma_g);
    println!(
        "collective motor field at motor term 1: applied ({:.4}, {:.4}, {:.4}) G, estimate ({:.4}, {:.4}, {:.4}) +- ({:.4}, {:.4}, {:.4}) G, reference term {}",
        m.x,
        m.y,
        m.z,
        e.x,
        e.y,
        e.z,
        sd.x,
        sd.y,
        sd.z,
        hi.motor_reference
            .map_or("unknown".to_string(), |h| format!("{h:.3}"))
    );
    report_against_reference(&trace, &outputs, plot_path.as_deref())
}

/// Removes `flag` from `args`; `true` when it was there.
fn take_flag(args: &mut Vec<String>, flag: &str) -> bool {
    let before = args.len();
    args.retain(|a| a != flag);
    args.len() != before
}

/// Heading error against `ref_yaw` (or `true_yaw`): the raw compass, the
/// pipeline and the autopilot's calibrated field, on the flown rows and on all.
fn report_against_reference(
    trace: &Trace,
    outputs: &[Output],
    plot: Option<&str>,
) -> Result<(), String> {
    let e = HeadingErrors::of(trace, outputs);
    if e.pipeline.is_empty() {
        return Ok(());
    }
    let flown = trace
        .rows
        .iter()
        .filter(|r| multirotor_compass::host::report::flying(r))
        .count();
    println!(
        "heading against the reference heading, {flown} of {} rows flown (mean motor command >= {FLYING_COMMAND})",
        trace.rows.len()
    );
    println!("  {:<36}    RMS     p95     max  (deg)", "");
    let mut series = vec![("raw compass", &e.raw), ("pipeline", &e.pipeline)];
    if !e.autopilot.is_empty() {
        series.push(("autopilot's calibrated compass", &e.autopilot));
    }
    for (name, errs) in &series {
        for (label, s) in [("flown", flying_stats(errs)), ("all rows", all_stats(errs))] {
            if s.count == 0 {
                continue;
            }
            println!(
                "  {name:<36} {:6.2}  {:6.2}  {:6.2}   {label}",
                s.rms, s.p95, s.max
            );
        }
    }
    if let Some(h) = HardIronComparison::of(trace, outputs) {
        let l = h.learned_g;
        print!("hard iron learned ({:.4}, {:.4}, {:.4}) G", l.x, l.y, l.z);
        match (h.autopilot_g, h.difference_g()) {
            (Some(a), Some(d)) => println!(
                ", the autopilot's ({:.4}, {:.4}, {:.4}) G{}: {:.4} G apart",
                a.x,
                a.y,
                a.z,
                if trace.meta.value("autopilot_cal_applied") == Some("1") {
                    " (its calibration is already applied to mag_*)"
                } else {
                    ""
                },
                d
            ),
            _ => println!(),
        }
    }
    if let Some(path) = plot {
        let points = |v: &[(f64, f64, bool)]| {
            let p: Vec<(f64, f64)> = v.iter().map(|e| (e.0, e.1)).collect();
            plot::decimate(&p, 4000)
        };
        let panels = [plot::Panel {
            title: "heading error against the reference".into(),
            y_label: "deg".into(),
            series: series
                .iter()
                .map(|(name, errs)| plot::Series {
                    name: (*name).into(),
                    points: points(errs),
                })
                .collect(),
        }];
        plot::write_svg(path, "t (s)", &panels)?;
        println!("plot written to {path}");
    }
    Ok(())
}
