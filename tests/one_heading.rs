//! Take-off, then hover at one heading with a few degrees of yaw wiggle: the
//! start of many real flights, and one that told a recorded flight's learner
//! nothing about its lateral offset while it moved it by half the field.
//!
//! The simulated vehicles here carry little hard iron (5 % of |B|, a compass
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
use multirotor_compass::host::sim::{Rng, Scenario, Script, Segment};
use multirotor_compass::pipeline::{Calibration, PipelineConfig};

const N: usize = 6;
const WINDOW_S: f64 = 2.0;

fn takeoff_and_one_heading(seed: u64) -> Scenario {
    let mut s = Scenario::standard_no_ramp(seed);
    let field = s.env.field_g;
    let hi = s.vehicle.hard_iron_g;
    s.vehicle.hard_iron_g = hi * (0.05 * field / hi.norm().max(1e-6));
    let mut rng = Rng::new(seed ^ 0x0_0ED1);
    let gain = rng.range(0.7, 1.3) as f32;
    let axis = |rng: &mut Rng| gain * rng.range(0.9, 1.1) as f32;
    let (gx, gy, gz) = (axis(&mut rng), axis(&mut rng), axis(&mut rng));
    s.sensors.mag_soft_iron = Some([[gx, 0.0, 0.0], [0.0, gy, 0.0], [0.0, 0.0, gz]]);
    let deg = |d: f64| d.to_radians();
    let mut segments = vec![Segment::hover(2.0), Segment::climb(2.0, 4.0)];
    for _ in 0..20 {
        // A few degrees of yaw wiggle, as a pilot holding a heading gives.
        segments.push(Segment::turn(deg(4.0), deg(8.0)));
        segments.push(Segment::turn(deg(-4.0), deg(8.0)));
    }
    segments.push(Segment::hover(4.0));
    s.script = Script::Segments(segments);
    s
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
        let s = takeoff_and_one_heading(seed);
        let rec: FlightRecord<N> = fly_with(
            &s,
            &Calibration::empty(),
            PipelineConfig::default(),
            |_, _| {},
        );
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
                Some(multirotor_compass::wrap_pi(((*a)? - (*b)?).to_radians() as f32).abs())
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
