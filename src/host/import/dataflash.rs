//! ArduPilot DataFlash logs, read with the `ardupilot-binlog` crate.

use std::collections::HashMap;
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use ardupilot_binlog::{Entry, Reader};

use super::{
    AttSample, GnssSample, Header, ImportError, ImportOptions, MagSample, Streams, assemble,
    civil_from_days, finish, wrap_rad,
};
use crate::frame::Vec3;
use crate::host::trace::{Trace, TraceMeta};

/// The FMT message's type.
const FMT_TYPE: u8 = 0x80;

/// Blanks every FMT record declaring a message shorter than its own 3-byte
/// header: `ardupilot-binlog` 0.2 subtracts 3 from that length unchecked and
/// would try to allocate the wrapped-around size when it meets such a message.
/// Real logs never declare one; only corrupt bytes do, and blanked they are
/// skipped as the garbage they are.
fn defuse_short_formats(bytes: &mut [u8]) {
    let mut i = 0;
    while i + 5 <= bytes.len() {
        if bytes[i] == 0xA3 && bytes[i + 1] == 0x95 && bytes[i + 2] == FMT_TYPE && bytes[i + 4] < 3
        {
            bytes[i] = 0;
        }
        i += 1;
    }
}

/// A parameter table: the first value each name is logged with (the one in
/// force when logging began).
#[derive(Default)]
struct Params(HashMap<String, f64>);

impl Params {
    fn get(&self, name: &str) -> Option<f64> {
        self.0.get(name).copied()
    }
    fn or(&self, name: &str, default: f64) -> f64 {
        self.get(name).unwrap_or(default)
    }
}

/// The compass calibration ArduPilot applied to one instance before logging.
struct CompassCal {
    /// Soft-iron matrix `M` (diagonals and off-diagonals).
    m: [[f64; 3]; 3],
    /// Its inverse.
    m_inv: [[f64; 3]; 3],
    /// `COMPASS_SCALE*`, 1 when unset.
    scale: f64,
    /// `COMPASS_OFS*`, mG.
    ofs: [f64; 3],
}

fn inverse(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let [[a, b, c], [d, e, f], [g, h, i]] = *m;
    let det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g);
    if !det.is_finite() || det.abs() < 1e-6 {
        return None;
    }
    let k = 1.0 / det;
    Some([
        [
            (e * i - f * h) * k,
            (c * h - b * i) * k,
            (b * f - c * e) * k,
        ],
        [
            (f * g - d * i) * k,
            (a * i - c * g) * k,
            (c * d - a * f) * k,
        ],
        [
            (d * h - e * g) * k,
            (b * g - a * h) * k,
            (a * e - b * d) * k,
        ],
    ])
}

fn mul(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    m.map(|r| r[0] * v[0] + r[1] * v[1] + r[2] * v[2])
}

impl CompassCal {
    fn of(p: &Params, instance: usize) -> Result<Self, ImportError> {
        let s = match instance {
            0 => "",
            1 => "2",
            _ => "3",
        };
        let get = |k: &str, d: f64| p.or(&format!("COMPASS_{k}"), d);
        let mut dia = [
            get(&format!("DIA{s}_X"), 1.0),
            get(&format!("DIA{s}_Y"), 1.0),
            get(&format!("DIA{s}_Z"), 1.0),
        ];
        // ArduPilot takes all-zero diagonals as "not calibrated": identity.
        if dia.iter().all(|&d| d == 0.0) {
            dia = [1.0; 3];
        }
        let odi = [
            get(&format!("ODI{s}_X"), 0.0),
            get(&format!("ODI{s}_Y"), 0.0),
            get(&format!("ODI{s}_Z"), 0.0),
        ];
        let m = [
            [dia[0], odi[0], odi[1]],
            [odi[0], dia[1], odi[2]],
            [odi[1], odi[2], dia[2]],
        ];
        let m_inv = inverse(&m).ok_or_else(|| {
            ImportError::new(format!(
                "COMPASS_DIA{s}/ODI{s}: the soft-iron matrix is singular, the raw field cannot be recovered"
            ))
        })?;
        let scale = match get(&format!("SCALE{s}"), 1.0) {
            x if x > 0.0 && x.is_finite() => x,
            _ => 1.0,
        };
        let ofs = [
            get(&format!("OFS{s}_X"), 0.0),
            get(&format!("OFS{s}_Y"), 0.0),
            get(&format!("OFS{s}_Z"), 0.0),
        ];
        Ok(Self {
            m,
            m_inv,
            scale,
            ofs,
        })
    }

    /// The raw field, mG, from the logged one: ArduPilot computed
    /// `logged = M (scale raw + ofs) + motor`, so undo it in reverse order.
    fn raw(&self, logged: [f64; 3], ofs: [f64; 3], motor: [f64; 3]) -> [f64; 3] {
        let v = mul(
            &self.m_inv,
            [
                logged[0] - motor[0],
                logged[1] - motor[1],
                logged[2] - motor[2],
            ],
        );
        [0, 1, 2].map(|i| (v[i] - ofs[i]) / self.scale)
    }
}

fn f(e: &Entry, name: &str) -> Option<f64> {
    e.get_f64(name)
}

fn f3(e: &Entry, names: [&str; 3]) -> Option<[f64; 3]> {
    Some([f(e, names[0])?, f(e, names[1])?, f(e, names[2])?])
}

/// The time of an entry, s since boot: `TimeUS`, `TimeMS`, or (old `GPS`)
/// `T` in ms. Always through whole microseconds, so that two messages logged
/// at the same millisecond get the same time whatever field carried it.
fn time_s(e: &Entry) -> Option<f64> {
    let us = match e.timestamp_usec {
        Some(us) => us as f64,
        // Old GPS messages call the GPS time of week `TimeMS`: their boot
        // time is `T`.
        None if e.name == "GPS" => f(e, "T")? * 1e3,
        None => f(e, "TimeUS").or_else(|| f(e, "TimeMS").map(|ms| ms * 1e3))?,
    };
    Some(us * 1e-6)
}

/// Motor count from the frame: `FRAME_CLASS` (3.5 and later), else the
/// `Frame: QUAD` message older firmware writes.
fn frame_motors(p: &Params, frame_msg: Option<&str>) -> Option<(usize, String)> {
    if let Some(c) = p.get("FRAME_CLASS") {
        let n = match c as i64 {
            1 => 4,
            2 | 5 => 6,
            3 | 4 => 8,
            7 => 3,
            12 => 12,
            14 => 10,
            _ => return None,
        };
        return Some((n, format!("FRAME_CLASS={c}")));
    }
    let name = frame_msg?.trim().to_ascii_uppercase();
    let n = match name.as_str() {
        "QUAD" => 4,
        "HEXA" | "Y6" => 6,
        "OCTA" | "OCTA_QUAD" => 8,
        "TRI" => 3,
        _ => return None,
    };
    Some((n, format!("Frame: {name}")))
}

/// The GPS week and time of week as a UTC date.
fn gps_date(week: f64, ms: f64) -> Option<(i32, u32, u32)> {
    if !(week > 0.0 && ms >= 0.0) {
        return None;
    }
    // GPS time runs ahead of UTC by the leap seconds since 1980.
    let gps_s = week * 604_800.0 + ms * 1e-3;
    let unix = gps_s + 315_964_800.0;
    let leap = if unix >= 1_483_228_800.0 {
        18.0
    } else if unix >= 1_435_708_800.0 {
        17.0
    } else if unix >= 1_341_100_800.0 {
        16.0
    } else {
        15.0
    };
    Some(civil_from_days(((unix - leap) / 86_400.0).floor() as i64))
}

struct MagRecord {
    t: f64,
    logged: [f64; 3],
    ofs: [f64; 3],
    motor: [f64; 3],
}

pub(super) fn read(bytes: &[u8], opts: &ImportOptions) -> Result<Trace, ImportError> {
    if bytes.len() < 3 || bytes[0] != 0xA3 || bytes[1] != 0x95 {
        return Err(ImportError::new(
            "not an ArduPilot DataFlash log (it does not start with the A3 95 message header)",
        ));
    }
    let mut owned = bytes.to_vec();
    defuse_short_formats(&mut owned);
    let reader = Reader::new(owned.as_slice());

    let mut params = Params::default();
    let mut firmware: Option<String> = None;
    let mut frame_msg: Option<String> = None;
    // Per instance 0..2: MAG, MAG2, MAG3 (or MAG with I on 4.x).
    let mut mags: [Vec<MagRecord>; 3] = Default::default();
    let mut streams = Streams::default();
    let mut rcou: Vec<(f64, Vec<f64>)> = Vec::new();
    let mut first_fix: Option<(f64, f64)> = None;
    let mut last_t = 0.0f64;
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut errors = 0usize;

    for entry in reader {
        let e = match entry {
            Ok(e) => e,
            Err(_) => {
                errors += 1;
                continue;
            }
        };
        *seen.entry(e.name.clone()).or_default() += 1;
        // Old firmware logs some messages (EV, PARM, GPS) without a boot
        // time: they take the time of the message before them.
        let t = match time_s(&e) {
            Some(t) if e.name != "GPS" => {
                last_t = t;
                t
            }
            _ => last_t,
        };
        match e.name.as_str() {
            "PARM" => {
                if let (Some(n), Some(v)) = (e.get_str("Name"), f(&e, "Value")) {
                    params.0.entry(n.to_string()).or_insert(v);
                }
            }
            "MSG" => {
                if let Some(m) = e.get_str("Message") {
                    if let Some(fr) = m.strip_prefix("Frame:") {
                        frame_msg.get_or_insert_with(|| fr.trim().to_string());
                    } else if firmware.is_none()
                        && (m.contains("Copter") || m.contains("ArduPilot") || m.contains("Plane"))
                    {
                        firmware = Some(m.to_string());
                    }
                }
            }
            "MAG" | "MAG2" | "MAG3" => {
                let instance = match (e.name.as_str(), f(&e, "I")) {
                    ("MAG", Some(i)) => i as usize,
                    ("MAG", None) => 0,
                    ("MAG2", _) => 1,
                    _ => 2,
                };
                let Some(slot) = mags.get_mut(instance) else {
                    continue;
                };
                let (Some(logged), Some(ofs)) = (
                    f3(&e, ["MagX", "MagY", "MagZ"]),
                    f3(&e, ["OfsX", "OfsY", "OfsZ"]),
                ) else {
                    continue;
                };
                let motor = f3(&e, ["MOfsX", "MOfsY", "MOfsZ"])
                    .or_else(|| f3(&e, ["MOX", "MOY", "MOZ"]))
                    .unwrap_or([0.0; 3]);
                slot.push(MagRecord {
                    t,
                    logged,
                    ofs,
                    motor,
                });
            }
            "ATT" => {
                if let (Some(r), Some(p), Some(y)) = (f(&e, "Roll"), f(&e, "Pitch"), f(&e, "Yaw")) {
                    streams.att.push((
                        t,
                        AttSample {
                            roll: r.to_radians() as f32,
                            pitch: p.to_radians() as f32,
                            yaw: wrap_rad(y.to_radians()),
                        },
                    ));
                }
            }
            "IMU" => {
                if f(&e, "I").is_some_and(|i| i != 0.0) {
                    continue;
                }
                if let (Some(g), Some(a)) = (
                    f3(&e, ["GyrX", "GyrY", "GyrZ"]),
                    f3(&e, ["AccX", "AccY", "AccZ"]),
                ) {
                    let v = |x: [f64; 3]| Vec3::new(x[0] as f32, x[1] as f32, x[2] as f32);
                    streams.imu.push((t, v(g), v(a)));
                }
            }
            "RCOU" => {
                let mut pwm = Vec::new();
                for k in 1..=14 {
                    match f(&e, &format!("C{k}")).or_else(|| f(&e, &format!("Ch{k}"))) {
                        Some(v) => pwm.push(v),
                        None => break,
                    }
                }
                rcou.push((t, pwm));
            }
            "GPS" => {
                if f(&e, "I").is_some_and(|i| i != 0.0) {
                    continue;
                }
                let Some(t) = time_s(&e) else {
                    continue;
                };
                if f(&e, "Status").is_none_or(|s| s < 3.0) {
                    continue;
                }
                let (Some(spd), Some(crs), Some(vz), Some(lat), Some(lon), Some(alt)) = (
                    f(&e, "Spd"),
                    f(&e, "GCrs"),
                    f(&e, "VZ"),
                    f(&e, "Lat"),
                    f(&e, "Lng"),
                    f(&e, "Alt"),
                ) else {
                    continue;
                };
                if first_fix.is_none() {
                    let week = f(&e, "GWk").or_else(|| f(&e, "Week"));
                    let ms = f(&e, "GMS").or_else(|| f(&e, "TimeMS"));
                    if let (Some(w), Some(ms)) = (week, ms) {
                        first_fix = Some((w, ms));
                    }
                }
                let c = crs.to_radians();
                streams.gnss.push((
                    t,
                    GnssSample {
                        vel_ned: [(spd * c.cos()) as f32, (spd * c.sin()) as f32, vz as f32],
                        lat_deg: lat * 1e-7,
                        lon_deg: lon * 1e-7,
                        alt_m: alt as f32,
                    },
                ));
            }
            "EV" => match f(&e, "Id").map(|v| v as i64) {
                Some(10) => streams.armed.push((t, true)),
                Some(11) => streams.armed.push((t, false)),
                _ => {}
            },
            _ => {}
        }
    }

    let count = |n: &str| seen.get(n).copied().unwrap_or(0);
    if seen.is_empty() {
        return Err(ImportError::new(format!(
            "no readable DataFlash message ({errors} unreadable)"
        )));
    }
    for need in ["ATT", "RCOU"] {
        if count(need) == 0 {
            return Err(ImportError::new(format!(
                "no {need} messages in the log: a trace needs {}",
                if need == "ATT" {
                    "the attitude"
                } else {
                    "the motor outputs"
                }
            )));
        }
    }
    let names = ["MAG", "MAG2", "MAG3"];
    let available: Vec<usize> = (0..3).filter(|&i| !mags[i].is_empty()).collect();
    if available.is_empty() {
        return Err(ImportError::new("no MAG messages in the log"));
    }
    let primary = params.get("COMPASS_PRIMARY").map(|p| p as usize);
    let instance = match opts.mag {
        Some(i) => {
            if !available.contains(&i) {
                return Err(ImportError::new(format!(
                    "compass {i} asked for ({}), the log has {}",
                    names.get(i).copied().unwrap_or("no such instance"),
                    available
                        .iter()
                        .map(|&i| format!("{i} ({})", names[i]))
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
            i
        }
        None => primary
            .filter(|p| available.contains(p))
            .unwrap_or(available[0]),
    };
    let cal = CompassCal::of(&params, instance)?;
    for r in &mags[instance] {
        let raw = cal.raw(r.logged, r.ofs, r.motor);
        let g = |v: [f64; 3]| Vec3::new(v[0] as f32 * 1e-3, v[1] as f32 * 1e-3, v[2] as f32 * 1e-3);
        streams.mag.push((
            r.t,
            MagSample {
                raw: g(raw),
                ap: Some(g(r.logged)),
            },
        ));
    }

    // Motors: the frame's count, PWM range from MOT_PWM_* or the throttle channel.
    let (n_motors, motors_from) = match (opts.motors, frame_motors(&params, frame_msg.as_deref())) {
        (Some(n), _) => (n, "given".to_string()),
        (None, Some((n, from))) => (n, from),
        (None, None) => {
            return Err(ImportError::new(
                "the motor count is not in the log (no FRAME_CLASS parameter, no Frame message): give it",
            ));
        }
    };
    if !(1..=crate::host::trace::MAX_MOTORS).contains(&n_motors) {
        return Err(ImportError::new(format!(
            "{n_motors} motors: a trace has 1 to {}",
            crate::host::trace::MAX_MOTORS
        )));
    }
    let (lo, hi, range_from) = match (params.get("MOT_PWM_MIN"), params.get("MOT_PWM_MAX")) {
        (Some(a), Some(b)) if a > 0.0 && b > a => (a, b, "MOT_PWM_MIN/MAX"),
        _ => match (params.get("RC3_MIN"), params.get("RC3_MAX")) {
            (Some(a), Some(b)) if b > a => (a, b, "RC3_MIN/MAX"),
            _ => {
                return Err(ImportError::new(
                    "no PWM range for the motors: neither MOT_PWM_MIN/MAX nor RC3_MIN/MAX is logged",
                ));
            }
        },
    };
    for (t, pwm) in &rcou {
        if pwm.len() < n_motors {
            continue;
        }
        let m = pwm[..n_motors]
            .iter()
            .map(|&p| ((p - lo) / (hi - lo)).clamp(0.0, 1.0) as f32)
            .collect();
        streams.motors.push((*t, m));
    }
    if streams.motors.is_empty() {
        return Err(ImportError::new(format!(
            "RCOU messages carry fewer than the {n_motors} motor channels"
        )));
    }

    let mut meta = TraceMeta::default();
    let x = &mut meta.extra;
    x.push((
        "vehicle".into(),
        format!("ArduPilot, {n_motors} motors ({motors_from})"),
    ));
    if let Some(fw) = &firmware {
        x.push(("firmware".into(), fw.clone()));
    }
    let dec = params.or("COMPASS_DEC", 0.0);
    let autodec = params.or("COMPASS_AUTODEC", 0.0) != 0.0;
    x.push((
        "declination_source".into(),
        if opts.declination_rad.is_some() {
            "given to the importer".into()
        } else if dec == 0.0 && autodec {
            "COMPASS_DEC is 0 with COMPASS_AUTODEC=1: the autopilot set its declination at run time \
             from its own table and did not log it; 0 written (give the World Magnetic Model's value \
             at the first fix instead)"
                .to_string()
        } else {
            "COMPASS_DEC parameter (what the autopilot applied)".into()
        },
    ));
    let compasses: Vec<String> = available
        .iter()
        .map(|&i| format!("{i}={}", names[i]))
        .collect();
    x.push((
        "compasses".into(),
        format!(
            "{} (COMPASS_PRIMARY={})",
            compasses.join(" "),
            primary.map_or("not logged".into(), |p| p.to_string())
        ),
    ));
    let [[d0, o0, o1], [_, d1, o2], [_, _, d2]] = cal.m;
    x.push((
        "mag_source".into(),
        format!(
            "{} (instance {instance}{}); raw = (inv(DIA/ODI) * (MagXYZ - MOfs) - Ofs) / scale, mGauss/1000",
            names[instance],
            if opts.mag.is_some() {
                ", chosen"
            } else {
                ", the estimator's"
            }
        ),
    ));
    x.push((
        "mag_cal_in_log".into(),
        format!(
            "COMPASS_OFS=({},{},{}) mG, DIA=({d0},{d1},{d2}), ODI=({o0},{o1},{o2}), SCALE={}, COMPASS_MOTCT={}",
            cal.ofs[0],
            cal.ofs[1],
            cal.ofs[2],
            cal.scale,
            params.or("COMPASS_MOTCT", 0.0)
        ),
    ));
    x.push((
        "motor_source".into(),
        format!(
            "RCOU C1..C{n_motors} PWM us, m=(pwm-{lo})/({hi}-{lo}) from {range_from}, clipped to 0..1; ArduPilot motor numbering"
        ),
    ));
    x.push(("ref_yaw_source".into(), "ATT.Yaw".into()));
    x.push((
        "gnss_source".into(),
        "GPS Status>=3: vel_n,vel_e from Spd,GCrs; vel_d = VZ".into(),
    ));
    if errors > 0 {
        x.push((
            "note_parse".into(),
            format!("{errors} unreadable records skipped"),
        ));
    }
    let hard_iron = Vec3::new(
        (-cal.ofs[0] * 1e-3) as f32,
        (-cal.ofs[1] * 1e-3) as f32,
        (-cal.ofs[2] * 1e-3) as f32,
    );
    let rows = assemble(streams, opts, n_motors, &mut meta)?;
    Ok(finish(
        meta,
        rows,
        Header {
            declination_rad: dec,
            date: first_fix.and_then(|(w, ms)| gps_date(w, ms)),
            hard_iron_g: hard_iron,
            cal_applied: false,
        },
        opts,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soft_iron_undone() {
        let mut p = Params::default();
        for (k, v) in [
            ("COMPASS_DIA_X", 0.99),
            ("COMPASS_DIA_Y", 1.01),
            ("COMPASS_DIA_Z", 1.0),
            ("COMPASS_ODI_X", 0.02),
            ("COMPASS_ODI_Y", -0.01),
            ("COMPASS_ODI_Z", 0.005),
        ] {
            p.0.insert(k.into(), v);
        }
        let cal = CompassCal::of(&p, 0).unwrap();
        let raw = [200.0, -50.0, 400.0];
        let ofs = [-90.0, 110.0, 210.0];
        let with_ofs = [0, 1, 2].map(|i| raw[i] + ofs[i]);
        let logged = mul(&cal.m, with_ofs);
        let back = cal.raw(logged, ofs, [0.0; 3]);
        for i in 0..3 {
            assert!((back[i] - raw[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn short_format_defused() {
        let mut b = std::vec![0xA3, 0x95, FMT_TYPE, 0x81, 2, 0, 0];
        defuse_short_formats(&mut b);
        assert_eq!(b[0], 0);
        let mut b = std::vec![0xA3, 0x95, FMT_TYPE, 0x81, 20, 0, 0];
        defuse_short_formats(&mut b);
        assert_eq!(b[0], 0xA3);
    }

    #[test]
    fn gps_dates() {
        // 2015-02-11 is GPS week 1831.
        assert_eq!(gps_date(1831.0, 298_636_000.0), Some((2015, 2, 11)));
        assert_eq!(gps_date(0.0, 0.0), None);
    }
}
