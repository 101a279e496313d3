//! Simulated ground test and flight, scored against the truth (host only, `std`).
//!
//! What the `simulate` example, the acceptance tests and the benches share:
//! fit a vehicle's motor model on its simulated ground ramp, fly a scenario
//! with [`CompassPipeline`] (closed or open loop, as the scenario says), and
//! record the heading error of each correction stage beside the estimators'
//! errors.

use std::vec::Vec;

use crate::error::ConfigError;
use crate::frame::{Tilt, Vec3};
use crate::heading::{HeadingConfig, angle_diff, true_heading};
use crate::host::replay::{ErrorStats, TimeBase, tick_from_row};
use crate::host::sim::{Scenario, Simulator, Vehicle};
use crate::motor::MotorModel;
use crate::motor_fit::{FitError, MotorFit, MotorFitConfig, MotorFitReport};
use crate::pipeline::{Calibration, CompassPipeline, Output, PipelineConfig};

/// Why a simulated ground test gave no model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EvalError {
    /// The fit's configuration was refused.
    Config(ConfigError),
    /// The fit failed.
    Fit(FitError),
}

impl core::fmt::Display for EvalError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Config(e) => write!(f, "{e}"),
            Self::Fit(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for EvalError {}

/// Fits the motor model of `vehicle` on its simulated ground ramp.
pub fn fit_motor_model<const N: usize>(
    vehicle: &Vehicle,
    seed: u64,
) -> Result<MotorFitReport<N>, EvalError> {
    let mut sim = Simulator::new(Scenario::motor_ramp(vehicle.clone(), seed));
    let mut fit = MotorFit::<N>::new(MotorFitConfig::default()).map_err(EvalError::Config)?;
    let mut time = TimeBase::default();
    while let Some(st) = sim.step(None) {
        let row = &st.row;
        let tick = tick_from_row::<N>(row, time.time_us(row.t_s));
        // The fit says what it did with each sample; skipped ones are expected.
        if let Some(field) = tick.field_g {
            let _ = fit.push(tick.time_us, field, &tick.motors, tick.supply_v);
        }
    }
    fit.solve().map_err(EvalError::Fit)
}

/// Correction stages, in pipeline order.
pub const STAGES: [&str; 4] = [
    "raw compass",
    "+ motor model",
    "+ hard iron",
    "+ heading bias",
];

/// One simulated flight, tick by tick.
#[derive(Clone, Debug)]
pub struct FlightRecord<const N: usize> {
    /// Tick times, s.
    pub t_s: Vec<f64>,
    /// Per stage of [`STAGES`], per tick: heading error against the truth, deg
    /// (`None` where that stage gives no heading).
    pub stage_error_deg: [Vec<Option<f64>>; 4],
    /// Per tick: hard-iron estimate error, % of |B|.
    pub hard_iron_error_pct: Vec<f64>,
    /// Per tick: heading-bias estimate error, deg.
    pub yaw_bias_error_deg: Vec<f64>,
    /// Per tick: the true motor interference, % of |B|.
    pub motor_field_pct: Vec<f64>,
    /// Per tick: what the motor model and the motor field learned in flight
    /// leave of it (`|model + learned - truth|`), % of |B|.
    pub motor_residual_pct: Vec<f64>,
    /// Every pipeline output, for bit-for-bit comparisons.
    pub outputs: Vec<Output>,
    /// Any non-finite number in any output.
    pub non_finite: bool,
    /// Length of the flight, s.
    pub duration_s: f64,
    /// The pipeline's diagnostics at the end of the flight.
    pub final_diagnostics: Option<crate::pipeline::Diagnostics>,
    /// What the pipeline had learned at the end of the flight.
    pub final_calibration: Option<Calibration<N>>,
}

impl<const N: usize> Default for FlightRecord<N> {
    fn default() -> Self {
        Self {
            t_s: Vec::new(),
            stage_error_deg: Default::default(),
            hard_iron_error_pct: Vec::new(),
            yaw_bias_error_deg: Vec::new(),
            motor_field_pct: Vec::new(),
            motor_residual_pct: Vec::new(),
            outputs: Vec::new(),
            non_finite: false,
            duration_s: 0.0,
            final_diagnostics: None,
            final_calibration: None,
        }
    }
}

impl<const N: usize> FlightRecord<N> {
    /// Error statistics of one stage from `from_s` on.
    pub fn stage_stats(&self, stage: usize, from_s: f64) -> ErrorStats {
        let errs = self
            .stage_error_deg
            .get(stage)
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        ErrorStats::of(
            self.t_s
                .iter()
                .zip(errs)
                .filter(|(t, _)| **t >= from_s)
                .filter_map(|(_, e)| *e),
        )
    }

    /// Error statistics of the pipeline's heading over the last `fraction` of the flight.
    pub fn final_stats(&self, fraction: f64) -> ErrorStats {
        self.stage_stats(3, (1.0 - fraction) * self.duration_s)
    }

    /// First time after which `series` stays below `bound` (absolute) to the end.
    pub fn settle_time(&self, series: &[f64], bound: f64) -> Option<f64> {
        match series.iter().rposition(|e| e.abs() >= bound || e.is_nan()) {
            None => self.t_s.first().copied(),
            Some(i) => self.t_s.get(i + 1).copied(),
        }
    }

    /// Ticks that gave no heading.
    pub fn missing_headings(&self) -> usize {
        self.outputs
            .iter()
            .filter(|o| o.heading_rad.is_err())
            .count()
    }
}

/// Flies `scenario` with a pipeline holding `model` and default gains.
pub fn fly<const N: usize>(scenario: &Scenario, model: &MotorModel<N>) -> FlightRecord<N> {
    let cal = Calibration {
        motor: *model,
        ..Calibration::empty()
    };
    fly_with(scenario, &cal, PipelineConfig::default(), |_, _| {})
}

/// As [`fly`], starting from a whole calibration (a warm start), with a
/// chosen config (its declination is replaced by the scenario's) and a hook
/// that may alter each tick before the pipeline sees it (fault injection); the
/// hook gets the tick index.
pub fn fly_with<const N: usize>(
    scenario: &Scenario,
    cal: &Calibration<N>,
    config: PipelineConfig,
    mut inject: impl FnMut(usize, &mut crate::pipeline::Tick<N>),
) -> FlightRecord<N> {
    let config = PipelineConfig {
        declination_rad: Some(scenario.env.declination_told_rad),
        ..config
    };
    let model = &cal.motor;
    let Ok(mut pipeline) = CompassPipeline::<N>::with_calibration(config, cal) else {
        return FlightRecord {
            non_finite: true,
            ..FlightRecord::default()
        };
    };
    // At a real site, the World Magnetic Model's field, as firmware hands it
    // in at the first GNSS fix.
    if let Some((position, date)) = scenario.env.site
        && let Ok(f) = crate::earth_field::EarthField::at(position, date)
    {
        pipeline.set_earth_field(Some(&f));
    }
    let field = scenario.env.field_g as f64;
    let mut sim = Simulator::new(scenario.clone());
    let mut rec = FlightRecord {
        duration_s: sim.duration_s(),
        ..FlightRecord::default()
    };
    let hc = HeadingConfig::default();
    let decl = config.declination_rad.unwrap_or(0.0);
    let mut time = TimeBase::default();
    let mut believed = None;
    let mut index = 0;
    while let Some(st) = sim.step(believed) {
        let row = &st.row;
        let mut tick = tick_from_row::<N>(row, time.time_us(row.t_s));
        inject(index, &mut tick);
        index += 1;
        let out = pipeline.step(&tick);
        rec.non_finite |= !(out.field_g.is_finite()
            && out.hard_iron_g.is_finite()
            && out.yaw_bias_rad.is_finite())
            || out.heading_rad.is_ok_and(|h| !h.is_finite());
        believed = out.heading_rad.ok();
        let truth = st.truth.yaw_rad;
        let tilt = Tilt::from_euler(row.roll_rad, row.pitch_rad).ok();
        let motor = model
            .interference(&tick.motors, tick.supply_v)
            .map(|i| i.field_g)
            .unwrap_or(Vec3::ZERO);
        let heading = |b: Vec3| tilt.and_then(|t| true_heading(b, &t, decl, &hc).ok());
        let stages = [
            row.mag_g.and_then(heading),
            row.mag_g.and_then(|b| heading(b - motor)),
            row.mag_g
                .and_then(|b| heading(b - motor - out.hard_iron_g - out.motor_collective_g)),
            out.heading_rad.ok(),
        ];
        for (e, h) in rec.stage_error_deg.iter_mut().zip(stages) {
            e.push(h.map(|h| angle_diff(h, truth).to_degrees() as f64));
        }
        rec.t_s.push(row.t_s);
        rec.hard_iron_error_pct
            .push(100.0 * (out.hard_iron_g - st.truth.hard_iron_g).norm() as f64 / field);
        rec.yaw_bias_error_deg
            .push(angle_diff(out.yaw_bias_rad, st.truth.heading_bias_rad).to_degrees() as f64);
        rec.motor_field_pct
            .push(100.0 * f64::from(st.truth.motor_g.norm()) / field);
        rec.motor_residual_pct.push(
            100.0 * f64::from((motor + out.motor_collective_g - st.truth.motor_g).norm()) / field,
        );
        rec.outputs.push(out);
    }
    rec.final_diagnostics = Some(pipeline.diagnostics());
    rec.final_calibration = Some(pipeline.calibration());
    rec
}

/// The per-motor table of a fit, for terminals: per motor and axis the
/// coefficients, residual RMS, R^2 and the interference at full command.
pub fn fit_table<const N: usize>(report: &MotorFitReport<N>) -> std::string::String {
    use std::fmt::Write as _;
    let mut s = std::string::String::new();
    let b = report.baseline_g;
    let _ = writeln!(
        s,
        "  baseline field ({:.4}, {:.4}, {:.4}) G, |B| {:.4} G",
        b.x,
        b.y,
        b.z,
        b.norm()
    );
    let _ = writeln!(
        s,
        "  motor axis         a (G)       b (G)       c (G)  resid (mG)     R^2  full (mG)  full (%)"
    );
    for (i, m) in report.motors.iter().enumerate() {
        for (axis, f) in ["x", "y", "z"].iter().zip(&m.axes) {
            let _ = writeln!(
                s,
                "  {:>5} {axis:>4} {:>11.5} {:>11.5} {:>11.5} {:>11.2} {:>7.4} {:>10.1} {:>9.2}",
                i + 1,
                f.coeffs[0],
                f.coeffs[1],
                f.coeffs[2],
                1e3 * f.residual_rms_g,
                f.r_squared,
                1e3 * f.full_command_g,
                f.full_command_percent
            );
        }
    }
    s
}
