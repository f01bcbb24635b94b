//! Cost of one estimator step: an IMU prediction, a GNSS update at the
//! newest time, and a GNSS update 0.1 s late (log replay of 5 IMU steps at
//! 50 Hz). Run: `cargo bench -p autopilot --bench nav`.

use autopilot::nav::{Estimator, GnssSample, ImuSample, NavConfig};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

const IMU_DT_S: f64 = 0.02;

fn imu(t: f64) -> ImuSample {
    ImuSample {
        time_s: t,
        gyro_z_rad_s: 0.1 + 0.01 * (t * 7.0).sin(),
        accel_fwd_m_s2: 0.05 * (t * 3.0).cos(),
        accel_stbd_m_s2: 0.15,
    }
}

fn gnss(t: f64) -> GnssSample {
    GnssSample {
        time_s: t,
        north_m: 1.5 * t,
        east_m: 0.1 * t,
        horizontal_accuracy_m: 0.02,
        velocity_ne_m_s: Some([1.5, 0.1]),
        speed_accuracy_m_s: 0.02,
        heading_rad: Some(0.07),
    }
}

/// An estimator that has run 20 s of a 50 Hz / 5 Hz stream.
fn warmed() -> (Estimator, f64) {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    let mut t = 0.0;
    for k in 0..1000 {
        t = k as f64 * IMU_DT_S;
        nav.predict_imu(&imu(t)).unwrap();
        if k % 10 == 0 {
            nav.update_gnss(&gnss(t)).unwrap();
        }
    }
    (nav, t)
}

fn bench(c: &mut Criterion) {
    let (nav0, t0) = warmed();
    c.bench_function("nav predict_imu", |b| {
        let mut nav = nav0.clone();
        let mut t = t0;
        b.iter(|| {
            t += IMU_DT_S;
            nav.predict_imu(black_box(&imu(t))).unwrap();
        })
    });
    c.bench_function("nav update_gnss (no latency)", |b| {
        b.iter_batched(
            || {
                let mut nav = nav0.clone();
                nav.predict_imu(&imu(t0 + IMU_DT_S)).unwrap();
                nav
            },
            |mut nav| nav.update_gnss(black_box(&gnss(t0 + IMU_DT_S))).unwrap(),
            criterion::BatchSize::SmallInput,
        )
    });
    c.bench_function("nav update_gnss (0.1 s late, replay)", |b| {
        b.iter_batched(
            || {
                let mut nav = nav0.clone();
                for k in 1..=5 {
                    nav.predict_imu(&imu(t0 + k as f64 * IMU_DT_S)).unwrap();
                }
                nav
            },
            |mut nav| nav.update_gnss(black_box(&gnss(t0 + IMU_DT_S))).unwrap(),
            criterion::BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
