//! The recorded flights beside the crate (`../shared/real-logs`, or
//! `COMPASS_REAL_LOGS`), replayed with no motor model as the `replay` example
//! does: every row gets an output, no output holds a non-finite number, and a
//! heading is given on almost every row. Skipped, with a note, when the folder
//! is absent: those data are not the crate's to ship.

mod common;

use multirotor_compass::pipeline::Calibration;
use multirotor_compass::replay::{ErrorStats, replay};
use multirotor_compass::trace::read_trace_file;
use multirotor_compass::with_motor_count;

#[test]
fn recorded_flights_replay_cleanly() {
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).expect("readable folder") {
        let path = entry.expect("entry").path();
        if path.extension().is_none_or(|e| e != "csv") {
            continue;
        }
        let trace = read_trace_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let n = trace.rows.first().map_or(0, |r| r.motors.len());
        let outputs = with_motor_count!(n, N => replay(&trace, &Calibration::<N>::empty()).expect("default config"))
            .expect("1 to 12 motors");
        assert_eq!(outputs.len(), trace.rows.len());
        for (row, out) in trace.rows.iter().zip(&outputs) {
            assert!(
                out.field_g.is_finite()
                    && out.hard_iron_g.is_finite()
                    && out.yaw_bias_rad.is_finite(),
                "{}: non-finite output at t = {}",
                path.display(),
                row.t_s
            );
            if let Ok(h) = out.heading_rad {
                assert!(h.is_finite() && h.abs() <= core::f32::consts::PI);
            }
        }
        let with_heading = outputs.iter().filter(|o| o.heading_rad.is_ok()).count();
        let errs = ErrorStats::of(trace.rows.iter().zip(&outputs).filter_map(|(r, o)| {
            Some(
                common::angle_err(f64::from(o.heading_rad.ok()?), f64::from(r.ref_yaw_rad?))
                    .to_degrees(),
            )
        }));
        println!(
            "{}: {} rows, {} with a heading; against ref_yaw RMS {:.2} deg, p95 {:.2} deg",
            path.file_name().unwrap_or_default().to_string_lossy(),
            outputs.len(),
            with_heading,
            errs.rms,
            errs.p95
        );
        assert!(
            with_heading * 100 >= outputs.len() * 95,
            "{}: headings on {with_heading} rows",
            path.display()
        );
        seen += 1;
    }
    assert!(seen >= 1, "no trace in {}", dir.display());
}
