//! The pipeline's life cycle in firmware: idle (all zeros, for a `static`),
//! started in place, reset in place.

use multirotor_compass::{Attitude, CompassPipeline, MotorModel, PipelineConfig, Tick, Vec3};
use multirotor_compass::{NoHeading, TickError};

const N: usize = 4;

/// A 400 Hz tick turning at 0.5 rad/s, with a compass sample on every 4th.
fn tick(i: u64) -> Tick<N> {
    let yaw = 0.5 * i as f32 / 400.0;
    let (s, c) = (libm::sinf(yaw), libm::cosf(yaw));
    // The Earth's field (0.2 north, 0.45 down) seen from the body, plus 0.1 G of hard iron.
    let field = Vec3::new(0.2 * c + 0.1, -0.2 * s, 0.45);
    let t = Tick::new(
        1_000 + i * 2_500,
        Attitude::Down(Vec3::new(0.0, 0.0, 1.0)),
        [0.5; N],
    )
    .with_gyro(Vec3::new(0.0, 0.0, 0.5));
    if i.is_multiple_of(4) {
        t.with_field(field)
    } else {
        t
    }
}

fn run(
    p: &mut CompassPipeline<N>,
    ticks: core::ops::Range<u64>,
) -> Vec<multirotor_compass::Output> {
    ticks.map(|i| p.step(&tick(i))).collect()
}

#[test]
fn an_idle_pipeline_rejects_every_tick_until_started() {
    let mut p = CompassPipeline::<N>::idle();
    assert!(!p.is_started());
    for out in run(&mut p, 0..8) {
        assert_eq!(
            out.heading_rad,
            Err(NoHeading::Rejected(TickError::NotStarted))
        );
    }
    // `reset` leaves an idle pipeline idle.
    p.reset();
    assert!(!p.is_started());
    p.init(PipelineConfig::DEFAULT, MotorModel::zero()).unwrap();
    assert!(p.is_started());
    assert!(run(&mut p, 8..16).iter().all(|o| o.heading_rad.is_ok()));
}

#[test]
fn started_in_place_is_the_same_as_built() {
    let mut built = CompassPipeline::<N>::new(PipelineConfig::DEFAULT, MotorModel::zero()).unwrap();
    let mut in_place = CompassPipeline::<N>::idle();
    in_place
        .init(PipelineConfig::DEFAULT, MotorModel::zero())
        .unwrap();
    assert_eq!(run(&mut built, 0..4_000), run(&mut in_place, 0..4_000));
    // Warm, from what was learned.
    let cal = built.calibration();
    let mut warm = CompassPipeline::<N>::with_calibration(PipelineConfig::DEFAULT, &cal).unwrap();
    in_place
        .init_with_calibration(PipelineConfig::DEFAULT, &cal)
        .unwrap();
    assert_eq!(run(&mut warm, 0..400), run(&mut in_place, 0..400));
}

#[test]
fn reset_is_a_cold_start_with_the_same_config() {
    let config = PipelineConfig {
        declination_rad: Some(0.1),
        ..PipelineConfig::DEFAULT
    };
    let mut p = CompassPipeline::<N>::new(config, MotorModel::zero()).unwrap();
    let first = run(&mut p, 0..4_000);
    assert_ne!(p.calibration().hard_iron_g, Vec3::ZERO, "learned something");
    p.reset();
    assert_eq!(p.config(), config);
    assert_eq!(p.diagnostics().ticks_accepted, 0);
    // The time base is forgotten too: the same ticks again give the same outputs.
    assert_eq!(run(&mut p, 0..4_000), first);
}

#[test]
fn a_bad_config_leaves_the_pipeline_idle() {
    let mut p = CompassPipeline::<N>::new(PipelineConfig::DEFAULT, MotorModel::zero()).unwrap();
    let bad = PipelineConfig {
        max_dt_s: -1.0,
        ..PipelineConfig::DEFAULT
    };
    assert!(p.init(bad, MotorModel::zero()).is_err());
    assert!(!p.is_started());
    assert_eq!(
        p.step(&tick(0)).heading_rad,
        Err(NoHeading::Rejected(TickError::NotStarted))
    );
}

/// `CALIBRATION_WORTH_SAVING`: not before the hard iron has converged, then
/// set on a cold start; cleared by `mark_saved` while the calibration stays
/// where it was saved; not set by restoring what was saved; set again once a
/// restored calibration is far from what the flight finds.
#[test]
fn the_calibration_is_worth_saving_once_converged_and_moved() {
    use multirotor_compass::Status;
    let worth =
        |o: &multirotor_compass::Output| o.status.contains(Status::CALIBRATION_WORTH_SAVING);
    let converged = |o: &multirotor_compass::Output| o.status.contains(Status::HARD_IRON_CONVERGED);
    let mut p = CompassPipeline::<N>::new(PipelineConfig::DEFAULT, MotorModel::zero()).unwrap();
    let outs = run(&mut p, 0..40_000);
    let first = outs
        .iter()
        .position(worth)
        .expect("worth saving at some point");
    assert!(outs[..first].iter().all(|o| !worth(o)));
    assert!(
        converged(&outs[first]),
        "not before the hard iron converged"
    );
    assert!(outs[first..].iter().all(worth), "held until saved");

    p.mark_saved();
    let saved = p.calibration();
    let outs = run(&mut p, 40_000..48_000);
    assert!(
        outs.iter().all(|o| !worth(o)),
        "the converged estimate stays put"
    );

    // What was saved, restored: nothing new to save.
    let mut restored =
        CompassPipeline::<N>::with_calibration(PipelineConfig::DEFAULT, &saved).unwrap();
    assert!(run(&mut restored, 0..20_000).iter().all(|o| !worth(o)));

    // A restored hard iron 0.05 G off (10 % of the field): once the flight
    // has converged on the right one, the calibration is worth saving.
    let off = multirotor_compass::Calibration {
        hard_iron_g: saved.hard_iron_g + Vec3::new(0.05, 0.0, 0.0),
        ..saved
    };
    let mut moved = CompassPipeline::<N>::with_calibration(PipelineConfig::DEFAULT, &off).unwrap();
    let outs = run(&mut moved, 0..80_000);
    assert!(!worth(&outs[0]));
    assert!(
        worth(outs.last().unwrap()),
        "{:?}",
        moved.calibration().hard_iron_g
    );
}
