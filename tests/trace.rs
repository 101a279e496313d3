//! The trace format, version 1: round trip, column order, metadata, file
//! errors and the recorded flights.

mod common;

use multirotor_compass::Vec3;
use multirotor_compass::host::sim::{Airframe, Scenario, Script, Simulator, Vehicle};
use multirotor_compass::host::trace::write_trace_file;
use multirotor_compass::host::trace::{
    Trace, TraceError, TraceKind, TraceMeta, TraceRow, read_trace, read_trace_file, write_trace,
};
use proptest::prelude::*;

fn read(s: &str) -> Result<Trace, TraceError> {
    read_trace(s.as_bytes())
}

fn write(t: &Trace) -> String {
    let mut out = Vec::new();
    write_trace(&mut out, t).expect("writable trace");
    String::from_utf8(out).expect("the writer writes UTF-8")
}

fn err(s: &str) -> TraceError {
    match read(s) {
        Ok(_) => panic!("read a file that should be refused:\n{s}"),
        Err(e) => e,
    }
}

/// Asserts the error's line and column, and that its message says `what`.
#[track_caller]
fn assert_err(s: &str, line: usize, column: Option<&str>, what: &str) {
    let e = err(s);
    assert_eq!(e.line, line, "{e}");
    assert_eq!(e.column.as_deref(), column, "{e}");
    assert!(e.message.contains(what), "{e}: expected \"{what}\"");
}

/// A trace that uses every column, with awkward numbers and gaps.
fn full_trace() -> Trace {
    let awkward = [
        1.0f32 / 3.0,
        -0.0,
        1e-30,
        f32::MIN_POSITIVE / 8.0, // subnormal
        f32::MAX,
        -f32::MAX,
        0.1,
        -2.5e-7,
        16_777_217.0,
        f32::EPSILON,
    ];
    let at = |i: usize| awkward[i % awkward.len()];
    let rows = (0..40)
        .map(|i| {
            let v = |k: usize| Vec3::new(at(i + k), at(i + k + 1), at(i + k + 2));
            TraceRow {
                t_s: 1e9 + i as f64 * 0.005 + 0.1 + 0.2,
                mag_g: Some(v(0)),
                roll_rad: at(i + 3),
                pitch_rad: -at(i + 4),
                gyro_rad_s: (i % 3 != 0).then(|| v(1)),
                acc_m_s2: (i % 5 != 1).then(|| v(2)),
                motors: (0..6).map(|m| at(i + m) * 0.25).collect(),
                gnss: i % 4 == 0,
                vel_ned_m_s: (i % 2 == 0).then(|| [at(i), at(i + 5), -at(i + 6)]),
                forward_only: match i % 3 {
                    0 => None,
                    1 => Some(false),
                    _ => Some(true),
                },
                supply_v: (i % 7 != 3).then_some(25.2 - i as f32 * 0.01),
                true_yaw_rad: Some(at(i + 7)),
                true_hard_iron_g: (i > 0).then(|| v(3)),
                true_motor_g: (i % 9 != 0).then(|| v(4)),
                ref_yaw_rad: (i % 2 == 1).then(|| at(i + 8)),
                lat_deg: (i % 4 == 0).then_some(-35.363_261_5 + i as f64 * 1e-7),
                lon_deg: (i % 4 == 0).then_some(149.165_230_8 - i as f64 * 1e-7),
                alt_m: (i % 4 == 0).then(|| 584.25 + at(i)),
                ap_mag_g: (i % 3 == 2).then(|| v(5)),
                armed: (i > 2).then_some(i % 11 != 0),
                ref_yaw_gsf_rad: (i % 5 != 2).then(|| at(i + 9)),
            }
        })
        .collect();
    Trace {
        meta: TraceMeta {
            kind: TraceKind::MotorRamp,
            declination_rad: -0.123_456_789,
            motors: Some(6),
            extra: vec![
                ("vehicle".into(), "hexa, 6 motors = 1 battery".into()),
                ("seed".into(), "42".into()),
                ("empty".into(), String::new()),
                ("date".into(), "2015-07-14".into()),
                ("autopilot_hard_iron_g".into(), "0.019,-0.25,1e-3".into()),
            ],
        },
        rows,
    }
}

#[test]
fn typed_metadata() {
    let t = full_trace();
    assert_eq!(t.meta.date(), Some((2015, 7, 14)));
    assert_eq!(
        t.meta.autopilot_hard_iron_g(),
        Some(Vec3::new(0.019, -0.25, 0.001))
    );
    assert_eq!(t.meta.value("seed"), Some("42"));
    let mut m = t.meta.clone();
    m.extra = vec![
        ("date".into(), "2015-13-01".into()),
        ("autopilot_hard_iron_g".into(), "1,2".into()),
    ];
    assert_eq!(m.date(), None);
    assert_eq!(m.autopilot_hard_iron_g(), None);
    assert_eq!(t.rows[0].position().map(|p| p.2), t.rows[0].alt_m);
    assert!(t.rows[1].position().is_none());
}

#[test]
fn round_trip_is_exact() {
    let t = full_trace();
    let text = write(&t);
    let back = read(&text).expect("written trace reads back");
    assert_eq!(back, t);
    // Signed zero survives too (PartialEq alone cannot tell -0 from 0).
    let sign = |t: &Trace| {
        t.rows
            .iter()
            .map(|r| r.mag_g.unwrap().y.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(sign(&back), sign(&t));
    // A second trip writes the same bytes.
    assert_eq!(write(&back), text);
}

#[test]
fn writer_header_and_metadata() {
    let text = write(&full_trace());
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("# format=compass-trace-1"));
    assert_eq!(lines.next(), Some("# kind=motor-ramp"));
    assert_eq!(lines.next(), Some("# declination_rad=-0.123456789"));
    assert_eq!(lines.next(), Some("# motors=6"));
    assert_eq!(lines.next(), Some("# vehicle=hexa, 6 motors = 1 battery"));
    assert_eq!(lines.next(), Some("# seed=42"));
    assert_eq!(lines.next(), Some("# empty="));
    assert_eq!(lines.next(), Some("# date=2015-07-14"));
    assert_eq!(
        lines.next(),
        Some("# autopilot_hard_iron_g=0.019,-0.25,1e-3")
    );
    assert_eq!(
        lines.next(),
        Some(
            "t,mag_x,mag_y,mag_z,roll,pitch,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,\
             m1,m2,m3,m4,m5,m6,gnss,vel_n,vel_e,vel_d,fwd_only,supply_v,true_yaw,\
             true_hard_iron_x,true_hard_iron_y,true_hard_iron_z,\
             true_motor_x,true_motor_y,true_motor_z,ref_yaw,\
             lat_deg,lon_deg,alt_m,ap_mag_x,ap_mag_y,ap_mag_z,armed,ref_yaw_gsf"
        )
    );
    assert_eq!(lines.count(), 40);
}

#[test]
fn optional_columns_only_when_some_row_has_them() {
    let t = Trace {
        meta: TraceMeta::default(),
        rows: (0..3)
            .map(|i| TraceRow {
                t_s: f64::from(i) * 0.01,
                mag_g: Some(Vec3::new(0.2, -0.1, 0.4)),
                motors: vec![0.5; 4],
                ..TraceRow::default()
            })
            .collect(),
    };
    let text = write(&t);
    let header = text.lines().find(|l| !l.starts_with('#')).unwrap();
    assert_eq!(header, "t,mag_x,mag_y,mag_z,roll,pitch,m1,m2,m3,m4");
    let mut back = read(&text).unwrap();
    // `motors` is always written, so it comes back even when it was unset.
    assert_eq!(back.meta.motors, Some(4));
    back.meta.motors = None;
    assert_eq!(back, t);
}

#[test]
fn nan_and_inf_are_data_not_errors() {
    let mut t = full_trace();
    t.rows[3].mag_g = t.rows[3].mag_g.map(|m| Vec3 { x: f32::NAN, ..m });
    t.rows[4].roll_rad = f32::INFINITY;
    t.rows[5].motors[2] = f32::NEG_INFINITY;
    t.rows[6].t_s = f64::NAN;
    let back = read(&write(&t)).unwrap();
    assert!(back.rows[3].mag_g.unwrap().x.is_nan());
    assert_eq!(back.rows[4].roll_rad, f32::INFINITY);
    assert_eq!(back.rows[5].motors[2], f32::NEG_INFINITY);
    assert!(back.rows[6].t_s.is_nan());
    assert_eq!(back.rows[7], t.rows[7]);

    let text = "t,mag_x,mag_y,mag_z,roll,pitch,m1\n\
                nan,NaN,inf,-inf,Infinity,-0,1e3\n";
    let r = &read(text).unwrap().rows[0];
    let m = r.mag_g.unwrap();
    assert!(r.t_s.is_nan() && m.x.is_nan());
    assert_eq!((m.y, m.z), (f32::INFINITY, f32::NEG_INFINITY));
    assert_eq!(r.roll_rad, f32::INFINITY);
    assert!(r.pitch_rad == 0.0 && r.pitch_rad.is_sign_negative());
    assert_eq!(r.motors, [1000.0]);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any finite value survives the trip bit for bit.
    #[test]
    fn any_finite_value_round_trips(
        t in proptest::num::f64::NORMAL | proptest::num::f64::SUBNORMAL | proptest::num::f64::ZERO,
        v in prop::array::uniform8(
            proptest::num::f32::NORMAL | proptest::num::f32::SUBNORMAL | proptest::num::f32::ZERO
        ),
        decl in proptest::num::f64::NORMAL,
    ) {
        let row = TraceRow {
            t_s: t,
            mag_g: Some(Vec3::new(v[0], v[1], v[2])),
            roll_rad: v[3],
            pitch_rad: v[4],
            motors: vec![v[5], v[6]],
            supply_v: Some(v[7]),
            ..TraceRow::default()
        };
        let trace = Trace {
            meta: TraceMeta { declination_rad: decl, motors: Some(2), ..TraceMeta::default() },
            rows: vec![row],
        };
        let back = read(&write(&trace)).unwrap();
        prop_assert_eq!(back.meta.declination_rad.to_bits(), decl.to_bits());
        let (a, b) = (&back.rows[0], &trace.rows[0]);
        prop_assert_eq!(a.t_s.to_bits(), b.t_s.to_bits());
        let bits = |r: &TraceRow| {
            let m = r.mag_g.unwrap();
            let mut x = vec![m.x, m.y, m.z, r.roll_rad, r.pitch_rad];
            x.extend(&r.motors);
            x.extend(r.supply_v);
            x.into_iter().map(f32::to_bits).collect::<Vec<_>>()
        };
        prop_assert_eq!(bits(a), bits(b));
    }
}

#[test]
fn columns_in_any_order_and_unknown_columns_ignored() {
    let text = "\
junk,m2,ref_yaw,pitch,gyro_z,vel_d,m1,gnss,t,roll,mag_z,gyro_x,vel_e,mag_y,other,gyro_y,vel_n,mag_x,fwd_only,supply_v\r\n\
a,0.75,1.5,-0.25,0.3,0.9,0.5,1,10.5,0.125,0.45,0.1,0.8,-0.05,x,0.2,0.7,0.2,1,24.5\r\n\
b,0.25,,0.5,,,1,0,10.75,0,0.5,0.1,,0,y,0.2,,0.1,,\r\n";
    let t = read(text).unwrap();
    assert_eq!(
        t.meta,
        TraceMeta {
            motors: Some(2),
            ..TraceMeta::default()
        }
    );
    let expected = [
        TraceRow {
            t_s: 10.5,
            mag_g: Some(Vec3::new(0.2, -0.05, 0.45)),
            roll_rad: 0.125,
            pitch_rad: -0.25,
            gyro_rad_s: Some(Vec3::new(0.1, 0.2, 0.3)),
            motors: vec![0.5, 0.75],
            gnss: true,
            vel_ned_m_s: Some([0.7, 0.8, 0.9]),
            forward_only: Some(true),
            supply_v: Some(24.5),
            ref_yaw_rad: Some(1.5),
            ..TraceRow::default()
        },
        TraceRow {
            t_s: 10.75,
            mag_g: Some(Vec3::new(0.1, 0.0, 0.5)),
            roll_rad: 0.0,
            pitch_rad: 0.5,
            // gyro_z empty: the group is not available on this row.
            gyro_rad_s: None,
            motors: vec![1.0, 0.25],
            ..TraceRow::default()
        },
    ];
    assert_eq!(t.rows, expected);
}

#[test]
fn a_group_with_a_missing_column_is_never_available() {
    // Only two acc columns: `acc_m_s2` is None everywhere, not an error.
    let t = read("t,mag_x,mag_y,mag_z,roll,pitch,m1,acc_x,acc_y\n0,1,1,1,0,0,0,1,2\n").unwrap();
    assert_eq!(t.rows[0].acc_m_s2, None);
    // But what is there must still be a number.
    assert_err(
        "t,mag_x,mag_y,mag_z,roll,pitch,m1,acc_x,acc_y\n0,1,1,1,0,0,0,1,?\n",
        2,
        Some("acc_y"),
        "not a number",
    );
}

#[test]
fn metadata_parsing() {
    let text = "\
# format=compass-trace-1\n\
# kind=motor-ramp\n\
# a comment, not metadata\n\
#declination_rad=0.25\n\
# motors=2\n\
# rows=one per new magnetometer sample (not per IMU tick)\n\
# source=a=b\n\
\n\
t,mag_x,mag_y,mag_z,roll,pitch,m1,m2\n\
# a comment among the rows\n\
0,1,1,1,0,0,0,0\n\
\n\
0.01,1,1,1,0,0,0,0\n";
    let t = read(text).unwrap();
    assert_eq!(t.meta.kind, TraceKind::MotorRamp);
    assert_eq!(t.meta.declination_rad, 0.25);
    assert_eq!(t.meta.motors, Some(2));
    assert_eq!(
        t.meta.extra,
        [
            (
                "rows".to_string(),
                "one per new magnetometer sample (not per IMU tick)".to_string()
            ),
            ("source".to_string(), "a=b".to_string()),
        ]
    );
    assert_eq!(t.rows.len(), 2);
    assert_eq!(t.rows[1].t_s, 0.01);

    // Defaults when there is no metadata at all.
    let t = read("t,mag_x,mag_y,mag_z,roll,pitch,m1\n").unwrap();
    assert_eq!(t.meta.kind, TraceKind::Flight);
    assert_eq!(t.meta.declination_rad, 0.0);
    assert!(t.meta.extra.is_empty() && t.rows.is_empty());
}

const HEADER: &str = "t,mag_x,mag_y,mag_z,roll,pitch,m1,m2,gnss,fwd_only";

#[test]
fn missing_required_columns_are_named() {
    let required = ["t", "mag_x", "mag_y", "mag_z", "roll", "pitch", "m1"];
    for name in required {
        let header: Vec<&str> = required.iter().copied().filter(|c| *c != name).collect();
        let text = format!("# kind=flight\n# c\n{},gnss\n", header.join(","));
        assert_err(&text, 3, Some(name), "required column missing");
    }
}

#[test]
fn field_errors_name_line_and_column() {
    let ok = "0,0.2,0.1,0.4,0,0,0.5,0.5,0,0";
    let with = |col: usize, v: &str| {
        let mut f: Vec<&str> = ok.split(',').collect();
        f[col] = v;
        format!("# c\n{HEADER}\n{ok}\n{ok}\n{}\n{ok}\n", f.join(","))
    };
    let e = err(&with(1, "abc"));
    assert_eq!(e.to_string(), "line 5, column mag_x: not a number: \"abc\"");
    assert_err(&with(0, "1.2.3"), 5, Some("t"), "not a number");
    assert_err(&with(7, "0x10"), 5, Some("m2"), "not a number");
    assert_err(&with(5, "1,5"), 5, None, "11 fields, the header has 10");
    assert_err(&with(4, ""), 5, Some("roll"), "required field is empty");
    assert_err(&with(6, ""), 5, Some("m1"), "required field is empty");
    assert_err(&with(3, " "), 5, Some("mag_z"), "required field is empty");
    assert_err(&with(8, "2"), 5, Some("gnss"), "must be 0 or 1");
    assert_err(&with(8, "true"), 5, Some("gnss"), "must be 0 or 1");
    assert_err(&with(9, "0.0"), 5, Some("fwd_only"), "must be 0 or 1");
    // Too few fields.
    assert_err(
        &format!("{HEADER}\n{ok}\n0,1,2\n"),
        3,
        None,
        "3 fields, the header has 10",
    );
    // `\r\n` does not shift the line count or leak into a field.
    let crlf = with(2, "oops").replace('\n', "\r\n");
    assert_err(&crlf, 5, Some("mag_y"), "\"oops\"");
}

#[test]
fn motor_column_errors() {
    let base = "t,mag_x,mag_y,mag_z,roll,pitch";
    let header = |motors: &str| format!("# k=v\n{base},{motors}\n");
    assert_err(&header("m1,m2,m4"), 2, Some("m3"), "not contiguous");
    assert_err(&header("m2,m3"), 2, Some("m1"), "not contiguous");
    let thirteen: Vec<String> = (1..=13).map(|k| format!("m{k}")).collect();
    assert_err(&header(&thirteen.join(",")), 2, Some("m13"), "more than 12");
    assert_err(&header("m0,m1"), 2, Some("m0"), "m1..m12");
    assert_err(&header("m1,m1"), 2, Some("m1"), "named twice");
    let twelve: Vec<String> = (1..=12).rev().map(|k| format!("m{k}")).collect();
    let t = read(&format!(
        "{base},{}\n0,0,0,0,0,0,12,11,10,9,8,7,6,5,4,3,2,1\n",
        twelve.join(",")
    ))
    .unwrap();
    assert_eq!(t.meta.motors, Some(12));
    let m: Vec<f32> = (1..=12).map(|k| k as f32).collect();
    assert_eq!(t.rows[0].motors, m);
    // `m` names that are not motors are just unknown columns.
    assert!(read(&format!("{base},m1,mx,m1a\n0,0,0,0,0,0,1,a,b\n")).is_ok());
}

#[test]
fn metadata_errors() {
    let rest = "t,mag_x,mag_y,mag_z,roll,pitch,m1\n0,0,0,0,0,0,0\n";
    assert_err(
        &format!("# format=compass-trace-2\n{rest}"),
        1,
        None,
        "unsupported format",
    );
    assert_err(
        &format!("# c\n# kind=hover\n{rest}"),
        2,
        None,
        "unknown kind",
    );
    assert_err(
        &format!("# declination_rad=east\n{rest}"),
        1,
        None,
        "not a number",
    );
    assert_err(&format!("# motors=four\n{rest}"), 1, None, "motor count");
    assert_err(
        &format!("# c\n# motors=4\n{rest}"),
        2,
        None,
        "motors=4 but the header has 1",
    );
    // nan is a number here too: passed on, not a file error.
    assert!(
        read(&format!("# declination_rad=nan\n{rest}"))
            .unwrap()
            .meta
            .declination_rad
            .is_nan()
    );
}

#[test]
fn other_file_errors() {
    assert_err("", 1, None, "no header");
    assert_err("# format=compass-trace-1\n# c\n\n", 4, None, "no header");
    assert_err("t,mag_x,,mag_y\n", 1, None, "header field 3 is empty");
    let mut bytes = b"t,mag_x,mag_y,mag_z,roll,pitch,m1\n0,0,0,0,0,0,0\n".to_vec();
    bytes.extend_from_slice(b"0,\xff,0,0,0,0,0\n");
    let e = read_trace(&bytes[..]).unwrap_err();
    assert_eq!((e.line, e.column.as_deref()), (3, None), "{e}");
    assert!(e.message.contains("UTF-8"), "{e}");

    let e = read_trace_file("/nonexistent/dir/trace.csv").unwrap_err();
    assert!(e.is_io(), "{e}");
    assert_eq!((e.line, e.column.as_deref()), (0, None));
    assert!(
        e.to_string()
            .starts_with("I/O error: /nonexistent/dir/trace.csv"),
        "{e}"
    );
    let as_error: &dyn std::error::Error = &e;
    assert!(!as_error.to_string().is_empty());
}

/// (file, motors, lowest and highest plausible magnetometer rate in Hz).
const REAL_LOGS: [(&str, usize, f64, f64); 4] = [
    ("ardupilot_erle_pxf_quad_16.csv", 4, 9.0, 11.0),
    ("ardupilot_erle_pxf_quad_218.csv", 4, 9.0, 11.0),
    ("ardupilot_quad_ac344_log0036.csv", 4, 9.0, 11.0),
    ("px4_octo_x8_01_07_59.csv", 8, 70.0, 90.0),
];

#[test]
fn real_flights_parse() {
    let Some(dir) = common::real_logs_dir() else {
        return;
    };
    for (name, motors, lo_hz, hi_hz) in REAL_LOGS {
        let t = read_trace_file(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let rows = &t.rows;
        assert_eq!(t.meta.kind, TraceKind::Flight, "{name}");
        assert_eq!(t.meta.motors, Some(motors), "{name}");
        assert!(rows.iter().all(|r| r.motors.len() == motors), "{name}");
        assert!(
            t.meta.declination_rad.abs() > 1e-3 && t.meta.declination_rad.abs() < 0.2,
            "{name}: declination {}",
            t.meta.declination_rad
        );
        assert!(t.meta.extra.iter().any(|(k, _)| k == "source"), "{name}");

        // 70 s to 6 min of flight at the stated magnetometer rate.
        let first = rows.first().unwrap().t_s;
        let last = rows.last().unwrap().t_s;
        let duration = last - first;
        assert!((60.0..400.0).contains(&duration), "{name}: {duration} s");
        let rate = (rows.len() - 1) as f64 / duration;
        assert!((lo_hz..hi_hz).contains(&rate), "{name}: {rate} Hz");
        assert!(
            rows.windows(2).all(|w| w[1].t_s > w[0].t_s),
            "{name}: time not increasing"
        );

        // GNSS at about 5 Hz, each new sample with a velocity.
        let gnss = rows.iter().filter(|r| r.gnss).count() as f64 / duration;
        assert!((4.5..6.0).contains(&gnss), "{name}: GNSS at {gnss} Hz");
        assert!(
            rows.iter()
                .filter(|r| r.gnss)
                .all(|r| r.vel_ned_m_s.is_some()),
            "{name}"
        );

        // Every row has the IMU and reference columns; none has forward_only.
        assert!(
            rows.iter()
                .all(|r| r.gyro_rad_s.is_some() && r.acc_m_s2.is_some() && r.ref_yaw_rad.is_some()),
            "{name}"
        );
        assert!(
            rows.iter()
                .all(|r| r.forward_only.is_none() && r.true_yaw_rad.is_none()),
            "{name}"
        );
        // Earth-sized fields in gauss (a unit slip would be off by 1000).
        let mean_field = rows
            .iter()
            .map(|r| f64::from(r.mag_g.unwrap().norm()))
            .sum::<f64>()
            / rows.len() as f64;
        assert!(
            (0.2..0.8).contains(&mean_field),
            "{name}: |B| {mean_field} G"
        );
        // Gravity on the accelerometer.
        let mean_acc = rows
            .iter()
            .filter_map(|r| r.acc_m_s2)
            .map(|a| f64::from(a.norm()))
            .sum::<f64>()
            / rows.len() as f64;
        assert!((9.0..10.6).contains(&mean_acc), "{name}: |acc| {mean_acc}");

        // What the reader kept survives a write and a read exactly.
        assert_eq!(read(&write(&t)).unwrap(), t, "{name}");
    }
}

/// What the simulator writes survives the format exactly, with every column
/// it fills, and has one row per IMU tick.
#[test]
fn simulated_traces_round_trip() {
    let hover = Script::Hover { duration_s: 20.0 };
    let cases = [
        (Scenario::standard(3), TraceKind::Flight, 6),
        (
            Scenario::quad(4).with_script(hover.clone()),
            TraceKind::Flight,
            4,
        ),
        (Scenario::octo(5).with_script(hover), TraceKind::Flight, 8),
        (Scenario::paper_yaw_bias(6), TraceKind::Flight, 6),
        (
            Scenario::motor_ramp(Vehicle::random(Airframe::Hex, 7), 7),
            TraceKind::MotorRamp,
            6,
        ),
    ];
    for (scenario, kind, motors) in cases {
        let name = scenario.name.clone();
        let rate = f64::from(scenario.sensors.imu_rate_hz);
        let duration = Simulator::new(scenario.clone()).duration_s();
        let t = Simulator::run(scenario);
        assert_eq!(t.meta.kind, kind, "{name}");
        assert_eq!(t.meta.motors, Some(motors), "{name}");
        let ticks = duration * rate;
        assert!(
            (t.rows.len() as f64 - ticks).abs() <= 1.0,
            "{name}: {} rows for {ticks} ticks",
            t.rows.len()
        );
        let text = write(&t);
        let header = text.lines().find(|l| !l.starts_with('#')).unwrap();
        for col in [
            "gyro_x",
            "acc_z",
            "supply_v",
            "true_yaw",
            "true_hard_iron_z",
            "true_motor_x",
        ] {
            assert!(
                header.split(',').any(|c| c == col),
                "{name}: no {col} in {header}"
            );
        }
        assert_eq!(read(&text).unwrap(), t, "{name}");
    }
}

#[test]
fn file_round_trip() {
    let t = Simulator::run(Scenario::quad(9).with_script(Script::Hover { duration_s: 5.0 }));
    let path = std::env::temp_dir().join(format!("compass-trace-{}.csv", std::process::id()));
    write_trace_file(&path, &t).unwrap();
    let back = read_trace_file(&path);
    std::fs::remove_file(&path).unwrap();
    assert_eq!(back.unwrap(), t);
}
