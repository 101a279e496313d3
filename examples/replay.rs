//! Replays a flight trace through `CompassPipeline`.
//!
//! ```sh
//! cargo run --release --example replay -- CALIBRATION|none FLIGHT.csv OUT.csv [--plot OUT.svg]
//! ```
//!
//! `CALIBRATION` is a file written by the `fit` example, or `none` for no
//! motor model. Writes one output row per input row (see the README) and, on
//! the terminal, the heading against the trace's reference heading
//! (`ref_yaw`, or `true_yaw` for a simulated trace) when it has one.

#[path = "support/plot.rs"]
mod plot;

use std::process::ExitCode;

use multirotor_compass::calibration_file;
use multirotor_compass::heading::{HeadingConfig, angle_diff, true_heading};
use multirotor_compass::pipeline::{Calibration, Output};
use multirotor_compass::replay::{ErrorStats, replay, write_outputs};
use multirotor_compass::trace::{Trace, read_trace_file};
use multirotor_compass::{Tilt, with_motor_count};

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
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: replay CALIBRATION|none FLIGHT.csv OUT.csv [--plot OUT.svg]";
    let (cal_path, flight, out_path) = match args.as_slice() {
        [c, f, o, ..] => (c.as_str(), f.as_str(), o.as_str()),
        _ => return Err(usage.into()),
    };
    let plot_path = match &args[3..] {
        [] => None,
        [flag, p] if flag == "--plot" => Some(p.clone()),
        _ => return Err(usage.into()),
    };
    let trace = read_trace_file(flight).map_err(|e| format!("{flight}: {e}"))?;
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
        replay(&trace, &cal).map_err(|e| e.to_string())?
    })
    .ok_or_else(|| format!("{flight}: {n} motors; 1 to 12 are supported"))?;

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
    report_against_reference(&trace, &outputs, plot_path.as_deref())
}

/// Heading error against `ref_yaw` (or `true_yaw`), raw compass beside the pipeline.
fn report_against_reference(
    trace: &Trace,
    outputs: &[Output],
    plot: Option<&str>,
) -> Result<(), String> {
    let decl = trace.meta.declination_rad as f32;
    let mut raw_err = Vec::new();
    let mut out_err = Vec::new();
    for (row, out) in trace.rows.iter().zip(outputs) {
        let Some(reference) = row.ref_yaw_rad.or(row.true_yaw_rad) else {
            continue;
        };
        let t = row.t_s;
        if let Ok(tilt) = Tilt::from_euler(row.roll_rad, row.pitch_rad)
            && let Ok(h) = true_heading(row.mag_g, &tilt, decl, &HeadingConfig::default())
        {
            raw_err.push((t, angle_diff(h, reference).to_degrees() as f64));
        }
        if let Ok(h) = out.heading_rad {
            out_err.push((t, angle_diff(h, reference).to_degrees() as f64));
        }
    }
    if out_err.is_empty() {
        return Ok(());
    }
    let t_end = trace.rows.last().map_or(0.0, |r| r.t_s);
    let t_late = trace.rows.first().map_or(0.0, |r| r.t_s) * 0.4 + t_end * 0.6;
    println!("heading against the reference heading   RMS     p95     max  (deg)");
    for (name, e) in [("raw compass", &raw_err), ("pipeline", &out_err)] {
        let all = ErrorStats::of(e.iter().map(|p| p.1));
        let late = ErrorStats::of(e.iter().filter(|p| p.0 >= t_late).map(|p| p.1));
        println!(
            "  {name:<36} {:6.2}  {:6.2}  {:6.2}   whole trace",
            all.rms, all.p95, all.max
        );
        println!(
            "  {:<36} {:6.2}  {:6.2}  {:6.2}   last 40 %",
            "", late.rms, late.p95, late.max
        );
    }
    if let Some(path) = plot {
        let panels = [plot::Panel {
            title: "heading error against the reference".into(),
            y_label: "deg".into(),
            series: vec![
                plot::Series {
                    name: "raw compass".into(),
                    points: plot::decimate(&raw_err, 4000),
                },
                plot::Series {
                    name: "pipeline".into(),
                    points: plot::decimate(&out_err, 4000),
                },
            ],
        }];
        plot::write_svg(path, "t (s)", &panels)?;
        println!("plot written to {path}");
    }
    Ok(())
}
