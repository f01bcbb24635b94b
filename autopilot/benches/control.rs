//! Per-step cost of the control cascade: IDA-PBC, LOS+PID, observer, allocation.
//!
//! Run: `cargo bench -p autopilot --bench control`.

use std::hint::black_box;

use autopilot::VesselState;
use autopilot::allocation::Allocator;
use autopilot::control::ida_pbc::{IdaPbcController, IdaPbcGains};
use autopilot::control::los_pid::{LosPidController, LosPidGains};
use autopilot::control::{ControlInput, Controller};
use autopilot::guidance::RefSample;
use autopilot::model::VesselParams;
use autopilot::observer::DisturbanceObserver;
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Vector2, Vector3};

fn input() -> ControlInput {
    ControlInput {
        state: VesselState {
            north_m: 1.0,
            east_m: 4.0,
            psi_rad: 0.4,
            u_m_s: 1.2,
            v_m_s: -0.1,
            r_rad_s: 0.2,
        },
        reference: RefSample {
            pos_m: Vector2::new(1.3, 4.2),
            vel_m_s: Vector2::new(1.1, 0.6),
            acc_m_s2: Vector2::new(-0.1, 0.3),
            jerk_m_s3: Vector2::new(0.02, -0.01),
        },
        disturbance_n: Vector3::new(1.0, -2.0, 0.5),
    }
}

fn bench(c: &mut Criterion) {
    let model = VesselParams::default();
    let inp = input();
    let mut ida = IdaPbcController::new(IdaPbcGains::default(), model.clone()).unwrap();
    c.bench_function("ida_pbc_step", |b| {
        b.iter(|| ida.step(black_box(&inp), black_box(0.02)))
    });
    let mut los = LosPidController::new(LosPidGains::default(), model.clone()).unwrap();
    c.bench_function("los_pid_step", |b| {
        b.iter(|| los.step(black_box(&inp), black_box(0.02)))
    });
    let mut obs = DisturbanceObserver::new(Vector3::repeat(1.5), model.clone()).unwrap();
    let nu = inp.state.nu();
    let tau = Vector3::new(80.0, 0.0, 5.0);
    c.bench_function("observer_step", |b| {
        b.iter(|| obs.step(black_box(&nu), black_box(&tau), black_box(0.02)))
    });
    let alloc = Allocator::new(&model);
    c.bench_function("allocate", |b| {
        b.iter(|| alloc.allocate(black_box(250.0), black_box(30.0)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
