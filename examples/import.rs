//! Reads a PX4 ULog or ArduPilot DataFlash log into a compass trace.
//!
//! ```sh
//! cargo run --release --example import -- LOG.ulg|LOG.bin TRACE.csv [options]
//! ```
//!
//! The options choose the compass and the stretch of the log (see `--help`).
//! On stderr: the flights the log holds (start, end, duration, log seconds)
//! and which was taken (`--flight K` for another, `--flight all` for the
//! whole log), the samples dropped as implausible, and what was wrong with
//! the file (damage, truncation). The trace's metadata lines say the same,
//! and what was taken from where.

#[macro_use]
#[path = "support/console.rs"]
mod console;
#[path = "support/log_args.rs"]
mod log_args;

use std::io::Write;
use std::process::ExitCode;

use console::Say;
use multirotor_compass::host::import::read_log;
use multirotor_compass::host::trace::write_trace;

fn main() -> ExitCode {
    console::run_tool("import", tool)
}

/// The tool on its arguments (without the program name): the exit status.
pub fn tool(args: Vec<String>, out: &mut dyn Write, err: &mut dyn Write) -> u8 {
    let (mut out, mut err) = (Say::new(out), Say::new(err));
    match run(args, &mut out, &mut err) {
        Ok(()) => 0,
        Err(e) => {
            say!(err, "import: {e}");
            if e.starts_with("usage") { 2 } else { 1 }
        }
    }
}

fn run(mut args: Vec<String>, out: &mut Say, err: &mut Say) -> Result<(), String> {
    let usage = format!(
        "usage: import LOG.ulg|LOG.bin TRACE.csv [options]\noptions:\n{}",
        log_args::HELP
    );
    if args.iter().any(|a| a == "--help" || a == "-h") {
        say!(out, "{usage}");
        return Ok(());
    }
    let opts = log_args::take_import_options(&mut args)?;
    let [log, trace_path] = args.as_slice() else {
        return Err(usage);
    };
    console::check_writable(trace_path)?;
    let imported = read_log(log, &opts).map_err(|e| e.to_string())?;
    log_args::report(err, "import", &imported.report);
    let trace = &imported.trace;
    console::write_file(trace_path, |w| write_trace(w, trace))?;
    let gnss = trace.rows.iter().filter(|r| r.gnss).count();
    let span = trace.rows.last().map_or(0.0, |r| r.t_s);
    say!(
        out,
        "{} rows ({span:.1} s, {gnss} GNSS samples, {} motors) written to {trace_path}",
        trace.rows.len(),
        trace.meta.motors.unwrap_or(0)
    );
    for key in ["mag_source", "compasses", "declination_source"] {
        if let Some(v) = trace.meta.value(key) {
            say!(out, "  {key}: {v}");
        }
    }
    Ok(())
}
