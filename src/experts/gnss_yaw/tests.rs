use super::*;
use core::f32::consts::PI;

/// A deterministic noise source (xorshift, a sum of uniforms for a
/// roughly normal draw): enough for these tests, no dependency.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }

    fn normal(&mut self) -> f32 {
        (0..4).map(|_| self.uniform()).sum::<f32>() * 1.732 - 3.464
    }
}

const DT: f32 = 0.0025;
/// Ticks per GNSS sample (5 Hz at 400 Hz).
const GNSS_EVERY: u32 = 80;

/// A level flight: the true yaw turns at `rate(t)`, the NED acceleration is
/// `accel(t)`; noisy gyro and accelerometer (with a bias), GNSS velocity
/// with 0.05 m/s of noise, 0.15 s late (the default latency). Calls `each(estimator, true yaw, tick)` after
/// every tick; `glitch(tick)` adds a velocity error to a sample.
struct Flight {
    psi: f32,
    v: [f32; 2],
    /// The velocity on each tick so far, for the late GNSS.
    past: std::vec::Vec<[f32; 2]>,
    noise: Noise,
}

/// The simulated GNSS latency, ticks (0.15 s).
const LATE: usize = 60;

impl Flight {
    fn new(psi: f32, seed: u64) -> Self {
        Self {
            psi,
            v: [0.0; 2],
            past: std::vec::Vec::new(),
            noise: Noise(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1),
        }
    }

    fn run<const M: usize>(
        &mut self,
        est: &mut GnssYawEstimator<M>,
        ticks: u32,
        mut rate: impl FnMut(f32) -> f32,
        mut accel: impl FnMut(f32) -> [f32; 2],
        mut glitch: impl FnMut(u32) -> [f32; 2],
        mut each: impl FnMut(&mut GnssYawEstimator<M>, f32, u32),
    ) {
        let tilt = Tilt::LEVEL;
        for i in 0..ticks {
            let t = i as f32 * DT;
            let r = rate(t);
            let a = accel(t);
            let (s, c) = (libm::sinf(self.psi), libm::cosf(self.psi));
            // Body = Rz(psi)^T NED for a level body.
            let f = Vec3::new(
                c * a[0] + s * a[1] + 0.03 + 0.05 * self.noise.normal(),
                -s * a[0] + c * a[1] - 0.02 + 0.05 * self.noise.normal(),
                -9.81 + 0.05 * self.noise.normal(),
            );
            let w = Vec3::new(0.0, 0.0, r + 0.003 * self.noise.normal());
            self.psi = wrap_pi(self.psi + r * DT);
            self.v = [self.v[0] + a[0] * DT, self.v[1] + a[1] * DT];
            self.past.push(self.v);
            est.integrate(DT, w, f, &tilt).unwrap();
            if i % GNSS_EVERY == GNSS_EVERY - 1 {
                let g = glitch(i);
                let at = self.past.len().saturating_sub(LATE + 1);
                let v = self.past.get(at).copied().unwrap_or([0.0; 2]);
                let n = v[0] + g[0] + 0.05 * self.noise.normal();
                let e = v[1] + g[1] + 0.05 * self.noise.normal();
                let _ = est.push_gnss(&GnssVelocity::new(n, e), true);
            } else {
                // A compass sample on every fourth tick.
                est.advance_when(i % 4 == 0);
            }
            each(est, self.psi, i);
        }
    }
}

/// Pushes of 2 m/s^2 for 1.5 s, each followed by the same braking, the
/// direction turning 100 deg from push to push, from `from_s` on.
fn pushes(from_s: f32) -> impl FnMut(f32) -> [f32; 2] {
    move |t| {
        if t < from_s {
            return [0.0, 0.0];
        }
        let k = ((t - from_s) / 6.0) as i32;
        let local = (t - from_s) - k as f32 * 6.0;
        let dir = k as f32 * 1.745;
        let mag = if local < 1.5 {
            2.0
        } else if (3.0..4.5).contains(&local) {
            -2.0
        } else {
            0.0
        };
        [mag * libm::cosf(dir), mag * libm::sinf(dir)]
    }
}

fn no_glitch(_: u32) -> [f32; 2] {
    [0.0, 0.0]
}

fn err_deg(a: f32, b: f32) -> f32 {
    wrap_pi(a - b).abs().to_degrees()
}

#[test]
fn fast_exponential_is_within_its_bound() {
    let mut worst = 0.0f64;
    let mut x = 0.0f32;
    while x >= -87.0 {
        let got = f64::from(exp_neg(x));
        let want = f64::from(x).exp();
        worst = worst.max(((got - want) / want).abs());
        x -= 0.0137;
    }
    assert!(worst < 5e-6, "{worst}");
    assert_eq!(exp_neg(-88.0), 0.0);
    assert_eq!(exp_neg(f32::NAN), 0.0);
    assert_eq!(exp_neg(0.5), 1.0);
}

#[test]
fn converges_from_any_heading_after_the_first_push() {
    for step in 0..12 {
        let psi0 = wrap_pi(step as f32 * PI / 6.0 + 0.1);
        let mut est = GnssYawEstimator::<5>::default();
        let mut fl = Flight::new(psi0, step);
        let mut first_trust = None;
        let mut worst_after = 0.0f32;
        fl.run(
            &mut est,
            40 * 400,
            |t| 0.2 * libm::sinf(0.3 * t),
            pushes(5.0),
            no_glitch,
            |e, truth, i| {
                let t = i as f32 * DT;
                if let Some(g) = e.trustworthy() {
                    first_trust.get_or_insert(t);
                    if t > 15.0 {
                        worst_after = worst_after.max(err_deg(g.yaw_rad, truth));
                    }
                }
            },
        );
        let t0 = first_trust.expect("trustworthy");
        // The first push starts at 5 s and lasts 1.5 s.
        assert!((5.0..12.0).contains(&t0), "{psi0}: trusted at {t0}");
        assert!(worst_after < 3.0, "{psi0}: {worst_after} deg");
        assert!(est.is_trustworthy());
    }
}

#[test]
fn hover_is_never_trustworthy() {
    let mut est = GnssYawEstimator::<5>::default();
    let mut fl = Flight::new(0.7, 3);
    let mut worst_sigma = f32::INFINITY;
    fl.run(
        &mut est,
        120 * 400,
        |_| 0.0,
        |_| [0.0, 0.0],
        no_glitch,
        |e, _, _| {
            assert!(!e.is_trustworthy());
            if let Some(g) = e.estimate() {
                worst_sigma = worst_sigma.min(g.sigma_rad);
            }
        },
    );
    assert!(worst_sigma > 0.5, "{worst_sigma}");
    assert!(est.status().fused > 500);
}

#[test]
fn a_velocity_glitch_is_rejected_and_not_followed() {
    let run = |glitch: bool, config: GnssYawConfig| {
        let mut est = GnssYawEstimator::<5>::new(config).unwrap();
        let mut fl = Flight::new(-2.0, 9);
        let mut yaws = std::vec::Vec::new();
        fl.run(
            &mut est,
            30 * 400,
            |_| 0.1,
            pushes(2.0),
            // One sample 10 m/s off north at 20 s, then two in a row at 25 s.
            |i| {
                let g = glitch && (i == 8000 - 1 || (10_000 - 1..10_080).contains(&i));
                [if g { 10.0 } else { 0.0 }, 0.0]
            },
            |e, _, _| yaws.push(e.trustworthy().map(|g| g.yaw_rad)),
        );
        (est, yaws)
    };
    let worst = |a: &[Option<f32>], b: &[Option<f32>]| {
        a.iter()
            .zip(b)
            .skip(7000)
            .map(|(a, b)| match (a, b) {
                (Some(a), Some(b)) => err_deg(*a, *b),
                _ => 180.0,
            })
            .fold(0.0f32, f32::max)
    };
    let d = GnssYawConfig::DEFAULT;
    let (clean, clean_yaws) = run(false, d);
    let (hit, hit_yaws) = run(true, d);
    assert_eq!(clean.status().rejected, 0);
    assert_eq!(hit.status().rejected, 3);
    assert_eq!(hit.status().reanchored, 0);
    // What three lost samples cost, no more.
    let moved = worst(&clean_yaws, &hit_yaws);
    assert!(moved < 0.2, "{moved} deg");
    // Not gated, the same glitches turn the yaw by degrees.
    let open = GnssYawConfig {
        gate_sigmas: 100.0,
        ..d
    };
    let (_, followed) = run(true, open);
    let (_, open_clean) = run(false, open);
    let moved_open = worst(&open_clean, &followed);
    std::println!("gated {moved} deg, not gated {moved_open} deg");
    assert!(moved_open > 2.0, "{moved_open} deg");
}

#[test]
fn a_receiver_that_really_jumped_is_followed_after_the_recovery_count() {
    let mut est = GnssYawEstimator::<5>::default();
    let mut fl = Flight::new(1.0, 4);
    fl.run(
        &mut est,
        30 * 400,
        |_| 0.0,
        pushes(2.0),
        |i| [if i >= 8000 { 10.0 } else { 0.0 }, 0.0],
        |_, _, _| {},
    );
    let s = est.status();
    assert_eq!((s.rejected, s.reanchored), (u32::from(OUTLIER_RECOVERY), 1));
    // The offset is the receiver's new truth: fused on from there.
    assert!(s.fused > 120, "{s:?}");
}

#[test]
fn predicting_every_tick_changes_nothing() {
    let run = |every_tick: bool| {
        let mut est = GnssYawEstimator::<5>::default();
        let mut fl = Flight::new(2.5, 5);
        let mut out = std::vec::Vec::new();
        fl.run(
            &mut est,
            40 * 400,
            |t| 0.3 * libm::sinf(0.2 * t),
            pushes(3.0),
            no_glitch,
            |e, _, _| {
                if every_tick {
                    e.predict();
                }
                out.push(e.estimate());
            },
        );
        out
    };
    let (a, b) = (run(false), run(true));
    let (mut worst, mut worst_sigma) = (0.0f32, 0.0f32);
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        match (x, y) {
            (Some(x), Some(y)) => {
                // Compared where both have fused the same samples: just
                // before each (the decimated one finishes a sample's
                // parts over the ticks after it).
                if i % GNSS_EVERY as usize == GNSS_EVERY as usize - 2 {
                    worst = worst.max(err_deg(x.yaw_rad, y.yaw_rad));
                    let ds = (x.sigma_rad - y.sigma_rad).abs() / y.sigma_rad;
                    worst_sigma = worst_sigma.max(ds);
                }
            }
            (None, None) => {}
            _ => panic!("one started, the other not"),
        }
    }
    std::println!("decimated against every tick: {worst} deg, sigma {worst_sigma} relative");
    assert!(worst < 0.05, "{worst} deg");
    assert!(worst_sigma < 0.01, "{worst_sigma}");
}

#[test]
fn the_composite_is_the_circular_mean_across_pi() {
    let mut est = GnssYawEstimator::<2>::default();
    est.start([0.0, 0.0], 0.25);
    for (m, psi) in est.models.iter_mut().zip([PI - 0.02, -PI + 0.02]) {
        m.psi = psi;
        m.p[5] = 1e-4;
        m.nis = 0.5;
    }
    let job = Job {
        interval: Interval::ZERO,
        z: [0.0, 0.0],
        r: 0.25,
        part: 4,
        nis_min: 0.0,
        sum_w: 1.0,
        sum_cos: -libm::cosf(0.02),
        sum_sin: 0.0,
    };
    est.compose(&job);
    let g = est.estimate().unwrap();
    assert!(err_deg(g.yaw_rad, PI) < 1e-3, "{g:?}");
    // The spread is 0.02 rad each way plus the models' own 0.01.
    let want = libm::sqrtf(0.02 * 0.02 + 1e-4);
    assert!((g.sigma_rad - want).abs() < 1e-4, "{g:?}");
}

#[test]
fn a_sample_takes_two_m_plus_one_parts() {
    let mut est = GnssYawEstimator::<5>::default();
    let tilt = Tilt::LEVEL;
    let f = Vec3::new(0.5, 0.0, -9.81);
    let w = Vec3::new(0.0, 0.0, 0.1);
    est.integrate(DT, w, f, &tilt).unwrap();
    assert_eq!(
        est.push_gnss(&GnssVelocity::new(0.0, 0.0), true),
        Ok(GnssYawSample::Started)
    );
    for _ in 0..80 {
        est.integrate(DT, w, f, &tilt).unwrap();
    }
    assert_eq!(
        est.push_gnss(&GnssVelocity::new(0.1, 0.0), true),
        Ok(GnssYawSample::Queued)
    );
    let mut parts = 0;
    while est.advance() {
        parts += 1;
        assert!(parts <= 20);
    }
    assert_eq!(parts, 11);
    assert_eq!(est.status().fused, 1);
}

#[test]
fn bad_input_is_refused_without_a_trace() {
    let mut est = GnssYawEstimator::<5>::default();
    let mut fl = Flight::new(0.3, 8);
    fl.run(
        &mut est,
        20 * 400,
        |_| 0.1,
        pushes(2.0),
        no_glitch,
        |_, _, _| {},
    );
    assert!(est.is_trustworthy());
    est.finish();
    let tilt = Tilt::LEVEL;
    let before = est;
    let same = |a: &GnssYawEstimator<5>, b: &GnssYawEstimator<5>| {
        let (mut a, mut b) = (*a, *b);
        a.last_reject = 0;
        b.last_reject = 0;
        a == b
    };
    // Bad GNSS samples: nothing changes.
    for (g, why) in [
        (GnssVelocity::new(f32::NAN, 0.0), GnssYawReject::Gnss),
        (GnssVelocity::new(0.0, f32::INFINITY), GnssYawReject::Gnss),
        (GnssVelocity::new(300.0, 0.0), GnssYawReject::Gnss),
        (
            GnssVelocity::new(0.0, 0.0).with_speed_accuracy_m_s(-0.1),
            GnssYawReject::Accuracy,
        ),
        (
            GnssVelocity::new(0.0, 0.0).with_speed_accuracy_m_s(f32::NAN),
            GnssYawReject::Accuracy,
        ),
        (
            GnssVelocity::new(0.0, 0.0).with_speed_accuracy_m_s(50.0),
            GnssYawReject::Accuracy,
        ),
    ] {
        assert_eq!(est.push_gnss(&g, true), Err(why));
        assert!(same(&est, &before));
    }
    assert_eq!(
        est.push_gnss(&GnssVelocity::new(0.0, 0.0), false),
        Err(GnssYawReject::NotFlying)
    );
    assert!(same(&est, &before));
    // Bad IMU data: not integrated, the interval marked incomplete.
    let good = Vec3::new(0.0, 0.0, -9.81);
    for (w, f) in [
        (Vec3::new(f32::NAN, 0.0, 0.0), good),
        (Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.0, f32::INFINITY, 0.0)),
        (Vec3::new(0.0, 0.0, 100.0), good),
        (Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 1e30)),
    ] {
        assert_eq!(est.integrate(DT, w, f, &tilt), Err(GnssYawReject::Imu));
        assert!(est.estimate().is_some_and(|g| g.yaw_rad.is_finite()));
    }
    let vertical = Tilt::from_down(Vec3::new(-1.0, 0.0, 0.001)).unwrap();
    assert_eq!(
        est.integrate(DT, good, good, &vertical),
        Err(GnssYawReject::NoseVertical)
    );
    assert!(est.live.missing_s + est.delay.missing_s() > 0.0);
    // The sample whose interval holds that time (once it is older than the
    // latency) only re-anchors; the yaw keeps its estimate.
    est.push_gnss(&GnssVelocity::new(0.0, 0.0), true).unwrap();
    est.finish();
    for _ in 0..120 {
        est.integrate(DT, Vec3::ZERO, good, &tilt).unwrap();
    }
    let yaw = est.estimate().unwrap().yaw_rad;
    assert_eq!(
        est.push_gnss(&GnssVelocity::new(0.0, 0.0), true),
        Ok(GnssYawSample::Reanchored)
    );
    assert!(err_deg(est.estimate().unwrap().yaw_rad, yaw) < 1e-3);
    // A bad interval starts the bank over.
    for dt in [0.0, -1.0, f32::NAN, f32::INFINITY, 2.0] {
        let mut e = before;
        assert_eq!(
            e.integrate(dt, good, good, &tilt),
            Err(GnssYawReject::Interval)
        );
        assert!(!e.status().started && e.estimate().is_none());
        assert_eq!(
            e.push_gnss(&GnssVelocity::new(0.0, 0.0), true),
            Ok(GnssYawSample::Started)
        );
        assert!(!e.is_trustworthy());
    }
}

#[test]
fn a_long_gnss_loss_starts_the_bank_over() {
    let mut est = GnssYawEstimator::<5>::default();
    let mut fl = Flight::new(-0.4, 2);
    fl.run(
        &mut est,
        20 * 400,
        |_| 0.1,
        pushes(2.0),
        no_glitch,
        |_, _, _| {},
    );
    assert!(est.is_trustworthy());
    let starts = est.status().starts;
    let tilt = Tilt::LEVEL;
    let f = Vec3::new(0.0, 0.0, -9.81);
    // 4.9 s without a sample: still carried by the gyro.
    for _ in 0..(4.9 / DT) as u32 {
        est.integrate(DT, Vec3::ZERO, f, &tilt).unwrap();
        est.advance_when(true);
    }
    assert!(est.is_trustworthy());
    for _ in 0..(0.2 / DT) as u32 {
        est.integrate(DT, Vec3::ZERO, f, &tilt).unwrap();
    }
    assert!(!est.is_trustworthy() && est.estimate().is_none());
    assert_eq!(
        est.push_gnss(&GnssVelocity::new(0.0, 0.0), true),
        Ok(GnssYawSample::Started)
    );
    assert_eq!(est.status().starts, starts + 1);
}

#[test]
fn the_idle_estimator_refuses_everything() {
    let mut est = GnssYawEstimator::<5>::idle();
    let f = Vec3::new(0.0, 0.0, -9.81);
    assert_eq!(
        est.integrate(DT, Vec3::ZERO, f, &Tilt::LEVEL),
        Err(GnssYawReject::Interval)
    );
    assert!(est.estimate().is_none() && !est.is_trustworthy());
    assert!(!est.advance());
}

#[test]
fn parts_wait_for_an_allowed_tick_but_not_for_ever() {
    let mut est = GnssYawEstimator::<5>::default();
    let tilt = Tilt::LEVEL;
    let f = Vec3::new(0.5, 0.0, -9.81);
    est.integrate(DT, Vec3::ZERO, f, &tilt).unwrap();
    est.push_gnss(&GnssVelocity::new(0.0, 0.0), true).unwrap();
    est.integrate(DT, Vec3::ZERO, f, &tilt).unwrap();
    est.push_gnss(&GnssVelocity::new(0.0, 0.0), true).unwrap();
    assert!(est.advance_when(true));
    let mut ran = 0;
    for _ in 0..10 * (usize::from(MAX_PART_WAIT) + 1) {
        ran += usize::from(est.advance_when(false));
    }
    assert_eq!(ran, 10);
    assert_eq!(est.status().pending_parts, 0);
}
