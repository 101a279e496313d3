//! The log importers on logs built here, byte by byte, in the spellings each
//! autopilot release writes (ArduCopter 3.2 to 4.5 DataFlash, PX4 1.5 to 1.15
//! ULog), with several flights, damaged and cut short; and the host tools
//! (`import`, `replay`, `fit`, `simulate`) run in process on closed pipes
//! and unwritable paths.
//!
//! The spellings come from ArduPilot's `LogStructure.h` of each release (and
//! `ArduCopter/Log.pde` before 3.3) and PX4's `msg/*.msg`; where a shared log
//! has the same spelling, `tests/import.rs` checks it on the real thing.

// Each tool brings its own copy of the support modules, as each example
// binary is built with its own.
#![allow(clippy::duplicate_mod)]

use multirotor_compass::host::import::{
    FlightChoice, ImportOptions, Imported, LogFormat, MAX_ACC_M_S2, MAX_FIELD_G, MAX_RATE_RAD_S,
    MAX_SPEED_M_S, Px4Mag, read_log_bytes,
};
use std::collections::HashMap;

// ---------------------------------------------------------------------------
// DataFlash, written as ArduPilot writes it.

/// A value for one field.
#[derive(Clone, Copy)]
enum V<'a> {
    N(f64),
    S(&'a str),
}
use V::{N, S};

/// A DataFlash log being written: FMT records as types are defined, then
/// records of them.
#[derive(Default)]
struct Df {
    bytes: Vec<u8>,
    types: HashMap<String, (u8, String)>,
    /// Where each record starts, by message name.
    at: Vec<(String, usize)>,
}

fn size_of(c: char) -> usize {
    match c {
        'b' | 'B' | 'M' => 1,
        'h' | 'H' | 'c' | 'C' => 2,
        'i' | 'I' | 'e' | 'E' | 'f' | 'L' | 'n' => 4,
        'q' | 'Q' | 'd' => 8,
        'N' => 16,
        'Z' | 'a' => 64,
        _ => panic!("format character {c}"),
    }
}

fn padded(s: &str, n: usize) -> Vec<u8> {
    let mut v = s.as_bytes().to_vec();
    v.resize(n, 0);
    v
}

impl Df {
    fn define(&mut self, name: &str, format: &str, labels: &str) {
        let ty = 0x81 + self.types.len() as u8;
        let len = 3 + format.chars().map(size_of).sum::<usize>();
        self.bytes.extend([0xA3, 0x95, 0x80, ty, len as u8]);
        self.bytes.extend(padded(name, 4));
        self.bytes.extend(padded(format, 16));
        self.bytes.extend(padded(labels, 64));
        self.types.insert(name.into(), (ty, format.into()));
    }

    fn rec(&mut self, name: &str, values: &[V]) {
        let (ty, format) = self.types[name].clone();
        assert_eq!(format.len(), values.len(), "{name}: values for {format}");
        self.at.push((name.into(), self.bytes.len()));
        self.bytes.extend([0xA3, 0x95, ty]);
        for (c, v) in format.chars().zip(values) {
            let x = match v {
                N(x) => *x,
                S(s) => {
                    self.bytes.extend(padded(s, size_of(c)));
                    continue;
                }
            };
            let b = &mut self.bytes;
            match c {
                'b' => b.push(x as i8 as u8),
                'B' | 'M' => b.push(x as u8),
                'h' => b.extend((x as i16).to_le_bytes()),
                'H' => b.extend((x as u16).to_le_bytes()),
                'c' => b.extend(((x * 100.0).round() as i16).to_le_bytes()),
                'C' => b.extend(((x * 100.0).round() as u16).to_le_bytes()),
                'i' | 'L' => b.extend((x as i32).to_le_bytes()),
                'I' => b.extend((x as u32).to_le_bytes()),
                'e' => b.extend(((x * 100.0).round() as i32).to_le_bytes()),
                'E' => b.extend(((x * 100.0).round() as u32).to_le_bytes()),
                'f' => b.extend((x as f32).to_le_bytes()),
                'd' => b.extend(x.to_le_bytes()),
                'q' => b.extend((x as i64).to_le_bytes()),
                'Q' => b.extend((x as u64).to_le_bytes()),
                _ => panic!("{c}"),
            }
        }
    }
}

/// The ArduCopter releases whose spellings differ.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Era {
    /// 3.2: `TimeMS`, `Chan1..Chan8`, untimed `PARM`/`EV`, `GPS` with `T`.
    V32,
    /// 3.3: `Ch1..Ch12`.
    V33,
    /// 3.4: `TimeUS`, `C1..C14`, `GMS`/`GWk`.
    V34,
    /// 4.1 to 4.4: instances `I` in one `MAG`/`IMU`/`GPS`, `MOX`, `PARM`
    /// with `Default`, `FRAME_CLASS`, `SERVOn_FUNCTION`, `ARM`.
    V41,
    /// 4.5: `ATT` in float degrees.
    V45,
}

/// What the synthetic vehicle does at time `t`, s: roll, pitch, yaw (deg),
/// field (mG, raw), gyro (rad/s), accelerometer (m/s^2), PWM of motors 1..4.
struct Truth {
    att: [f64; 3],
    mag: [f64; 3],
    gyro: [f64; 3],
    acc: [f64; 3],
    pwm: [f64; 4],
}

fn truth(t: f64, armed: bool) -> Truth {
    let s = (0.3 * t).sin();
    Truth {
        att: [8.0 * s, -5.0 * s, (20.0 * t) % 360.0],
        mag: [200.0 + 50.0 * s, -80.0, 400.0 - 30.0 * s],
        gyro: [0.1 * s, -0.05, 0.35],
        acc: [0.2, -0.1 * s, -9.8],
        pwm: if armed {
            [1400.0, 1450.0, 1500.0, 1550.0]
        } else {
            [1000.0; 4]
        },
    }
}

/// The hard iron the synthetic autopilot has calibrated, mG.
const OFS: [f64; 3] = [-90.0, 110.0, 210.0];

/// A log of `era`, `secs` long, armed over each of `flights` (start, end, s);
/// the motor outputs of motor K on output `outputs[K-1]`.
fn dataflash(era: Era, secs: f64, flights: &[(f64, f64)], outputs: [usize; 4]) -> Vec<u8> {
    dataflash_records(era, secs, flights, outputs).bytes
}

/// As [`dataflash`], with where each record starts.
fn dataflash_records(era: Era, secs: f64, flights: &[(f64, f64)], outputs: [usize; 4]) -> Df {
    let mut d = Df::default();
    let old = matches!(era, Era::V32 | Era::V33);
    let inst = matches!(era, Era::V41 | Era::V45);
    // The FMT record that defines FMT itself (type 128), as every log has.
    d.bytes.extend([0xA3, 0x95, 0x80, 0x80, 89]);
    d.bytes.extend(padded("FMT", 4));
    d.bytes.extend(padded("BBnNZ", 16));
    d.bytes
        .extend(padded("Type,Length,Name,Format,Columns", 64));
    let chan = |k: usize| match era {
        Era::V32 => format!("Chan{k}"),
        Era::V33 => format!("Ch{k}"),
        _ => format!("C{k}"),
    };
    let n_out = match era {
        Era::V32 => 8,
        Era::V33 => 12,
        _ => 14,
    };
    let chans: Vec<String> = (1..=n_out).map(chan).collect();
    match era {
        Era::V32 | Era::V33 => {
            d.define("PARM", "Nf", "Name,Value");
            d.define("MSG", "Z", "Message");
            d.define("EV", "B", "Id");
            d.define(
                "GPS",
                "BIHBcLLeeEefI",
                "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T",
            );
            d.define("IMU", "Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ");
            d.define(
                "MAG",
                "Ihhhhhhhhh",
                "TimeMS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ",
            );
            if era == Era::V32 {
                d.define(
                    "ATT",
                    "IccccCC",
                    "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw",
                );
            } else {
                d.define(
                    "ATT",
                    "IccccCCCC",
                    "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw",
                );
            }
            d.define(
                "RCOU",
                &format!("I{}", "h".repeat(n_out)),
                &format!("TimeMS,{}", chans.join(",")),
            );
        }
        Era::V34 => {
            d.define("PARM", "QNf", "TimeUS,Name,Value");
            d.define("MSG", "QZ", "TimeUS,Message");
            d.define("EV", "QB", "TimeUS,Id");
            d.define(
                "GPS",
                "QBIHBcLLefffB",
                "TimeUS,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,U",
            );
            d.define(
                "IMU",
                "QffffffIIfBB",
                "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp,GyHlt,AcHlt",
            );
            d.define(
                "MAG",
                "QhhhhhhhhhBI",
                "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ,Health,S",
            );
            d.define(
                "ATT",
                "QccccCCCC",
                "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw",
            );
            d.define(
                "RCOU",
                "QHHHHHHHHHHHHHH",
                &format!("TimeUS,{}", chans.join(",")),
            );
        }
        Era::V41 | Era::V45 => {
            d.define("PARM", "QNff", "TimeUS,Name,Value,Default");
            d.define("MSG", "QZ", "TimeUS,Message");
            d.define("EV", "QB", "TimeUS,Id");
            d.define("ARM", "QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method");
            d.define(
                "GPS",
                "QBBIHBcLLeffffB",
                "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
            );
            d.define(
                "IMU",
                "QBffffffIIfBBHH",
                "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz",
            );
            d.define(
                "MAG",
                "QBhhhhhhhhhBI",
                "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S",
            );
            if era == Era::V45 {
                d.define(
                    "ATT",
                    "QffffffB",
                    "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF",
                );
            } else {
                d.define(
                    "ATT",
                    "QccccCCCCB",
                    "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF",
                );
            }
            d.define(
                "RCOU",
                "QHHHHHHHHHHHHHH",
                &format!("TimeUS,{}", chans.join(",")),
            );
        }
    }
    // Time fields: ms for the old releases, us from 3.4.
    let tf = |t: f64| {
        if old {
            N((t * 1e3).round())
        } else {
            N((t * 1e6).round())
        }
    };
    let parm = |d: &mut Df, t: f64, name: &str, v: f64| match era {
        Era::V32 | Era::V33 => d.rec("PARM", &[S(name), N(v)]),
        Era::V34 => d.rec("PARM", &[tf(t), S(name), N(v)]),
        _ => d.rec("PARM", &[tf(t), S(name), N(v), N(0.0)]),
    };
    let msg = |d: &mut Df, t: f64, m: &str| {
        if old {
            d.rec("MSG", &[S(m)]);
        } else {
            d.rec("MSG", &[tf(t), S(m)]);
        }
    };
    // A first timed record, so that the untimed ones have a time to take.
    d.rec("ATT", &att_values(era, 0.0, tf(0.0), &truth(0.0, false)));
    msg(&mut d, 0.0, "ArduCopter V3.2.1 (36b405fb)");
    if inst {
        parm(&mut d, 0.0, "FRAME_CLASS", 1.0);
        parm(&mut d, 0.0, "MOT_PWM_MIN", 1000.0);
        parm(&mut d, 0.0, "MOT_PWM_MAX", 2000.0);
        for (k, &o) in outputs.iter().enumerate() {
            parm(&mut d, 0.0, &format!("SERVO{o}_FUNCTION"), 33.0 + k as f64);
        }
    } else {
        msg(&mut d, 0.0, "Frame: QUAD");
        parm(&mut d, 0.0, "RC3_MIN", 1000.0);
        parm(&mut d, 0.0, "RC3_MAX", 2000.0);
    }
    for (i, axis) in ["X", "Y", "Z"].iter().enumerate() {
        parm(&mut d, 0.0, &format!("COMPASS_OFS_{axis}"), OFS[i]);
    }
    parm(&mut d, 0.0, "COMPASS_DEC", 0.1);
    let armed_at = |t: f64| flights.iter().any(|&(a, b)| t >= a && t < b);
    let mut was_armed = false;
    let mut k = 0u64;
    // 50 Hz loop: IMU each tick, ATT/MAG/RCOU at 10 Hz, GPS at 5 Hz.
    while (k as f64) * 0.02 <= secs {
        let t = 0.02 * k as f64 + 0.5;
        let armed = armed_at(t);
        let tr = truth(t, armed);
        if armed != was_armed {
            let id = if armed { 10.0 } else { 11.0 };
            if old {
                d.rec("EV", &[N(id)]);
            } else {
                d.rec("EV", &[tf(t), N(id)]);
                if inst {
                    d.rec(
                        "ARM",
                        &[tf(t), N(armed as u8 as f64), N(0.0), N(0.0), N(0.0)],
                    );
                }
            }
            was_armed = armed;
        }
        let imu = |i: f64| {
            let mut v = vec![tf(t)];
            if inst {
                v.push(N(i));
            }
            let (g, a) = if i == 0.0 {
                (tr.gyro, tr.acc)
            } else {
                ([9.0; 3], [90.0; 3])
            };
            v.extend(g.iter().chain(&a).map(|&x| N(x)));
            match era {
                Era::V32 | Era::V33 => {}
                Era::V34 => v.extend([N(0.0), N(0.0), N(30.0), N(1.0), N(1.0)]),
                _ => v.extend([N(0.0), N(0.0), N(30.0), N(1.0), N(1.0), N(400.0), N(400.0)]),
            }
            v
        };
        d.rec("IMU", &imu(0.0));
        if inst {
            d.rec("IMU", &imu(1.0));
        }
        if k.is_multiple_of(5) {
            d.rec("ATT", &att_values(era, t, tf(t), &tr));
            let mag = |i: f64| {
                let mut v = vec![tf(t)];
                if inst {
                    v.push(N(i));
                }
                let m = if i == 0.0 { tr.mag } else { [1.0, 2.0, 3.0] };
                v.extend((0..3).map(|j| N((m[j] + OFS[j]).round())));
                v.extend(OFS.iter().map(|&o| N(o)));
                v.extend([N(0.0); 3]);
                if !old {
                    v.extend([N(1.0), N(0.0)]);
                }
                v
            };
            d.rec("MAG", &mag(0.0));
            if inst {
                d.rec("MAG", &mag(1.0));
            }
            let mut out = vec![N(0.0); n_out];
            for (m, &o) in outputs.iter().enumerate() {
                out[o - 1] = N(tr.pwm[m]);
            }
            let mut v = vec![tf(t)];
            v.extend(out);
            d.rec("RCOU", &v);
        }
        if k.is_multiple_of(10) {
            let (lat, lon, week, ms) = (47.397742e7, 8.545594e7, 1831.0, 298_636_000.0 + t * 1e3);
            let (spd, crs, vz) = (3.0, 90.0, -0.5);
            match era {
                Era::V32 | Era::V33 => d.rec(
                    "GPS",
                    &[
                        N(3.0),
                        N(ms),
                        N(week),
                        N(10.0),
                        N(1.2),
                        N(lat),
                        N(lon),
                        N(20.0),
                        N(500.0),
                        N(spd),
                        N(crs),
                        N(vz),
                        N((t * 1e3).round()),
                    ],
                ),
                Era::V34 => d.rec(
                    "GPS",
                    &[
                        tf(t),
                        N(3.0),
                        N(ms),
                        N(week),
                        N(10.0),
                        N(1.2),
                        N(lat),
                        N(lon),
                        N(500.0),
                        N(spd),
                        N(crs),
                        N(vz),
                        N(1.0),
                    ],
                ),
                _ => {
                    for i in [0.0, 1.0] {
                        let s = if i == 0.0 { spd } else { 150.0 };
                        d.rec(
                            "GPS",
                            &[
                                tf(t),
                                N(i),
                                N(3.0),
                                N(ms),
                                N(week),
                                N(10.0),
                                N(1.2),
                                N(lat),
                                N(lon),
                                N(500.0),
                                N(s),
                                N(crs),
                                N(vz),
                                N(0.0),
                                N(1.0),
                            ],
                        );
                    }
                }
            }
        }
        k += 1;
    }
    d
}

fn att_values<'a>(era: Era, _t: f64, time: V<'a>, tr: &Truth) -> Vec<V<'a>> {
    let [r, p, y] = tr.att;
    let mut v = vec![time, N(r), N(r), N(p), N(p), N(y), N(y)];
    match era {
        Era::V32 => {}
        Era::V33 | Era::V34 => v.extend([N(0.0), N(0.0)]),
        Era::V41 => v.extend([N(0.0), N(0.0), N(3.0)]),
        Era::V45 => v.push(N(3.0)),
    }
    v
}

fn import(bytes: &[u8], format: LogFormat, opts: &ImportOptions) -> Imported {
    read_log_bytes(bytes, format, opts).unwrap_or_else(|e| panic!("{e}"))
}

/// The rows carry what the synthetic vehicle did.
fn check_rows_match_truth(imp: &Imported, flights: &[(f64, f64)]) {
    let t = &imp.trace;
    assert!(t.rows.len() > 50, "{} rows", t.rows.len());
    let origin: f64 = t.meta.value("log_time_origin_s").unwrap().parse().unwrap();
    let mut armed_rows = 0;
    for r in &t.rows {
        let lt = origin + r.t_s;
        let armed = flights.iter().any(|&(a, b)| lt >= a && lt < b);
        let tr = truth(lt, armed);
        let m = r.mag_g.unwrap();
        for (j, v) in [m.x, m.y, m.z].iter().enumerate() {
            assert!(
                (f64::from(*v) * 1e3 - tr.mag[j]).abs() < 1.01,
                "t {lt}: mag {j} {v} vs {}",
                tr.mag[j]
            );
        }
        assert!((f64::from(r.roll_rad).to_degrees() - tr.att[0]).abs() < 0.02);
        assert!((f64::from(r.pitch_rad).to_degrees() - tr.att[1]).abs() < 0.02);
        // Only instance 0 of the IMU and the GPS (the others read 9 rad/s,
        // 150 m/s).
        let g = r.gyro_rad_s.unwrap();
        assert!((f64::from(g.z) - 0.35).abs() < 1e-4, "gyro {g:?}");
        assert!((f64::from(r.acc_m_s2.unwrap().z) + 9.8).abs() < 1e-3);
        if let Some(v) = r.vel_ned_m_s {
            assert!((f64::from(v[1]) - 3.0).abs() < 0.01 && (f64::from(v[2]) + 0.5).abs() < 0.01);
        }
        let want: Vec<f32> = tr
            .pwm
            .iter()
            .map(|p| ((p - 1000.0) / 1000.0) as f32)
            .collect();
        // The motor sample at a row was logged with it: within a sample of
        // an arming change, the previous one may hold.
        if flights
            .iter()
            .all(|&(a, b)| (lt - a).abs() > 0.2 && (lt - b).abs() > 0.2)
        {
            assert_eq!(r.motors, want, "t {lt}");
        }
        armed_rows += usize::from(r.armed == Some(true));
    }
    assert!(armed_rows > 0);
    assert!(t.rows.iter().filter(|r| r.gnss).count() > 10);
    assert_eq!(imp.report.dropped_total(), 0, "{:?}", imp.report.dropped);
    assert_eq!(t.meta.date(), Some((2015, 2, 11)));
    assert!((t.meta.declination_rad - 0.1).abs() < 1e-6);
    let hi = t.meta.autopilot_hard_iron_g().unwrap();
    assert!((f64::from(hi.x) * 1e3 - 90.0).abs() < 1e-3);
}

fn era_case(era: Era, outputs: [usize; 4]) -> Imported {
    let flights = [(5.0, 55.0)];
    let bytes = dataflash(era, 60.0, &flights, outputs);
    let imp = import(&bytes, LogFormat::DataFlash, &ImportOptions::default());
    check_rows_match_truth(&imp, &flights);
    assert_eq!(imp.report.flights.len(), 1, "{era:?}");
    assert!((imp.report.flights[0].start_s - 5.0).abs() < 0.05);
    assert!(
        imp.report.notes.iter().all(|n| !n.contains("damaged")),
        "{:?}",
        imp.report.notes
    );
    imp
}

/// ArduCopter 3.2.1 (the 2015 logs the importer refused): `RCOU` as
/// `Chan1..Chan8`, `TimeMS`, `GPS` with `Week`/`TimeMS` and boot time `T`,
/// `PARM` and `EV` with no time.
#[test]
fn arducopter_3_2_rcou_chan() {
    let imp = era_case(Era::V32, [1, 2, 3, 4]);
    assert!(
        imp.trace
            .meta
            .value("motor_source")
            .unwrap()
            .starts_with("RCOU C1,C2,C3,C4")
    );
}

/// ArduCopter 3.3: `RCOU` as `Ch1..Ch12`.
#[test]
fn arducopter_3_3_rcou_ch() {
    era_case(Era::V33, [1, 2, 3, 4]);
}

/// ArduCopter 3.4: `TimeUS`, `RCOU` `C1..C14`, `GPS` `GMS`/`GWk`, `MOfsX`.
#[test]
fn arducopter_3_4_timeus() {
    era_case(Era::V34, [1, 2, 3, 4]);
}

/// ArduCopter 4.1 to 4.4: one `MAG`, `IMU` and `GPS` message with instance
/// `I` (instance 1 is ignored), `MOX/MOY/MOZ`, `PARM` with `Default`,
/// `FRAME_CLASS`, `ARM`; motors on the outputs `SERVOn_FUNCTION` names.
#[test]
fn arducopter_4_1_instances_and_servo_functions() {
    let imp = era_case(Era::V41, [5, 6, 7, 8]);
    let src = imp.trace.meta.value("motor_source").unwrap();
    assert!(
        src.starts_with("RCOU C5,C6,C7,C8 (motor outputs by SERVOn_FUNCTION)"),
        "{src}"
    );
}

/// ArduCopter 4.5: `ATT` in float degrees.
#[test]
fn arducopter_4_5_float_attitude() {
    era_case(Era::V45, [1, 2, 3, 4]);
}

// ---------------------------------------------------------------------------
// Several flights.

fn rows_span(imp: &Imported) -> (f64, f64) {
    let o: f64 = imp
        .trace
        .meta
        .value("log_time_origin_s")
        .unwrap()
        .parse()
        .unwrap();
    (o, o + imp.trace.rows.last().unwrap().t_s)
}

/// A log of three arm/disarm cycles: all three listed; by default the
/// longest taken; `Number(K)` takes the K-th, `WholeLog` all of it; a flight
/// the log does not have is refused with the list.
#[test]
fn several_flights_listed_and_chosen() {
    let flights = [(5.0, 15.0), (20.0, 45.0), (50.0, 58.0)];
    let bytes = dataflash(Era::V34, 60.0, &flights, [1, 2, 3, 4]);
    let opts = |flight| ImportOptions {
        flight,
        ..ImportOptions::default()
    };
    let auto = import(&bytes, LogFormat::DataFlash, &opts(FlightChoice::Auto));
    let r = &auto.report;
    assert_eq!(r.flights.len(), 3);
    assert_eq!(r.flights_from, "arming");
    for (f, want) in r.flights.iter().zip(flights) {
        assert!(
            (f.start_s - want.0).abs() < 0.05 && (f.end_s - want.1).abs() < 0.05,
            "{f:?}"
        );
    }
    assert_eq!(r.flight_taken, Some(2));
    assert!(r.taken_because.contains("longest"), "{}", r.taken_because);
    let (a, b) = rows_span(&auto);
    assert!(a >= 20.0 && b <= 45.0, "{a} {b}");
    assert!(
        auto.trace
            .meta
            .value("flights")
            .unwrap()
            .starts_with("3 (from arming")
    );
    check_rows_match_truth(&auto, &flights);

    let first = import(&bytes, LogFormat::DataFlash, &opts(FlightChoice::Number(1)));
    let (a, b) = rows_span(&first);
    assert!(a >= 5.0 && b <= 15.0, "{a} {b}");
    assert_eq!(first.report.flight_taken, Some(1));

    let whole = import(&bytes, LogFormat::DataFlash, &opts(FlightChoice::WholeLog));
    let (a, b) = rows_span(&whole);
    assert!(a < 1.0 && b > 59.0, "{a} {b}");
    assert_eq!(whole.report.flight_taken, None);

    let e = read_log_bytes(&bytes, LogFormat::DataFlash, &opts(FlightChoice::Number(4)))
        .expect_err("three flights");
    assert!(
        e.message.contains("flight 4") && e.message.contains("3: 50.0"),
        "{e}"
    );
}

/// A window in log time, with no flight asked for, is cut from the whole log.
#[test]
fn a_window_cuts_the_whole_log() {
    let flights = [(5.0, 15.0), (20.0, 45.0)];
    let bytes = dataflash(Era::V34, 60.0, &flights, [1, 2, 3, 4]);
    let imp = import(
        &bytes,
        LogFormat::DataFlash,
        &ImportOptions {
            from_s: Some(10.0),
            to_s: Some(25.0),
            ..ImportOptions::default()
        },
    );
    let (a, b) = rows_span(&imp);
    assert!(
        (10.0..10.2).contains(&a) && b <= 25.0 && b > 24.8,
        "{a} {b}"
    );
    assert_eq!(imp.report.flight_taken, None);
}

// ---------------------------------------------------------------------------
// ULog, written as PX4's logger writes it.

/// A ULog file being written.
struct Ulog {
    bytes: Vec<u8>,
    /// Per format: (type, array length, field name).
    formats: HashMap<String, Vec<(String, Option<usize>, String)>>,
    ids: HashMap<(String, u8), u16>,
    /// Where each message starts: (type, topic or format name, offset).
    at: Vec<(u8, String, usize)>,
}

fn prim_size(t: &str) -> Option<usize> {
    Some(match t {
        "int8_t" | "uint8_t" | "bool" | "char" => 1,
        "int16_t" | "uint16_t" => 2,
        "int32_t" | "uint32_t" | "float" => 4,
        "int64_t" | "uint64_t" | "double" => 8,
        _ => return None,
    })
}

impl Ulog {
    fn new() -> Self {
        let mut bytes = b"ULog\x01\x12\x35".to_vec();
        bytes.push(1);
        bytes.extend(0u64.to_le_bytes());
        let mut u = Self {
            bytes,
            formats: HashMap::new(),
            ids: HashMap::new(),
            at: Vec::new(),
        };
        u.msg(b'B', &[0; 40], "");
        u
    }

    fn msg(&mut self, ty: u8, payload: &[u8], what: &str) {
        self.at.push((ty, what.into(), self.bytes.len()));
        self.bytes.extend((payload.len() as u16).to_le_bytes());
        self.bytes.push(ty);
        self.bytes.extend(payload);
    }

    fn format(&mut self, text: &str) {
        let (name, body) = text.split_once(':').unwrap();
        let fields = body
            .split(';')
            .filter(|f| !f.is_empty())
            .map(|f| {
                let (ty, name) = f.split_once(' ').unwrap();
                match ty.split_once('[') {
                    Some((t, n)) => (
                        t.into(),
                        Some(n.trim_end_matches(']').parse().unwrap()),
                        name.into(),
                    ),
                    None => (ty.into(), None, name.into()),
                }
            })
            .collect();
        self.formats.insert(name.into(), fields);
        self.msg(b'F', text.as_bytes(), name);
    }

    fn info(&mut self, key: &str, value: &str) {
        let k = format!("char[{}] {key}", value.len());
        let mut p = vec![k.len() as u8];
        p.extend(k.as_bytes());
        p.extend(value.as_bytes());
        self.msg(b'I', &p, key);
    }

    fn param(&mut self, name: &str, v: f64, int: bool) {
        let k = format!("{} {name}", if int { "int32_t" } else { "float" });
        let mut p = vec![k.len() as u8];
        p.extend(k.as_bytes());
        if int {
            p.extend((v as i32).to_le_bytes());
        } else {
            p.extend((v as f32).to_le_bytes());
        }
        self.msg(b'P', &p, name);
    }

    fn subscribe(&mut self, topic: &str, multi: u8) {
        let id = self.ids.len() as u16;
        self.ids.insert((topic.into(), multi), id);
        let mut p = vec![multi];
        p.extend(id.to_le_bytes());
        p.extend(topic.as_bytes());
        self.msg(b'A', &p, topic);
    }

    fn encode(&self, format: &str, prefix: &str, values: &HashMap<String, f64>, out: &mut Vec<u8>) {
        for (ty, n, name) in &self.formats[format] {
            for i in 0..n.unwrap_or(1) {
                let flat = match n {
                    Some(_) => format!("{prefix}{name}[{i}]"),
                    None => format!("{prefix}{name}"),
                };
                match prim_size(ty) {
                    Some(_) => {
                        let v = values.get(&flat).copied().unwrap_or(0.0);
                        match ty.as_str() {
                            "int8_t" => out.push(v as i8 as u8),
                            "uint8_t" | "bool" | "char" => out.push(v as u8),
                            "int16_t" => out.extend((v as i16).to_le_bytes()),
                            "uint16_t" => out.extend((v as u16).to_le_bytes()),
                            "int32_t" => out.extend((v as i32).to_le_bytes()),
                            "uint32_t" => out.extend((v as u32).to_le_bytes()),
                            "int64_t" => out.extend((v as i64).to_le_bytes()),
                            "uint64_t" => out.extend((v as u64).to_le_bytes()),
                            "float" => out.extend((v as f32).to_le_bytes()),
                            _ => out.extend(v.to_le_bytes()),
                        }
                    }
                    None => self.encode(ty, &format!("{flat}."), values, out),
                }
            }
        }
    }

    fn data(&mut self, topic: &str, multi: u8, values: &[(&str, f64)]) {
        let id = self.ids[&(topic.to_string(), multi)];
        let values: HashMap<String, f64> =
            values.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        let mut p = id.to_le_bytes().to_vec();
        self.encode(topic, "", &values, &mut p);
        self.msg(b'D', &p, topic);
    }
}

/// The PX4 releases whose topics differ.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Px4 {
    /// 1.14: vehicle_magnetometer, sensor_mag, actuator_motors,
    /// vehicle_gps_position with integer lat/lon/alt, actuator_armed,
    /// estimator_selector_status.
    V114,
    /// 1.15: sensor_gps with latitude_deg/longitude_deg/altitude_msl_m.
    V115,
    /// 1.5-1.7: the field in sensor_combined.magnetometer_ga,
    /// actuator_outputs, vehicle_status.arming_state.
    V16,
    /// Before the quaternion: vehicle_attitude roll/pitch/yaw,
    /// sensor_combined gyro_rad_s, vehicle_magnetometer.
    Euler,
}

/// Body-to-NED quaternion of Z-Y-X Euler angles, rad.
fn quat(r: f64, p: f64, y: f64) -> [f64; 4] {
    let (cr, sr) = ((r / 2.0).cos(), (r / 2.0).sin());
    let (cp, sp) = ((p / 2.0).cos(), (p / 2.0).sin());
    let (cy, sy) = ((y / 2.0).cos(), (y / 2.0).sin());
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

const DEVICE: f64 = 396_825.0;
/// The calibration offsets of the raw compass, gauss.
const PX4_OFF: [f64; 3] = [0.05, -0.02, 0.1];

/// A ULog of `v`, `secs` long, armed over `flights`; `armed_topic` false
/// leaves the arming state out (flights from motor activity).
fn ulog(v: Px4, secs: f64, flights: &[(f64, f64)], armed_topic: bool) -> Ulog {
    let mut u = Ulog::new();
    u.info("sys_name", "PX4");
    u.info("ver_hw", "SYNTHETIC");
    u.format("esc_report:uint64_t timestamp;int32_t esc_rpm;float esc_voltage;");
    u.format(
        "esc_status:uint64_t timestamp;uint8_t esc_count;uint8_t[7] _padding0;esc_report[2] esc;",
    );
    match v {
        Px4::V16 => u.format(
            "sensor_combined:uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;\
             int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;\
             uint32_t accelerometer_integral_dt;int32_t magnetometer_timestamp_relative;\
             float[3] magnetometer_ga;int32_t baro_timestamp_relative;float baro_alt_meter;\
             float baro_temp_celcius;",
        ),
        Px4::Euler => u.format(
            "sensor_combined:uint64_t timestamp;float[3] gyro_rad_s;float[3] accelerometer_m_s2;",
        ),
        _ => u.format(
            "sensor_combined:uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;\
             int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;\
             uint32_t accelerometer_integral_dt;uint8_t accelerometer_clipping;\
             uint8_t gyro_clipping;uint8_t accel_calibration_count;uint8_t gyro_calibration_count;",
        ),
    }
    if v != Px4::V16 {
        u.format(
            "vehicle_magnetometer:uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;\
             float[3] magnetometer_ga;uint8_t calibration_count;uint8_t[3] _padding0;",
        );
    }
    if matches!(v, Px4::V114 | Px4::V115) {
        u.format(
            "sensor_mag:uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;float x;\
             float y;float z;float temperature;uint32_t error_count;uint8_t rotation;uint8_t[3] _padding0;",
        );
        u.format(
            "actuator_motors:uint64_t timestamp;uint64_t timestamp_sample;uint16_t reversible_flags;\
             float[12] control;uint8_t[6] _padding0;",
        );
        u.format("estimator_selector_status:uint64_t timestamp;uint32_t mag_device_id;uint8_t[4] _padding0;");
    } else {
        u.format("actuator_outputs:uint64_t timestamp;uint32_t noutputs;float[16] output;");
    }
    if v == Px4::Euler {
        u.format(
            "vehicle_attitude:uint64_t timestamp;float roll;float pitch;float yaw;float rollspeed;\
             float pitchspeed;float yawspeed;",
        );
    } else {
        u.format(
            "vehicle_attitude:uint64_t timestamp;uint64_t timestamp_sample;float[4] q;\
             float[4] delta_q_reset;uint8_t quat_reset_counter;uint8_t[7] _padding0;",
        );
    }
    let gps = if v == Px4::V115 {
        u.format(
            "sensor_gps:uint64_t timestamp;uint64_t timestamp_sample;double latitude_deg;\
             double longitude_deg;double altitude_msl_m;double altitude_ellipsoid_m;\
             uint64_t time_utc_usec;uint32_t device_id;float vel_m_s;float vel_n_m_s;\
             float vel_e_m_s;float vel_d_m_s;uint8_t fix_type;uint8_t[3] _padding0;",
        );
        "sensor_gps"
    } else {
        u.format(
            "vehicle_gps_position:uint64_t timestamp;uint64_t time_utc_usec;int32_t lat;int32_t lon;\
             int32_t alt;float vel_n_m_s;float vel_e_m_s;float vel_d_m_s;uint8_t fix_type;\
             uint8_t[7] _padding0;",
        );
        "vehicle_gps_position"
    };
    let armed_via_status = matches!(v, Px4::V16 | Px4::Euler);
    if armed_via_status {
        u.format("vehicle_status:uint64_t timestamp;uint8_t nav_state;uint8_t arming_state;uint8_t[6] _padding0;");
    } else {
        u.format(
            "actuator_armed:uint64_t timestamp;bool armed;bool prearmed;bool ready_to_arm;bool lockdown;\
             bool manual_lockdown;bool force_failsafe;bool in_esc_calibration_mode;uint8_t[1] _padding0;",
        );
    }
    u.param("CAL_MAG0_ID", DEVICE, true);
    u.param("CAL_MAG0_ROT", 0.0, true);
    for (i, a) in ["X", "Y", "Z"].iter().enumerate() {
        u.param(&format!("CAL_MAG0_{a}OFF"), PX4_OFF[i], false);
    }
    u.param("EKF2_MAG_DECL", 3.0, false);
    if matches!(v, Px4::V114 | Px4::V115) {
        u.param("CA_ROTOR_COUNT", 4.0, true);
    } else {
        u.param("PWM_MIN", 1000.0, true);
        u.param("PWM_MAX", 2000.0, true);
    }
    let mut topics: Vec<String> = u
        .formats
        .keys()
        .filter(|k| *k != "esc_report")
        .cloned()
        .collect();
    topics.sort_unstable();
    // (Without `armed_topic` the arming topic is subscribed, never written.)
    for t in &topics {
        u.subscribe(t, 0);
    }
    let armed_at = |t: f64| flights.iter().any(|&(a, b)| t >= a && t < b);
    let mut was_armed: Option<bool> = None;
    let mut k = 0u64;
    while (k as f64) * 0.02 <= secs {
        let t = 0.02 * k as f64 + 0.5;
        let us = (t * 1e6).round();
        let armed = armed_at(t);
        let tr = truth(t, armed);
        if was_armed != Some(armed) && armed_topic {
            if armed_via_status {
                u.data(
                    "vehicle_status",
                    0,
                    &[
                        ("timestamp", us),
                        ("arming_state", if armed { 2.0 } else { 1.0 }),
                    ],
                );
            } else {
                u.data(
                    "actuator_armed",
                    0,
                    &[("timestamp", us), ("armed", f64::from(u8::from(armed)))],
                );
            }
        }
        was_armed = Some(armed);
        let m = tr.mag.map(|x| x * 1e-3);
        let mut imu = vec![("timestamp", us)];
        let gyro_name = if v == Px4::Euler {
            "gyro_rad_s"
        } else {
            "gyro_rad"
        };
        let names_g = [0, 1, 2].map(|i| format!("{gyro_name}[{i}]"));
        let names_a = [0, 1, 2].map(|i| format!("accelerometer_m_s2[{i}]"));
        let names_m = [0, 1, 2].map(|i| format!("magnetometer_ga[{i}]"));
        for i in 0..3 {
            imu.push((names_g[i].as_str(), tr.gyro[i]));
            imu.push((names_a[i].as_str(), tr.acc[i]));
        }
        if v == Px4::V16 {
            // The compass at 10 Hz: its time moves only on a new sample.
            let last = (k / 5 * 5) as f64 * 0.02 + 0.5;
            imu.push((
                "magnetometer_timestamp_relative",
                ((last - t) * 1e6).round(),
            ));
            let lm = truth(last, armed_at(last)).mag.map(|x| x * 1e-3);
            for i in 0..3 {
                imu.push((names_m[i].as_str(), lm[i]));
            }
        }
        u.data("sensor_combined", 0, &imu);
        if k.is_multiple_of(5) {
            let [r, p, y] = tr.att.map(f64::to_radians);
            if v == Px4::Euler {
                u.data(
                    "vehicle_attitude",
                    0,
                    &[("timestamp", us), ("roll", r), ("pitch", p), ("yaw", y)],
                );
            } else {
                let q = quat(r, p, y);
                u.data(
                    "vehicle_attitude",
                    0,
                    &[
                        ("timestamp", us),
                        ("q[0]", q[0]),
                        ("q[1]", q[1]),
                        ("q[2]", q[2]),
                        ("q[3]", q[3]),
                    ],
                );
            }
            if v != Px4::V16 {
                let mut vm = vec![("timestamp", us), ("device_id", DEVICE)];
                for i in 0..3 {
                    vm.push((names_m[i].as_str(), m[i]));
                }
                u.data("vehicle_magnetometer", 0, &vm);
            }
            if matches!(v, Px4::V114 | Px4::V115) {
                u.data(
                    "sensor_mag",
                    0,
                    &[
                        ("timestamp", us),
                        ("device_id", DEVICE),
                        ("x", m[0] + PX4_OFF[0]),
                        ("y", m[1] + PX4_OFF[1]),
                        ("z", m[2] + PX4_OFF[2]),
                    ],
                );
                let c = tr.pwm.map(|p| (p - 1000.0) / 1000.0);
                u.data(
                    "actuator_motors",
                    0,
                    &[
                        ("timestamp", us),
                        ("control[0]", c[0]),
                        ("control[1]", c[1]),
                        ("control[2]", c[2]),
                        ("control[3]", c[3]),
                        ("control[4]", f64::NAN),
                        ("control[5]", f64::NAN),
                    ],
                );
                u.data(
                    "estimator_selector_status",
                    0,
                    &[("timestamp", us), ("mag_device_id", DEVICE)],
                );
            } else {
                let mut o = vec![("timestamp", us), ("noutputs", 4.0)];
                let names = [0, 1, 2, 3].map(|i| format!("output[{i}]"));
                for (name, pwm) in names.iter().zip(tr.pwm) {
                    o.push((name.as_str(), pwm));
                }
                u.data("actuator_outputs", 0, &o);
            }
            u.data(
                "esc_status",
                0,
                &[
                    ("timestamp", us),
                    ("esc_count", 2.0),
                    ("esc[1].esc_rpm", 5000.0),
                ],
            );
        }
        if k.is_multiple_of(10) {
            let utc = 1_709_300_000e6 + us;
            if v == Px4::V115 {
                u.data(
                    gps,
                    0,
                    &[
                        ("timestamp", us),
                        ("latitude_deg", 47.397742),
                        ("longitude_deg", 8.545594),
                        ("altitude_msl_m", 500.0),
                        ("time_utc_usec", utc),
                        ("vel_n_m_s", 0.0),
                        ("vel_e_m_s", 3.0),
                        ("vel_d_m_s", -0.5),
                        ("fix_type", 3.0),
                    ],
                );
            } else {
                u.data(
                    gps,
                    0,
                    &[
                        ("timestamp", us),
                        ("lat", 473977420.0),
                        ("lon", 85455940.0),
                        ("alt", 500_000.0),
                        ("time_utc_usec", utc),
                        ("vel_n_m_s", 0.0),
                        ("vel_e_m_s", 3.0),
                        ("vel_d_m_s", -0.5),
                        ("fix_type", 3.0),
                    ],
                );
            }
        }
        k += 1;
    }
    u
}

fn px4_case(v: Px4, px4_mag: Px4Mag) -> Imported {
    let flights = [(5.0, 55.0)];
    let u = ulog(v, 60.0, &flights, true);
    let imp = import(
        &u.bytes,
        LogFormat::Ulog,
        &ImportOptions {
            px4_mag,
            motors: (!matches!(v, Px4::V114 | Px4::V115)).then_some(4),
            ..ImportOptions::default()
        },
    );
    check_px4_rows(
        &imp,
        &flights,
        px4_mag == Px4Mag::Raw && matches!(v, Px4::V114 | Px4::V115),
    );
    assert_eq!(imp.report.flights.len(), 1, "{v:?}");
    assert!((imp.report.flights[0].start_s - 5.0).abs() < 0.05);
    assert!(
        imp.report
            .notes
            .iter()
            .all(|n| !n.contains("damaged") && !n.contains("format")),
        "{:?}",
        imp.report.notes
    );
    imp
}

/// The rows carry what the vehicle did; with `raw`, `mag_*` is the raw
/// field (the truth plus the calibration offsets) and `ap_mag_*` the truth.
fn check_px4_rows(imp: &Imported, flights: &[(f64, f64)], raw: bool) {
    let t = &imp.trace;
    assert!(t.rows.len() > 50, "{} rows", t.rows.len());
    let origin: f64 = t.meta.value("log_time_origin_s").unwrap().parse().unwrap();
    for r in &t.rows {
        let lt = origin + r.t_s;
        let armed = flights.iter().any(|&(a, b)| lt >= a && lt < b);
        let tr = truth(lt, armed);
        let m = r.mag_g.unwrap();
        let off = if raw { PX4_OFF } else { [0.0; 3] };
        for (j, v) in [m.x, m.y, m.z].iter().enumerate() {
            let want = tr.mag[j] + 1e3 * off[j];
            assert!(
                (f64::from(*v) * 1e3 - want).abs() < 0.01,
                "t {lt}: mag {j} {v} vs {want}"
            );
        }
        if raw {
            let a = r.ap_mag_g.unwrap();
            assert!((f64::from(a.x) * 1e3 - tr.mag[0]).abs() < 0.01);
        }
        assert!((f64::from(r.roll_rad).to_degrees() - tr.att[0]).abs() < 0.01);
        assert!((f64::from(r.pitch_rad).to_degrees() - tr.att[1]).abs() < 0.01);
        assert!((f64::from(r.gyro_rad_s.unwrap().z) - 0.35).abs() < 1e-4);
        if let Some(v) = r.vel_ned_m_s {
            assert!((f64::from(v[1]) - 3.0).abs() < 0.01);
            assert!((r.lat_deg.unwrap() - 47.397742).abs() < 1e-6);
            assert!((f64::from(r.alt_m.unwrap()) - 500.0).abs() < 0.01);
        }
        if flights
            .iter()
            .all(|&(a, b)| (lt - a).abs() > 0.2 && (lt - b).abs() > 0.2)
        {
            let want: Vec<f32> = tr
                .pwm
                .iter()
                .map(|p| ((p - 1000.0) / 1000.0) as f32)
                .collect();
            assert_eq!(r.motors, want, "t {lt}");
        }
    }
    assert!(t.rows.iter().filter(|r| r.gnss).count() > 10);
    assert!(t.rows.iter().any(|r| r.armed == Some(true)));
    assert_eq!(imp.report.dropped_total(), 0, "{:?}", imp.report.dropped);
    assert_eq!(t.meta.date(), Some((2024, 3, 1)));
}

/// PX4 1.14: `vehicle_magnetometer.magnetometer_ga[0..2]`, calibrated.
#[test]
fn px4_vehicle_magnetometer() {
    let imp = px4_case(Px4::V114, Px4Mag::Calibrated);
    assert_eq!(imp.trace.meta.value("autopilot_cal_applied"), Some("1"));
    assert!(
        imp.trace
            .meta
            .value("mag_source")
            .unwrap()
            .starts_with("vehicle_magnetometer")
    );
}

/// PX4 1.14: `sensor_mag` `x`, `y`, `z`, raw, the calibration in `ap_mag`;
/// `actuator_motors.control[]` (NaN past the rotors); `vehicle_gps_position`
/// with integer `lat`/`lon`/`alt`; `actuator_armed`; the compass
/// `estimator_selector_status` names.
#[test]
fn px4_sensor_mag_raw() {
    let imp = px4_case(Px4::V114, Px4Mag::Raw);
    let t = &imp.trace;
    assert_eq!(t.meta.value("autopilot_cal_applied"), Some("0"));
    let src = t.meta.value("mag_source").unwrap();
    assert!(
        src.starts_with("sensor_mag") && src.contains("estimator_selector_status"),
        "{src}"
    );
    let hi = t.meta.autopilot_hard_iron_g().unwrap();
    assert!((f64::from(hi.x) - PX4_OFF[0]).abs() < 1e-6);
}

/// PX4 1.15: `sensor_gps` with `latitude_deg`, `longitude_deg`,
/// `altitude_msl_m`.
#[test]
fn px4_1_15_sensor_gps_degrees() {
    let imp = px4_case(Px4::V115, Px4Mag::Calibrated);
    assert!(
        imp.trace
            .meta
            .value("gnss_source")
            .unwrap()
            .starts_with("sensor_gps")
    );
}

/// PX4 1.5-1.7: the field in `sensor_combined.magnetometer_ga` (one sample per
/// `magnetometer_timestamp_relative`), `actuator_outputs.output[]` in PWM,
/// `vehicle_status.arming_state`.
#[test]
fn px4_1_6_sensor_combined_field() {
    let imp = px4_case(Px4::V16, Px4Mag::Raw);
    let t = &imp.trace;
    assert!(
        t.meta
            .value("mag_source")
            .unwrap()
            .starts_with("sensor_combined.magnetometer_ga")
    );
    assert!(
        t.meta
            .value("motor_source")
            .unwrap()
            .starts_with("actuator_outputs")
    );
    // One row per compass sample (10 Hz), not per IMU message (50 Hz).
    assert!((590..=610).contains(&t.rows.len()), "{}", t.rows.len());
}

/// Older still: `vehicle_attitude` `roll`/`pitch`/`yaw` with no quaternion,
/// `sensor_combined.gyro_rad_s`.
#[test]
fn px4_euler_attitude_and_gyro_rad_s() {
    px4_case(Px4::Euler, Px4Mag::Calibrated);
}

/// With no arming state in the log, flights are the stretches of the motors
/// at flying power.
#[test]
fn flights_from_motor_activity() {
    let flights = [(5.0, 20.0), (30.0, 55.0)];
    let u = ulog(Px4::V114, 60.0, &flights, false);
    let imp = import(&u.bytes, LogFormat::Ulog, &ImportOptions::default());
    let r = &imp.report;
    assert_eq!(r.flights_from, "motor activity");
    assert_eq!(r.flights.len(), 2, "{:?}", r.flights);
    assert!((r.flights[1].start_s - 30.0).abs() < 0.2 && (r.flights[1].end_s - 55.0).abs() < 0.2);
    assert_eq!(r.flight_taken, Some(2));
}

// ---------------------------------------------------------------------------
// Damage.

/// Every row within the physical bounds, in time order, and the whole trace
/// no longer than `max_span_s`.
fn assert_plausible(imp: &Imported, max_span_s: f64, what: &str) {
    let big = |v: multirotor_compass::experts::frame::Vec3| v.x.abs().max(v.y.abs()).max(v.z.abs());
    let rows = &imp.trace.rows;
    let mut last = f64::NEG_INFINITY;
    for r in rows {
        assert!(r.t_s > last, "{what}: t {} after {last}", r.t_s);
        last = r.t_s;
        let m = r.mag_g.expect("a row per compass sample");
        assert!(big(m) <= MAX_FIELD_G, "{what}: field {m:?}");
        if let Some(g) = r.gyro_rad_s {
            assert!(big(g) <= MAX_RATE_RAD_S, "{what}: gyro {g:?}");
        }
        if let Some(a) = r.acc_m_s2 {
            assert!(big(a) <= MAX_ACC_M_S2, "{what}: acc {a:?}");
        }
        if let Some(v) = r.vel_ned_m_s {
            let s = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!(s <= MAX_SPEED_M_S, "{what}: speed {s}");
        }
        assert!(r.roll_rad.is_finite() && r.pitch_rad.is_finite());
        assert!(r.motors.iter().all(|m| (0.0..=1.0).contains(m)));
    }
    assert!(last <= max_span_s, "{what}: the trace spans {last} s");
}

fn offsets(d: &Df, name: &str) -> Vec<usize> {
    d.at.iter().filter(|a| a.0 == name).map(|a| a.1).collect()
}

/// The damage of the reliability issue, one value each: a field of -27 G,
/// an acceleration of 4e34, a gyro of 5e35, a GNSS speed of 2.9e7 m/s, a
/// time 1.78 Ms on, another 15 s back: each sample dropped and counted
/// under its reason, in the metadata and the report.
#[test]
fn dataflash_implausible_values_dropped_and_counted() {
    let flights = [(5.0, 55.0)];
    let mut d = dataflash_records(Era::V34, 60.0, &flights, [1, 2, 3, 4]);
    let (mag, imu, gps, att) = (
        offsets(&d, "MAG"),
        offsets(&d, "IMU"),
        offsets(&d, "GPS"),
        offsets(&d, "ATT"),
    );
    let b = &mut d.bytes;
    // MAG QhhhhhhhhhBI: MagZ at 3 + 8 + 4.
    b[mag[100] + 15..mag[100] + 17].copy_from_slice(&(-27_000i16).to_le_bytes());
    // IMU QffffffIIfBB: GyrX at 3 + 8, AccZ at 3 + 8 + 20.
    b[imu[700] + 31..imu[700] + 35].copy_from_slice(&4e34f32.to_le_bytes());
    b[imu[900] + 11..imu[900] + 15].copy_from_slice(&5e35f32.to_le_bytes());
    // GPS QBIHBcLLefffB: Spd at 3 + 8 + 1 + 4 + 2 + 1 + 2 + 4 + 4 + 4.
    b[gps[50] + 33..gps[50] + 37].copy_from_slice(&2.9e7f32.to_le_bytes());
    // Time stamps: an ATT 1.78 Ms on, a MAG 15 s back.
    b[att[200] + 3..att[200] + 11].copy_from_slice(&1_780_000_000_000u64.to_le_bytes());
    let t = u64::from_le_bytes(b[mag[300] + 3..mag[300] + 11].try_into().unwrap());
    b[mag[300] + 3..mag[300] + 11].copy_from_slice(&(t - 15_000_000).to_le_bytes());

    let imp = import(&d.bytes, LogFormat::DataFlash, &ImportOptions::default());
    let got: HashMap<&str, usize> = imp
        .report
        .dropped
        .iter()
        .map(|(k, v)| (k.as_str(), *v))
        .collect();
    println!("{:?}", imp.report.dropped);
    for why in [
        "magnetometer beyond 10 G",
        "accelerometer beyond 32 g",
        "gyro beyond 40 rad/s",
        "GNSS speed beyond 200 m/s",
        "time jump forward",
        "time jump backward",
    ] {
        assert_eq!(got.get(why), Some(&1), "{why}: {got:?}");
    }
    assert_eq!(imp.report.dropped_total(), 6);
    let meta = imp.trace.meta.value("dropped_implausible").unwrap();
    assert!(
        meta.starts_with("6 (") && meta.contains("time jump forward: 1"),
        "{meta}"
    );
    assert_plausible(&imp, 61.0, "synthetic");
}

/// A record header overwritten: the reader resynchronises at the next
/// record, loses only that one, and says at which byte.
#[test]
fn dataflash_damage_is_skipped_and_located() {
    let mut d = dataflash_records(Era::V34, 60.0, &[(5.0, 55.0)], [1, 2, 3, 4]);
    let whole = import(&d.bytes, LogFormat::DataFlash, &ImportOptions::default());
    let mag = offsets(&d, "MAG");
    // The header of one MAG record, and the type of another (to one that
    // is not defined).
    d.bytes[mag[250]] = 0x00;
    d.bytes[mag[400] + 2] = 0x7F;
    let imp = import(&d.bytes, LogFormat::DataFlash, &ImportOptions::default());
    assert_eq!(imp.trace.rows.len() + 2, whole.trace.rows.len());
    let note = imp.trace.meta.value("note_damage").expect("a damage note");
    assert!(
        note.contains("2 stretch(es)") && note.contains(&format!("the first at byte {}", mag[250])),
        "{note}"
    );
    assert!(imp.report.notes.iter().any(|n| n == note));
}

/// A format definition that contradicts the first one for its type (damage
/// that made a FMT out of data bytes) is refused, and the records go on
/// being read with the first.
#[test]
fn dataflash_contradicting_format_refused() {
    let mut d = dataflash_records(Era::V34, 30.0, &[(5.0, 25.0)], [1, 2, 3, 4]);
    let whole = import(&d.bytes, LogFormat::DataFlash, &ImportOptions::default());
    let (ty, _) = d.types["ATT"].clone();
    let mut fake = vec![0xA3, 0x95, 0x80, ty, 3 + 8 + 2];
    fake.extend(padded("ATT", 4));
    fake.extend(padded("Qc", 16));
    fake.extend(padded("TimeUS,Roll", 64));
    let at = offsets(&d, "IMU")[100];
    d.bytes.splice(at..at, fake);
    let imp = import(&d.bytes, LogFormat::DataFlash, &ImportOptions::default());
    assert_eq!(imp.trace.rows.len(), whole.trace.rows.len());
    let note = imp.trace.meta.value("note_format_refused").expect("a note");
    assert!(
        note.contains(&format!("byte {at}")) && note.contains("different definition"),
        "{note}"
    );
}

/// A log cut part way through a record keeps the rows before, and says so
/// with the byte (the module docs promised it).
#[test]
fn dataflash_truncation_noted() {
    let d = dataflash_records(Era::V32, 60.0, &[(5.0, 55.0)], [1, 2, 3, 4]);
    let cut = offsets(&d, "IMU")[2000];
    let imp = import(
        &d.bytes[..cut + 9],
        LogFormat::DataFlash,
        &ImportOptions::default(),
    );
    let note = imp
        .trace
        .meta
        .value("note_truncated")
        .expect("a truncation note");
    assert!(note.contains(&format!("at byte {cut}")), "{note}");
    assert!(imp.trace.rows.len() > 300);
    // A cut between records is no truncation.
    let imp = import(
        &d.bytes[..cut],
        LogFormat::DataFlash,
        &ImportOptions::default(),
    );
    assert_eq!(imp.trace.meta.value("note_truncated"), None);
}

fn ulog_offset(u: &Ulog, ty: u8, name: &str, nth: usize) -> usize {
    u.at.iter()
        .filter(|a| a.0 == ty && a.1 == name)
        .nth(nth)
        .unwrap_or_else(|| panic!("{} {name}", ty as char))
        .2
}

/// One format definition corrupted: the topics built on it are lost, the
/// rest is read, and the note gives the byte of the definition. (The
/// crate's earlier parser refused the whole file, with no offset.)
#[test]
fn ulog_corrupt_format_costs_only_its_topics() {
    let u = ulog(Px4::V114, 30.0, &[(5.0, 25.0)], true);
    let whole = import(&u.bytes, LogFormat::Ulog, &ImportOptions::default());
    for (format, lost) in [("esc_status", false), ("vehicle_gps_position", true)] {
        let mut b = u.bytes.clone();
        let at = ulog_offset(&u, b'F', format, 0);
        // A field name turned into one no format has (`;` and ` ` gone).
        let text = at + 3;
        let semi = b[text..].iter().position(|&c| c == b';').unwrap() + text;
        b[semi] = b'#';
        let imp = import(&b, LogFormat::Ulog, &ImportOptions::default());
        let note = imp
            .report
            .notes
            .iter()
            .find(|n| n.contains("format definition"))
            .unwrap_or_else(|| panic!("{format}: {:?}", imp.report.notes));
        assert!(note.contains(&format!("at byte {at}")), "{note}");
        assert_eq!(imp.trace.rows.len(), whole.trace.rows.len(), "{format}");
        let gnss = imp.trace.rows.iter().filter(|r| r.gnss).count();
        assert_eq!(gnss == 0, lost, "{format}: {gnss} GNSS rows");
        assert!(
            imp.report.notes.iter().all(|n| !n.contains("damaged:")),
            "{:?}",
            imp.report.notes
        );
    }
    // The attitude's own format: no trace, and the error says why and where.
    let mut b = u.bytes.clone();
    let at = ulog_offset(&u, b'F', "vehicle_attitude", 0);
    b[at + 3] = b'#';
    let e =
        read_log_bytes(&b, LogFormat::Ulog, &ImportOptions::default()).expect_err("no attitude");
    assert!(
        e.message.contains("vehicle_attitude") && e.message.contains(&format!("byte {at}")),
        "{e}"
    );
}

/// A data message's header overwritten: skipped to the next readable
/// message, located; a file cut part way through a message says so.
#[test]
fn ulog_damage_and_truncation_located() {
    let u = ulog(Px4::V114, 30.0, &[(5.0, 25.0)], true);
    let whole = import(&u.bytes, LogFormat::Ulog, &ImportOptions::default());
    let mut b = u.bytes.clone();
    let at = ulog_offset(&u, b'D', "sensor_mag", 100);
    b[at] = 0xFF;
    b[at + 1] = 0xFF;
    let imp = import(&b, LogFormat::Ulog, &ImportOptions::default());
    let note = imp.trace.meta.value("note_damage").expect("a damage note");
    assert!(note.contains(&format!("the first at byte {at}")), "{note}");
    assert_eq!(imp.trace.rows.len() + 1, whole.trace.rows.len());

    let cut = ulog_offset(&u, b'D', "sensor_combined", 700);
    let imp = import(
        &u.bytes[..cut + 10],
        LogFormat::Ulog,
        &ImportOptions::default(),
    );
    let note = imp
        .trace
        .meta
        .value("note_truncated")
        .expect("a truncation note");
    assert!(note.contains(&format!("at byte {cut}")), "{note}");
}

/// Bytes changed at random through a synthetic log of each kind, at one in
/// 10 kB and one in 1 kB: a trace within the physical bounds, never a panic.
#[test]
fn random_damage_gives_plausible_traces() {
    let logs = [
        (
            LogFormat::DataFlash,
            dataflash(Era::V34, 120.0, &[(5.0, 115.0)], [1, 2, 3, 4]),
        ),
        (
            LogFormat::DataFlash,
            dataflash(Era::V32, 120.0, &[(5.0, 115.0)], [1, 2, 3, 4]),
        ),
        (
            LogFormat::Ulog,
            ulog(Px4::V114, 120.0, &[(5.0, 115.0)], true).bytes,
        ),
    ];
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    for (format, bytes) in &logs {
        for every in [10_000usize, 1_000] {
            let mut b = bytes.clone();
            let mut k = (next() as usize) % every;
            while k < b.len() {
                b[k] ^= 1 + (next() % 255) as u8;
                k += every;
            }
            let what = format!("{format:?}, one byte in {every}");
            match read_log_bytes(&b, *format, &ImportOptions::default()) {
                Ok(imp) => {
                    println!(
                        "{what}: {} rows, dropped {:?}, notes {:?}",
                        imp.trace.rows.len(),
                        imp.report.dropped,
                        imp.report.notes
                    );
                    assert_plausible(&imp, 121.0, &what);
                    assert!(imp.trace.rows.len() > 100, "{what}");
                }
                Err(e) => {
                    assert!(!e.message.contains("internal error"), "{what}: {e}");
                    println!("{what}: {e}");
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------
// The host tools, run in process: their `tool` functions take the arguments
// and two writers, so a closed pipe is a writer that fails.

#[allow(dead_code)]
#[path = "../examples/fit.rs"]
mod fit_tool;
#[allow(dead_code)]
#[path = "../examples/import.rs"]
mod import_tool;
#[allow(dead_code)]
#[path = "../examples/replay.rs"]
mod replay_tool;
#[allow(dead_code)]
#[path = "../examples/simulate.rs"]
mod simulate_tool;

use std::io::{self, Write};
use std::path::PathBuf;

use multirotor_compass::host::trace::read_trace_file;

/// A stdout whose reader has gone: every write fails as on a closed pipe.
struct ClosedPipe;

impl Write for ClosedPipe {
    fn write(&mut self, _: &[u8]) -> io::Result<usize> {
        Err(io::ErrorKind::BrokenPipe.into())
    }
    fn flush(&mut self) -> io::Result<()> {
        Err(io::ErrorKind::BrokenPipe.into())
    }
}

/// A fresh directory for one test's files.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mc-log-import-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

type Tool = fn(Vec<String>, &mut dyn Write, &mut dyn Write) -> u8;

/// Runs a tool with stdout closed; returns its status and stderr.
fn run_closed(tool: Tool, args: &[&str]) -> (u8, String) {
    let mut err = Vec::new();
    let code = tool(
        args.iter().map(|s| s.to_string()).collect(),
        &mut ClosedPipe,
        &mut err,
    );
    (code, String::from_utf8_lossy(&err).into_owned())
}

/// Runs a tool; returns its status, stdout and stderr.
fn run(tool: Tool, args: &[&str]) -> (u8, String, String) {
    let (mut out, mut err) = (Vec::new(), Vec::new());
    let code = tool(
        args.iter().map(|s| s.to_string()).collect(),
        &mut out,
        &mut err,
    );
    (
        code,
        String::from_utf8_lossy(&out).into_owned(),
        String::from_utf8_lossy(&err).into_owned(),
    )
}

fn no_partial_files(dir: &std::path::Path) {
    for e in std::fs::read_dir(dir).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.ends_with(".part"), "{name} left behind");
    }
}

/// `import` and `replay` on a log of three flights: the flights on stderr,
/// with start, end and duration, and which one was taken; `--flight K`
/// takes another. With stdout closed both finish their files and exit 0.
#[test]
fn import_and_replay_list_flights_and_survive_a_closed_pipe() {
    let dir = scratch("flights");
    let log = dir.join("three.bin");
    let flights = [(5.0, 15.0), (20.0, 45.0), (50.0, 58.0)];
    std::fs::write(&log, dataflash(Era::V34, 60.0, &flights, [1, 2, 3, 4])).unwrap();
    let (log, trace, out) = (
        log.to_str().unwrap().to_string(),
        dir.join("t.csv").to_str().unwrap().to_string(),
        dir.join("out.csv").to_str().unwrap().to_string(),
    );
    let (code, err) = run_closed(import_tool::tool, &[&log, &trace]);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("3 flight(s) in the log"), "{err}");
    assert!(
        err.contains("  2: 20.0 s to 45.0 s (25.0 s)  <- taken"),
        "{err}"
    );
    assert!(err.contains("taken: flight 2, the longest of 3"), "{err}");
    let t = read_trace_file(&trace).unwrap();
    let lib = import(
        &std::fs::read(&log).unwrap(),
        LogFormat::DataFlash,
        &ImportOptions::default(),
    );
    assert_eq!(t.rows.len(), lib.trace.rows.len());

    let (code, err) = run_closed(import_tool::tool, &[&log, &trace, "--flight", "1"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("  1: 5.0 s to 15.0 s (10.0 s)  <- taken"),
        "{err}"
    );
    assert!(err.contains("taken: flight 1, as asked"), "{err}");
    let (code, err) = run_closed(import_tool::tool, &[&log, &trace, "--flight", "all"]);
    assert_eq!(code, 0, "{err}");
    assert!(read_trace_file(&trace).unwrap().rows.len() > t.rows.len());

    let (code, err) = run_closed(replay_tool::tool, &["none", &log, &out, "--flight", "3"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("  3: 50.0 s to 58.0 s (8.0 s)  <- taken"),
        "{err}"
    );
    let rows = std::fs::read_to_string(&out).unwrap().lines().count();
    assert!(rows > 50, "{rows} lines");
    no_partial_files(&dir);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--flight` is in the usage text of both tools.
#[test]
fn flight_option_documented() {
    for tool in [import_tool::tool as Tool, replay_tool::tool] {
        let (code, out, _) = run(tool, &["--help"]);
        assert_eq!(code, 0);
        assert!(
            out.contains("--flight K|all") && out.contains("longest"),
            "{out}"
        );
    }
}

/// `replay` prints the importer's notes: here, that the log was cut short.
#[test]
fn replay_prints_the_importers_notes() {
    let dir = scratch("notes");
    let d = dataflash_records(Era::V34, 30.0, &[(5.0, 25.0)], [1, 2, 3, 4]);
    let cut = offsets(&d, "IMU")[1000] + 5;
    let log = dir.join("cut.bin");
    std::fs::write(&log, &d.bytes[..cut]).unwrap();
    let out = dir.join("out.csv");
    let (code, err) = run_closed(
        replay_tool::tool,
        &["none", log.to_str().unwrap(), out.to_str().unwrap()],
    );
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("replay: note: the log is truncated"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A plot into a directory that is not there: the error names the plot's
/// path, and nothing else was written (OUT.csv was, before).
#[test]
fn plot_path_checked_before_any_output() {
    let dir = scratch("plot");
    let log = dir.join("f.bin");
    std::fs::write(
        &log,
        dataflash(Era::V34, 30.0, &[(5.0, 25.0)], [1, 2, 3, 4]),
    )
    .unwrap();
    let out = dir.join("out.csv");
    let svg = dir.join("missing").join("p.svg");
    let (code, _, err) = run(
        replay_tool::tool,
        &[
            "none",
            log.to_str().unwrap(),
            out.to_str().unwrap(),
            "--plot",
            svg.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 1);
    assert!(
        err.contains(svg.to_str().unwrap()) && err.contains("no directory"),
        "{err}"
    );
    assert!(!out.exists(), "OUT.csv written before the plot failed");
    // With the directory there, both are written, whole.
    std::fs::create_dir_all(svg.parent().unwrap()).unwrap();
    let (code, err) = run_closed(
        replay_tool::tool,
        &[
            "none",
            log.to_str().unwrap(),
            out.to_str().unwrap(),
            "--plot",
            svg.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        std::fs::read_to_string(&svg)
            .unwrap()
            .trim_end()
            .ends_with("</svg>")
    );
    no_partial_files(&dir);

    let missing = dir.join("nowhere").join("s.svg");
    let traces = dir.join("traces");
    let (code, _, err) = run(
        simulate_tool::tool,
        &[
            "--svg",
            missing.to_str().unwrap(),
            "--traces",
            traces.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 1);
    assert!(err.contains(missing.to_str().unwrap()), "{err}");
    assert!(
        !traces.exists(),
        "traces written before the plot path was checked"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `simulate --seed 3 | true`, then `fit` and `replay` on its traces with
/// stdout closed: all exit 0, and every file is there and whole.
#[test]
fn simulate_fit_replay_with_stdout_closed() {
    let dir = scratch("sim");
    let p = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let (code, err) = run_closed(
        simulate_tool::tool,
        &[
            "--seed",
            "3",
            "--svg",
            &p("sim.svg"),
            "--traces",
            &p("traces"),
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        std::fs::read_to_string(p("sim.svg"))
            .unwrap()
            .trim_end()
            .ends_with("</svg>")
    );
    let ramp = read_trace_file(p("traces/ramp.csv")).unwrap();
    let flight = read_trace_file(p("traces/flight.csv")).unwrap();
    assert!(!ramp.rows.is_empty() && !flight.rows.is_empty());
    let (code, err) = run_closed(fit_tool::tool, &[&p("traces/ramp.csv"), &p("cal.json")]);
    assert_eq!(code, 0, "{err}");
    assert!(
        std::fs::read_to_string(p("cal.json"))
            .unwrap()
            .contains("multirotor-compass-calibration")
    );
    let (code, err) = run_closed(
        replay_tool::tool,
        &[&p("cal.json"), &p("traces/flight.csv"), &p("out.csv")],
    );
    assert_eq!(code, 0, "{err}");
    let lines = std::fs::read_to_string(p("out.csv"))
        .unwrap()
        .lines()
        .count();
    assert_eq!(lines, flight.rows.len() + 1);
    no_partial_files(&dir);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every error names its path; no input makes a tool panic (a panic here
/// fails the test, as exit 101 would).
#[test]
fn errors_name_their_paths_and_nothing_panics() {
    let dir = scratch("errors");
    let p = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let good = p("good.bin");
    std::fs::write(
        &good,
        dataflash(Era::V34, 20.0, &[(5.0, 15.0)], [1, 2, 3, 4]),
    )
    .unwrap();
    std::fs::write(p("empty.bin"), b"").unwrap();
    std::fs::write(p("text.bin"), b"not a log at all").unwrap();
    std::fs::write(p("text.ulg"), b"ULog\x01\x12\x35\x01junk").unwrap();
    std::fs::write(p("garbage.csv"), b"t,mag_x\n1,2,3\n").unwrap();
    let mut noise = vec![0xA3u8, 0x95, 0x80];
    noise.extend((0..20_000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
    std::fs::write(p("noise.bin"), &noise).unwrap();
    let out = p("out.csv");
    let nowhere = p("nowhere/out.csv");
    let cases: Vec<(Tool, Vec<String>, Option<String>)> = vec![
        (
            import_tool::tool,
            vec![p("missing.bin"), out.clone()],
            Some(p("missing.bin")),
        ),
        (
            import_tool::tool,
            vec![good.clone(), nowhere.clone()],
            Some(nowhere.clone()),
        ),
        (
            import_tool::tool,
            vec![p("empty.bin"), out.clone()],
            Some(p("empty.bin")),
        ),
        (
            import_tool::tool,
            vec![p("text.bin"), out.clone()],
            Some(p("text.bin")),
        ),
        (
            import_tool::tool,
            vec![p("text.ulg"), out.clone()],
            Some(p("text.ulg")),
        ),
        (
            import_tool::tool,
            vec![p("noise.bin"), out.clone()],
            Some(p("noise.bin")),
        ),
        (
            import_tool::tool,
            vec![good.clone(), out.clone(), "--flight".into(), "0".into()],
            None,
        ),
        (
            import_tool::tool,
            vec![good.clone(), out.clone(), "--flight".into(), "7".into()],
            None,
        ),
        (import_tool::tool, vec![good.clone()], None),
        (
            replay_tool::tool,
            vec!["none".into(), p("garbage.csv"), out.clone()],
            Some(p("garbage.csv")),
        ),
        (
            replay_tool::tool,
            vec![p("nocal.json"), good.clone(), out.clone()],
            Some(p("nocal.json")),
        ),
        (
            replay_tool::tool,
            vec!["none".into(), good.clone(), nowhere.clone()],
            Some(nowhere.clone()),
        ),
        (
            replay_tool::tool,
            vec!["none".into(), p("noise.bin"), out.clone()],
            Some(p("noise.bin")),
        ),
        (replay_tool::tool, vec![], None),
        (
            fit_tool::tool,
            vec![p("garbage.csv"), p("cal.json")],
            Some(p("garbage.csv")),
        ),
        (
            fit_tool::tool,
            vec![p("garbage.csv"), nowhere.clone()],
            Some(nowhere.clone()),
        ),
        (fit_tool::tool, vec![], None),
        (simulate_tool::tool, vec!["--seed".into(), "x".into()], None),
        (
            simulate_tool::tool,
            vec!["--scenario".into(), "nope".into()],
            None,
        ),
    ];
    for (tool, args, path) in cases {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, _, err) = run(tool, &a);
        assert!(code == 1 || code == 2, "{args:?}: exit {code}: {err}");
        assert!(!err.is_empty(), "{args:?}: no message");
        if let Some(path) = path {
            assert!(err.contains(&path), "{args:?}: {err}");
        }
    }
    assert!(!std::path::Path::new(&out).exists());
    no_partial_files(&dir);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The ground calibration's soft-iron matrix (`COMPASS_DIA_*`,
/// `COMPASS_ODI_*`) comes out as `autopilot_soft_iron=xx,yy,zz,xy,xz,yz`, a
/// yardstick for the one learned in flight; without them it is the
/// identity.
#[test]
fn dataflash_soft_iron_is_written_as_metadata() {
    let flights = [(5.0, 55.0)];
    let plain = import(
        &dataflash(Era::V41, 60.0, &flights, [1, 2, 3, 4]),
        LogFormat::DataFlash,
        &ImportOptions::default(),
    );
    assert_eq!(
        plain.trace.meta.value("autopilot_soft_iron"),
        Some("1.00000,1.00000,1.00000,0.00000,0.00000,0.00000")
    );
    let mut d = dataflash_records(Era::V41, 60.0, &flights, [1, 2, 3, 4]);
    for (k, v) in [
        ("COMPASS_DIA_X", 0.97),
        ("COMPASS_DIA_Y", 1.02),
        ("COMPASS_DIA_Z", 1.01),
        ("COMPASS_ODI_X", 0.015),
        ("COMPASS_ODI_Y", -0.02),
        ("COMPASS_ODI_Z", 0.005),
    ] {
        d.rec("PARM", &[V::N(60e6), V::S(k), V::N(v), V::N(0.0)]);
    }
    let imp = import(&d.bytes, LogFormat::DataFlash, &ImportOptions::default());
    let w = imp.trace.meta.autopilot_soft_iron().expect("soft iron");
    let want = [0.97, 1.02, 1.01, 0.015, -0.02, 0.005];
    for (got, want) in w.to_array().iter().zip(want) {
        assert!((f64::from(*got) - want).abs() < 1e-5, "{w:?}");
    }
}
