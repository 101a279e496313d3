//! PX4 ULog files.
//!
//! The file's messages are walked by `reader` (the parser is this crate's
//! own, so that damage costs only what it touches, see the parent module's
//! docs, and is reported with its byte offset); `topics` collects what a
//! trace is made from, `calibration` reads PX4's compass calibration from
//! the parameters; here the choices are made (which compass, raw or
//! calibrated, which motor outputs, which GNSS) and the trace is built.

mod calibration;
mod reader;
mod topics;

use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use super::{
    AttSample, GnssSample, Header, ImportError, ImportOptions, Imported, MagSample, Px4Mag,
    Streams, Timed, assemble, civil_from_days, wrap_rad,
};
use crate::frame::Vec3;
use crate::host::trace::{MAX_MOTORS, TraceMeta};

use calibration::{apply, mag_cal, similar};
use reader::{Damage, MAGIC, walk};
use topics::{Raw, vec3};

pub(super) fn read(bytes: &[u8], opts: &ImportOptions) -> Result<Imported, ImportError> {
    if bytes.len() < 16 || !bytes.starts_with(MAGIC) {
        return Err(ImportError::new(
            "not a PX4 ULog file (it does not start with the ULog magic bytes)",
        ));
    }
    let mut raw = Raw::default();
    let damage = walk(bytes, &mut raw);
    let mut streams = Streams {
        // The logger writes every topic's last sample when it starts,
        // however old: a time before its neighbours' is no sign of damage.
        check_backwards: false,
        clock: core::mem::take(&mut raw.clock),
        ..Streams::default()
    };
    if damage.stretches > 0 {
        streams.note(
            "note_damage",
            format!(
                "the log is damaged: {} stretch(es), {} bytes in all, skipped up to the next readable message, the first at byte {}",
                damage.stretches,
                damage.bytes,
                damage.first_at.unwrap_or(0)
            ),
        );
    }
    for n in &damage.notes {
        streams.note("note_format", n.clone());
    }
    if let Some(at) = damage.truncated_at {
        streams.note(
            "note_truncated",
            format!(
                "the log is truncated: it ends part way through a message at byte {at}; the messages before are kept"
            ),
        );
    }
    let hint = damage_hint(&damage);
    build(raw, streams, opts).map_err(|e| ImportError::new(format!("{}{hint}", e.message)))
}

/// The trace from what the walk found (any error gets the damage's note).
fn build(
    mut raw: Raw,
    mut streams: Streams,
    opts: &ImportOptions,
) -> Result<Imported, ImportError> {
    let params = &raw.params;

    let count = |n: &str| raw.counts.get(n).copied().unwrap_or(0);
    if count("vehicle_attitude") == 0 {
        return Err(ImportError::new(
            "no vehicle_attitude topic in the log: a trace needs the attitude",
        ));
    }
    if count("vehicle_magnetometer") == 0 && count("sensor_mag") == 0 && raw.sc_mag.is_empty() {
        return Err(ImportError::new(
            "no vehicle_magnetometer or sensor_mag topic in the log",
        ));
    }

    // The compass: the vehicle_magnetometer instance, and its device.
    let mut instances: Vec<(u8, u32)> = Vec::new();
    for &(i, _, _, id, _) in &raw.vm {
        if !instances.iter().any(|e| e.0 == i) {
            instances.push((i, id));
        }
    }
    instances.sort_unstable();
    let listed = instances
        .iter()
        .map(|(i, id)| format!("{i}=device {id}"))
        .collect::<Vec<_>>()
        .join(" ");
    let mut meta = TraceMeta::default();
    let mut hard_iron = Vec3::ZERO;
    // The identity where the field is calibrated already.
    let mut soft_iron = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let mut use_raw = false;
    let mag_source;
    if instances.is_empty() && raw.sm.is_empty() {
        // PX4 1.5-1.7: the calibrated field in sensor_combined is all there is.
        if opts.mag.is_some_and(|k| k != 0) {
            return Err(ImportError::new(
                "compass asked for, the log has only sensor_combined's (instance 0)",
            ));
        }
        for &(t, seq, m) in &raw.sc_mag {
            streams.mag.push(Timed {
                t,
                seq,
                v: MagSample {
                    raw: vec3(m),
                    ap: None,
                },
            });
        }
        if opts.px4_mag == Px4Mag::Raw {
            streams.note(
                "note_mag",
                "the raw field could not be used (no sensor_mag in this log): mag_* is PX4's calibrated field",
            );
        }
        mag_source = "sensor_combined.magnetometer_ga (calibrated by PX4, body FRD, gauss; not raw; PX4 1.5-1.7)".to_string();
    } else {
        let (instance, device, chosen_by) = match opts.mag {
            Some(k) => {
                let &(i, id) = instances
                    .iter()
                    .find(|e| e.0 as usize == k)
                    .ok_or_else(|| {
                        ImportError::new(format!(
                            "compass {k} asked for, the log's vehicle_magnetometer instances are: {}",
                            if listed.is_empty() { "none" } else { &listed }
                        ))
                    })?;
                (i, id, "chosen")
            }
            None => match raw
                .selected_mag
                .and_then(|d| instances.iter().find(|e| e.1 == d))
            {
                Some(&(i, id)) => (i, id, "the one EKF2 fused (estimator_selector_status)"),
                None => match instances.first() {
                    Some(&(i, id)) => (i, id, "instance 0 (the estimator's choice is not logged)"),
                    None => match raw.sm.first() {
                        Some(&(_, _, id, _)) => (
                            0,
                            id,
                            "the first sensor_mag device (no vehicle_magnetometer)",
                        ),
                        None => return Err(ImportError::new("no magnetometer samples")),
                    },
                },
            },
        };
        let cal = mag_cal(params, device)?;
        let have_raw = raw.sm.iter().any(|s| s.2 == device);
        use_raw = match opts.px4_mag {
            Px4Mag::Raw => have_raw && cal.is_some(),
            Px4Mag::Calibrated => false,
        };
        match (&cal, use_raw) {
            (Some(c), true) => {
                for &(t, seq, id, m) in &raw.sm {
                    if id != device {
                        continue;
                    }
                    let body = apply(&c.rot, m);
                    let d = [m[0] - c.off[0], m[1] - c.off[1], m[2] - c.off[2]];
                    let ap = apply(&c.rot, apply(&c.scale, d));
                    streams.mag.push(Timed {
                        t,
                        seq,
                        v: MagSample {
                            raw: vec3(body),
                            ap: Some(vec3(ap)),
                        },
                    });
                }
                hard_iron = vec3(apply(&c.rot, c.off));
                // `ap = R S (m - off) = R S R^T (R m - R off)`: the body
                // frame's matrix.
                soft_iron = similar(&c.rot, &c.scale);
                mag_source = format!(
                    "sensor_mag device {device} (vehicle_magnetometer instance {instance}, {chosen_by}), raw, \
                     rotated to body by {}; ap_mag = R * S * (m - CAL_MAG{}_OFF), the ground calibration \
                     as PX4 applies it, without the in-flight bias",
                    c.rot_from, c.index
                );
                meta.extra.push((
                    "mag_cal_in_log".into(),
                    format!(
                        "CAL_MAG{n}_XOFF/YOFF/ZOFF=({},{},{}) G, XSCALE/YSCALE/ZSCALE=({},{},{}), ODIAG=({},{},{})",
                        c.off[0],
                        c.off[1],
                        c.off[2],
                        c.scale[0][0],
                        c.scale[1][1],
                        c.scale[2][2],
                        c.scale[0][1],
                        c.scale[0][2],
                        c.scale[1][2],
                        n = c.index
                    ),
                ));
            }
            _ => {
                for &(i, t, seq, _, m) in &raw.vm {
                    if i == instance {
                        streams.mag.push(Timed {
                            t,
                            seq,
                            v: MagSample {
                                raw: vec3(m),
                                ap: None,
                            },
                        });
                    }
                }
                if opts.px4_mag == Px4Mag::Raw {
                    streams.note(
                        "note_mag",
                        format!(
                            "the raw field could not be used ({}): mag_* is PX4's calibrated field",
                            if !have_raw {
                                format!("no sensor_mag samples of device {device}")
                            } else {
                                format!("no CAL_MAGn_ID parameter for device {device}")
                            }
                        ),
                    );
                }
                mag_source = format!(
                    "vehicle_magnetometer (calibrated by PX4, body FRD, gauss; not raw); instance {instance} \
                     (device_id {device}, {chosen_by})"
                );
            }
        }
        if streams.mag.is_empty() {
            return Err(ImportError::new(format!(
                "no magnetometer samples of device {device}"
            )));
        }
    }
    let cal_applied = !use_raw;

    for &(t, seq, [r, p, y]) in &raw.att {
        streams.att.push(Timed {
            t,
            seq,
            v: AttSample {
                roll: r as f32,
                pitch: p as f32,
                yaw: wrap_rad(y),
            },
        });
    }
    streams.imu = core::mem::take(&mut raw.imu);

    // Motors: actuator_motors (0..1 already), else actuator_outputs in PWM.
    let rotor_count = params
        .get("CA_ROTOR_COUNT")
        .map(|n| n as usize)
        .filter(|&n| n > 0);
    let (n_motors, motor_source) = if !raw.motors.is_empty() {
        let n = opts.motors.or(rotor_count).unwrap_or_else(|| {
            raw.motors
                .iter()
                .map(|m| m.2.iter().take_while(|c| !c.is_nan()).count())
                .max()
                .unwrap_or(0)
        });
        if !(1..=MAX_MOTORS).contains(&n) {
            return Err(ImportError::new(format!(
                "{n} motors in actuator_motors: a trace has 1 to {MAX_MOTORS}"
            )));
        }
        for (t, seq, c) in &raw.motors {
            // A command is -1..1 (NaN = stopped): anything else is damage.
            if c.iter()
                .take(n)
                .any(|v| v.is_finite() && v.abs() > 1.0 + 1e-6)
                || c.iter().take(n).any(|v| v.is_infinite())
            {
                streams.drops.add("motor command outside -1..1");
                continue;
            }
            // NaN is PX4's "stopped"; reversible motors' negative half is
            // below this format's idle floor.
            let m = (0..n)
                .map(|k| match c.get(k) {
                    Some(v) if v.is_finite() => v.clamp(0.0, 1.0) as f32,
                    _ => 0.0,
                })
                .collect();
            streams.motors.push(Timed {
                t: *t,
                seq: *seq,
                v: m,
            });
        }
        (
            n,
            "actuator_motors control[] (already 0..1; NaN = stopped = 0)".to_string(),
        )
    } else if !raw.outputs.is_empty() {
        let n = opts.motors.or(rotor_count).ok_or_else(|| {
            ImportError::new("actuator_outputs without CA_ROTOR_COUNT: give the motor count")
        })?;
        if !(1..=MAX_MOTORS).contains(&n) {
            return Err(ImportError::new(format!(
                "{n} motors: a trace has 1 to {MAX_MOTORS}"
            )));
        }
        let lim = |k: usize, which: &str, d: f64| {
            params
                .get(&format!("PWM_MAIN_{which}{}", k + 1))
                .or_else(|| params.get(&format!("PWM_{which}")))
                .unwrap_or(d)
        };
        let ranges: Vec<(f64, f64)> = (0..n)
            .map(|k| (lim(k, "MIN", 1000.0), lim(k, "MAX", 2000.0)))
            .collect();
        if ranges.iter().any(|(a, b)| b <= a) {
            return Err(ImportError::new("PWM_MAIN_MIN/MAX: an empty PWM range"));
        }
        for (t, seq, c) in &raw.outputs {
            if c.iter().take(n).any(|v| !(0.0..=3000.0).contains(v)) {
                streams.drops.add("motor PWM outside 0..3000 us");
                continue;
            }
            let m = (0..n)
                .map(|k| {
                    let (a, b) = ranges[k];
                    c.get(k)
                        .map_or(0.0, |v| ((v - a) / (b - a)).clamp(0.0, 1.0) as f32)
                })
                .collect();
            streams.motors.push(Timed {
                t: *t,
                seq: *seq,
                v: m,
            });
        }
        (
            n,
            format!(
                "actuator_outputs output[] PWM us, m=(pwm-min)/(max-min) by PWM_MAIN_MINn/MAXn \
                 (1000..2000 where unset): {ranges:?}"
            ),
        )
    } else {
        return Err(ImportError::new(
            "no actuator_motors or actuator_outputs topic in the log: a trace needs the motor commands",
        ));
    };

    let (gps, gnss_source) = if !raw.gps.is_empty() {
        (&raw.gps, "vehicle_gps_position fix>=3")
    } else {
        (&raw.sensor_gps, "sensor_gps fix>=3")
    };
    let mut first_utc = None;
    for g in gps.iter().filter(|g| g.fix >= 3.0) {
        if first_utc.is_none() && g.utc_us > 0.0 {
            first_utc = Some(g.utc_us);
        }
        streams.gnss.push(Timed {
            t: g.t,
            seq: g.seq,
            v: GnssSample {
                vel_ned: [g.vel[0] as f32, g.vel[1] as f32, g.vel[2] as f32],
                lat_deg: g.lat,
                lon_deg: g.lon,
                alt_m: g.alt as f32,
            },
        });
    }
    streams.armed = if raw.armed.is_empty() {
        core::mem::take(&mut raw.status_armed)
    } else {
        core::mem::take(&mut raw.armed)
    };
    streams.gsf_yaw = core::mem::take(&mut raw.gsf_yaw);

    let info = &raw.info;
    let x = &mut meta.extra;
    let sys = info.get("sys_name").map_or("PX4", String::as_str);
    x.push((
        "vehicle".into(),
        format!(
            "{sys} {}, {n_motors} motors{}",
            info.get("ver_hw").map_or("", String::as_str),
            params
                .get("SYS_AUTOSTART")
                .map_or(String::new(), |a| format!(", SYS_AUTOSTART={a}"))
        ),
    ));
    if let Some(v) = info.get("ver_sw") {
        x.push(("firmware".into(), format!("{sys} {v}")));
    }
    let decl_deg = params
        .get("EKF2_MAG_DECL")
        .or_else(|| params.get("ATT_MAG_DECL"));
    x.push((
        "declination_source".into(),
        if opts.declination_rad.is_some() {
            "given to the importer".into()
        } else if decl_deg.is_some() {
            "EKF2_MAG_DECL/ATT_MAG_DECL parameter (auto declination may override onboard)".into()
        } else {
            "no declination parameter in the log: 0 written".to_string()
        },
    ));
    x.push((
        "compasses".into(),
        format!("vehicle_magnetometer instances: {listed}"),
    ));
    x.push(("mag_source".into(), mag_source));
    x.push(("motor_source".into(), motor_source));
    x.push(("ref_yaw_source".into(), "vehicle_attitude".into()));
    x.push(("gnss_source".into(), gnss_source.into()));
    assemble(
        streams,
        opts,
        n_motors,
        meta,
        Header {
            declination_rad: decl_deg.map_or(0.0, f64::to_radians),
            date: first_utc.and_then(|us| civil_from_days((us * 1e-6 / 86_400.0).floor() as i64)),
            hard_iron_g: hard_iron,
            cal_applied,
            soft_iron: Some(soft_iron),
        },
    )
}

/// A word on the damage, for an error: what is missing may be what it cost.
fn damage_hint(d: &Damage) -> String {
    if d.notes.is_empty() && d.stretches == 0 {
        String::new()
    } else {
        format!(
            " (the log is damaged: {})",
            d.notes.first().cloned().unwrap_or_else(|| format!(
                "{} stretch(es) skipped, the first at byte {}",
                d.stretches,
                d.first_at.unwrap_or(0)
            ))
        )
    }
}
