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
//! For a log, the flights it holds and the one taken (`--flight K` for
//! another, `--flight all` for the whole log), the samples the importer
//! dropped as implausible and its notes on the file go to stderr.
//!
//! Output paths are checked before any work, and each file is written whole
//! or not at all; a closed stdout (`replay ... | head`) ends the printing,
//! not the run.
//!
//! `--start-from-autopilot` restores the trace's `autopilot_hard_iron_g` (the
//! recording autopilot's ground calibration) as the starting hard iron, as
//! firmware restores a saved calibration, and says at the end whether the
//! flight confirmed it, contradicted it (it is then dropped) or neither.

#[macro_use]
#[path = "support/console.rs"]
mod console;
#[path = "support/log_args.rs"]
mod log_args;
#[path = "support/plot.rs"]
mod plot;

use std::io::Write;
use std::process::ExitCode;

use console::Say;

use multirotor_compass::host::calibration_file;
use multirotor_compass::host::import::{LogFormat, read_log};
use multirotor_compass::host::replay::{ReplayRun, replay_run, write_outputs};
use multirotor_compass::host::report::{
    FLYING_COMMAND, HardIronComparison, HeadingErrors, all_stats, flying_stats,
};
use multirotor_compass::host::trace::{Trace, read_trace_file};
use multirotor_compass::with_motor_count;
use multirotor_compass::{Calibration, Output, Status};

fn main() -> ExitCode {
    console::run_tool("replay", tool)
}

/// The tool on its arguments (without the program name): the exit status.
pub fn tool(args: Vec<String>, out: &mut dyn Write, err: &mut dyn Write) -> u8 {
    let (mut out, mut err) = (Say::new(out), Say::new(err));
    match run(args, &mut out, &mut err) {
        Ok(()) => 0,
        Err(e) => {
            say!(err, "replay: {e}");
            if e.starts_with("usage") { 2 } else { 1 }
        }
    }
}

fn run(mut args: Vec<String>, out: &mut Say, err: &mut Say) -> Result<(), String> {
    let usage = format!(
        "usage: replay CALIBRATION|none FLIGHT.csv|LOG.ulg|LOG.bin OUT.csv [--plot OUT.svg] \
         [--start-from-autopilot] [options]\n\
         options for a log:\n{}",
        log_args::HELP
    );
    if args.iter().any(|a| a == "--help" || a == "-h") {
        say!(out, "{usage}");
        return Ok(());
    }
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
    // Nothing is computed before the outputs are known to be writable.
    console::check_writable(out_path)?;
    if let Some(p) = &plot_path {
        console::check_writable(p)?;
    }
    let trace = if LogFormat::from_path(flight).is_some() {
        let imported = read_log(flight, &import_opts).map_err(|e| e.to_string())?;
        log_args::report(err, "replay", &imported.report);
        imported.trace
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
    console::write_file(out_path, |w| write_outputs(w, &trace, &outputs))?;
    let given = outputs.iter().filter(|o| o.heading_rad.is_ok()).count();
    say!(
        out,
        "{} rows replayed, {given} with a heading, written to {out_path}",
        outputs.len()
    );
    // Why the others have none, by reason: a summary scored on fewer rows
    // must say so.
    let mut why: Vec<(String, usize)> = Vec::new();
    for o in &outputs {
        if let Err(e) = o.heading_rad {
            let reason = format!("{e:?}");
            match why.iter_mut().find(|(r, _)| *r == reason) {
                Some((_, n)) => *n += 1,
                None => why.push((reason, 1)),
            }
        }
    }
    why.sort_by_key(|w| core::cmp::Reverse(w.1));
    for (reason, n) in &why {
        say!(out, "  {n} rows without a heading: {reason}");
    }
    if diagnostics.compass_held > 0 {
        let rows = outputs
            .iter()
            .filter(|o| o.status.contains(Status::COMPASS_HELD))
            .count();
        say!(
            out,
            "  {rows} compass samples held out by the gyro gate (turned against the gyro)"
        );
    }
    if let Some(last) = outputs.last() {
        let h = last.hard_iron_g;
        say!(
            out,
            "final hard iron ({:.4}, {:.4}, {:.4}) G, heading bias {:.2} deg",
            h.x,
            h.y,
            h.z,
            last.yaw_bias_rad.to_degrees()
        );
    }
    let w = diagnostics.soft_iron.applied;
    let row = |w: &multirotor_compass::SoftIron| {
        format!(
            "xx {:.4} yy {:.4} zz {:.4} xy {:.4} xz {:.4} yz {:.4}",
            w.xx, w.yy, w.zz, w.xy, w.xz, w.yz
        )
    };
    say!(
        out,
        "soft iron learned ({} pairs): {}",
        diagnostics.soft_iron.rows,
        row(&w)
    );
    match trace.meta.autopilot_soft_iron() {
        Some(ap) => say!(out, "soft iron of the autopilot:      {}", row(&ap)),
        None => say!(out, "soft iron of the autopilot: not in the trace"),
    }
    if from_autopilot {
        let hi = &diagnostics.hard_iron;
        let zero = trace
            .meta
            .autopilot_hard_iron_g()
            .is_some_and(|h| h.norm_squared() == 0.0);
        say!(
            out,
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
        Some(f) => say!(
            out,
            "Earth field (World Magnetic Model at {:.4}, {:.4}): {:.3} G, inclination {:.1} deg, declination {:.2} deg",
            f.position.latitude_deg,
            f.position.longitude_deg,
            f.strength_g,
            f.inclination_rad.to_degrees(),
            f.declination_rad.to_degrees()
        ),
        None => say!(
            out,
            "Earth field: no model (the trace has no GNSS position or no date)"
        ),
    }
    say!(
        out,
        "learned: field strength {} (as this compass sees it), inclination {}",
        gauss(field_strength_g),
        deg(diagnostics.inclination_rad)
    );
    let hi = &diagnostics.hard_iron;
    let (m, e, sd) = (hi.motor_collective_g, hi.motor_estimate_g, hi.motor_sigma_g);
    say!(
        out,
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
    report_against_reference(out, &trace, &outputs, plot_path.as_deref())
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
    out: &mut Say,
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
    say!(
        out,
        "heading against the reference heading, {flown} of {} rows flown (mean motor command >= {FLYING_COMMAND})",
        trace.rows.len()
    );
    say!(out, "  {:<36}    RMS     p95     max  (deg)", "");
    let mut series = vec![("raw compass", &e.raw), ("pipeline", &e.pipeline)];
    if !e.autopilot.is_empty() {
        series.push(("autopilot's calibrated compass", &e.autopilot));
    }
    for (name, errs) in &series {
        for (label, s) in [("flown", flying_stats(errs)), ("all rows", all_stats(errs))] {
            if s.count == 0 {
                continue;
            }
            say!(
                out,
                "  {name:<36} {:6.2}  {:6.2}  {:6.2}   {label}",
                s.rms,
                s.p95,
                s.max
            );
        }
    }
    if let Some(h) = HardIronComparison::of(trace, outputs) {
        let l = h.learned_g;
        let learned = format!("hard iron learned ({:.4}, {:.4}, {:.4}) G", l.x, l.y, l.z);
        match (h.autopilot_g, h.difference_g()) {
            (Some(a), Some(d)) => say!(
                out,
                "{learned}, the autopilot's ({:.4}, {:.4}, {:.4}) G{}: {:.4} G apart",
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
            _ => say!(out, "{learned}"),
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
        say!(out, "plot written to {path}");
    }
    Ok(())
}
