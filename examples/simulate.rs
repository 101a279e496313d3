//! The main job: simulate a multirotor, fit its motor model on a simulated
//! ground test, fly it with `CompassPipeline`, and report the heading error
//! stage by stage.
//!
//! ```sh
//! cargo run --release --example simulate -- [--seed N] [--scenario NAME] [--steering closed|open] [--svg PATH] [--traces DIR]
//!     [--imu-hz HZ] [--mag-hz HZ] [--mag-delay-ms MS]
//! ```
//!
//! `--imu-hz` sets the tick rate (default 200); `--mag-hz` a compass slower
//! than it (its rows in the traces have empty `mag_*` between samples) and
//! `--mag-delay-ms` how old each sample is when it arrives.
//!
//! `--traces DIR` also writes the vehicle's ground test (`DIR/ramp.csv`) and
//! the flight as a recorded log would have it (`DIR/flight.csv`, open loop) in
//! the trace format, ready for the `fit` and `replay` examples.
//!
//! Scenarios: `standard` (default), `windy`, `battery-sag`, `agricultural`,
//! `quad`, `octo`, `paper-hard-iron`, `paper-yaw-bias`, `hostile` (soft iron,
//! a misaligned, slow and late compass, late GNSS, a larger tilt error). Closed loop (default):
//! the simulated autopilot steers with the pipeline's heading, as in firmware;
//! open loop: it steers with its own raw compass, as in a recorded log that is
//! replayed.

#[macro_use]
#[path = "support/console.rs"]
mod console;
#[path = "support/plot.rs"]
mod plot;

use std::io::Write;
use std::process::ExitCode;

use console::Say;

use multirotor_compass::host::evaluate::{STAGES, fit_motor_model, fit_table, fly};
use multirotor_compass::host::sim::{Scenario, Simulator, Steering};
use multirotor_compass::host::trace::write_trace;
use multirotor_compass::with_motor_count;

struct Options {
    seed: u64,
    scenario: String,
    steering: Steering,
    svg: String,
    traces: Option<String>,
    imu_hz: Option<f32>,
    mag_hz: Option<f32>,
    mag_delay_ms: f32,
}

fn main() -> ExitCode {
    console::run_tool("simulate", tool)
}

/// The tool on its arguments (without the program name): the exit status.
pub fn tool(args: Vec<String>, out: &mut dyn Write, err: &mut dyn Write) -> u8 {
    let (mut out, mut err) = (Say::new(out), Say::new(err));
    let opts = match parse_args(args) {
        Ok(Some(o)) => o,
        Ok(None) => {
            say!(out, "{USAGE}");
            return 0;
        }
        Err(e) => {
            say!(err, "simulate: {e}\n{USAGE}");
            return 2;
        }
    };
    let Some(scenario) = scenario_by_name(&opts.scenario, opts.seed) else {
        say!(err, "simulate: unknown scenario `{}`", opts.scenario);
        return 2;
    };
    let mut scenario = scenario.with_steering(opts.steering);
    if let Some(hz) = opts.imu_hz {
        scenario.sensors.imu_rate_hz = hz;
    }
    scenario.sensors.mag_rate_hz = opts.mag_hz;
    scenario.sensors.mag_delay_s = 1e-3 * opts.mag_delay_ms;
    let n = scenario.vehicle.airframe.motors();
    // The plot's path is checked before minutes of simulation, not after.
    if let Err(e) = console::check_writable(&opts.svg) {
        say!(err, "simulate: {e}");
        return 1;
    }
    match with_motor_count!(n, N => run::<N>(scenario, &opts, &mut out)) {
        Some(Ok(())) => 0,
        Some(Err(e)) => {
            say!(err, "simulate: {e}");
            1
        }
        None => {
            say!(err, "simulate: {n} motors: 1 to 12 are supported");
            1
        }
    }
}

const USAGE: &str = "usage: simulate [--seed N] [--scenario NAME] [--steering closed|open] [--svg PATH] [--traces DIR] [--imu-hz HZ] [--mag-hz HZ] [--mag-delay-ms MS]";

/// The options; `None` for `--help`.
fn parse_args(args: Vec<String>) -> Result<Option<Options>, String> {
    let mut o = Options {
        seed: 1,
        scenario: "standard".into(),
        steering: Steering::ClosedLoop,
        svg: "simulate.svg".into(),
        traces: None,
        imu_hz: None,
        mag_hz: None,
        mag_delay_ms: 0.0,
    };
    let mut args = args.into_iter();
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--seed" => o.seed = value()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--scenario" => o.scenario = value()?,
            "--steering" => {
                o.steering = match value()?.as_str() {
                    "closed" => Steering::ClosedLoop,
                    "open" => Steering::OpenLoop,
                    other => {
                        return Err(format!("--steering: `{other}` is neither closed nor open"));
                    }
                }
            }
            "--svg" => o.svg = value()?,
            "--traces" => o.traces = Some(value()?),
            "--imu-hz" => o.imu_hz = Some(positive(&a, &value()?)?),
            "--mag-hz" => o.mag_hz = Some(positive(&a, &value()?)?),
            "--mag-delay-ms" => {
                o.mag_delay_ms = value()?
                    .parse::<f32>()
                    .ok()
                    .filter(|v| (0.0..=500.0).contains(v))
                    .ok_or("--mag-delay-ms: a number of milliseconds in [0, 500]")?;
            }
            "-h" | "--help" => return Ok(None),
            other => return Err(format!("unknown argument `{other}`")),
        }
    }
    Ok(Some(o))
}

fn positive(name: &str, v: &str) -> Result<f32, String> {
    v.parse::<f32>()
        .ok()
        .filter(|x| x.is_finite() && *x > 0.0 && *x <= 10_000.0)
        .ok_or_else(|| format!("{name}: a rate in Hz in (0, 10000]"))
}

/// The named scenarios the example offers.
pub fn scenario_by_name(name: &str, seed: u64) -> Option<Scenario> {
    Some(match name {
        "standard" => Scenario::standard(seed),
        "windy" => Scenario::windy(seed),
        "battery-sag" => Scenario::battery_sag(seed),
        "agricultural" => Scenario::agricultural(seed),
        "quad" => Scenario::quad(seed),
        "octo" => Scenario::octo(seed),
        "paper-hard-iron" => Scenario::paper_hard_iron(seed),
        "paper-yaw-bias" => Scenario::paper_yaw_bias(seed),
        "hostile" => Scenario::hostile(seed),
        _ => return None,
    })
}

fn run<const N: usize>(scenario: Scenario, opts: &Options, out: &mut Say) -> Result<(), String> {
    say!(
        out,
        "scenario `{}`, seed {}, {} motors, {:?}; heading bias {:.1} deg, hard iron {:.3} G ({:.0} % of |B|)",
        opts.scenario,
        opts.seed,
        N,
        opts.steering,
        scenario.env.heading_bias_rad().to_degrees(),
        scenario.vehicle.hard_iron_g.norm(),
        100.0 * scenario.vehicle.hard_iron_g.norm() / scenario.env.field_g,
    );

    say!(
        out,
        "[1/3] ground test: each motor ramped alone, then the fit ..."
    );
    let report = fit_motor_model::<N>(&scenario.vehicle, scenario.seed ^ 0xF17)
        .map_err(|e| format!("motor fit: {e}"))?;
    for line in fit_table(&report).lines() {
        say!(out, "{line}");
    }

    say!(out, "[2/3] flight ...");
    let rec = fly(&scenario, &report.model);
    let duration = rec.duration_s;
    let from = 0.6 * duration;
    say!(
        out,
        "      {duration:.0} s, {} ticks, {} without a heading",
        rec.t_s.len(),
        rec.missing_headings()
    );

    let last = |v: &[f64]| v.last().copied().unwrap_or(f64::NAN);
    let rms_from = |v: &[f64]| {
        let (sq, n) = rec
            .t_s
            .iter()
            .zip(v)
            .filter(|(t, _)| **t >= from)
            .fold((0.0, 0usize), |(sq, n), (_, x)| (sq + x * x, n + 1));
        (sq / n.max(1) as f64).sqrt()
    };
    let raw = rec.stage_stats(0, from);
    let end = rec.stage_stats(3, from);
    say!(out, "");
    say!(
        out,
        "what each stage removes, against the truth (last 40 %: t >= {from:.0} s)"
    );
    say!(
        out,
        "  term           before the stage          left after it"
    );
    say!(
        out,
        "  motor field    {:6.2} % of |B| (RMS)     {:6.2} % of |B| (RMS)",
        rms_from(&rec.motor_field_pct),
        rms_from(&rec.motor_residual_pct)
    );
    say!(
        out,
        "  hard iron      {:6.2} % of |B|           {:6.2} % of |B| (at the end)",
        100.0 * scenario.vehicle.hard_iron_g.norm() / scenario.env.field_g,
        last(&rec.hard_iron_error_pct)
    );
    say!(
        out,
        "  heading bias   {:6.2} deg                {:6.2} deg (at the end)",
        scenario.env.heading_bias_rad().to_degrees(),
        last(&rec.yaw_bias_error_deg)
    );
    say!(
        out,
        "  heading        {:6.2} deg RMS (raw)      {:6.2} deg RMS",
        raw.rms,
        end.rms
    );
    say!(out, "");
    say!(
        out,
        "heading error with the corrections applied so far (cumulative: until the hard iron is"
    );
    say!(
        out,
        "removed it dominates, so the motor model's row alone can look worse than raw)"
    );
    say!(out, "  stage              RMS (deg)  p95 (deg)  max (deg)");
    for (i, name) in STAGES.iter().enumerate() {
        let s = rec.stage_stats(i, from);
        say!(
            out,
            "  {name:<18} {:9.2}  {:9.2}  {:9.2}",
            s.rms,
            s.p95,
            s.max
        );
    }
    say!(out, "");
    let hi = rec.settle_time(&rec.hard_iron_error_pct, 2.0);
    let rho = rec.settle_time(&rec.yaw_bias_error_deg, 1.5);
    say!(
        out,
        "hard iron within 2 % of |B| from t = {}; final error {:.2} % of |B|",
        fmt_time(hi),
        rec.hard_iron_error_pct.last().copied().unwrap_or(f64::NAN)
    );
    say!(
        out,
        "heading bias within 1.5 deg from t = {}; final error {:.2} deg",
        fmt_time(rho),
        rec.yaw_bias_error_deg.last().copied().unwrap_or(f64::NAN)
    );
    say!(
        out,
        "non-finite output on any tick: {}",
        if rec.non_finite { "YES" } else { "no" }
    );

    let points = |v: &[Option<f64>]| -> Vec<(f64, f64)> {
        let p: Vec<(f64, f64)> = rec
            .t_s
            .iter()
            .zip(v)
            .filter_map(|(t, e)| e.map(|e| (*t, e)))
            .collect();
        plot::decimate(&p, 3000)
    };
    let timed = |v: &[f64]| -> Vec<(f64, f64)> {
        let p: Vec<(f64, f64)> = rec.t_s.iter().copied().zip(v.iter().copied()).collect();
        plot::decimate(&p, 3000)
    };
    let panels = [
        plot::Panel {
            title: "heading error by correction stage".into(),
            y_label: "deg".into(),
            series: STAGES
                .iter()
                .zip(&rec.stage_error_deg)
                .map(|(n, e)| plot::Series {
                    name: (*n).into(),
                    points: points(e),
                })
                .collect(),
        },
        plot::Panel {
            title: "hard-iron estimate error".into(),
            y_label: "% of |B|".into(),
            series: vec![plot::Series {
                name: "|s_hat - s|".into(),
                points: timed(&rec.hard_iron_error_pct),
            }],
        },
        plot::Panel {
            title: "heading-bias estimate error".into(),
            y_label: "deg".into(),
            series: vec![plot::Series {
                name: "rho_hat - rho".into(),
                points: timed(&rec.yaw_bias_error_deg),
            }],
        },
    ];
    plot::write_svg(&opts.svg, "t (s)", &panels)?;
    say!(out, "[3/3] plot written to {}", opts.svg);
    if let Some(dir) = &opts.traces {
        write_traces(&scenario, dir, out)?;
    }
    Ok(())
}

/// The ground test and the open-loop flight, as trace files.
fn write_traces(scenario: &Scenario, dir: &str, out: &mut Say) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{dir}: {e}"))?;
    let ramp = Simulator::run(Scenario::motor_ramp(
        scenario.vehicle.clone(),
        scenario.seed ^ 0xF17,
    ));
    let flight = Simulator::run(scenario.clone());
    for (name, trace) in [("ramp.csv", &ramp), ("flight.csv", &flight)] {
        let path = format!("{dir}/{name}");
        console::write_file(&path, |w| write_trace(w, trace))?;
        say!(
            out,
            "      trace written to {path} ({} rows)",
            trace.rows.len()
        );
    }
    Ok(())
}

fn fmt_time(t: Option<f64>) -> String {
    t.map_or_else(|| "never".into(), |t| format!("{t:.1} s"))
}
