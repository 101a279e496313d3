//! The autopilot logs in `../shared/real-logs/raw` (or `$COMPASS_REAL_LOGS/raw`)
//! imported straight into traces, checked against the traces made from them
//! beside (`../shared/real-logs/*.csv`): the same magnetometer samples, field
//! within 1 mG, attitude within 0.01 rad, the same GNSS samples, motor commands
//! and reference yaw; and `replay` on the imported log gives the heading
//! figures it gives on the CSV. Skipped, with a note, when the folder is
//! absent: those logs are not the crate's to ship.
//!
//! Where a shared trace was cut to a window of its log (a flight, a stretch
//! before the GNSS went bad), the import is given the same window with
//! `from_s`/`to_s`, taken from the trace's `log_time_origin_s` and its last row.
//! Where its declination came from the World Magnetic Model (the log has
//! `COMPASS_DEC = 0` with auto-declination on), the import is given that
//! value. PX4 traces were made from `vehicle_magnetometer`, so those logs are
//! imported with [`Px4Mag::Calibrated`].

mod common;

use multirotor_compass::Calibration;
use multirotor_compass::host::import::{FlightChoice, ImportOptions, Px4Mag, import_file};
use multirotor_compass::host::replay::replay;
use multirotor_compass::host::trace::{Trace, read_trace_file};
use multirotor_compass::with_motor_count;

/// Shared trace, its raw log, and whether it is a PX4 one.
const PAIRS: [(&str, &str); 9] = [
    (
        "ardupilot_erle_pxf_quad_112",
        "erle_pxf_copter_11-2-2015_112.BIN",
    ),
    (
        "ardupilot_erle_pxf_quad_118",
        "erle_pxf_copter_14-11-2014_118.BIN",
    ),
    (
        "ardupilot_erle_pxf_quad_16",
        "erle_pxf_copter_15-12-2014_16.BIN",
    ),
    (
        "ardupilot_erle_pxf_quad_181",
        "erle_pxf_copter_26-11-2014_181.BIN",
    ),
    (
        "ardupilot_erle_pxf_quad_218",
        "erle_pxf_copter_5-12-2014_218.BIN",
    ),
    (
        "ardupilot_quad_ac33dev_log171",
        "dronekit-la-testdata_log171.bin",
    ),
    (
        "ardupilot_quad_ac344_log0036",
        "beastayyg_log_0036_mechanical_failure.bin",
    ),
    (
        "px4_octo_x8_v114_cubeorange_log123",
        "fsyr-h_log_123_2024-3-1-14-47-02.ulg",
    ),
    (
        "px4_octo_x8_v114_cubeorange_log61",
        "fsyr-h_log_61_2024-2-6-16-27-02.ulg",
    ),
];

fn meta_f64(t: &Trace, key: &str) -> f64 {
    t.meta
        .value(key)
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("metadata {key}"))
}

/// Options that reproduce the choices the shared trace was made with.
fn options_like(csv: &Trace, px4: bool) -> ImportOptions {
    let origin = meta_f64(csv, "log_time_origin_s");
    let last = csv.rows.last().map_or(0.0, |r| r.t_s);
    let wmm = csv
        .meta
        .value("declination_source")
        .is_some_and(|s| s.starts_with("WMM"));
    ImportOptions {
        from_s: Some(origin - 1e-6),
        to_s: Some(origin + last + 1e-6),
        declination_rad: wmm.then_some(csv.meta.declination_rad),
        px4_mag: if px4 { Px4Mag::Calibrated } else { Px4Mag::Raw },
        ..ImportOptions::default()
    }
}

/// Largest absolute difference over the rows of `f(row)` components.
fn max_diff(
    a: &Trace,
    b: &Trace,
    f: impl Fn(&multirotor_compass::host::trace::TraceRow) -> Vec<f64>,
) -> f64 {
    a.rows
        .iter()
        .zip(&b.rows)
        .flat_map(|(x, y)| {
            f(x).into_iter()
                .zip(f(y))
                .map(|(p, q)| (p - q).abs())
                .collect::<Vec<_>>()
        })
        .fold(0.0, f64::max)
}

fn heading_rms(trace: &Trace) -> f64 {
    let n = trace.rows.first().map_or(0, |r| r.motors.len());
    let outs = with_motor_count!(n, N => replay(trace, &Calibration::<N>::empty()).expect("default config"))
        .expect("1 to 12 motors");
    let e: Vec<f64> = trace
        .rows
        .iter()
        .zip(&outs)
        .filter_map(|(r, o)| {
            Some(
                common::angle_err(f64::from(o.heading_rad.ok()?), f64::from(r.ref_yaw_rad?))
                    .to_degrees(),
            )
        })
        .collect();
    (e.iter().map(|x| x * x).sum::<f64>() / e.len().max(1) as f64).sqrt()
}

#[test]
fn imported_logs_match_the_shared_traces() {
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    let mut seen = 0;
    for (name, log) in PAIRS {
        let csv_path = dir.join(format!("{name}.csv"));
        let log_path = dir.join("raw").join(log);
        if !csv_path.is_file() || !log_path.is_file() {
            eprintln!("note: {name}: trace or log missing, skipped");
            continue;
        }
        let csv = read_trace_file(&csv_path).expect("shared trace reads");
        let px4 = log.ends_with(".ulg");
        let t0 = std::time::Instant::now();
        let imp = import_file(&log_path, &options_like(&csv, px4))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let took = t0.elapsed();
        let (n_csv, n_imp) = (csv.rows.len(), imp.rows.len());
        let dt = max_diff(&csv, &imp, |r| vec![r.t_s]);
        let mag = max_diff(&csv, &imp, |r| {
            r.mag_g
                .unwrap_or_default()
                .to_array()
                .map(f64::from)
                .to_vec()
        });
        let att = max_diff(&csv, &imp, |r| vec![r.roll_rad.into(), r.pitch_rad.into()]);
        let yaw = csv
            .rows
            .iter()
            .zip(&imp.rows)
            .filter_map(|(a, b)| {
                Some(common::angle_err(a.ref_yaw_rad?.into(), b.ref_yaw_rad?.into()).abs())
            })
            .fold(0.0, f64::max);
        let mot = max_diff(&csv, &imp, |r| {
            r.motors.iter().map(|&m| f64::from(m)).collect()
        });
        let gyro = max_diff(&csv, &imp, |r| {
            r.gyro_rad_s
                .map_or(vec![], |v| v.to_array().map(f64::from).to_vec())
        });
        let acc = max_diff(&csv, &imp, |r| {
            r.acc_m_s2
                .map_or(vec![], |v| v.to_array().map(f64::from).to_vec())
        });
        let ap = max_diff(&csv, &imp, |r| {
            r.ap_mag_g
                .map_or(vec![], |v| v.to_array().map(f64::from).to_vec())
        });
        let g_csv: Vec<_> = csv.rows.iter().filter(|r| r.gnss).collect();
        let g_imp: Vec<_> = imp.rows.iter().filter(|r| r.gnss).collect();
        let vel = g_csv
            .iter()
            .zip(&g_imp)
            .flat_map(|(a, b)| {
                let (va, vb) = (
                    a.vel_ned_m_s.unwrap_or_default(),
                    b.vel_ned_m_s.unwrap_or_default(),
                );
                (0..3).map(move |i| f64::from((va[i] - vb[i]).abs()))
            })
            .fold(0.0, f64::max);
        let (rms_csv, rms_imp) = (heading_rms(&csv), heading_rms(&imp));
        println!(
            "{name}: rows {n_csv}/{n_imp}, dt {dt:.4} s, field {:.3} mG, ap {:.3} mG, att {att:.4} rad, yaw {yaw:.4} rad, motors {mot:.4}, gyro {gyro:.4}, acc {acc:.3}, gnss {}/{} vel {vel:.4} m/s, replay RMS {rms_csv:.3}/{rms_imp:.3} deg, {:.0} ms",
            mag * 1e3,
            ap * 1e3,
            g_csv.len(),
            g_imp.len(),
            took.as_secs_f64() * 1e3
        );
        assert_eq!(n_csv, n_imp, "{name}: magnetometer samples");
        assert!(dt < 1e-4, "{name}: row times differ by {dt} s");
        assert!(mag < 1e-3, "{name}: field differs by {mag} G");
        assert!(ap < 1e-3, "{name}: autopilot field differs by {ap} G");
        assert!(att < 0.01, "{name}: attitude differs by {att} rad");
        assert!(yaw < 0.01, "{name}: ref_yaw differs by {yaw} rad");
        assert!(mot < 1e-3, "{name}: motor commands differ by {mot}");
        assert!(gyro < 1e-3 && acc < 1e-2, "{name}: IMU means differ");
        assert_eq!(g_csv.len(), g_imp.len(), "{name}: GNSS samples");
        assert!(
            csv.rows
                .iter()
                .zip(&imp.rows)
                .all(|(a, b)| a.gnss == b.gnss),
            "{name}: GNSS samples on other rows"
        );
        assert!(vel < 0.01, "{name}: GNSS velocity differs by {vel} m/s");
        assert!(
            (rms_csv - rms_imp).abs() < 0.05,
            "{name}: replay heading RMS {rms_csv} deg on the trace, {rms_imp} deg on the log"
        );
        assert_eq!(csv.meta.date(), imp.meta.date(), "{name}: date");
        assert!(
            (csv.meta.declination_rad - imp.meta.declination_rad).abs() < 1e-5,
            "{name}: declination"
        );
        let hi = |t: &Trace| {
            t.meta
                .autopilot_hard_iron_g()
                .expect("autopilot_hard_iron_g")
        };
        assert!(
            (hi(&csv) - hi(&imp)).norm() < 1e-5,
            "{name}: autopilot hard iron"
        );
        assert_eq!(
            csv.meta.value("autopilot_cal_applied"),
            imp.meta.value("autopilot_cal_applied"),
            "{name}"
        );
        assert!(took.as_secs_f64() < 2.0, "{name}: import took {took:?}");
        seen += 1;
    }
    assert!(seen > 0, "no log in {}", dir.join("raw").display());
}

/// Logs cut short, bytes overwritten, files of the wrong kind: an error naming
/// what is wrong, or a trace from what could be read, never a panic (which
/// the importer would report as the parser giving up).
#[test]
fn damaged_logs_give_errors_or_the_rows_before_the_damage() {
    use multirotor_compass::host::import::{LogFormat, import_bytes};
    let opts = ImportOptions::default();
    for format in [LogFormat::Ulog, LogFormat::DataFlash] {
        for bytes in [
            &b""[..],
            b"ULog",
            b"\xA3\x95",
            b"not a log at all, just text",
        ] {
            let e = import_bytes(bytes, format, &opts).expect_err("not a log");
            assert!(!e.message.is_empty());
        }
    }
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    for (_, log) in PAIRS {
        let path = dir.join("raw").join(log);
        let Ok(bytes) = std::fs::read(&path) else {
            continue;
        };
        let format = LogFormat::from_path(&path).expect("a log");
        let n = bytes.len();
        let mut cases: Vec<(String, Vec<u8>)> = [n / 50, n / 3, n - 7]
            .iter()
            .map(|&k| (format!("cut at {k}"), bytes[..k].to_vec()))
            .collect();
        for round in 0..3 {
            let mut b = bytes.clone();
            for _ in 0..200 {
                let k = (next() as usize) % n;
                b[k] = next() as u8;
            }
            cases.push((format!("200 bytes overwritten, round {round}"), b));
        }
        for (what, b) in cases {
            match import_bytes(&b, format, &opts) {
                Ok(t) => assert!(!t.rows.is_empty(), "{log}, {what}: a trace with no rows"),
                Err(e) => {
                    assert!(
                        !e.message.contains("gave up"),
                        "{log}, {what}: the parser panicked"
                    );
                    println!("{log}, {what}: {e}");
                }
            }
        }
    }
}

/// Options that ask for what the log does not have are refused by name.
#[test]
fn impossible_choices_are_refused() {
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    let bin = dir.join("raw").join(PAIRS[6].1);
    let ulg = dir.join("raw").join(PAIRS[8].1);
    if !bin.is_file() || !ulg.is_file() {
        return;
    }
    let e = import_file(
        &bin,
        &ImportOptions {
            mag: Some(2),
            ..ImportOptions::default()
        },
    )
    .expect_err("no third compass");
    assert!(e.message.contains("compass 2"), "{e}");
    let e = import_file(
        &ulg,
        &ImportOptions {
            flight: FlightChoice::Number(5),
            ..ImportOptions::default()
        },
    )
    .expect_err("one flight");
    assert!(e.message.contains("flight 5"), "{e}");
    let e = import_file(
        &bin,
        &ImportOptions {
            from_s: Some(1e6),
            ..ImportOptions::default()
        },
    )
    .expect_err("nothing that late");
    assert!(e.message.contains("window"), "{e}");
    // The second compass of the ArduCopter 3.4 log, and its one flight.
    let t = import_file(
        &bin,
        &ImportOptions {
            mag: Some(1),
            flight: FlightChoice::Number(1),
            ..ImportOptions::default()
        },
    )
    .expect("MAG2");
    assert!(
        t.meta
            .value("mag_source")
            .is_some_and(|s| s.starts_with("MAG2"))
    );
    assert!(!t.rows.is_empty());
}

/// The shared logs with one byte in 10 kB, then one in 1 kB, changed (the
/// reliability issue's damage): each DataFlash log still gives a trace, and
/// every row of every trace is within the physical bounds (before, one byte
/// in 10 kB gave a trace spanning 1.78 Ms with mag_z -27 G and acc_z 4e34).
/// The counts dropped per reason are printed.
#[test]
fn shared_logs_with_bytes_changed_give_plausible_traces() {
    use multirotor_compass::host::import::{
        LogFormat, MAX_ACC_M_S2, MAX_FIELD_G, MAX_RATE_RAD_S, MAX_SPEED_M_S, read_log_bytes,
    };
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    let big = |v: multirotor_compass::experts::frame::Vec3| v.x.abs().max(v.y.abs()).max(v.z.abs());
    for (_, log) in PAIRS {
        let path = dir.join("raw").join(log);
        let Ok(bytes) = std::fs::read(&path) else {
            continue;
        };
        let format = LogFormat::from_path(&path).expect("a log");
        let clean = read_log_bytes(&bytes, format, &ImportOptions::default()).expect("clean");
        let span = clean.trace.rows.last().map_or(0.0, |r| r.t_s);
        for every in [10_000usize, 1_000] {
            let mut b = bytes.clone();
            let mut k = every / 2;
            while k < b.len() {
                b[k] = b[k].wrapping_add(0x5B);
                k += every;
            }
            let what = format!("{log}, one byte in {every}");
            let imp = match read_log_bytes(&b, format, &ImportOptions::default()) {
                Ok(imp) => imp,
                Err(e) => {
                    // A ULog's definitions are dense at its start: at one
                    // byte in 1 kB a needed one may be lost, and the error
                    // says so.
                    assert!(
                        format == LogFormat::Ulog
                            && every == 1_000
                            && e.message.contains("damaged"),
                        "{what}: {e}"
                    );
                    println!("{what}: {e}");
                    continue;
                }
            };
            let rows = &imp.trace.rows;
            println!(
                "{what}: {} of {} rows, dropped {}, notes {:?}",
                rows.len(),
                clean.trace.rows.len(),
                imp.trace.meta.value("dropped_implausible").unwrap_or("-"),
                imp.report.notes
            );
            let mut last = f64::NEG_INFINITY;
            for r in rows {
                assert!(r.t_s > last, "{what}: time");
                last = r.t_s;
                assert!(big(r.mag_g.unwrap()) <= MAX_FIELD_G, "{what}: field");
                assert!(
                    r.gyro_rad_s.is_none_or(|g| big(g) <= MAX_RATE_RAD_S),
                    "{what}: gyro"
                );
                assert!(
                    r.acc_m_s2.is_none_or(|a| big(a) <= MAX_ACC_M_S2),
                    "{what}: acc"
                );
                assert!(
                    r.vel_ned_m_s.is_none_or(
                        |v| v.iter().map(|x| x * x).sum::<f32>().sqrt() <= MAX_SPEED_M_S
                    ),
                    "{what}: speed"
                );
            }
            assert!(
                last <= span + 5.0,
                "{what}: spans {last} s, the log {span} s"
            );
            assert!(
                rows.len() * 2 > clean.trace.rows.len(),
                "{what}: most rows kept"
            );
        }
    }
}

/// Each shared log cut part way through a record keeps the rows before the
/// cut and says so, with the byte, in a note.
#[test]
fn shared_logs_cut_short_say_so() {
    use multirotor_compass::host::import::{LogFormat, read_log_bytes};
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    for (_, log) in PAIRS {
        let path = dir.join("raw").join(log);
        let Ok(bytes) = std::fs::read(&path) else {
            continue;
        };
        let format = LogFormat::from_path(&path).expect("a log");
        // Five bytes into the first DataFlash record header after two
        // thirds of the file (any point, for a ULog: its messages are
        // seldom shorter than the 5 bytes this leaves of one).
        let from = bytes.len() * 2 / 3;
        let cut = match format {
            LogFormat::DataFlash => {
                from + bytes[from..]
                    .windows(2)
                    .position(|w| w == [0xA3, 0x95])
                    .unwrap()
                    + 5
            }
            LogFormat::Ulog => from,
        };
        let imp = read_log_bytes(&bytes[..cut], format, &ImportOptions::default())
            .unwrap_or_else(|e| panic!("{log}: {e}"));
        let note = imp
            .trace
            .meta
            .value("note_truncated")
            .unwrap_or_else(|| panic!("{log} cut at {cut}: no note ({:?})", imp.report.notes));
        println!("{log} cut at {cut}: {note}");
        assert!(
            note.contains("truncated") && note.contains("at byte"),
            "{note}"
        );
        assert!(!imp.trace.rows.is_empty());
    }
}

/// A shared ULog with one format definition corrupted (the GNSS topic's):
/// read all the same, the GNSS from `sensor_gps` instead, and the note gives
/// the byte of the definition. The parser this crate used before refused the whole file.
#[test]
fn shared_ulog_with_a_corrupt_format_definition() {
    use multirotor_compass::host::import::{LogFormat, read_log_bytes};
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    let path = dir.join("raw").join(PAIRS[8].1);
    let Ok(mut bytes) = std::fs::read(&path) else {
        return;
    };
    let clean = read_log_bytes(&bytes, LogFormat::Ulog, &ImportOptions::default()).expect("clean");
    // The definitions: 3-byte headers (u16 size, u8 type) after the 16-byte
    // file header.
    let mut p = 16;
    let at = loop {
        let size = u16::from_le_bytes([bytes[p], bytes[p + 1]]) as usize;
        if bytes[p + 2] == b'F' && bytes[p + 3..].starts_with(b"vehicle_gps_position:") {
            break p;
        }
        assert!(bytes[p + 2] != b'A', "no vehicle_gps_position format");
        p += 3 + size;
    };
    let semi = at + bytes[at..].iter().position(|&c| c == b';').unwrap();
    bytes[semi] = b'#';
    let imp = read_log_bytes(&bytes, LogFormat::Ulog, &ImportOptions::default())
        .expect("the rest is read");
    let note = imp
        .report
        .notes
        .iter()
        .find(|n| n.contains("format definition"))
        .expect("a note");
    println!("{note}");
    assert!(note.contains(&format!("at byte {at}")), "{note}");
    assert_eq!(imp.trace.rows.len(), clean.trace.rows.len());
    // The log also has sensor_gps, which stands in.
    let source = imp.trace.meta.value("gnss_source").unwrap();
    assert!(source.starts_with("sensor_gps"), "{source}");
}
