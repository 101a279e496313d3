//! `CompassPipeline`: one step per IMU tick.
//!
//! # Order of operations
//!
//! Every tick, in this order (the paper's sections 2–4 and eq. 5):
//!
//! 1. **Validate** the tick. Time must go forward; the field, attitude and
//!    motor commands must be finite and in range. A tick that fails is
//!    rejected whole: nothing is learned from it and the output carries the
//!    last good estimates, with no heading ([`NoHeading::Rejected`]). Optional
//!    inputs (GNSS, gyro, accelerometer, supply voltage) that are non-finite
//!    are dropped (treated as absent) and flagged; the tick goes on without them.
//! 2. **Motor interference** (eq. 8–9): `b_m = b_raw - sum_i dm_i(u_i)`.
//! 3. **Hard iron** (eq. 16–19), with a collective motor field learned in
//!    flight: the estimator learns from `b_m`, the motor term
//!    `h = mean_i g(u_i)` ([`PipelineConfig::motor_shape`]) and the gyro,
//!    and the corrected field is `c = b_m - s_hat - h m_hat` (`m_hat` zero
//!    until the data support it). Its block solve is spread over the ticks
//!    after the block ([`HardIronEstimator::advance`], called first on every
//!    tick but a compass sample's, when the caller has ticks without one,
//!    and the one after a GNSS sample's, which carries that sample's votes).
//! 4. **Disturbance check** (the paper's fourth class, navigation-frame
//!    dynamic interference): once the hard iron has settled, the field
//!    strength and inclination of `c` are compared with their learned values
//!    (and the inclination with the World Magnetic Model's, when one was
//!    handed in and the hard-iron estimator has not found it contradicted);
//!    a departure beyond [`DisturbanceConfig`] flags the heading
//!    [`Status::DEGRADED`] and freezes both learners while it lasts.
//!    Then the **gyro gate** ([`gate`]): a sample whose heading departs from
//!    a slow gyro-aided reference by more than the gate, or a reading
//!    repeated while the body turns, is held out ([`Status::COMPASS_HELD`]):
//!    the learners skip it and the heading is carried by the gyro.
//! 5. **Heading** (eq. 5, corrected): `psi_m = heading(c_f) + declination`,
//!    where `c_f` is `c` through a gyro-aided filter that removes white compass
//!    noise without lag ([`PipelineConfig::field_filter_tau_s`]).
//! 6. **Heading bias** (eq. 27–30): the estimator sees `psi_m` and, on ticks
//!    with a fresh GNSS sample, learns `rho_hat`; the output heading is
//!    `psi = wrap(psi_m - rho_hat)`.
//! 7. **GNSS yaw and the compass check** ([`crate::gnss_yaw`]; feature
//!    `gnss-yaw`), beside the
//!    others and blind to the compass: the IMU is integrated on every tick
//!    with both gyro and accelerometer, a GNSS sample is queued on its tick
//!    while flying, and its fusion's parts run on the ticks with a compass
//!    sample but no GNSS sample. The output heading is compared with the
//!    trustworthy GNSS yaw ([`Status::COMPASS_INCONSISTENT`]). Nothing else
//!    reads either yet: what the learners should do with the flag is left
//!    to measurement.
//!
//! # Time
//!
//! Time is an argument: [`Tick::time_us`], a `u64` of microseconds from any
//! origin, which keeps its resolution for half a million years. A tick whose
//! time does not increase ([`TickError::TimeNotIncreasing`]) or jumps ahead by
//! more than [`PipelineConfig::max_time_jump_s`] ([`TickError::TimeJump`]) is
//! rejected without touching any estimator; a few consistent ticks on a new
//! time base (a counter that wrapped, a driver restart, a long stall) move the
//! clock to it, with everything learned kept ([`crate::clock`]). Irregular
//! spacing is fine; a gap longer than
//! [`PipelineConfig::max_dt_s`] is flagged ([`Status::TIME_GAP`]) and the
//! learners see at most `max_dt_s`, so a stalled sensor cannot make one step
//! count for seconds of flight.
//!
//! # Rates
//!
//! `step` runs on every IMU tick (200–2000 Hz); the compass (10–400 Hz) and
//! the GNSS receiver (1–10 Hz) deliver at their own rates, and each sample
//! comes in the one tick it arrives on ([`Tick::field_g`], [`Tick::gnss`]).
//!
//! - **On a tick with a compass sample** steps 2–4 run on it. Its age
//!   ([`Tick::field_age_us`], the driver's conversion and bus time) is
//!   undone by the gyro: the Earth's part of the field is turned to the
//!   tick's time (`db/dt = -w x b`), the body-fixed hard iron is not. The
//!   learners see the sample once, paired with the tick's attitude and motor
//!   commands (the ones nearest its measurement that the pipeline has), and
//!   with the interval since the previous sample's measurement as its
//!   weight. A sample not newer than the last one, or older than
//!   [`PipelineConfig::max_dt_s`], is dropped ([`Status::INPUT_DROPPED`]).
//! - **On the ticks between** the heading is carried by the gyro: the last
//!   tick's heading turned by the ZYX yaw rate `(w_y d_y + w_z d_z) /
//!   (d_y^2 + d_z^2)` (the body rates `w`, the down vector `d`), its sine
//!   and cosine turned with it, no trigonometry; the filtered field is
//!   turned by the rotation since only when the next sample needs it.
//!   Without a gyro, after a gap or a tick without a heading, the heading
//!   is computed from the held field with the tick's tilt instead. The
//!   heading-bias stage runs as on any tick. [`Output::field_age_s`] is the
//!   age of the field behind the heading; [`Status::FIELD_FRESH`] marks the
//!   ticks with a sample. Before the first sample there is no heading
//!   ([`NoHeading::NoField`]).
//!
//! On the simulator (400 Hz IMU, `tests/rates.rs`) a 25–100 Hz compass
//! whose samples are 0–20 ms old gives the heading within 0.3 deg RMS of a
//! fresh sample every tick; not told the age, a 50 Hz compass 20 ms late
//! costs 0.08–0.12 deg.
//!
//! # State and calibration
//!
//! Configuration is validated once, in [`CompassPipeline::new`]. The state is
//! plain data; everything learned comes out of [`CompassPipeline::calibration`]
//! as a [`Calibration`] that firmware saves (see [`crate::persist`]) and hands
//! back to [`CompassPipeline::restore`] after a restart.

mod calibration;
mod config;
mod disturbance;
mod field;
pub mod gate;
#[cfg(feature = "gnss-yaw")]
mod gnss;
mod tick;

use crate::clock::{Clock, Verdict};
use crate::earth_field::EarthField;
use crate::error::{ConfigError, InitError, Parameter};
use crate::frame::Vec3;
#[cfg(feature = "gnss-yaw")]
use crate::gnss_yaw::{CompassCheck, GnssYawEstimator, GnssYawStatus};
use crate::hard_iron::{HardIronEstimator, HardIronStatus, HardIronUpdate};
use crate::heading::{Declination, HeadingConfig, true_heading_sin_cos_per_nose};
use crate::math;
use crate::motor::MotorModel;
use crate::soft_iron::{SoftIronEstimator, SoftIronStatus};
use crate::yaw_bias::{YawBiasConfig, YawBiasEstimator, YawBiasInput, YawBiasStatus};
use gate::Gate;

pub use calibration::{Calibration, SAVE_FIELD_FRACTION, SAVE_SOFT_IRON, SAVE_YAW_BIAS_RAD};
pub use config::{DisturbanceConfig, PipelineConfig};
pub use tick::{NoHeading, Output, Status, Tick, TickError};

use calibration::Saved;
use config::Settings;
use disturbance::{INCLINATION_STEP_S, Inclination, Probe, tolerance_cos};
use field::FieldSample;

/// A diagnostic view of the whole pipeline, for logs.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct Diagnostics {
    /// Hard-iron stage.
    pub hard_iron: HardIronStatus,
    /// Soft-iron stage: the learned `W` ([`SoftIronStatus::applied`]).
    pub soft_iron: SoftIronStatus,
    /// Heading-bias stage.
    pub yaw_bias: YawBiasStatus,
    /// The yaw from GNSS and the IMU alone.
    #[cfg(feature = "gnss-yaw")]
    pub gnss_yaw: GnssYawStatus<5>,
    /// Learned inclination, rad, when known.
    pub inclination_rad: Option<f32>,
    /// How long the current disturbance has lasted, s (0 when none).
    pub disturbed_s: f32,
    /// Ticks accepted and rejected since construction.
    pub ticks_accepted: u32,
    /// Ticks rejected whole.
    pub ticks_rejected: u32,
    /// Compass samples held out by the gyro gate since construction
    /// ([`Status::COMPASS_HELD`]).
    pub compass_held: u32,
}

/// The whole compass: motor model, hard iron, heading, heading bias.
#[derive(Clone, Debug)]
pub struct CompassPipeline<const N: usize> {
    /// The pipeline's own settings; the estimators keep theirs, so nothing is
    /// stored twice.
    config: Settings,
    declination: Declination,
    /// The configuration fixed the declination.
    declination_fixed: bool,
    earth_field: Option<EarthField>,
    motor: MotorModel<N>,
    hard_iron: HardIronEstimator,
    soft_iron: SoftIronEstimator,
    /// Motor term of the last compass sample.
    motor_term: f32,
    /// The last accepted tick brought a compass sample.
    last_tick_sampled: bool,
    yaw_bias: YawBiasEstimator,
    /// The yaw from GNSS and the IMU, and the compass checked against it.
    #[cfg(feature = "gnss-yaw")]
    gnss_yaw: GnssYawEstimator,
    #[cfg(feature = "gnss-yaw")]
    compass_check: CompassCheck,
    /// The compass check judges this tick's heading (else carries its time).
    #[cfg(feature = "gnss-yaw")]
    compass_judged: bool,
    clock: Clock,
    inclination: Option<Inclination>,
    /// `cos` of [`DisturbanceConfig::inclination_tolerance_rad`] (below -1
    /// when the tolerance is pi or more), so the per-tick test needs no angle.
    inclination_tolerance_cos: f32,
    /// The World Magnetic Model's inclination and the cosine of the
    /// tolerance around it, while the disturbance check compares with it.
    model_inclination: Option<(Inclination, f32)>,
    /// Learning time since the inclination learner last ran, s.
    inclination_pending_s: f32,
    disturbed_s: f32,
    last_field: Vec3,
    filtered_field: Option<Vec3>,
    /// The body's rotation since `filtered_field` was last turned, rad.
    filter_turn: Vec3,
    /// The learned correction the last sample in `filtered_field` was
    /// corrected by, and that sample's motor term (see `gate`).
    filter_correction: Vec3,
    filter_motor_term: f32,
    /// The gyro gate on the compass samples.
    gate: Gate,
    /// The last tick's true heading and its per-nose sine and cosine, for
    /// the ticks between compass samples to carry by the gyro.
    carried: Option<(f32, (f32, f32))>,
    /// Measurement time of the last compass sample used, µs.
    last_field_time_us: Option<u64>,
    /// Age of the field behind the heading, s; `None` before the first.
    field_age_s: Option<f32>,
    /// The disturbance check's verdict on the last compass sample.
    degraded: bool,
    accepted: u32,
    rejected: u32,
    /// Started by `init` or `init_with_calibration`; `false` when idle.
    started: bool,
    /// The calibration last saved or restored; `None` after a cold start.
    saved: Option<Saved>,
    /// [`Status::CALIBRATION_WORTH_SAVING`] as of the last compass sample.
    worth_saving: bool,
}

impl<const N: usize> CompassPipeline<N> {
    /// A pipeline that is not started, every byte zero: a `static` holding
    /// it lands in `.bss`, with no `Option` around it and nothing copied
    /// from flash at boot. [`step`](Self::step) rejects every tick
    /// ([`TickError::NotStarted`]) until [`init`](Self::init) or
    /// [`init_with_calibration`](Self::init_with_calibration) starts it in
    /// place:
    ///
    /// ```
    /// use multirotor_compass::{CompassPipeline, MotorModel, PipelineConfig};
    ///
    /// // In firmware a `static`, e.g. `Mutex<RefCell<CompassPipeline<6>>>`
    /// // (`cortex_m::interrupt::Mutex`) initialised with
    /// // `Mutex::new(RefCell::new(CompassPipeline::idle()))`.
    /// const IDLE: CompassPipeline<6> = CompassPipeline::idle();
    /// let mut compass = IDLE;
    /// assert!(!compass.is_started());
    /// // At boot: started in place.
    /// compass.init(PipelineConfig::DEFAULT, MotorModel::zero())?;
    /// assert!(compass.is_started());
    /// # Ok::<(), multirotor_compass::InitError>(())
    /// ```
    pub const fn idle() -> Self {
        Self {
            config: Settings {
                learn_min_command: 0.0,
                motor_shape: [0.0; 3],
                heading: HeadingConfig {
                    min_horizontal_ratio: 0.0,
                    min_nose_horizontal: 0.0,
                },
                disturbance: DisturbanceConfig {
                    field_tolerance: 0.0,
                    inclination_tolerance_rad: 0.0,
                    inclination_tau_s: 0.0,
                    recovery_s: 0.0,
                    gyro_gate_floor_rad: 0.0,
                    gyro_gate_sigmas: 0.0,
                    gyro_hold_max_s: 0.0,
                },
                field_filter_tau_s: 0.0,
                max_dt_s: 0.0,
                max_time_jump_s: 0.0,
                max_time_jump_us: 0,
                max_field_g: 0.0,
            },
            declination: Declination::UNSET,
            declination_fixed: false,
            earth_field: None,
            motor: MotorModel::zero(),
            hard_iron: HardIronEstimator::idle(),
            soft_iron: SoftIronEstimator::idle(),
            motor_term: 0.0,
            last_tick_sampled: false,
            yaw_bias: YawBiasEstimator::idle(),
            #[cfg(feature = "gnss-yaw")]
            gnss_yaw: GnssYawEstimator::idle(),
            #[cfg(feature = "gnss-yaw")]
            compass_check: CompassCheck::idle(),
            #[cfg(feature = "gnss-yaw")]
            compass_judged: false,
            clock: Clock::new(),
            inclination: None,
            inclination_tolerance_cos: 0.0,
            model_inclination: None,
            inclination_pending_s: 0.0,
            disturbed_s: 0.0,
            last_field: Vec3::ZERO,
            filtered_field: None,
            filter_turn: Vec3::ZERO,
            filter_correction: Vec3::ZERO,
            filter_motor_term: 0.0,
            gate: Gate::IDLE,
            carried: None,
            last_field_time_us: None,
            field_age_s: None,
            degraded: false,
            accepted: 0,
            rejected: 0,
            started: false,
            saved: None,
            worth_saving: false,
        }
    }

    /// A pipeline with nothing learned and the given motor model. The heading
    /// bias starts at 0 with the prior of a new estimator
    /// ([`YawBiasConfig::initial_sigma_rad`]), not that of a restored one:
    /// nothing was saved. [`idle`](Self::idle) then [`init`](Self::init)
    /// does the same in place.
    pub fn new(config: PipelineConfig, motor: MotorModel<N>) -> Result<Self, InitError> {
        let mut p = Self::idle();
        p.init(config, motor)?;
        Ok(p)
    }

    /// A pipeline starting warm from a saved calibration.
    /// [`idle`](Self::idle) then
    /// [`init_with_calibration`](Self::init_with_calibration) does the same
    /// in place.
    pub fn with_calibration(
        config: PipelineConfig,
        cal: &Calibration<N>,
    ) -> Result<Self, InitError> {
        let mut p = Self::idle();
        p.init_with_calibration(config, cal)?;
        Ok(p)
    }

    /// Starts (or restarts) the pipeline in place, cold: as
    /// [`new`](Self::new), without building a second pipeline on the stack.
    /// Everything before is forgotten: the time base, what was learned, the
    /// Earth's field handed in. On an error the pipeline is left idle.
    pub fn init(&mut self, config: PipelineConfig, motor: MotorModel<N>) -> Result<(), InitError> {
        self.init_with_calibration(
            config,
            &Calibration {
                motor,
                ..Calibration::empty()
            },
        )?;
        match YawBiasEstimator::new(config.yaw_bias) {
            Ok(y) => self.yaw_bias = y,
            Err(e) => {
                *self = Self::idle();
                return Err(e.into());
            }
        }
        // Nothing saved: the first converged calibration is worth saving.
        self.saved = None;
        Ok(())
    }

    /// Starts (or restarts) the pipeline in place, warm from a saved
    /// calibration: as [`with_calibration`](Self::with_calibration).
    /// Everything before is forgotten: the time base, what was learned, the
    /// Earth's field handed in. On an error the pipeline is left idle.
    pub fn init_with_calibration(
        &mut self,
        config: PipelineConfig,
        cal: &Calibration<N>,
    ) -> Result<(), InitError> {
        let started = self.start(config, cal);
        if started.is_err() {
            *self = Self::idle();
        }
        started
    }

    /// Back to a cold start in place, keeping the configuration, the motor
    /// model and the Earth's field: as [`init`](Self::init) with
    /// [`config`](Self::config) and the motor model in use. An idle
    /// pipeline stays idle.
    pub fn reset(&mut self) {
        if !self.started {
            return;
        }
        let (config, motor, earth_field) = (self.config(), self.motor, self.earth_field);
        // Cannot fail: the configuration and the model were accepted before.
        if self.init(config, motor).is_ok() {
            self.set_earth_field(earth_field.as_ref());
        }
    }

    fn start(&mut self, config: PipelineConfig, cal: &Calibration<N>) -> Result<(), InitError> {
        config.validate()?;
        let declination =
            Declination::new(config.declination_rad.unwrap_or(0.0)).ok_or(ConfigError {
                parameter: Parameter::DeclinationRad,
            })?;
        *self = Self::idle();
        self.config = Settings {
            heading: config.heading,
            disturbance: config.disturbance,
            field_filter_tau_s: config.field_filter_tau_s,
            max_dt_s: config.max_dt_s,
            max_time_jump_s: config.max_time_jump_s,
            // Once, here: a float to 64-bit conversion is a software call on
            // a Cortex-M4F.
            max_time_jump_us: (config.max_time_jump_s * 1e6) as u64,
            max_field_g: config.max_field_g,
            learn_min_command: config.learn_min_command,
            motor_shape: config.motor_shape,
        };
        self.declination = declination;
        self.declination_fixed = config.declination_rad.is_some();
        self.motor = cal.motor;
        self.hard_iron = HardIronEstimator::new(config.hard_iron)?;
        self.soft_iron = SoftIronEstimator::new(config.soft_iron)?;
        self.yaw_bias = YawBiasEstimator::new(config.yaw_bias)?;
        #[cfg(feature = "gnss-yaw")]
        {
            self.gnss_yaw = GnssYawEstimator::new(config.gnss_yaw)?;
            self.compass_check = CompassCheck::new(config.gnss_yaw.check);
        }
        self.inclination_tolerance_cos =
            tolerance_cos(config.disturbance.inclination_tolerance_rad);
        self.started = true;
        Ok(self.restore(cal)?)
    }

    /// `true` once started ([`init`](Self::init),
    /// [`init_with_calibration`](Self::init_with_calibration), or built by
    /// [`new`](Self::new) or [`with_calibration`](Self::with_calibration));
    /// `false` while [`idle`](Self::idle).
    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Hands in the Earth's field where the vehicle flies (from
    /// [`EarthField::at`], evaluated off the IMU path, e.g. in the GNSS task,
    /// when [`EarthField::needs_update`] says so), or `None` to go back to
    /// flying without one. With it the declination follows the model
    /// unless the configuration fixes one.
    /// Cheap: no model evaluation happens here.
    pub fn set_earth_field(&mut self, field: Option<&EarthField>) {
        // The declination may change: the next heading is computed whole.
        self.carried = None;
        // The declination's sine and cosine are computed once, and double
        // as its validity test.
        let usable = field
            .filter(|f| {
                math::is_finite(f.inclination_rad) && math::is_finite(f.inclination_sigma_rad)
            })
            .and_then(|f| Some((*f, Declination::new(f.declination_rad)?)));
        self.earth_field = usable.map(|(f, _)| f);
        // The model's inclination with the check's tolerance widened by three
        // of the model's sigmas and of the local deviation the hard-iron
        // estimator allows (3 deg by default): 15 deg in all, where the
        // recorded flights' compasses sit within 2-8 deg of the model.
        self.model_inclination = usable.map(|(f, _)| {
            let local = self.hard_iron.config().inclination_sigma_rad;
            let sigma =
                math::sqrt(f.inclination_sigma_rad * f.inclination_sigma_rad + local * local);
            (
                Inclination::new(f.inclination_rad),
                tolerance_cos(self.config.disturbance.inclination_tolerance_rad + 3.0 * sigma),
            )
        });
        self.hard_iron
            .set_inclination(usable.map(|(f, _)| (f.inclination_rad, f.inclination_sigma_rad)));
        if !self.declination_fixed
            && let Some(d) = usable.map_or_else(|| Declination::new(0.0), |(_, d)| Some(d))
        {
            self.declination = d;
        }
    }

    /// The Earth's field in use, if one was handed in.
    pub fn earth_field(&self) -> Option<&EarthField> {
        self.earth_field.as_ref()
    }

    /// The declination in use, rad.
    pub fn declination_rad(&self) -> f32 {
        self.declination.rad
    }

    /// The configuration in force.
    pub fn config(&self) -> PipelineConfig {
        let c = &self.config;
        PipelineConfig {
            declination_rad: self.declination_fixed.then_some(self.declination.rad),
            learn_min_command: c.learn_min_command,
            motor_shape: c.motor_shape,
            heading: c.heading,
            hard_iron: *self.hard_iron.config(),
            soft_iron: *self.soft_iron.config(),
            yaw_bias: *self.yaw_bias.config(),
            #[cfg(feature = "gnss-yaw")]
            gnss_yaw: *self.gnss_yaw.config(),
            #[cfg(not(feature = "gnss-yaw"))]
            gnss_yaw: crate::gnss_yaw::GnssYawConfig::DEFAULT,
            disturbance: c.disturbance,
            field_filter_tau_s: c.field_filter_tau_s,
            max_dt_s: c.max_dt_s,
            max_time_jump_s: c.max_time_jump_s,
            max_field_g: c.max_field_g,
        }
    }

    /// A view of every stage's internal state.
    pub fn diagnostics(&self) -> Diagnostics {
        Diagnostics {
            hard_iron: self.hard_iron.status(),
            soft_iron: self.soft_iron.status(),
            yaw_bias: self.yaw_bias.status(),
            #[cfg(feature = "gnss-yaw")]
            gnss_yaw: self.gnss_yaw.status(),
            inclination_rad: self.inclination.map(|i| i.rad),
            disturbed_s: self.disturbed_s,
            ticks_accepted: self.accepted,
            ticks_rejected: self.rejected,
            compass_held: self.gate.held(),
        }
    }

    /// Processes one IMU tick. See the module docs for the order of operations.
    pub fn step(&mut self, tick: &Tick<N>) -> Output {
        let mut status = Status::default();
        // The attitude is converted here rather than inside `check`, so that
        // its frame does not sit on top of `check`'s (the deepest stack of a
        // tick); `check` still reports its error in the documented order.
        let tilt = tick.attitude.tilt();
        // Matched by reference: moving the checked inputs out of the
        // `Result` would copy them.
        let jump_us = self.config.max_time_jump_us;
        let verdict = self.clock.judge(tick.time_us, jump_us);
        let checked = self.check(tick, tilt, verdict, &mut status);
        let checked = match &checked {
            Ok(c) => c,
            Err(e) => {
                // A rejected time may be the first of a new time base.
                if matches!(verdict, Verdict::Behind | Verdict::Ahead) {
                    self.clock.record(tick.time_us, jump_us, verdict);
                }
                self.rejected = self.rejected.saturating_add(1);
                status.set(Status::REJECTED, true);
                return self.output(Err(NoHeading::Rejected(*e)), status);
            }
        };
        self.accepted = self.accepted.saturating_add(1);
        // The interval since the last accepted tick, s, as elapsed. The u64
        // difference keeps full resolution however long the uptime.
        self.clock.record(tick.time_us, jump_us, verdict);
        let (elapsed_s, resync) = match verdict {
            Verdict::Accept { elapsed_us } => (elapsed_us.map(micros_to_s), false),
            // A new time base: the first tick after a gap of unknown length,
            // and the last compass sample's time is on the old base.
            _ => {
                self.last_field_time_us = None;
                self.field_age_s = None;
                (None, true)
            }
        };
        let gap = resync || elapsed_s.is_some_and(|dt| dt > self.config.max_dt_s);
        status.set(Status::TIME_GAP, gap);
        // What the time-constant learners see: never more than `max_dt_s`.
        let dt_s = elapsed_s.map(|dt| math::min(dt, self.config.max_dt_s));
        // Nothing is learned across a gap: the pairs and intervals the learners
        // rely on do not connect through it.
        // The mean command against the threshold, as sums: no division per
        // tick, and with no motors (N = 0) the learners always run. A NaN
        // cannot reach here (`check` rejected non-finite commands).
        let command_sum: f32 = tick.motors.iter().sum();
        let flying = command_sum >= self.config.learn_min_command * N as f32;
        let learn = !gap && flying;
        self.gate.turn(match (checked.gyro, dt_s) {
            (Some(w), Some(dt)) if !gap => Some(w * dt),
            _ => None,
        });

        // The hard-iron stage's last block solve, spread over the ticks
        // after it: not onto the tick that votes on a GNSS sample (the one
        // after the sample's) nor the one after that, which settles the
        // votes, and not onto a compass sample's tick when the caller has
        // ticks without one, which take it instead.
        let sampled = tick.field_g.is_some();
        let between = !sampled || self.last_tick_sampled;
        if between && !self.yaw_bias.has_deferred_work() {
            // A kinematic pair for the soft-iron stage (its three rows and
            // the correction) takes the first such tick once its solve is
            // done, ahead of the next block's rows: the pair is dropped
            // when those start, and where a block has fewer ticks than the
            // solve has parts (a compass on every tick at 100 Hz, a trace
            // at the compass's rate) the next block always came first, and
            // the soft-iron stage never learned.
            if let Some(pair) = self.hard_iron.take_kinematic_pair() {
                self.soft_iron.learn(&pair);
            } else if self.hard_iron.is_busy() {
                self.hard_iron.advance();
            }
        }
        self.last_tick_sampled = sampled;
        #[cfg(feature = "gnss-yaw")]
        self.step_gnss_yaw(checked, elapsed_s, sampled, flying);
        #[cfg(not(feature = "gnss-yaw"))]
        let _ = flying;
        // The compass sample, when this tick brings one (eq. 8–9 applied).
        let sample = self.take_sample(tick, checked, &mut status);
        let fresh = sample.is_some();
        let mut spike = false;
        let mut held = false;
        if let Some(FieldSample {
            motor_free,
            motor_term,
            dt_s: field_dt,
            gap: field_gap,
            age_s,
        }) = sample
        {
            status.set(Status::TIME_GAP, gap || field_gap);
            self.motor_term = motor_term;
            let learn = learn && !field_gap;
            // Disturbance check against what was learned before this sample.
            // The same probe feeds the inclination learner below: one
            // hard-iron step later the sample differs by far less than that
            // learner averages.
            let corrected = self.hard_iron.corrected(motor_free, motor_term);
            let probe = Probe::new(corrected, &checked.tilt);
            self.degraded = self.disturbed(&probe, motor_free, motor_term);
            // The gyro gate, against the correction in force now.
            self.rebase_filter();
            let tested = checked.tilt.down().z >= gate::UPRIGHT_MIN_COS
                && !field_gap
                && self.hard_iron.is_converged();
            let verdict = self.gate.judge(
                corrected,
                tick.field_g.unwrap_or(Vec3::ZERO),
                &checked.tilt,
                field_dt.unwrap_or(0.0),
                tested && field_dt.is_some(),
                &self.config.disturbance,
            );
            held = verdict == gate::Verdict::Hold;
            if verdict == gate::Verdict::Restart {
                self.filtered_field = None;
            }
            if let Some(r) = self.gate.snap_to() {
                // The reference is turned to this tick already; the filter
                // is turned by this tick's rotation when it is next used.
                let back = checked.gyro.zip(dt_s).map_or(Vec3::ZERO, |(w, dt)| w * dt);
                self.filtered_field = Some(r + back.cross(r));
                self.filter_turn = Vec3::ZERO;
            }
            if let Some(dt) = field_dt {
                self.disturbed_s = if self.degraded {
                    self.disturbed_s + dt
                } else {
                    0.0
                };
                if self.disturbed_s > self.config.disturbance.recovery_s {
                    // A lasting change is the new normal, not a disturbance:
                    // a local anomaly the model does not know, too, until
                    // the next model field is handed in.
                    self.inclination = None;
                    self.model_inclination = None;
                    self.disturbed_s = 0.0;
                }
            }
            // Eq. 16–19.
            if let Some(dt) = field_dt {
                match self.hard_iron.update(
                    motor_free,
                    motor_term,
                    checked.tilt.down(),
                    checked.gyro,
                    dt,
                    learn && !self.degraded && !held,
                ) {
                    HardIronUpdate::Learned => {
                        status.set(Status::HARD_IRON_LEARNED, true);
                        // The previous block's solve may have finished on
                        // this sample: it moves the old samples too.
                        self.rebase_filter();
                    }
                    HardIronUpdate::RejectedSpike => spike = true,
                    _ => {}
                }
            }
            if !spike {
                self.last_field = self.hard_iron.corrected(motor_free, motor_term);
                self.field_age_s = Some(age_s);
            }
            if let Some(dt) = field_dt
                && !spike
                && self.hard_iron.is_settled()
                && learn
                && !self.degraded
                && !held
            {
                // A 20 s moving mean gains nothing from 200 samples a second:
                // it takes one every INCLINATION_STEP_S with their summed
                // weight, and not on a GNSS sample's tick (the dearest).
                self.inclination_pending_s += dt;
                let due =
                    self.inclination_pending_s >= INCLINATION_STEP_S && checked.gnss.is_none();
                if self.inclination.is_none() || due {
                    self.learn_inclination(&probe, self.inclination_pending_s);
                    self.inclination_pending_s = 0.0;
                }
            }
        }
        status.set(Status::SPIKE, spike);
        status.set(Status::COMPASS_HELD, held);
        status.set(Status::DEGRADED, self.degraded);
        status.set(Status::HARD_IRON_CONVERGED, self.hard_iron.is_converged());
        if fresh {
            self.worth_saving = self.calibration_worth_saving();
        }
        if spike {
            self.propagate_field(None, checked.gyro, dt_s, gap);
            self.age_field(elapsed_s);
            return self.output(Err(NoHeading::Spike), status);
        }
        if !fresh {
            self.age_field(elapsed_s);
        }
        status.set(Status::FIELD_FRESH, fresh);
        if self.field_age_s.is_none() {
            return self.output(Err(NoHeading::NoField), status);
        }
        // Between compass samples the heading is carried by the gyro (no
        // trigonometry), and the filtered field turned only when the next
        // sample needs it.
        let carried = match (fresh || gap, self.carried, checked.gyro, dt_s) {
            (false, Some(c), Some(w), Some(dt)) => {
                carry_heading(c, w, checked.tilt.down(), dt, &self.config.heading)
                    .inspect(|_| self.filter_turn += w * dt)
            }
            _ => None,
        };
        let heading = match carried {
            Some(c) => Ok(c),
            None => {
                let measured = (fresh && !held).then_some(self.last_field);
                let smoothed = self.propagate_field(measured, checked.gyro, dt_s, gap);
                // Eq. 5 with declination.
                true_heading_sin_cos_per_nose(
                    smoothed,
                    &checked.tilt,
                    &self.declination,
                    &self.config.heading,
                )
            }
        };
        self.carried = heading.ok();
        // Then eq. 27–30.
        let (heading, heading_sin_cos) = match heading {
            Ok(h) => h,
            Err(e) => {
                status.set(Status::YAW_BIAS_CONVERGED, self.yaw_bias.is_converged());
                status.set(Status::YAW_BIAS_BLOCKED, self.yaw_bias.blocked().is_some());
                return self.output(Err(NoHeading::Heading(e)), status);
            }
        };
        // The estimator detects a stalled caller itself, from the real interval.
        if let Some(elapsed) = elapsed_s {
            let input = YawBiasInput {
                dt_s: elapsed,
                heading_rad: heading,
                tilt: checked.tilt,
                gnss: checked.gnss,
                forward_only: tick.forward_only,
                gyro_rad_s: checked.gyro,
                accel_m_s2: checked.accel,
                heading_sin_cos: Some(heading_sin_cos),
            };
            let before = self.yaw_bias.bias_rad();
            // `check` validated every input the estimator would check again;
            // the sine and cosine are per nose length (`per_nose`).
            self.yaw_bias
                .update_valid(&input, learn && !self.degraded, true, true);
            status.set(Status::YAW_BIAS_LEARNED, self.yaw_bias.bias_rad() != before);
        }
        status.set(Status::YAW_BIAS_CONVERGED, self.yaw_bias.is_converged());
        status.set(Status::YAW_BIAS_BLOCKED, self.yaw_bias.blocked().is_some());
        let out = self.yaw_bias.corrected(heading);
        self.output(Ok(out), status)
    }

    fn output(&mut self, heading_rad: Result<f32, NoHeading>, mut status: Status) -> Output {
        // A tick without a heading breaks the carried one; a rejected tick
        // changes nothing (time has not moved on for the next to carry).
        if heading_rad.is_err_and(|e| !matches!(e, NoHeading::Rejected(_))) {
            self.carried = None;
        }
        status.set(Status::CALIBRATION_WORTH_SAVING, self.worth_saving);
        #[cfg(feature = "gnss-yaw")]
        let gnss_yaw = self.check_compass(&heading_rad, &mut status);
        #[cfg(not(feature = "gnss-yaw"))]
        let gnss_yaw: Option<crate::gnss_yaw::GnssYaw> = None;
        Output {
            heading_rad,
            field_g: self.last_field,
            hard_iron_g: self.hard_iron.offset_g(),
            motor_collective_g: self.hard_iron.motor_collective_g() * self.motor_term,
            yaw_bias_rad: self.yaw_bias.bias_rad(),
            field_age_s: self.field_age_s,
            gnss_yaw_rad: gnss_yaw.map(|g| g.yaw_rad),
            gnss_yaw_sigma_rad: gnss_yaw.map(|g| g.sigma_rad),
            status,
        }
    }
}

/// The last tick's true heading `psi` and its per-nose `(sin, cos)`,
/// carried over `dt` by the body rates `w` with the body's down vector `d`
/// (unit): `dpsi/dt = (w_y d_y + w_z d_z) / (d_y^2 + d_z^2)`, which is the
/// ZYX yaw rate `(q sin(roll) + r cos(roll)) / cos(pitch)`; the sine and
/// cosine turned to first order. `None` with the nose near vertical, where
/// the full computation gives its error.
fn carry_heading(
    (psi, (s, c)): (f32, (f32, f32)),
    w: Vec3,
    d: Vec3,
    dt: f32,
    config: &crate::heading::HeadingConfig,
) -> Option<(f32, (f32, f32))> {
    let h2 = d.y * d.y + d.z * d.z;
    let min = config.min_nose_horizontal;
    // A NaN fails this too.
    if h2.is_nan() || h2 < min * min {
        return None;
    }
    let dpsi = (w.y * d.y + w.z * d.z) / h2 * dt;
    if !math::is_finite(dpsi) {
        return None;
    }
    Some((
        crate::frame::wrap_pi(psi + dpsi),
        (s + c * dpsi, c - s * dpsi),
    ))
}

/// `us` microseconds in seconds. Intervals that fit in 32 bits (71 minutes)
/// take the FPU's own conversion instead of the 64-bit software one.
fn micros_to_s(us: u64) -> f32 {
    // Split by hand: written as a `try_from` match, the compiler folds both
    // arms back into the one 64-bit conversion. Beyond 32 bits the two
    // roundings differ from one by at most an ulp.
    let (hi, lo) = ((us >> 32) as u32, us as u32);
    let s = if hi == 0 {
        lo as f32
    } else {
        hi as f32 * 4_294_967_296.0 + lo as f32
    };
    s * 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heading::HeadingConfig;

    #[test]
    fn carried_heading_turns_at_the_zyx_yaw_rate() {
        let config = HeadingConfig::default();
        for (roll, pitch) in [(0.0f32, 0.0f32), (0.3, -0.2), (-0.5, 0.4), (0.1, 1.2)] {
            // The down vector of ZYX roll and pitch (as `Tilt::from_euler`
            // gives it), from libm: exact whatever the `fast-math` feature.
            let (sr, cr, k) = (libm::sinf(roll), libm::cosf(roll), libm::cosf(pitch));
            let d = Vec3::new(-libm::sinf(pitch), sr * k, cr * k);
            for w in [
                Vec3::new(0.0, 0.0, 1.0),
                Vec3::new(0.4, -0.7, 0.2),
                Vec3::new(-1.0, 0.3, -0.5),
            ] {
                let want = (w.y * sr + w.z * cr) / k;
                let dt = 1e-3;
                let psi = 3.1f32;
                let (sp, cp) = (libm::sinf(psi), libm::cosf(psi));
                let (next, (s1, c1)) =
                    carry_heading((psi, (sp / k, cp / k)), w, d, dt, &config).unwrap();
                let rate = crate::frame::wrap_pi(next - psi) / dt;
                assert!(
                    (rate - want).abs() <= 1e-3 * (1.0 + want.abs()),
                    "{rate} {want}"
                );
                // The sine and cosine turn with it, per nose length.
                let (sn, cn) = (libm::sinf(next), libm::cosf(next));
                assert!((s1 * k - sn).abs() < 1e-5 && (c1 * k - cn).abs() < 1e-5);
            }
        }
        // Nose near vertical: not carried (the full heading gives its error).
        let d = Vec3::new(-1.0, 0.0, 1e-4);
        assert!(
            carry_heading(
                (0.0, (0.0, 1.0)),
                Vec3::new(0.0, 0.0, 1.0),
                d,
                1e-3,
                &config
            )
            .is_none()
        );
    }
}
