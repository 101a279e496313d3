//! Reads a PX4 ULog or ArduPilot DataFlash log into a compass trace.
//!
//! ```sh
//! cargo run --release --example import -- LOG.ulg|LOG.bin TRACE.csv [options]
//! ```
//!
//! The options choose the compass and the stretch of the log (see `--help`);
//! the trace's metadata lines say what was taken from where, and list the
//! compasses and armed stretches the log holds.

#[path = "support/log_args.rs"]
mod log_args;

use std::process::ExitCode;

use multirotor_compass::host::import::import_file;
use multirotor_compass::host::trace::write_trace_file;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("import: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let usage = format!(
        "usage: import LOG.ulg|LOG.bin TRACE.csv [options]\n{}",
        log_args::HELP
    );
    if args.iter().any(|a| a == "--help" || a == "-h") {
        println!("{usage}");
        return Ok(());
    }
    let opts = log_args::take_import_options(&mut args)?;
    let [log, out] = args.as_slice() else {
        return Err(usage);
    };
    let trace = import_file(log, &opts).map_err(|e| e.to_string())?;
    write_trace_file(out, &trace).map_err(|e| format!("{out}: {e}"))?;
    let gnss = trace.rows.iter().filter(|r| r.gnss).count();
    let span = trace.rows.last().map_or(0.0, |r| r.t_s);
    println!(
        "{} rows ({span:.1} s, {gnss} GNSS samples, {} motors) written to {out}",
        trace.rows.len(),
        trace.meta.motors.unwrap_or(0)
    );
    for key in ["mag_source", "compasses", "flights", "declination_source"] {
        if let Some(v) = trace.meta.value(key) {
            println!("  {key}: {v}");
        }
    }
    for (k, v) in &trace.meta.extra {
        if k.starts_with("note_") {
            println!("  {k}: {v}");
        }
    }
    Ok(())
}
