//! The host calibration file (`std` feature): what `fit` writes and `replay` reads.
//!
//! A motor-interference calibration ([`crate::motor::MotorModel`], paper
//! eq. 8–9) travels between the host tools as a small JSON document. Firmware
//! does not parse it; it stores the coefficients in its own format.
//!
//! # Format `multirotor-compass-calibration-1`
//!
//! ```json
//! {
//!   "format": "multirotor-compass-calibration-1",
//!   "motor_count": 2,
//!   "reference_voltage_v": 25.2,
//!   "baseline_g": [0.2107, -0.0493, 0.4312],
//!   "drift_g_per_s": [1.2e-5, -3.0e-6, 8.0e-6],
//!   "motors": [
//!     {
//!       "motor": 1,
//!       "x": [0.0123, 0.0251, -0.0011],
//!       "y": [-0.0042, 0.0138, 0.0007],
//!       "z": [0.0009, -0.0064, 0.0002],
//!       "fit": {
//!         "samples": 3399, "span": 0.9997, "condition": 2861.3,
//!         "residual_rms_g": [0.0030, 0.0030, 0.0030],
//!         "r_squared": [0.93, 0.88, 0.41],
//!         "full_command_g": [0.0363, 0.0103, -0.0053],
//!         "full_command_percent": [7.6, 2.2, 1.1]
//!       }
//!     },
//!     { "motor": 2, "x": [0.0, 0.0, 0.0], "y": [0.0, 0.0, 0.0], "z": [0.0, 0.0, 0.0] }
//!   ]
//! }
//! ```
//!
//! | key | meaning |
//! |---|---|
//! | `format` | exactly `multirotor-compass-calibration-1` |
//! | `motor_count` | N, the number of entries in `motors` |
//! | `reference_voltage_v` | supply voltage of the ramp, V, or `null`: with it the model is voltage-aware (see [`crate::motor`]) |
//! | `baseline_g` | mean motors-off field of the ramp, body FRD, gauss (informative) |
//! | `drift_g_per_s` | sensor drift seen during the ramp, gauss/s, or `null` (informative) |
//! | `motors[k].motor` | motor number, 1-based, in mixer order: entry `k` must be motor `k + 1` |
//! | `motors[k].x`, `.y`, `.z` | `[a, b, c]` of `a u^3 + b u^2 + c u` on that body axis, gauss |
//! | `motors[k].fit` | fit statistics for humans (optional; ignored when loading): samples used, command span, condition number, and per axis x, y, z the residual RMS (gauss), R², and the interference at full command (gauss and % of the baseline field) |
//!
//! Unknown keys are ignored. Numbers are written with the shortest decimal
//! that reads back to the same `f32`, so a file round-trips exactly. Loading
//! ([`CalibrationFile::motor_model`]) refuses a wrong `format`, a motor count
//! other than the firmware's, motors out of order, and coefficients or a
//! voltage that [`MotorModel::validate`] refuses.

use std::fmt;
use std::string::{String, ToString};
use std::vec::Vec;

use serde::{Deserialize, Serialize};

use crate::motor::{MotorError, MotorModel};
use crate::motor_fit::MotorFitReport;

/// The value of the `format` key.
pub const FORMAT: &str = "multirotor-compass-calibration-1";

/// A calibration file, as read or about to be written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFile {
    /// Must be [`FORMAT`].
    pub format: String,
    /// Number of motors.
    pub motor_count: usize,
    /// Supply voltage of the ramp, V; `None` for the paper's command-only model.
    pub reference_voltage_v: Option<f32>,
    /// Mean motors-off field of the ramp, body FRD, gauss.
    #[serde(default)]
    pub baseline_g: Option<[f32; 3]>,
    /// Sensor drift during the ramp, gauss/s.
    #[serde(default)]
    pub drift_g_per_s: Option<[f32; 3]>,
    /// Per motor, in mixer order.
    pub motors: Vec<MotorEntry>,
}

/// One motor's coefficients and, optionally, its fit statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotorEntry {
    /// Motor number, 1-based.
    pub motor: usize,
    /// `[a, b, c]` on body x, gauss.
    pub x: [f32; 3],
    /// `[a, b, c]` on body y, gauss.
    pub y: [f32; 3],
    /// `[a, b, c]` on body z, gauss.
    pub z: [f32; 3],
    /// Fit statistics, for humans.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSummary>,
}

/// Fit statistics of one motor, per body axis x, y, z where an array.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitSummary {
    /// Samples used.
    pub samples: u32,
    /// Command span, dimensionless.
    pub span: f32,
    /// Condition number of the equilibrated normal matrix.
    pub condition: f32,
    /// Residual RMS, gauss.
    pub residual_rms_g: [f32; 3],
    /// Coefficient of determination.
    pub r_squared: [f32; 3],
    /// Interference at full command, gauss.
    pub full_command_g: [f32; 3],
    /// Interference at full command, % of the baseline field magnitude.
    pub full_command_percent: [f32; 3],
}

/// Why a calibration file could not be read or used.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibrationFileError {
    /// Not JSON, or not the expected structure.
    Json {
        /// Line of the problem, 1-based.
        line: usize,
        /// Column of the problem, 1-based.
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// The `format` key is not [`FORMAT`].
    Format {
        /// What the file says.
        found: String,
    },
    /// The file is for another number of motors.
    MotorCount {
        /// The firmware's number of motors.
        expected: usize,
        /// `motor_count` in the file.
        found: usize,
    },
    /// `motor_count` and the `motors` list disagree, or entry `index` is not motor `index + 1`.
    MotorList {
        /// 0-based position in `motors`.
        index: usize,
    },
    /// The coefficients or the voltage are refused by [`MotorModel::validate`].
    Model(MotorError),
}

impl fmt::Display for CalibrationFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Json {
                line,
                column,
                message,
            } => write!(
                f,
                "calibration file, line {line} column {column}: {message}"
            ),
            Self::Format { found } => {
                write!(
                    f,
                    "calibration file format is `{found}`, expected `{FORMAT}`"
                )
            }
            Self::MotorCount { expected, found } => write!(
                f,
                "calibration file is for {found} motors, this vehicle has {expected}"
            ),
            Self::MotorList { index } => write!(
                f,
                "calibration file: motor entry {} is not motor {} (or motor_count disagrees)",
                index + 1,
                index + 1
            ),
            Self::Model(e) => write!(f, "calibration file: {e}"),
        }
    }
}

impl std::error::Error for CalibrationFileError {}

impl CalibrationFile {
    /// The file for a fit result.
    pub fn from_report<const N: usize>(report: &MotorFitReport<N>) -> Self {
        let motors = report
            .model
            .coeffs
            .iter()
            .zip(report.motors.iter())
            .enumerate()
            .map(|(k, (c, s))| MotorEntry {
                motor: k + 1,
                x: c[0],
                y: c[1],
                z: c[2],
                fit: Some(FitSummary {
                    samples: s.samples,
                    span: s.span,
                    condition: s.condition,
                    residual_rms_g: s.axes.map(|a| a.residual_rms_g),
                    r_squared: s.axes.map(|a| a.r_squared),
                    full_command_g: s.axes.map(|a| a.full_command_g),
                    full_command_percent: s.axes.map(|a| a.full_command_percent),
                }),
            })
            .collect();
        Self {
            format: FORMAT.to_string(),
            motor_count: N,
            reference_voltage_v: report.model.reference_voltage_v,
            baseline_g: Some(report.baseline_g.to_array()),
            drift_g_per_s: report.drift_g_per_s.map(|d| d.to_array()),
            motors,
        }
    }

    /// The file as pretty-printed JSON (with a final newline).
    pub fn to_json(&self) -> String {
        // Plain structs with string keys: serialisation cannot fail.
        let pretty = serde_json::to_string_pretty(self)
            .unwrap_or_else(|e| std::format!("{{\"error\": \"{e}\"}}"));
        let mut s = inline_number_arrays(&pretty);
        s.push('\n');
        s
    }

    /// The motor model for a vehicle with `N` motors, checked.
    pub fn motor_model<const N: usize>(&self) -> Result<MotorModel<N>, CalibrationFileError> {
        if self.format != FORMAT {
            return Err(CalibrationFileError::Format {
                found: self.format.clone(),
            });
        }
        if self.motor_count != N {
            return Err(CalibrationFileError::MotorCount {
                expected: N,
                found: self.motor_count,
            });
        }
        if self.motors.len() != N {
            return Err(CalibrationFileError::MotorList {
                index: self.motors.len().min(N),
            });
        }
        let mut model = MotorModel::<N>::zero();
        model.reference_voltage_v = self.reference_voltage_v;
        for (index, (entry, c)) in self.motors.iter().zip(model.coeffs.iter_mut()).enumerate() {
            if entry.motor != index + 1 {
                return Err(CalibrationFileError::MotorList { index });
            }
            *c = [entry.x, entry.y, entry.z];
        }
        model.validate().map_err(CalibrationFileError::Model)?;
        Ok(model)
    }
}

/// Puts every array of numbers on one line (`[a, b, c]`), as in the
/// documented example, so that a file reads as a table.
fn inline_number_arrays(pretty: &str) -> String {
    let mut out = String::with_capacity(pretty.len());
    let mut rest = pretty;
    while let Some(open) = rest.find('[') {
        let (head, tail) = rest.split_at(open);
        out.push_str(head);
        let close = tail.find(']');
        let inner = close.and_then(|c| tail.get(1..c));
        match (close, inner) {
            (Some(c), Some(inner))
                if inner
                    .chars()
                    .all(|ch| ch.is_ascii_digit() || " \n\t,.-+eE".contains(ch)) =>
            {
                out.push('[');
                let items: Vec<&str> = inner
                    .split(',')
                    .map(str::trim)
                    .filter(|x| !x.is_empty())
                    .collect();
                out.push_str(&items.join(", "));
                out.push(']');
                rest = tail.get(c + 1..).unwrap_or("");
            }
            _ => {
                out.push('[');
                rest = tail.get(1..).unwrap_or("");
            }
        }
    }
    out.push_str(rest);
    out
}

/// The calibration file of a fit, as JSON.
pub fn to_json<const N: usize>(report: &MotorFitReport<N>) -> String {
    CalibrationFile::from_report(report).to_json()
}

/// Parses a calibration file. The `format` key is checked here; the motor
/// count and the coefficients by [`CalibrationFile::motor_model`].
pub fn from_json(s: &str) -> Result<CalibrationFile, CalibrationFileError> {
    let file: CalibrationFile =
        serde_json::from_str(s).map_err(|e| CalibrationFileError::Json {
            line: e.line(),
            column: e.column(),
            message: e.to_string(),
        })?;
    if file.format != FORMAT {
        return Err(CalibrationFileError::Format { found: file.format });
    }
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Vec3;
    use crate::motor_fit::{AxisFit, MotorFitStats};

    fn report() -> MotorFitReport<2> {
        let mut r = MotorFitReport {
            model: MotorModel {
                coeffs: [
                    [
                        [0.0123, 0.0251, -0.0011],
                        [-0.0042, 0.0138, 0.0007],
                        [0.1, -0.2, 0.3],
                    ],
                    [[1e-7, -3.3e-3, 0.0], [0.5, 0.25, -0.125], [-0.0, 1.0, -1.0]],
                ],
                reference_voltage_v: Some(25.2),
            },
            motors: [MotorFitStats::default(); 2],
            baseline_g: Vec3::new(0.21, -0.05, 0.43),
            drift_g_per_s: None,
        };
        r.motors[0].samples = 3399;
        r.motors[0].axes[1] = AxisFit {
            coeffs: [-0.0042, 0.0138, 0.0007],
            residual_rms_g: 0.003,
            r_squared: 0.88,
            full_command_g: 0.0103,
            full_command_percent: 2.2,
        };
        r
    }

    #[test]
    fn round_trip_is_exact() {
        let r = report();
        let json = to_json(&r);
        let file = from_json(&json).unwrap();
        assert_eq!(file, CalibrationFile::from_report(&r));
        assert_eq!(file.motor_model::<2>().unwrap(), r.model);
        assert!(json.contains("\"format\": \"multirotor-compass-calibration-1\""));
        assert!(json.contains("\"x\": [0.0123, 0.0251, -0.0011]"), "{json}");
        assert_eq!(file.motors[0].fit.as_ref().unwrap().samples, 3399);
        assert_eq!(file.drift_g_per_s, None);
    }

    #[test]
    fn simulated_ramp_fit_round_trips() {
        use crate::host::sim::{Airframe, Scenario, Simulator, Vehicle};
        use crate::motor_fit::{MotorFit, MotorFitConfig};
        let trace = Simulator::run(Scenario::motor_ramp(Vehicle::random(Airframe::Hex, 3), 4));
        let mut fit = MotorFit::<6>::new(MotorFitConfig::default()).unwrap();
        for row in &trace.rows {
            let u: [f32; 6] = row.motors.as_slice().try_into().unwrap();
            let t = (row.t_s * 1e6).round() as u64;
            fit.push(t, row.mag_g.unwrap(), &u, row.supply_v).unwrap();
        }
        let report = fit.solve().unwrap();
        let file = from_json(&to_json(&report)).unwrap();
        assert_eq!(file.motor_model::<6>().unwrap(), report.model);
        assert!(report.model.reference_voltage_v.is_some());
        assert_eq!(file.baseline_g, Some(report.baseline_g.to_array()));
        assert_eq!(
            file.motor_model::<4>()
                .err()
                .map(|e| e.to_string())
                .as_deref(),
            Some("calibration file is for 6 motors, this vehicle has 4")
        );
    }

    #[test]
    fn minimal_hand_written_file_loads() {
        let json = r#"{"format": "multirotor-compass-calibration-1", "motor_count": 1,
            "reference_voltage_v": null, "extra": 1,
            "motors": [{"motor": 1, "x": [1e-3, 0, 0], "y": [0, 2e-3, 0], "z": [0, 0, -3e-3]}]}"#;
        let m = from_json(json).unwrap().motor_model::<1>().unwrap();
        assert_eq!(
            m.coeffs,
            [[[1e-3, 0.0, 0.0], [0.0, 2e-3, 0.0], [0.0, 0.0, -3e-3]]]
        );
        assert_eq!(m.reference_voltage_v, None);
    }

    #[test]
    fn bad_files_are_refused_with_a_reason() {
        let good = to_json(&report());
        assert!(matches!(
            from_json(&good.replace("calibration-1", "calibration-2")),
            Err(CalibrationFileError::Format { .. })
        ));
        assert!(matches!(
            from_json("{ not json"),
            Err(CalibrationFileError::Json { line: 1, .. })
        ));
        // NaN is written as null by JSON encoders: not a number, refused.
        let nan = good.replacen("0.0123", "null", 1);
        assert!(matches!(
            from_json(&nan),
            Err(CalibrationFileError::Json { .. })
        ));
        let file = from_json(&good).unwrap();
        assert_eq!(
            file.motor_model::<6>(),
            Err(CalibrationFileError::MotorCount {
                expected: 6,
                found: 2
            })
        );
        let mut swapped = file.clone();
        swapped.motors.swap(0, 1);
        assert_eq!(
            swapped.motor_model::<2>(),
            Err(CalibrationFileError::MotorList { index: 0 })
        );
        let mut short = file.clone();
        short.motors.pop();
        assert_eq!(
            short.motor_model::<2>(),
            Err(CalibrationFileError::MotorList { index: 1 })
        );
        let mut huge = file.clone();
        huge.motors[1].z[0] = 1e6;
        assert_eq!(
            huge.motor_model::<2>(),
            Err(CalibrationFileError::Model(
                MotorError::CoefficientOutOfRange { motor: 2, axis: 2 }
            ))
        );
        let mut volts = file;
        volts.reference_voltage_v = Some(-1.0);
        assert_eq!(
            volts.motor_model::<2>(),
            Err(CalibrationFileError::Model(MotorError::BadReferenceVoltage))
        );
        // A number beyond f32 is refused, by the parser or by validation.
        let inf = good.replacen("0.0123", "1e60", 1);
        let r = from_json(&inf).and_then(|f| f.motor_model::<2>());
        assert!(r.is_err(), "{r:?}");
    }
}
