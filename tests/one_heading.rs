//! Take-off, then hover at one heading with a few degrees of yaw wiggle: the
//! start of many real flights, and one that told a recorded flight's learner
//! nothing about its lateral offset while it moved it by half the field.
//!
//! The simulated vehicles here ([`Scenario::take_off_one_heading`]) carry little hard iron (5 % of |B|, a compass
//! on a mast), an unmodelled motor field that follows the throttle (no
//! ground ramp), and a compass whose gain is 0.7-1.3 of the true strength
//! (the same on all axes, and up to 10 % apart per axis), at a site with the
//! standard scenario's heading bias: so the raw compass
//! is off by what no offset explains, and a learner that takes the take-off's
//! field change for an offset is what does the harm. The properties, on
//! every vehicle: in no 2 s stretch of the take-off and the hover is the
//! heading more than 2 deg worse than the raw compass's, and the in-flight
//! hard-iron correction turns it by at most 1 deg (measured: 0-0.41 deg).

use multirotor_compass::host::evaluate::{FlightRecord, fly_with};
use multirotor_compass::host::sim::Scenario;
use multirotor_compass::{Calibration, PipelineConfig};

const N: usize = 6;
const WINDOW_S: f64 = 2.0;

/// The flight with no calibration at all, default gains.
fn fly_cold(s: &Scenario) -> FlightRecord<N> {
    fly_with(
        s,
        &Calibration::empty(),
        PipelineConfig::default(),
        |_, _| {},
    )
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// The largest (pipeline RMS - raw RMS) over consecutive 2 s windows, deg.
fn worst_excess(rec: &FlightRecord<N>) -> (f64, f64) {
    let mut worst = (f64::NEG_INFINITY, 0.0);
    let mut t0 = 0.0;
    while t0 + WINDOW_S <= rec.duration_s {
        let (mut raw, mut ours) = (Vec::new(), Vec::new());
        for (i, &t) in rec.t_s.iter().enumerate() {
            if t >= t0
                && t < t0 + WINDOW_S
                && let (Some(r), Some(p)) = (rec.stage_error_deg[0][i], rec.stage_error_deg[3][i])
            {
                raw.push(r);
                ours.push(p);
            }
        }
        if !ours.is_empty() {
            let excess = rms(&ours) - rms(&raw);
            if excess > worst.0 {
                worst = (excess, t0);
            }
        }
        t0 += WINDOW_S;
    }
    worst
}

#[test]
fn take_off_and_one_heading_do_no_harm() {
    for seed in 0..8 {
        let s = Scenario::take_off_one_heading(seed);
        let rec = fly_cold(&s);
        assert!(!rec.non_finite, "seed {seed}");
        let (excess, at) = worst_excess(&rec);
        // What the in-flight hard-iron correction turns the heading by: the
        // heading with it against the same field with the motor model alone
        // (none here), tick by tick. The flight shows no lateral offset, so
        // nothing may be applied: applied at half a sigma, with a broad
        // prior, the correction turned it by up to 13.7 deg here.
        let moved = rec.stage_error_deg[2]
            .iter()
            .zip(&rec.stage_error_deg[1])
            .filter_map(|(a, b)| {
                Some(
                        multirotor_compass::experts::frame::wrap_pi(
                            ((*a)? - (*b)?).to_radians() as f32
                        )
                        .abs(),
                    )
            })
            .fold(0.0f32, f32::max)
            .to_degrees();
        let raw = rec.stage_stats(0, 0.0).rms;
        let ours = rec.stage_stats(3, 0.0).rms;
        println!(
            "seed {seed}: raw {raw:.2} deg, pipeline {ours:.2} deg, worst 2 s stretch {excess:+.2} deg over raw at {at:.0} s, corrections turned the heading by up to {moved:.2} deg"
        );
        assert!(
            excess <= 2.0,
            "seed {seed}: {excess:.2} deg worse than raw at {at:.0} s"
        );
        assert!(
            moved <= 1.0,
            "seed {seed}: the correction turned the heading by {moved:.2} deg"
        );
    }
}

/// An internal compass with a large offset (0.3 G) seeing a weak field
/// (0.35 G: its gain 0.7 of a 0.5 G Earth field), flown slowly with many
/// level turns. A recorded flight like it swung its heading between -72 and
/// +41 deg for 40 s while the learned offset ran 0.3 G the wrong way and
/// back. Here the applied offset never moves further from the truth than
/// not correcting at all, and the heading ends better than raw. (Measured:
/// the horizontal offset is known to 3 mG within 10 s; the vertical one
/// stays at its prior in level flight with no field model, which is most
/// of the 9-53 % of |B| left. The heading keeps 15-32 deg RMS: on seed 0 a
/// steady -15 deg, the scenario's heading bias, which only GNSS runs show,
/// and this flight has none.)
#[test]
fn a_large_offset_in_a_weak_field_is_learned_without_running_away() {
    for seed in 0..6 {
        let s = Scenario::large_offset_weak_field(seed);
        let rec = fly_cold(&s);
        assert!(!rec.non_finite, "seed {seed}");
        let start = rec.hard_iron_error_pct[0];
        let worst = rec.hard_iron_error_pct.iter().copied().fold(0.0, f64::max);
        let end = *rec.hard_iron_error_pct.last().expect("ticks");
        let (raw, ours) = (
            rec.stage_stats(0, 0.6 * rec.duration_s).rms,
            rec.final_stats(0.4).rms,
        );
        println!(
            "seed {seed}: hard iron {start:.1} -> {end:.1} % of |B| (worst {worst:.1}), heading over the last 40 %: {ours:.2} deg, raw {raw:.2}"
        );
        assert!(
            worst <= start + 1.0,
            "seed {seed}: worst {worst:.1} % from {start:.1}"
        );
        assert!(
            ours < raw,
            "seed {seed}: {ours:.2} deg against raw {raw:.2}"
        );
    }
}
