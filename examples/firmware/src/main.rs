//! A flight-controller skeleton that owns the compass.
//!
//! What firmware does with `multirotor-compass`, and nothing else:
//!
//! - **Boot**: read the calibration sector and decode it with
//!   [`persist::from_bytes`]. A good blob starts the pipeline warm, in place
//!   ([`CompassPipeline::init_with_calibration`]). No blob (or a corrupt one: the
//!   decoder checks length, magic, version, motor count and CRC, then every
//!   value) means the vehicle has no motor model yet: run the ground ramp.
//! - **Ground ramp** (paper Fig. 2; props off or vehicle tied down): the firmware
//!   ramps each motor alone from stopped to full and back while
//!   [`MotorFit::push`] accumulates every tick; [`MotorFit::solve`] gives the
//!   model, which is saved at once and starts the pipeline
//!   ([`CompassPipeline::init`]).
//! - **Every IMU tick** (the SysTick exception, 200 Hz): build a [`Tick`] from the
//!   drivers, [`CompassPipeline::step`], hand the heading to navigation. The
//!   compass and GNSS drivers run at their own rates (their own interrupts)
//!   and leave their latest sample for the tick to take: a sample goes into
//!   one tick only, with its age, and the ticks between carry none.
//! - **Background loop**: when the status says
//!   [`Status::CALIBRATION_WORTH_SAVING`] (the hard iron has converged and the
//!   calibration moved since it was last saved or restored), take
//!   [`CompassPipeline::calibration`] and [`CompassPipeline::mark_saved`] (in
//!   a critical section), encode it with [`persist::to_bytes`] and write the
//!   sector (flash writes stall the bus, so never in the interrupt).
//!
//! The estimator state lives in `static`s behind [`cortex_m::interrupt::Mutex`]
//! and [`RefCell`]: no `static mut`, and the library itself has no `unsafe`.
//! The compass is one, with no `Option` around it: it starts
//! [`CompassPipeline::idle`], every byte zero, so it lands in `.bss` (nothing
//! copied from flash at boot) and is started in place.
//! Every borrow is a `try_borrow_mut` (a critical section cannot nest a second
//! borrow, but the plain `borrow_mut` would still link a panic path).
//!
//! The `board` module stands in for the drivers. Its readings go through
//! [`core::hint::black_box`] so that the compiler knows nothing about them:
//! with `--features prove-no-panic` the panic handler calls a function that
//! does not exist, and the link succeeds only if no input can reach a panic in
//! `step`, `MotorFit::push`/`solve` or `from_bytes`/`to_bytes`.

#![no_std]
#![no_main]

#[cfg(all(feature = "prove-no-panic", feature = "qemu"))]
compile_error!(
    "`qemu` formats text, which has panic paths of its own: build `prove-no-panic` without it"
);

use core::cell::{Cell, RefCell};

use cortex_m::interrupt::{self, CriticalSection, Mutex};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use multirotor_compass::persist;
use multirotor_compass::{
    CompassPipeline, MotorFit, MotorModel, Output, PipelineConfig, Status, Tick,
};

/// Motors of this airframe (a hexacopter).
const N: usize = 6;
/// Length of the calibration blob, bytes.
const BLOB_LEN: usize = persist::blob_len(N);
/// IMU (and compass) rate, Hz.
const IMU_RATE_HZ: u32 = 200;
/// Core clock, Hz (25 MHz on the QEMU mps2 boards this example runs on).
const CORE_CLOCK_HZ: u32 = 25_000_000;
/// Tick interval, µs.
const TICK_US: u64 = 1_000_000 / IMU_RATE_HZ as u64;

/// The compass: idle (all zeros, in `.bss`) until `boot` or the ground ramp
/// starts it in place.
static COMPASS: Mutex<RefCell<CompassPipeline<N>>> =
    Mutex::new(RefCell::new(CompassPipeline::idle()));
/// The ground ramp, while it runs.
static GROUND_RAMP: Mutex<RefCell<Option<GroundRamp>>> = Mutex::new(RefCell::new(None));
/// The latest compass output, for navigation and telemetry.
static LATEST: Mutex<Cell<Option<Output>>> = Mutex::new(Cell::new(None));
/// The background loop is to write the compass's calibration.
static SAVE_REQUESTED: Mutex<Cell<bool>> = Mutex::new(Cell::new(false));
/// The board's microsecond clock (a free-running timer on real hardware).
static NOW_US: Mutex<Cell<u64>> = Mutex::new(Cell::new(0));

/// What firmware configures: the site's declination from its parameter store.
fn pipeline_config() -> PipelineConfig {
    PipelineConfig {
        declination_rad: Some(board::declination_rad()),
        ..PipelineConfig::default()
    }
}

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        // Only reachable if something took the peripherals before `main`.
        loop {
            cortex_m::asm::wfi();
        }
    };
    interrupt::free(boot);
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(CORE_CLOCK_HZ / IMU_RATE_HZ - 1);
    cp.SYST.clear_current();
    cp.SYST.enable_interrupt();
    cp.SYST.enable_counter();
    loop {
        cortex_m::asm::wfi();
        background();
    }
}

/// Restores the calibration, or starts the ground ramp when there is none.
fn boot(cs: &CriticalSection) {
    let mut blob = [0u8; BLOB_LEN];
    board::read_calibration_sector(&mut blob);
    let Ok(mut compass) = COMPASS.borrow(cs).try_borrow_mut() else {
        return;
    };
    let restored = match persist::from_bytes::<N>(&blob) {
        // In place: no second pipeline on the stack.
        Ok(cal) => compass
            .init_with_calibration(pipeline_config(), &cal)
            .is_ok(),
        Err(_why) => {
            demo::say_no_calibration();
            false
        }
    };
    drop(compass);
    if restored {
        demo::say_restored();
    } else if let Ok(mut slot) = GROUND_RAMP.borrow(cs).try_borrow_mut() {
        // A config out of range would be a firmware bug: no fit, no compass.
        *slot = MotorFit::new(board::motor_fit_config())
            .ok()
            .map(|fit| GroundRamp {
                fit,
                start_us: NOW_US.borrow(cs).get(),
            });
    }
}

#[exception]
fn SysTick() {
    interrupt::free(|cs| {
        let now = NOW_US.borrow(cs).get().saturating_add(TICK_US);
        NOW_US.borrow(cs).set(now);
        if !ground_ramp_tick(cs, now) {
            compass_tick(cs, now);
        }
    });
}

/// One tick of the running compass.
fn compass_tick(cs: &CriticalSection, time_us: u64) {
    let Ok(mut compass) = COMPASS.borrow(cs).try_borrow_mut() else {
        return;
    };
    if !compass.is_started() {
        return;
    }
    // Every IMU tick: the required inputs, and whatever the slower sensors'
    // drivers have handed in since the last tick (each sample once).
    let tick = Tick {
        field_g: board::take_magnetometer_g(),
        field_age_us: board::magnetometer_age_us(),
        supply_v: board::supply_v(),
        gnss: board::take_gnss_velocity(),
        forward_only: board::pilot_forward_only(),
        gyro_rad_s: board::gyro_rad_s(),
        accel_m_s2: board::accel_m_s2(),
        ..Tick::new(time_us, board::attitude(), board::motor_commands())
    };
    let out = compass.step(&tick);
    // `out.heading_rad` is `Err` when there is no trustworthy heading: navigation
    // then coasts on the gyro instead of fusing it.
    board::to_navigation(out.heading_rad.ok(), out.status);
    LATEST.borrow(cs).set(Some(out));
    if out.status.contains(Status::CALIBRATION_WORTH_SAVING) {
        // On a real vehicle, also wait for disarm: flash erase stalls the bus.
        SAVE_REQUESTED.borrow(cs).set(true);
    }
}

/// The ground ramp in progress.
struct GroundRamp {
    fit: MotorFit<N>,
    start_us: u64,
}

/// One tick of the ground ramp; `false` when no ramp is running.
fn ground_ramp_tick(cs: &CriticalSection, time_us: u64) -> bool {
    let Ok(mut slot) = GROUND_RAMP.borrow(cs).try_borrow_mut() else {
        return false;
    };
    let Some(ramp) = slot.as_mut() else {
        return false;
    };
    let elapsed_us = time_us.saturating_sub(ramp.start_us);
    let Some(commands) = ramp_schedule::commands::<N>(elapsed_us) else {
        board::set_motor_commands(&[0.0; N]);
        let model = match ramp.fit.solve() {
            Ok(report) => {
                demo::say_fitted();
                report.model
            }
            // Refuse to fly on a bad ramp in real firmware; here the compass
            // runs without a motor model (headings then degrade with throttle).
            Err(_why) => MotorModel::zero(),
        };
        *slot = None;
        if let Ok(mut compass) = COMPASS.borrow(cs).try_borrow_mut()
            && compass.init(pipeline_config(), model).is_ok()
        {
            // Keep the model even if the vehicle never flies long enough to converge.
            SAVE_REQUESTED.borrow(cs).set(true);
        }
        return true;
    };
    board::set_motor_commands(&commands);
    // The command lags the current a little; the fit skips the settling ticks.
    let _use = ramp.fit.push(
        time_us,
        board::magnetometer_g(),
        &commands,
        board::supply_v(),
    );
    true
}

/// Writes a queued calibration, outside any interrupt.
fn background() {
    let cal = interrupt::free(|cs| {
        let requested = SAVE_REQUESTED.borrow(cs).replace(false);
        let mut compass = COMPASS.borrow(cs).try_borrow_mut().ok()?;
        requested.then(|| {
            // Taken for writing: the status asks again only once it moves.
            compass.mark_saved();
            compass.calibration()
        })
    });
    let Some(cal) = cal else {
        demo::maybe_finish();
        return;
    };
    let mut blob = [0u8; BLOB_LEN];
    if let Ok(len) = persist::to_bytes(&cal, &mut blob) {
        board::write_calibration_sector(blob.get(..len).unwrap_or(&blob));
        demo::say_saved();
    }
}

/// The ground ramp schedule: all motors stopped, then each motor alone ramped
/// from stopped to full and back, then all stopped again.
mod ramp_schedule {
    /// Motors-off baselines at both ends, µs.
    const BASELINE_US: u64 = 5_000_000;
    /// Off time before each motor, µs (lets the previous motor spin down).
    const GAP_US: u64 = 3_000_000;
    /// Stopped to full (and full to stopped), µs: slow, so the current follows.
    const RAMP_US: u64 = 8_000_000;
    /// Held at full, µs.
    const HOLD_US: u64 = 1_000_000;
    const PER_MOTOR_US: u64 = GAP_US + 2 * RAMP_US + HOLD_US;

    /// The commands `elapsed_us` into the ramp; `None` once it is over.
    pub fn commands<const N: usize>(elapsed_us: u64) -> Option<[f32; N]> {
        let mut out = [0.0f32; N];
        let Some(t) = elapsed_us.checked_sub(BASELINE_US) else {
            return Some(out);
        };
        let motor = usize::try_from(t / PER_MOTOR_US).unwrap_or(usize::MAX);
        let Some(u) = out.get_mut(motor) else {
            let end = BASELINE_US + PER_MOTOR_US * N as u64;
            return (elapsed_us < end + BASELINE_US).then_some(out);
        };
        let s = t % PER_MOTOR_US;
        let frac = |us: u64| us as f32 / RAMP_US as f32;
        *u = if s < GAP_US {
            0.0
        } else if s < GAP_US + RAMP_US {
            frac(s - GAP_US)
        } else if s < GAP_US + RAMP_US + HOLD_US {
            1.0
        } else {
            1.0 - frac(s - GAP_US - RAMP_US - HOLD_US)
        };
        Some(out)
    }
}

/// Stand-ins for the board's drivers. Each reading passes through
/// `black_box`, so nothing about it is known at compile time.
mod board {
    use core::cell::RefCell;
    use core::hint::black_box;

    use cortex_m::interrupt::{self, Mutex};
    use multirotor_compass::GnssVelocity;
    use multirotor_compass::experts::motor_fit::MotorFitConfig;
    use multirotor_compass::{Attitude, Vec3};

    use super::{BLOB_LEN, N};

    /// The calibration sector (flash on a real board; erased, all ones, at first).
    static SECTOR: Mutex<RefCell<[u8; BLOB_LEN]>> = Mutex::new(RefCell::new([0xFF; BLOB_LEN]));

    /// Declination of the flying site, rad (from the parameter store or a
    /// world magnetic model lookup at the GNSS fix).
    pub fn declination_rad() -> f32 {
        black_box(0.05)
    }

    /// Settings of the ground ramp fit.
    pub fn motor_fit_config() -> MotorFitConfig {
        black_box(MotorFitConfig::default())
    }

    /// Magnetometer, body FRD, gauss (after the driver's axis mapping and scale).
    pub fn magnetometer_g() -> Vec3 {
        black_box(Vec3::new(0.21, 0.02, 0.43))
    }

    /// Tilt from the AHRS. A quaternion or a down vector costs no trigonometry.
    pub fn attitude() -> Attitude {
        black_box(Attitude::Quaternion([1.0, 0.0, 0.0, 0.0]))
    }

    /// The mixer's latest normalised motor commands.
    pub fn motor_commands() -> [f32; N] {
        black_box([0.45; N])
    }

    /// Drives the ESCs (the ground ramp only).
    pub fn set_motor_commands(commands: &[f32; N]) {
        black_box(commands);
    }

    /// Battery voltage, V, if the board measures it.
    pub fn supply_v() -> Option<f32> {
        black_box(Some(16.2))
    }

    /// The compass sample the magnetometer driver (its data-ready interrupt
    /// or DMA completion, 10-400 Hz) has stored since the last IMU tick,
    /// taken so that the pipeline sees it once; `None` on most ticks.
    pub fn take_magnetometer_g() -> Option<Vec3> {
        black_box(Some(magnetometer_g()))
    }

    /// How long before now that sample was measured, µs: the driver's
    /// conversion time plus the bus transfer (0 when unknown).
    pub fn magnetometer_age_us() -> u32 {
        black_box(2_000)
    }

    /// The GNSS velocity the receiver's driver has parsed since the last IMU
    /// tick, taken once; `None` on most ticks.
    pub fn take_gnss_velocity() -> Option<GnssVelocity> {
        black_box(None)
    }

    /// Whether the pilot commands forward/backward velocity alone.
    pub fn pilot_forward_only() -> Option<bool> {
        black_box(Some(false))
    }

    /// Gyro, body FRD, rad/s.
    pub fn gyro_rad_s() -> Option<Vec3> {
        black_box(Some(Vec3::ZERO))
    }

    /// Accelerometer (specific force), body FRD, m/s^2.
    pub fn accel_m_s2() -> Option<Vec3> {
        black_box(Some(Vec3::new(0.0, 0.0, -9.81)))
    }

    /// Hands the heading (`None`: no trustworthy heading) and flags to navigation.
    pub fn to_navigation(heading_rad: Option<f32>, status: multirotor_compass::Status) {
        black_box((heading_rad, status));
    }

    /// Reads the calibration sector.
    pub fn read_calibration_sector(out: &mut [u8; BLOB_LEN]) {
        interrupt::free(|cs| {
            if let Ok(s) = SECTOR.borrow(cs).try_borrow() {
                out.copy_from_slice(&*s);
            }
        });
        black_box(out);
    }

    /// Erases and writes the calibration sector.
    pub fn write_calibration_sector(blob: &[u8]) {
        interrupt::free(|cs| {
            if let Ok(mut s) = SECTOR.borrow(cs).try_borrow_mut() {
                for (d, b) in s.iter_mut().zip(blob) {
                    *d = *b;
                }
            }
        });
    }
}

/// What the `qemu` feature prints; nothing at all in a real build.
#[cfg(feature = "qemu")]
mod demo {
    use core::cell::Cell;

    use cortex_m::interrupt::{self, Mutex};
    use cortex_m_semihosting::{debug, hprintln};

    /// Flight ticks to run after the ramp before the demonstration restarts.
    const FLIGHT_TICKS: u32 = 2_000;
    static STAGE: Mutex<Cell<u8>> = Mutex::new(Cell::new(0));

    pub fn say_no_calibration() {
        hprintln!("boot: no valid calibration blob, starting the ground ramp");
    }
    pub fn say_restored() {
        hprintln!("boot: calibration restored, compass running");
    }
    pub fn say_fitted() {
        hprintln!("ground ramp: motor model fitted");
    }
    pub fn say_saved() {
        hprintln!("calibration saved ({} bytes)", super::BLOB_LEN);
    }

    /// After the ramp and a short flight, restart once (the blob must now
    /// restore), then stop QEMU.
    pub fn maybe_finish() {
        let (accepted, stage) = interrupt::free(|cs| {
            let accepted = super::COMPASS
                .borrow(cs)
                .try_borrow()
                .ok()
                .filter(|c| c.is_started())
                .map(|c| c.diagnostics().ticks_accepted);
            (accepted, STAGE.borrow(cs).get())
        });
        let Some(accepted) = accepted else { return };
        if accepted < FLIGHT_TICKS {
            return;
        }
        let out = interrupt::free(|cs| super::LATEST.borrow(cs).get());
        if let Some(out) = out {
            hprintln!(
                "after {} ticks: heading {:?}, status {:#06x}",
                accepted,
                out.heading_rad,
                out.status.bits()
            );
        }
        if stage == 0 {
            interrupt::free(|cs| STAGE.borrow(cs).set(1));
            hprintln!("restart");
            interrupt::free(super::boot);
        } else {
            debug::exit(debug::EXIT_SUCCESS);
        }
    }
}

#[cfg(not(feature = "qemu"))]
mod demo {
    pub fn say_no_calibration() {}
    pub fn say_restored() {}
    pub fn say_fitted() {}
    pub fn say_saved() {}
    pub fn maybe_finish() {}
}

#[cfg(feature = "prove-no-panic")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    unsafe extern "C" {
        /// Defined nowhere: referencing it fails the link, and it is referenced
        /// only if the optimiser could not remove every path to a panic.
        safe fn a_panic_is_reachable_from_the_compass() -> !;
    }
    a_panic_is_reachable_from_the_compass()
}

#[cfg(all(not(feature = "prove-no-panic"), feature = "qemu"))]
#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    cortex_m_semihosting::hprintln!("panic: {}", info);
    cortex_m_semihosting::debug::exit(cortex_m_semihosting::debug::EXIT_FAILURE);
    loop {}
}

#[cfg(all(not(feature = "prove-no-panic"), not(feature = "qemu")))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    // A real firmware would log the fault and reset into a safe state.
    cortex_m::peripheral::SCB::sys_reset()
}
