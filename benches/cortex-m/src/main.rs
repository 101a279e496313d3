//! Instructions per call of the compass on a Cortex-M4F, in QEMU `mps2-an386`.
//!
//! Run with `./run.sh` (which installs QEMU if needed). Under `-icount shift=0`
//! every instruction advances virtual time by exactly 1 ns and the mps2 CPU
//! clock is 25 MHz, so one SysTick count is 40 instructions. A single call is
//! timed to within one count; a mean over many calls is exact to well under
//! one instruction (the rounding of each call's count is unbiased), and the
//! same binary prints the same numbers on every run.
//!
//! Inputs come from the crate's simulator (see `build.rs`): every IMU tick of a
//! three-minute hexacopter flight, replayed through a cold pipeline with the
//! motor model fitted from the vehicle's ground ramp, exactly as firmware would
//! feed it. Each flight is replayed twice: attitude as Euler angles (two
//! `sin`/`cos` pairs per tick) and as the trig-free down vector.
//!
//! With `--features breakdown` the binary instead calls `mark_N()` around a
//! few chosen steps and stops: run it with QEMU's exec log and
//! `insn_breakdown.py` for exact per-function counts (`run.sh --breakdown`).

#![no_std]
#![no_main]
// The breakdown build uses only the stepping half of the harness.
#![cfg_attr(feature = "breakdown", allow(dead_code, unused_imports))]

mod flight;
mod record;

use core::hint::black_box;

use cortex_m::peripheral::{SYST, syst::SystClkSource};
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use multirotor_compass::Vec3;
use multirotor_compass::experts::frame::Tilt;
use multirotor_compass::experts::heading::{HeadingConfig, magnetic_heading};
use multirotor_compass::experts::motor::MotorModel;
use multirotor_compass::experts::motor_fit::{MotorFit, MotorFitConfig};
use multirotor_compass::{Calibration, CompassPipeline, Output, PipelineConfig, Status, Tick};

use multirotor_compass::GnssVelocity;
use multirotor_compass::experts::gnss_yaw::GnssYawEstimator;

use flight::{AttitudeAs, Flight};

/// Instructions per SysTick count: 1 instruction per ns, 25 MHz clock.
const INSNS_PER_COUNT: u64 = 40;

/// Start of the stretch of the flight whose ticks count as typical, µs: by
/// then the estimators have settled and every stage runs its steady path.
const WARM_US: u64 = 60_000_000;

/// Times the first tick of a cold pipeline is repeated (on fresh copies).
const FIRST_REPS: u32 = 100;

/// Bytes of stack painted below the caller of a measured function.
const PAINT_BYTES: usize = 4096;
const PAINT: u32 = 0xC0DE_5AFE;

const N: usize = record::MOTORS;

/// Running statistics of one kind of call, in SysTick counts.
#[derive(Clone, Copy)]
struct Stats {
    n: u64,
    sum: u64,
    min: u32,
    max: u32,
    stack: usize,
}

impl Stats {
    const fn new() -> Self {
        Self {
            n: 0,
            sum: 0,
            min: u32::MAX,
            max: 0,
            stack: 0,
        }
    }

    fn add(&mut self, m: Measured) {
        self.n += 1;
        self.sum += u64::from(m.counts);
        self.min = self.min.min(m.counts);
        self.max = self.max.max(m.counts);
        self.stack = self.stack.max(m.stack);
    }

    /// Mean instructions per call, less the measuring overhead.
    fn mean(&self, overhead: u64) -> u64 {
        if self.n == 0 {
            return 0;
        }
        let total = self.sum * INSNS_PER_COUNT;
        (total.saturating_sub(overhead * self.n) + self.n / 2) / self.n
    }

    fn min_insns(&self, overhead: u64) -> u64 {
        (u64::from(self.min) * INSNS_PER_COUNT).saturating_sub(overhead)
    }

    fn max_insns(&self, overhead: u64) -> u64 {
        (u64::from(self.max) * INSNS_PER_COUNT).saturating_sub(overhead)
    }
}

/// What one measured call took.
#[derive(Clone, Copy)]
struct Measured {
    /// SysTick counts.
    counts: u32,
    /// Deepest stack below the caller's stack pointer, bytes.
    stack: usize,
}

/// SysTick counts elapsed from `start` to `end` (it counts down, 24 bits).
fn elapsed(start: u32, end: u32) -> u32 {
    start.wrapping_sub(end) & 0x00FF_FFFF
}

/// Paints the stack below the caller, runs `f`, and returns its result, the
/// SysTick counts it took and how deep below the caller's stack pointer it
/// wrote. Nothing may interrupt: no exception is enabled.
#[inline(never)]
fn measure<R>(f: impl FnOnce() -> R) -> (R, Measured) {
    let sp = cortex_m::register::msp::read() as usize;
    let bottom = sp - PAINT_BYTES;
    let mut a = bottom;
    while a < sp {
        // SAFETY: the words below the stack pointer are free (nothing else
        // runs), and writing them is what painting means.
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
    let start = SYST::get_current();
    let r = f();
    let end = SYST::get_current();
    let mut a = bottom;
    // SAFETY: as above, reading back the painted words.
    while a < sp && unsafe { core::ptr::read_volatile(a as *const u32) } == PAINT {
        a += 4;
    }
    let stack = if a == bottom { usize::MAX } else { sp - a };
    (
        r,
        Measured {
            counts: elapsed(start, end),
            stack,
        },
    )
}

#[inline(never)]
fn nothing(x: u32) -> u32 {
    black_box(x)
}

/// Instructions `measure` adds around a call (the SysTick reads and the call
/// of an empty function), subtracted from every figure.
fn overhead() -> (u64, usize) {
    let mut s = Stats::new();
    for i in 0..1000 {
        let (_, m) = measure(|| nothing(black_box(i)));
        s.add(m);
    }
    (s.mean(0), s.stack)
}

#[inline(never)]
fn step(p: &mut CompassPipeline<N>, t: &Tick<N>) -> Output {
    p.step(t)
}

#[inline(never)]
fn heading_of(field: Vec3, tilt: &Tilt, cfg: &HeadingConfig) -> Option<f32> {
    magnetic_heading(field, tilt, cfg).ok()
}

/// Calls of the scalar functions per measurement: one is below the
/// SysTick's resolution of 40 instructions.
const SCALAR_REPS: u32 = 32;

#[inline(never)]
fn sqrt_of(x: f32) -> f32 {
    let mut acc = 0.0;
    for _ in 0..SCALAR_REPS {
        acc += multirotor_compass::experts::math::sqrt(black_box(x));
    }
    acc
}

#[inline(never)]
fn atan2_of(y: f32, x: f32) -> f32 {
    let mut acc = 0.0;
    for _ in 0..SCALAR_REPS {
        acc += multirotor_compass::experts::math::atan2(black_box(y), black_box(x));
    }
    acc
}

#[cfg(not(feature = "breakdown"))]
#[inline(never)]
fn gnss_yaw_integrate(g: &mut GnssYawEstimator, dt: f32, w: Vec3, f: Vec3, tilt: &Tilt) -> bool {
    g.integrate(dt, w, f, tilt).is_ok()
}

#[cfg(not(feature = "breakdown"))]
#[inline(never)]
fn gnss_yaw_push(g: &mut GnssYawEstimator, v: &GnssVelocity) -> bool {
    g.push_gnss(v, true).is_ok()
}

#[cfg(not(feature = "breakdown"))]
#[inline(never)]
fn gnss_yaw_advance(g: &mut GnssYawEstimator) -> bool {
    g.advance()
}

#[cfg(not(feature = "breakdown"))]
/// The GNSS yaw estimator alone over the flight's ticks (Down attitude):
/// its per-tick integration, a sample's queueing, and each part of a
/// fusion as the pipeline spreads them (one per tick after the sample).
fn gnss_yaw_alone() -> (Stats, Stats, Stats) {
    let (mut integrate, mut push, mut part) = (Stats::new(), Stats::new(), Stats::new());
    let mut g = GnssYawEstimator::default();
    let mut last: Option<u64> = None;
    for t in Flight::new(flight::down) {
        let dt = last.map(|l| t.time_us.saturating_sub(l) as f32 * 1e-6);
        last = Some(t.time_us);
        let (Some(dt), Ok(tilt), Some(w), Some(f)) =
            (dt, t.attitude.tilt(), t.gyro_rad_s, t.accel_m_s2)
        else {
            continue;
        };
        let (_, m) = measure(|| gnss_yaw_integrate(black_box(&mut g), dt, w, f, &tilt));
        integrate.add(m);
        if let Some(v) = t.gnss {
            let (_, m) = measure(|| gnss_yaw_push(black_box(&mut g), &v));
            push.add(m);
        } else {
            let (ran, m) = measure(|| gnss_yaw_advance(black_box(&mut g)));
            if ran {
                part.add(m);
            }
        }
    }
    (integrate, push, part)
}

#[inline(never)]
fn earth_field_at(lat: f32, lon: f32) -> Option<f32> {
    use multirotor_compass::{CalendarDate, EarthField, GeoPosition};
    let position = GeoPosition {
        latitude_deg: lat,
        longitude_deg: lon,
        altitude_m: 400.0,
    };
    let date = CalendarDate {
        year: 2026,
        month: 6,
        day: 1,
    };
    EarthField::at(position, date).ok().map(|f| f.strength_g)
}

#[inline(never)]
fn tilt_of(roll: f32, pitch: f32) -> Option<Tilt> {
    Tilt::from_euler(roll, pitch).ok()
}

#[inline(never)]
fn push(fit: &mut MotorFit<N>, s: &flight::RampSample) -> bool {
    fit.push(s.time_us, s.field_g, &s.motors, s.supply_v)
        .is_ok()
}

fn model() -> MotorModel<N> {
    MotorModel {
        coeffs: flight::MOTOR_COEFFS,
        reference_voltage_v: flight::MOTOR_REFERENCE_V,
    }
}

fn config() -> PipelineConfig {
    PipelineConfig {
        declination_rad: Some(flight::DECLINATION_RAD),
        ..PipelineConfig::default()
    }
}

/// One replay of the flight.
struct Pass {
    /// Ticks with a compass sample and no GNSS sample.
    typical: Stats,
    /// Ticks with neither.
    imu_only: Stats,
    gnss: Stats,
    /// Every tick from `WARM_US`.
    all: Stats,
    /// Every tick of the flight, start-up included, and the time of its
    /// dearest, µs.
    whole: Stats,
    whole_worst_us: u64,
    first: Stats,
    /// Typical ticks that had a heading, and whose status said both
    /// estimators had converged.
    with_heading: u64,
    converged: u64,
}

fn replay(attitude: AttitudeAs) -> (Pass, Calibration<N>) {
    match CompassPipeline::new(config(), model()) {
        Ok(p) => replay_from(p, attitude),
        Err(e) => {
            hprintln!("config refused: {}", e);
            stop(debug::EXIT_FAILURE)
        }
    }
}

/// The flight from `cold` (a new pipeline, or one started from a saved
/// calibration), and the calibration it ends with.
fn replay_from(cold: CompassPipeline<N>, attitude: AttitudeAs) -> (Pass, Calibration<N>) {
    let mut pass = Pass {
        typical: Stats::new(),
        imu_only: Stats::new(),
        gnss: Stats::new(),
        all: Stats::new(),
        whole: Stats::new(),
        whole_worst_us: 0,
        first: Stats::new(),
        with_heading: 0,
        converged: 0,
    };
    if let Some(t0) = Flight::new(attitude).next() {
        for _ in 0..FIRST_REPS {
            let mut p = cold.clone();
            let (out, m) = measure(|| step(black_box(&mut p), black_box(&t0)));
            black_box(out);
            pass.first.add(m);
        }
    }
    let mut p = cold;
    let both = Status::HARD_IRON_CONVERGED | Status::YAW_BIAS_CONVERGED;
    for tick in Flight::new(attitude) {
        let (out, m) = measure(|| step(black_box(&mut p), black_box(&tick)));
        let out = black_box(out);
        if m.counts > pass.whole.max {
            pass.whole_worst_us = tick.time_us;
        }
        pass.whole.add(m);
        if tick.time_us < WARM_US {
            continue;
        }
        pass.all.add(m);
        if tick.gnss.is_some() {
            pass.gnss.add(m);
        } else if tick.field_g.is_none() {
            pass.imu_only.add(m);
        } else {
            pass.typical.add(m);
            pass.with_heading += u64::from(out.heading_rad.is_ok());
            pass.converged += u64::from(out.status.contains(both));
        }
    }
    (pass, p.calibration())
}

fn print_row(name: &str, down: u64, euler: u64, target: &str, note: core::fmt::Arguments) {
    hprintln!(
        "{:<18}{:>8}{:>8}  {:<17}{}",
        name,
        down,
        euler,
        target,
        note
    );
}

#[cfg(not(feature = "breakdown"))]
fn run() {
    let (ovh, ovh_stack) = overhead();
    let (down, learned) = replay(flight::down);
    let (euler, _) = replay(flight::euler);
    // Started from the calibration the flight ends with: the same flight
    // with a restored calibration's test against the data on every eighth
    // solve.
    let restored = match CompassPipeline::with_calibration(config(), &learned) {
        Ok(p) => replay_from(p, flight::down).0,
        Err(e) => {
            hprintln!("calibration refused: {}", e);
            stop(debug::EXIT_FAILURE)
        }
    };

    let cfg = HeadingConfig::default();
    let mut heading = Stats::new();
    let mut tilt = Stats::new();
    let (mut sqrt, mut atan2) = (Stats::new(), Stats::new());
    // Rows with a compass sample: the others carry a zero field.
    for r in Flight::new(flight::euler)
        .rows()
        .filter(|r| r.flags & record::MAG != 0)
    {
        let (v, m) = measure(|| sqrt_of(black_box(r.mag_g.norm_squared())));
        black_box(v);
        sqrt.add(m);
        let (v, m) = measure(|| atan2_of(black_box(r.mag_g.y), black_box(r.mag_g.x)));
        black_box(v);
        atan2.add(m);
        let (t, m) = measure(|| tilt_of(black_box(r.roll), black_box(r.pitch)));
        tilt.add(m);
        if let Some(t) = t {
            let (h, m) = measure(|| heading_of(black_box(r.mag_g), black_box(&t), &cfg));
            black_box(h);
            heading.add(m);
        }
    }
    let mut fit_stats = Stats::new();
    if let Ok(mut fit) = MotorFit::<N>::new(MotorFitConfig::default()) {
        for s in flight::ramp() {
            let (ok, m) = measure(|| push(black_box(&mut fit), black_box(&s)));
            black_box(ok);
            fit_stats.add(m);
        }
    }

    hprintln!("single calls (instructions, mean over the flight; stack bytes):");
    let one = |name: &str, s: &Stats| {
        hprintln!(
            "  {:<28}{:>7}  min {:>5}  max {:>5}  stack {:>4}  calls {}",
            name,
            s.mean(ovh),
            s.min_insns(ovh),
            s.max_insns(ovh),
            s.stack.saturating_sub(ovh_stack),
            s.n
        );
    };
    let per_call = |s: &Stats| s.mean(ovh) / u64::from(SCALAR_REPS);
    hprintln!(
        "  math::sqrt {:>4}, math::atan2 {:>4} (per call, mean of {} in a loop, the loop's add and black_box included)",
        per_call(&sqrt),
        per_call(&atan2),
        SCALAR_REPS
    );
    let mut wmm = Stats::new();
    for (lat, lon) in [(47.4, 8.5), (-33.9, 151.2), (64.1, -21.9), (1.35, 103.8)] {
        let (f, m) = measure(|| earth_field_at(black_box(lat), black_box(lon)));
        black_box(f);
        wmm.add(m);
    }
    one("EarthField::at (WMM2025)", &wmm);
    one("Tilt::from_euler", &tilt);
    one("magnetic_heading", &heading);
    one("MotorFit::push (ground ramp)", &fit_stats);
    let (gy_integrate, gy_push, gy_part) = gnss_yaw_alone();
    one("GnssYawEstimator::integrate", &gy_integrate);
    one("GnssYawEstimator::push_gnss", &gy_push);
    one("GnssYawEstimator::advance", &gy_part);
    hprintln!(
        "  size_of::<MotorFit<6>>() = {} bytes; measuring overhead {} instructions, {} bytes (subtracted)",
        core::mem::size_of::<MotorFit<N>>(),
        ovh,
        ovh_stack
    );
    {
        use core::mem::size_of;
        use multirotor_compass::experts::hard_iron::{HardIronConfig, HardIronEstimator};
        use multirotor_compass::experts::yaw_bias::{YawBiasConfig, YawBiasEstimator};
        hprintln!(
            "  state parts (bytes): PipelineConfig {} (HardIronConfig {}, YawBiasConfig {}), MotorModel<6> {}, HardIronEstimator {}, YawBiasEstimator {}, GnssYawEstimator {}",
            size_of::<PipelineConfig>(),
            size_of::<HardIronConfig>(),
            size_of::<YawBiasConfig>(),
            size_of::<MotorModel<N>>(),
            size_of::<HardIronEstimator>(),
            size_of::<YawBiasEstimator>(),
            size_of::<GnssYawEstimator>()
        );
    }
    hprintln!("");
    let (d, e) = (&down, &euler);
    hprintln!(
        "{:<18}{:>8}{:>8}  {:<17}{}",
        "",
        "Down",
        "Euler",
        "target",
        ""
    );
    print_row(
        "imu-only tick",
        d.imu_only.mean(ovh),
        e.imu_only.mean(ovh),
        "<= 250",
        format_args!(
            "instructions, mean of {} ticks from t = 60 s with neither a compass nor a GNSS sample (Down {}..{})",
            d.imu_only.n,
            d.imu_only.min_insns(ovh),
            d.imu_only.max_insns(ovh)
        ),
    );
    print_row(
        "compass tick",
        d.typical.mean(ovh),
        e.typical.mean(ovh),
        "<= 1000",
        format_args!(
            "instructions, mean of {} ticks from t = 60 s with a compass sample, without GNSS (Down {}..{}); {} with a heading, {} converged",
            d.typical.n,
            d.typical.min_insns(ovh),
            d.typical.max_insns(ovh),
            d.with_heading,
            d.converged
        ),
    );
    print_row(
        "gnss tick",
        d.gnss.mean(ovh),
        e.gnss.mean(ovh),
        "<= 1300",
        format_args!(
            "instructions, mean of {} ticks from t = 60 s with a GNSS sample (Down {}..{})",
            d.gnss.n,
            d.gnss.min_insns(ovh),
            d.gnss.max_insns(ovh)
        ),
    );
    print_row(
        "worst tick",
        d.all.max_insns(ovh),
        e.all.max_insns(ovh),
        "<= 1.5x compass",
        format_args!("instructions, the most expensive tick from t = 60 s"),
    );
    print_row(
        "worst, whole flight",
        d.whole.max_insns(ovh),
        e.whole.max_insns(ovh),
        "<= 1.5x compass",
        format_args!(
            "instructions, the most expensive tick of the whole flight, start-up included (Down at t = {} ms)",
            d.whole_worst_us / 1000
        ),
    );
    print_row(
        "worst, no GNSS",
        d.imu_only.max_insns(ovh).max(d.typical.max_insns(ovh)),
        e.imu_only.max_insns(ovh).max(e.typical.max_insns(ovh)),
        "<= 1.5x compass",
        format_args!(
            "instructions, the most expensive tick from t = 60 s without a GNSS sample (1.5x compass = {})",
            d.typical.mean(ovh) * 3 / 2
        ),
    );
    print_row(
        "mean per tick",
        d.all.mean(ovh),
        e.all.mean(ovh),
        "",
        format_args!(
            "instructions, every tick from t = 60 s ({} ticks: IMU 400 Hz, compass 100 Hz, GNSS 5 Hz)",
            d.all.n
        ),
    );
    print_row(
        "worst, restored",
        restored.all.max_insns(ovh),
        restored.all.max_insns(ovh),
        "<= 1.5x compass",
        format_args!(
            "instructions, the most expensive tick from t = 60 s started from a saved calibration (the one the flight ends with; Down in both columns); mean per tick {}",
            restored.all.mean(ovh)
        ),
    );
    print_row(
        "first tick",
        d.first.mean(ovh),
        e.first.mean(ovh),
        "",
        format_args!("instructions, first step of a new pipeline (mean of {FIRST_REPS} copies)"),
    );
    let deepest = |p: &Pass| p.all.stack.max(p.first.stack);
    print_row(
        "stack",
        deepest(d).saturating_sub(ovh_stack) as u64,
        deepest(e).saturating_sub(ovh_stack) as u64,
        "<= 512",
        format_args!("bytes, deepest of every step of the flight (stack painting)"),
    );
    let state = core::mem::size_of::<CompassPipeline<N>>() as u64;
    print_row(
        "state",
        state,
        state,
        "<= 400",
        format_args!("bytes, size_of::<CompassPipeline<6>>()"),
    );
}

/// Marker functions for the exec-log method; each has its own number of
/// `nop`s so the linker cannot fold them into one.
#[cfg(feature = "breakdown")]
mod marks {
    macro_rules! mark {
        ($name:ident, $nops:literal) => {
            #[inline(never)]
            #[unsafe(no_mangle)]
            pub extern "C" fn $name() {
                for _ in 0..$nops {
                    cortex_m::asm::nop();
                }
            }
        };
    }
    mark!(mark_1, 1);
    mark!(mark_2, 2);
    mark!(mark_3, 3);
    mark!(mark_4, 4);
    mark!(mark_5, 5);
    mark!(mark_6, 6);
    mark!(mark_7, 7);
    mark!(mark_8, 8);
    mark!(mark_9, 9);
    mark!(mark_10, 10);
    mark!(mark_11, 11);
    mark!(mark_12, 12);
    mark!(mark_13, 13);
    mark!(mark_14, 14);
    mark!(mark_15, 15);
    mark!(mark_16, 16);
    mark!(mark_17, 17);
    mark!(mark_18, 18);
    mark!(mark_19, 19);
    mark!(mark_20, 20);
    mark!(mark_21, 21);
    mark!(mark_22, 22);
    mark!(mark_23, 23);
    mark!(mark_24, 24);
    mark!(mark_25, 25);
    mark!(mark_26, 26);
    mark!(mark_27, 27);
    mark!(mark_28, 28);
    mark!(mark_29, 29);
    mark!(mark_30, 30);
    mark!(mark_31, 31);
    mark!(mark_32, 32);
    mark!(mark_33, 33);
    mark!(mark_34, 34);
    mark!(mark_35, 35);
    mark!(mark_36, 36);
    mark!(mark_37, 37);
    mark!(mark_38, 38);
    mark!(mark_39, 39);
    mark!(mark_40, 40);
    mark!(mark_41, 41);
    mark!(mark_42, 42);
    mark!(mark_43, 43);
    mark!(mark_44, 44);
    mark!(mark_45, 45);
    mark!(mark_46, 46);
    mark!(mark_47, 47);
    mark!(mark_48, 48);
    mark!(mark_49, 49);
    mark!(mark_50, 50);
    mark!(mark_51, 51);
    mark!(mark_52, 52);
    mark!(mark_53, 53);
    mark!(mark_54, 54);
}

/// Ticks after a block's tick that are bracketed: those that carry its
/// solve ([`multirotor_compass::experts::hard_iron::HardIronEstimator::advance`]).
#[cfg(feature = "breakdown")]
const AFTER_BLOCK: u8 = 20;

#[cfg(feature = "breakdown")]
type Marks = (extern "C" fn(), extern "C" fn());

#[cfg(feature = "breakdown")]
const AFTER_BLOCK_MARKS: [Marks; AFTER_BLOCK as usize] = [
    (marks::mark_13, marks::mark_14),
    (marks::mark_15, marks::mark_16),
    (marks::mark_17, marks::mark_18),
    (marks::mark_19, marks::mark_20),
    (marks::mark_21, marks::mark_22),
    (marks::mark_23, marks::mark_24),
    (marks::mark_25, marks::mark_26),
    (marks::mark_27, marks::mark_28),
    (marks::mark_29, marks::mark_30),
    (marks::mark_31, marks::mark_32),
    (marks::mark_33, marks::mark_34),
    (marks::mark_35, marks::mark_36),
    (marks::mark_37, marks::mark_38),
    (marks::mark_39, marks::mark_40),
    (marks::mark_41, marks::mark_42),
    (marks::mark_43, marks::mark_44),
    (marks::mark_45, marks::mark_46),
    (marks::mark_47, marks::mark_48),
    (marks::mark_49, marks::mark_50),
    (marks::mark_51, marks::mark_52),
];

/// Steps the flight (Down attitude) and brackets with markers: the first
/// tick (1 -> 2), the first typical tick from t = 60 s (3 -> 4: no GNSS, no
/// hard-iron step), the first
/// GNSS tick from then (5 -> 6), the same two ticks again with Euler
/// attitude on a copy of the pipeline (7 -> 8, 9 -> 10), the first tick
/// from then with a hard-iron block step (11 -> 12) and the twenty after
/// it, which carry the block's solve (13 -> 14 to 51 -> 52), and the tick
/// after the GNSS tick, which votes on its sample (53 -> 54).
#[cfg(feature = "breakdown")]
fn run() {
    let Ok(mut p) = CompassPipeline::new(config(), model()) else {
        return;
    };
    let mut euler = Flight::new(flight::euler);
    let (mut first, mut typical, mut gnss, mut block) = (true, false, false, false);
    let mut after_block = 0u8;
    // The tick after the GNSS tick, which votes on its sample.
    let mut after_gnss = false;
    for tick in Flight::new(flight::down) {
        let as_euler = euler.next();
        let warm = tick.time_us >= WARM_US;
        // Typical: no GNSS sample and no hard-iron step (19 ticks in 20 at
        // 200 Hz; the step runs once per averaged block), checked on a copy.
        let pick_typical = warm
            && !typical
            && !after_gnss
            && tick.gnss.is_none()
            && !step(&mut p.clone(), &tick)
                .status
                .contains(multirotor_compass::Status::HARD_IRON_LEARNED);
        let pick_gnss = warm && !gnss && tick.gnss.is_some();
        let pick_block = warm
            && !block
            && !after_gnss
            && !pick_typical
            && !pick_gnss
            && step(&mut p.clone(), &tick)
                .status
                .contains(multirotor_compass::Status::HARD_IRON_LEARNED);
        if (pick_typical || pick_gnss)
            && let Some(te) = as_euler
        {
            let mut q = p.clone();
            let (a, b): (extern "C" fn(), extern "C" fn()) = if pick_typical {
                (marks::mark_7, marks::mark_8)
            } else {
                (marks::mark_9, marks::mark_10)
            };
            a();
            black_box(step(black_box(&mut q), black_box(&te)));
            b();
        }
        let (a, b): (extern "C" fn(), extern "C" fn()) = if first {
            (marks::mark_1, marks::mark_2)
        } else if pick_typical {
            (marks::mark_3, marks::mark_4)
        } else if after_gnss {
            (marks::mark_53, marks::mark_54)
        } else if pick_gnss {
            (marks::mark_5, marks::mark_6)
        } else if pick_block {
            (marks::mark_11, marks::mark_12)
        } else if (1..=AFTER_BLOCK).contains(&after_block) {
            AFTER_BLOCK_MARKS[usize::from(after_block - 1)]
        } else {
            black_box(step(black_box(&mut p), black_box(&tick)));
            continue;
        };
        a();
        black_box(step(black_box(&mut p), black_box(&tick)));
        b();
        first = false;
        typical |= pick_typical;
        after_gnss = pick_gnss;
        gnss |= pick_gnss;
        after_block = match (pick_block, after_block) {
            (true, _) => 1,
            (false, 0) => 0,
            (false, n) => n.saturating_add(1),
        };
        block |= pick_block;
        if typical && gnss && block && after_block > AFTER_BLOCK {
            break;
        }
    }
}

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        stop(debug::EXIT_FAILURE)
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    run();
    stop(debug::EXIT_SUCCESS)
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("panic: {}", info);
    stop(debug::EXIT_FAILURE)
}

/// Ends the QEMU run with `code` as its exit status.
fn stop(code: debug::ExitStatus) -> ! {
    debug::exit(code);
    loop {
        cortex_m::asm::wfi();
    }
}
