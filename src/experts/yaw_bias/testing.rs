//! A simulated flight of straight runs shared by the unit tests.

use core::f32::consts::PI;

use super::{GnssVelocity, YawBiasEstimator, YawBiasInput, YawBiasUpdate};
use crate::frame::{Tilt, Vec3, wrap_pi};

pub(super) const DEG: f32 = PI / 180.0;
pub(super) const DT: f32 = 0.005;

/// xorshift64* with Box-Muller: seeded, reproducible noise.
pub(super) struct Rng(pub(super) u64);
impl Rng {
    pub(super) fn uniform(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        ((x >> 40) as f32 + 0.5) / (1u64 << 24) as f32
    }
    pub(super) fn gauss(&mut self) -> f32 {
        let (u, v) = (self.uniform(), self.uniform());
        libm::sqrtf(-2.0 * libm::logf(u)) * libm::cosf(2.0 * PI * v)
    }
}

/// Forward acceleration of a straight forward-and-back run, m/s^2, at `t` s:
/// rest, push to 5 m/s at 4 m/s^2, cruise, brake, rest, then the same
/// backward. 16 s.
pub(super) fn run_profile(t: f32) -> f32 {
    let t = t % 16.0;
    let a = 4.0;
    match t {
        t if (1.0..2.25).contains(&t) => a,
        t if (4.5..5.75).contains(&t) => -a,
        t if (9.0..10.25).contains(&t) => -a,
        t if (12.5..13.75).contains(&t) => a,
        _ => 0.0,
    }
}

/// The GNSS velocity of a run along the course `(sin, cos)` on every
/// 40th tick `k` (5 Hz), 0.1 s late and with 5 cm/s of noise per axis;
/// `hist` holds the forward speed of the last 64 ticks by `k % 64`.
pub(super) fn late_gnss(
    k: usize,
    hist: &[f32; 64],
    (s, c): (f32, f32),
    rng: &mut Rng,
) -> Option<GnssVelocity> {
    const LATE_TICKS: usize = 20;
    (k % 40 == 39).then(|| {
        let old = hist[(k + hist.len() - LATE_TICKS) % hist.len()];
        GnssVelocity {
            north_m_s: old * c + 0.05 * rng.gauss(),
            east_m_s: old * s + 0.05 * rng.gauss(),
            down_m_s: None,
            speed_accuracy_m_s: None,
        }
    })
}

/// Straight runs along the true heading `psi` (no velocity loop: the
/// course is the nose), fed through the estimator; returns it.
pub(super) fn fly(
    est: &mut YawBiasEstimator,
    psi: f32,
    rho: f32,
    seconds: f32,
    with_accel: bool,
    forward_only: Option<bool>,
    seed: u64,
) {
    let mut rng = Rng(seed);
    let steps = (seconds / DT) as usize;
    let mut v_fwd_hist = [0.0f32; 64];
    let mut v_fwd = 0.0f32;
    let course = libm::sincosf(psi);
    for k in 0..steps {
        let t = k as f32 * DT;
        let a = run_profile(t);
        v_fwd += a * DT;
        v_fwd_hist[k % 64] = v_fwd;
        let gnss = late_gnss(k, &v_fwd_hist, course, &mut rng);
        let accel = Vec3::new(a + 0.05 * rng.gauss(), 0.05 * rng.gauss(), -9.81);
        let input = YawBiasInput {
            dt_s: DT,
            heading_rad: wrap_pi(psi + rho + 0.01 * rng.gauss()),
            tilt: Tilt::LEVEL,
            gnss,
            forward_only,
            gyro_rad_s: Some(Vec3::ZERO),
            accel_m_s2: with_accel.then_some(accel),
            heading_sin_cos: None,
        };
        let before = est.bias_rad();
        let out = est.update(&input, true);
        assert!(matches!(out, YawBiasUpdate::Used { .. }));
        // The applied bias never steps by more than the slew bound.
        let step = wrap_pi(est.bias_rad() - before).abs();
        assert!(step <= est.config().max_slew_rad_s * DT * 1.0001, "{step}");
    }
}
