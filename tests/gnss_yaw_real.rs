//! The GNSS yaw ([`multirotor_compass::experts::gnss_yaw`]) on the recorded flights
//! beside the crate (`../shared/real-logs`, or `COMPASS_REAL_LOGS`),
//! replayed as the `replay` example does. Skipped, with a note, when the
//! folder is absent: those data are not the crate's to ship.
//!
//! Scored against the recording autopilot's yaw (`ref_yaw`, itself from its
//! compass: a reference, not the truth) on the rows flown (as in
//! `tests/real_logs.rs`: mean command above 0.15, not disarmed; for
//! `ardupilot_quad_ac344_log0036` only up to t = 143.5 s, it crashes after)
//! from the first row where the GNSS yaw is trustworthy: its RMS error
//! there, the share of those rows where it is given and within 10 deg,
//! and its coverage (the share where it is given at all). Where the
//! compass check raised [`Status::COMPASS_INCONSISTENT`] is listed too.
//!
//! Where a log records the autopilot's own GNSS yaw (PX4's
//! `yaw_estimator_status`, imported as the trace column `ref_yaw_gsf`), the
//! crate's is compared with it on the same rows.
//!
//! Run with `--nocapture` for the table.

mod common;

use multirotor_compass::experts::gnss_yaw::GnssYawConfig;
use multirotor_compass::host::import::{ImportOptions, Px4Mag, import_file};
use multirotor_compass::host::replay::{ReplayRun, replay_run_with};
use multirotor_compass::host::trace::{Trace, TraceRow};
use multirotor_compass::with_motor_count;
use multirotor_compass::{Calibration, PipelineConfig, Status};

const FLY_COMMAND: f32 = 0.15;
/// Flights that reach this GNSS speed (m/s) somewhere are held to the bound.
const FAST_M_S: f32 = 3.0;
/// Share of the rows after the first trustworthy one within 10 deg.
const WITHIN_10_DEG: f64 = 0.80;

fn traces() -> Vec<(String, Trace)> {
    common::real_traces()
}

fn replayed(trace: &Trace, config: PipelineConfig) -> ReplayRun {
    let n = trace.rows.first().map_or(0, |r| r.motors.len());
    with_motor_count!(n, N => {
        replay_run_with(trace, &Calibration::<N>::empty(), true, config).expect("valid config")
    })
    .expect("1 to 12 motors")
}

fn flown(name: &str, row: &TraceRow) -> bool {
    let n = row.motors.len().max(1) as f32;
    row.armed != Some(false)
        && row.ref_yaw_rad.is_some()
        && row.motors.iter().sum::<f32>() / n > FLY_COMMAND
        && !(name == "ardupilot_quad_ac344_log0036" && row.t_s >= 143.5)
}

/// One flight's figures.
#[derive(Debug)]
struct Score {
    max_speed_m_s: f32,
    /// From the first row, s.
    first_trusted_s: Option<f64>,
    rms_deg: f64,
    within_10: f64,
    coverage: f64,
    rows: usize,
    /// Stretches (from, to, s from the first row) with the flag raised,
    /// and the share of the flown rows.
    flagged: Vec<(f64, f64)>,
    flagged_share: f64,
}

fn score(name: &str, trace: &Trace, config: PipelineConfig) -> Score {
    let run = replayed(trace, config);
    let t0 = trace.rows.first().map_or(0.0, |r| r.t_s);
    let max_speed_m_s = trace
        .rows
        .iter()
        .filter_map(|r| r.gnss_velocity())
        .map(|g| g.north_m_s.hypot(g.east_m_s))
        .fold(0.0, f32::max);
    let mut first = None;
    let (mut rows, mut given, mut within, mut sq) = (0usize, 0usize, 0usize, 0.0f64);
    let (mut flown_rows, mut flagged_rows) = (0usize, 0usize);
    let mut flagged: Vec<(f64, f64)> = Vec::new();
    for (row, out) in trace.rows.iter().zip(&run.outputs) {
        let t = row.t_s - t0;
        let raised = out.status.contains(Status::COMPASS_INCONSISTENT);
        if raised {
            match flagged.last_mut() {
                Some((_, to)) if t - *to < 1.0 => *to = t,
                _ => flagged.push((t, t)),
            }
        }
        if !flown(name, row) {
            continue;
        }
        flown_rows += 1;
        flagged_rows += usize::from(raised);
        if first.is_none() && out.gnss_yaw_rad.is_some() {
            first = Some(t);
        }
        if first.is_none() {
            continue;
        }
        rows += 1;
        if let (Some(g), Some(r)) = (out.gnss_yaw_rad, row.ref_yaw_rad) {
            given += 1;
            let e = common::angle_err(f64::from(g), f64::from(r)).to_degrees();
            sq += e * e;
            within += usize::from(e.abs() <= 10.0);
        }
    }
    let share = |k: usize, n: usize| if n > 0 { k as f64 / n as f64 } else { 0.0 };
    Score {
        max_speed_m_s,
        first_trusted_s: first,
        rms_deg: if given > 0 {
            (sq / given as f64).sqrt()
        } else {
            f64::NAN
        },
        within_10: share(within, rows),
        coverage: share(given, rows),
        rows,
        flagged,
        flagged_share: share(flagged_rows, flown_rows),
    }
}

fn print(name: &str, s: &Score) {
    let flags: Vec<String> = s
        .flagged
        .iter()
        .map(|(a, b)| format!("{a:.0}-{b:.0} s"))
        .collect();
    println!(
        "| {name} | {:.1} | {} | {:.1} | {:.0} % | {:.0} % | {:.0} % ({}) |",
        s.max_speed_m_s,
        s.first_trusted_s
            .map_or_else(|| String::from("never"), |t| format!("{t:.0} s")),
        s.rms_deg,
        100.0 * s.within_10,
        100.0 * s.coverage,
        100.0 * s.flagged_share,
        if flags.is_empty() {
            String::from("-")
        } else {
            flags.join(", ")
        }
    );
}

/// The acceleration check of a yaw series against the flight's own IMU and
/// GNSS (the heading-bias stage's acceleration method, `yaw_bias`): over
/// each 10 s window of flown rows whose GNSS velocity changes carry at
/// least 5 m^2/s^2 (`sum |dv|^2`), the specific force levelled and turned
/// into NED by `yaw`, integrated over each GNSS interval shifted back by
/// the latency, is the velocity change turned by the yaw's error:
/// `error = arg(sum F conj(dv))`. Windows (start s, error deg) where `yaw`
/// is given on every row used.
fn acceleration_check(
    trace: &Trace,
    flown: &[bool],
    yaw: impl Fn(usize) -> Option<f64>,
) -> Vec<(f64, f64)> {
    const WINDOW_S: f64 = 10.0;
    const MIN_EVIDENCE: f64 = 5.0;
    let latency = f64::from(GnssYawConfig::DEFAULT.gnss_latency_s);
    let rows = &trace.rows;
    let t0 = rows.first().map_or(0.0, |r| r.t_s);
    let t: Vec<f64> = rows.iter().map(|r| r.t_s - t0).collect();
    // Cumulative NED velocity change from the accelerometer, and whether
    // every row up to each had a yaw and was flown.
    let mut cum = vec![(0.0f64, 0.0f64)];
    let mut bad = vec![0usize];
    for i in 1..rows.len() {
        let r = &rows[i];
        let (mut n, mut e) = cum[i - 1];
        let usable = yaw(i).zip(r.acc_m_s2).filter(|_| flown[i]);
        if let Some((psi, f)) = usable {
            let (sr, cr) = f64::from(r.roll_rad).sin_cos();
            let (sp, cp) = f64::from(r.pitch_rad).sin_cos();
            let d = [-sp, sr * cp, cr * cp];
            let f = [f64::from(f.x), f64::from(f.y), f64::from(f.z)];
            let fd = f[0] * d[0] + f[1] * d[1] + f[2] * d[2];
            let c = (d[1] * d[1] + d[2] * d[2]).sqrt();
            let (x, y) = ((f[0] - fd * d[0]) / c, (d[2] * f[1] - d[1] * f[2]) / c);
            let (s, co) = psi.sin_cos();
            let dt = t[i] - t[i - 1];
            n += (co * x - s * y) * dt;
            e += (s * x + co * y) * dt;
        }
        cum.push((n, e));
        bad.push(bad[i - 1] + usize::from(usable.is_none()));
    }
    let at = |s: f64| t.partition_point(|&x| x <= s).saturating_sub(1);
    let samples: Vec<(f64, f64, f64)> = rows
        .iter()
        .zip(&t)
        .filter_map(|(r, &ti)| {
            r.gnss_velocity()
                .map(|g| (ti, f64::from(g.north_m_s), f64::from(g.east_m_s)))
        })
        .collect();
    let mut out = Vec::new();
    let mut w0 = 0.0;
    while w0 < t.last().copied().unwrap_or(0.0) {
        let (mut sn, mut se, mut evidence, mut usable) = (0.0, 0.0, 0.0, true);
        for pair in samples.windows(2) {
            let ((ta, na, ea), (tb, nb, eb)) = (pair[0], pair[1]);
            if !(w0..w0 + WINDOW_S).contains(&tb) || tb - ta > 0.5 {
                continue;
            }
            let (i0, i1) = (at(ta - latency), at(tb - latency));
            if bad[i1] != bad[i0] {
                usable = false;
                break;
            }
            let (fnn, fe) = (cum[i1].0 - cum[i0].0, cum[i1].1 - cum[i0].1);
            let (dn, de) = (nb - na, eb - ea);
            // F conj(dv), with z = north + i east.
            sn += fnn * dn + fe * de;
            se += fe * dn - fnn * de;
            evidence += dn * dn + de * de;
        }
        if usable && evidence >= MIN_EVIDENCE {
            out.push((w0, se.atan2(sn).to_degrees()));
        }
        w0 += WINDOW_S;
    }
    out
}

/// Fast flights on which the GNSS yaw is not within 10 deg of `ref_yaw` on
/// 80 % of the rows: the expectation, not met. On four of them
/// (112, 181, 218, 01_07_59) the flight's own IMU and GNSS contradict
/// `ref_yaw`, the autopilot's compass-based yaw, by more than they do the
/// GNSS yaw in the windows with the most acceleration (the check above,
/// printed); flight 16 hovers with too little acceleration for the check
/// and the GNSS yaw is first trustworthy 107 s in. See `docs/accuracy.md`.
/// The test fails when one of them meets the bound, so that the list and
/// the docs follow.
const SHORT_OF_THE_BOUND: [&str; 5] = [
    "ardupilot_erle_pxf_quad_112",
    "ardupilot_erle_pxf_quad_16",
    "ardupilot_erle_pxf_quad_181",
    "ardupilot_erle_pxf_quad_218",
    "px4_octo_x8_01_07_59",
];

#[test]
fn the_gnss_yaw_follows_the_autopilots_yaw_on_the_fast_recorded_flights() {
    let traces = traces();
    println!(
        "| flight | top GNSS speed, m/s | first trustworthy | RMS vs ref_yaw, deg | within 10 deg | coverage | compass_inconsistent (share of flown rows; when) |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut failures = Vec::new();
    let mut checks = Vec::new();
    for (name, trace) in &traces {
        let config = PipelineConfig::default();
        let s = score(name, trace, config);
        print(name, &s);
        let run = replayed(trace, config);
        let flown: Vec<bool> = trace.rows.iter().map(|r| flown(name, r)).collect();
        let reference =
            acceleration_check(trace, &flown, |i| trace.rows[i].ref_yaw_rad.map(f64::from));
        let gnss = acceleration_check(trace, &flown, |i| {
            run.outputs[i].gnss_yaw_rad.map(f64::from)
        });
        checks.push(format!(
            "{name}: ref_yaw {reference:.0?}, GNSS yaw {gnss:.0?}"
        ));
        if s.max_speed_m_s <= FAST_M_S {
            continue;
        }
        let met = s.rows > 0 && s.within_10 >= WITHIN_10_DEG;
        let expected = !SHORT_OF_THE_BOUND.contains(&name.as_str());
        if met != expected {
            failures.push(format!(
                "{name}: {:.0} % of {} rows within 10 deg ({})",
                100.0 * s.within_10,
                s.rows,
                if met {
                    "now meets the bound: update SHORT_OF_THE_BOUND and the docs"
                } else {
                    "below the bound"
                }
            ));
        }
    }
    println!("\nacceleration check (window start s, yaw error deg):");
    for c in &checks {
        println!("{c}");
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The tuning sweep behind the defaults (`--ignored --nocapture`).
/// The raw PX4 logs whose EKF2 logged its Gaussian-sum yaw
/// (`yaw_estimator_status`), in `raw/` beside the traces.
const LOGS_WITH_GSF: [&str; 2] = [
    "fsyr-h_log_61_2024-2-6-16-27-02.ulg",
    "fsyr-h_log_123_2024-3-1-14-47-02.ulg",
];

/// The crate's GNSS yaw against the autopilot's own, on the rows where both
/// are given: imported from the raw log (as the shared traces were, from
/// `vehicle_magnetometer`), replayed, and compared with the autopilot's
/// yaw. The crate's may not be further from the autopilot's attitude yaw
/// than the autopilot's own GNSS yaw is (plus 1 deg): the same evidence,
/// and the autopilot's estimator is the bar.
#[test]
fn the_autopilots_own_gnss_yaw_where_logged() {
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    let opts = ImportOptions {
        px4_mag: Px4Mag::Calibrated,
        ..ImportOptions::default()
    };
    let mut seen = 0;
    for log in LOGS_WITH_GSF {
        let path = dir.join("raw").join(log);
        if !path.is_file() {
            eprintln!("note: {log} missing, skipped");
            continue;
        }
        let trace = import_file(&path, &opts).unwrap_or_else(|e| panic!("{log}: {e}"));
        let given: Vec<f32> = trace
            .rows
            .iter()
            .filter_map(|r| r.ref_yaw_gsf_rad)
            .collect();
        assert!(
            given.len() * 2 >= trace.rows.len(),
            "{log}: the autopilot's GNSS yaw on {} of {} rows",
            given.len(),
            trace.rows.len()
        );
        assert!(
            given
                .iter()
                .all(|y| y.is_finite() && y.abs() <= core::f32::consts::PI)
        );
        let run = replayed(&trace, PipelineConfig::DEFAULT);
        let (mut crate_ref, mut autopilot_ref, mut between) = (Vec::new(), Vec::new(), Vec::new());
        for (row, out) in trace.rows.iter().zip(&run.outputs) {
            let (Some(ours), Some(theirs), Some(reference)) =
                (out.gnss_yaw_rad, row.ref_yaw_gsf_rad, row.ref_yaw_rad)
            else {
                continue;
            };
            let (ours, theirs, reference) = (ours as f64, theirs as f64, reference as f64);
            crate_ref.push(common::angle_err(ours, reference).to_degrees());
            autopilot_ref.push(common::angle_err(theirs, reference).to_degrees());
            between.push(common::angle_err(ours, theirs).to_degrees());
        }
        let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt();
        let within = between.iter().filter(|e| e.abs() <= 10.0).count();
        println!(
            "{log}: {} rows with both: crate - autopilot's GNSS yaw RMS {:.1} deg ({within} within 10 deg); \
             against the attitude's yaw: crate {:.1}, autopilot's GNSS yaw {:.1} deg",
            between.len(),
            rms(&between),
            rms(&crate_ref),
            rms(&autopilot_ref)
        );
        assert!(
            between.len() >= 20,
            "{log}: {} rows with both",
            between.len()
        );
        assert!(
            rms(&crate_ref) <= rms(&autopilot_ref) + 1.0,
            "{log}: crate {:.1} deg, the autopilot's own {:.1} deg",
            rms(&crate_ref),
            rms(&autopilot_ref)
        );
        seen += 1;
    }
    if seen == 0 {
        eprintln!("note: no PX4 log with yaw_estimator_status found");
    }
}

#[test]
#[ignore]
fn sweep() {
    let traces = traces();
    for latency in [0.15, 0.25] {
        for trust in [0.1, 0.15] {
            for yaw_rw in [0.02, 0.03, 0.05] {
                for vel_rw in [0.2, 0.35] {
                    let config = PipelineConfig {
                        gnss_yaw: GnssYawConfig {
                            gnss_latency_s: latency,
                            trust_sigma_rad: trust,
                            yaw_random_walk_rad_per_sqrt_s: yaw_rw,
                            velocity_random_walk_m_s_per_sqrt_s: vel_rw,
                            ..GnssYawConfig::DEFAULT
                        },
                        ..PipelineConfig::DEFAULT
                    };
                    let mut line = format!("L {latency} trust {trust} yrw {yaw_rw} vrw {vel_rw}:");
                    let mut pass = 0;
                    for (name, trace) in &traces {
                        let s = score(name, trace, config);
                        line += &format!(" {:.0}/{:.0}", 100.0 * s.within_10, s.rms_deg);
                        pass += usize::from(s.within_10 >= WITHIN_10_DEG);
                    }
                    println!("{line} pass {pass}");
                }
            }
        }
    }
}
