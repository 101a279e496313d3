//! Measures the code the pipeline adds to a firmware: `run.sh` builds this
//! twice, as it is and with `--features baseline` (the same program without
//! the pipeline), and the difference of the two `.text` sizes is what
//! `CompassPipeline::new` and `step`, with everything they call, cost in flash.
//! Both builds decode and touch the same ticks (attitude as the down vector,
//! the cost table's first column), so the harness cancels out.

#![no_std]
#![no_main]

#[path = "../flight.rs"]
#[allow(dead_code)]
mod flight;
#[path = "../record.rs"]
#[allow(dead_code)]
mod record;

use core::hint::black_box;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};

use flight::Flight;

#[entry]
fn main() -> ! {
    let mut seen = 0u32;
    #[cfg(not(feature = "baseline"))]
    {
        use multirotor_compass::experts::motor::MotorModel;
        use multirotor_compass::{CompassPipeline, PipelineConfig};
        let config = PipelineConfig {
            declination_rad: Some(flight::DECLINATION_RAD),
            ..PipelineConfig::default()
        };
        let model = MotorModel {
            coeffs: flight::MOTOR_COEFFS,
            reference_voltage_v: flight::MOTOR_REFERENCE_V,
        };
        if let Ok(mut p) = CompassPipeline::new(black_box(config), black_box(model)) {
            for tick in Flight::new(flight::down) {
                seen += u32::from(p.step(&tick).heading_rad.is_ok());
            }
        }
    }
    #[cfg(feature = "baseline")]
    for tick in Flight::new(flight::down) {
        seen += u32::from(black_box(&tick).time_us & 1 == 0);
    }
    hprintln!("{}", seen);
    stop(debug::EXIT_SUCCESS)
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    stop(debug::EXIT_FAILURE)
}

/// Ends the QEMU run with `code` as its exit status.
fn stop(code: debug::ExitStatus) -> ! {
    debug::exit(code);
    loop {
        cortex_m::asm::wfi();
    }
}
