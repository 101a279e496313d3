//! Host cost per call (criterion).

use criterion::{Criterion, criterion_group, criterion_main};
use multirotor_compass::{HeadingConfig, Tilt, Vec3, magnetic_heading};
use std::hint::black_box;

fn heading(c: &mut Criterion) {
    let tilt = Tilt::from_euler(0.1, -0.2).unwrap();
    let field = Vec3::new(0.2, -0.1, 0.4);
    let cfg = HeadingConfig::default();
    c.bench_function("magnetic_heading", |b| {
        b.iter(|| magnetic_heading(black_box(field), black_box(&tilt), &cfg))
    });
}

criterion_group!(benches, heading);
criterion_main!(benches);
