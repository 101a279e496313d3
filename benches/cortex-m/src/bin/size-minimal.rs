//! The smallest firmware that uses the compass as a flight controller does:
//! restore the calibration from a flash page (`persist::from_bytes`, then
//! `CompassPipeline::with_calibration`, or `new` when there is none), `step`
//! on every IMU tick, and save (`calibration`, `persist::to_bytes`,
//! `mark_saved`) when the status says it is worth it. The attitude is the
//! down vector; every input goes through `black_box`, so every branch of
//! `step` is linked. No semihosting and no formatting: `.text` is the
//! compass, cortex-m-rt's start-up and this loop. With `--features
//! earth-field` the World Magnetic Model is evaluated (`EarthField::at`)
//! and handed in (`CompassPipeline::set_earth_field`) too.
//!
//! Built, not run: `run.sh --size` prints its `.text` and largest symbols.

#![no_std]
#![no_main]

use core::hint::black_box;

use cortex_m_rt::entry;
use multirotor_compass::persist;
use multirotor_compass::{
    Attitude, CompassPipeline, GnssVelocity, MotorModel, PipelineConfig, Status, Tick, Vec3,
};

const N: usize = 6;

/// A tick with every input: `black_box` hides its values from the compiler.
const TICK: Tick<N> = Tick::new(0, Attitude::Down(Vec3::new(0.0, 0.0, 1.0)), [0.5; N])
    .with_field(Vec3::new(0.2, 0.0, 0.4))
    .with_gnss(GnssVelocity::new(1.0, 0.0))
    .with_gyro(Vec3::new(0.0, 0.0, 0.0))
    .with_accel(Vec3::new(0.0, 0.0, -9.81))
    .with_supply_v(16.0)
    .with_forward_only(false);

#[entry]
fn main() -> ! {
    // The calibration sector, as the flash driver would read it.
    let mut page = [0u8; 256];
    black_box(&mut page);
    let config = black_box(PipelineConfig::default());
    let started = match persist::from_bytes::<N>(&page) {
        Ok(cal) => CompassPipeline::with_calibration(config, &cal),
        Err(_) => CompassPipeline::new(config, black_box(MotorModel::default())),
    };
    let Ok(mut compass) = started else { idle() };
    loop {
        #[cfg(feature = "earth-field")]
        if black_box(false) {
            use multirotor_compass::{CalendarDate, EarthField, GeoPosition};
            let position = GeoPosition {
                latitude_deg: black_box(47.0),
                longitude_deg: black_box(8.0),
                altitude_m: black_box(500.0),
            };
            let date = CalendarDate {
                year: black_box(2026),
                month: black_box(6),
                day: black_box(1),
            };
            let field = EarthField::at(position, date);
            compass.set_earth_field(field.as_ref().ok());
        }
        let mut tick = black_box(TICK);
        tick.attitude = Attitude::Down(black_box(Vec3::new(0.0, 0.0, 1.0)));
        let out = compass.step(&tick);
        black_box(out.heading_rad.ok());
        if out.status.contains(Status::CALIBRATION_WORTH_SAVING) {
            if persist::to_bytes(&compass.calibration(), &mut page).is_ok() {
                black_box(&page);
            }
            compass.mark_saved();
        }
    }
}

fn idle() -> ! {
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    idle()
}
