//! Tests against a ground-truth generator: a boat trajectory with known
//! u, v, r, psi, sampled into noisy IMU (50 Hz) and GNSS (5 Hz) with seeded
//! noise whose densities match the estimator's configuration.

use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::state::wrap_pi;

/// Body velocities and their derivatives at one time.
#[derive(Clone, Copy)]
struct Kin {
    u: f64,
    v: f64,
    r: f64,
    u_dot: f64,
    v_dot: f64,
}

type MotionFn = fn(f64) -> Kin;

fn still(_t: f64) -> Kin {
    Kin {
        u: 0.0,
        v: 0.0,
        r: 0.0,
        u_dot: 0.0,
        v_dot: 0.0,
    }
}

fn straight(_t: f64) -> Kin {
    Kin {
        u: 1.5,
        v: 0.0,
        r: 0.0,
        u_dot: 0.0,
        v_dot: 0.0,
    }
}

/// Sideslip in a steady turn from the model's sway row (docs/paper-notes.md, model):
/// m22 v_dot = -m11 u r - d22 v, so v_ss = -m11 u r / d22 (default boat:
/// 65.5 / 142.5 = 0.46).
const SWAY_PER_UR: f64 = -65.5 / 142.5;

/// Weaving: r = 0.3 sin(0.2 t), u = 1.2 + 0.3 sin(0.05 t), v at the
/// quasi-steady sideslip of the model. Peak |v| is about 0.2 m/s,
/// sideslip up to about 0.15 rad.
fn weaving(t: f64) -> Kin {
    let (r, r_dot) = (0.3 * (0.2 * t).sin(), 0.06 * (0.2 * t).cos());
    let (u, u_dot) = (1.2 + 0.3 * (0.05 * t).sin(), 0.015 * (0.05 * t).cos());
    let v = SWAY_PER_UR * u * r;
    let v_dot = SWAY_PER_UR * (u_dot * r + u * r_dot);
    Kin {
        u,
        v,
        r,
        u_dot,
        v_dot,
    }
}

/// Still for 10 s, then a 2 s run-up to 1.5 m/s straight ahead (peak
/// 1.2 m/s^2: a speed-up under own thrust, as the alignment run's 72 N on
/// the 65.5 kg boat).
fn moving_off(t: f64) -> Kin {
    const RUN_UP_S: f64 = 2.0;
    let (u, u_dot) = if t < 10.0 {
        (0.0, 0.0)
    } else if t < 10.0 + RUN_UP_S {
        let a = std::f64::consts::PI * (t - 10.0) / RUN_UP_S;
        (
            0.75 * (1.0 - a.cos()),
            0.75 * a.sin() * std::f64::consts::PI / RUN_UP_S,
        )
    } else {
        (1.5, 0.0)
    };
    Kin {
        u,
        v: 0.0,
        r: 0.0,
        u_dot,
        v_dot: 0.0,
    }
}

/// A 5 s straight run-up from rest to 1.2 m/s, then [`weaving`] (shifted
/// by 5 s): a single-antenna boat must speed up under thrust to align.
fn weaving_after_run_up(t: f64) -> Kin {
    if t < 5.0 {
        let a = std::f64::consts::PI * t / 5.0;
        return Kin {
            u: 0.6 * (1.0 - a.cos()),
            v: 0.0,
            r: 0.0,
            u_dot: 0.6 * a.sin() * std::f64::consts::PI / 5.0,
            v_dot: 0.0,
        };
    }
    weaving(t - 5.0)
}

/// Drift in a 0.6 m/s current across the bow: still in the water, moving
/// sideways over ground at constant velocity.
fn drifting(_t: f64) -> Kin {
    Kin {
        u: 0.0,
        v: 0.6,
        r: 0.0,
        u_dot: 0.0,
        v_dot: 0.0,
    }
}

/// The same cross current, then from 10 s a straight 2 s run-up under own
/// thrust to 1.5 m/s through the water ([`moving_off`]'s profile).
fn moving_off_in_cross_current(t: f64) -> Kin {
    Kin {
        v: 0.6,
        ..moving_off(t)
    }
}

/// Pushed sideways from rest (a gust or a wave train from abeam): 0 to
/// 0.6 m/s of sway in 3 s from t = 10 s, no surge.
fn pushed_sideways(t: f64) -> Kin {
    let (v, v_dot) = if t < 10.0 {
        (0.0, 0.0)
    } else if t < 13.0 {
        let a = std::f64::consts::PI * (t - 10.0) / 3.0;
        (
            0.3 * (1.0 - a.cos()),
            0.3 * a.sin() * std::f64::consts::PI / 3.0,
        )
    } else {
        (0.6, 0.0)
    };
    Kin {
        u: 0.0,
        v,
        r: 0.0,
        u_dot: 0.0,
        v_dot,
    }
}

/// A steady circle: u = 1.5 m/s, r = 0.2 rad/s, steady sideslip.
fn circle(_t: f64) -> Kin {
    Kin {
        u: 1.5,
        v: SWAY_PER_UR * 1.5 * 0.2,
        r: 0.2,
        u_dot: 0.0,
        v_dot: 0.0,
    }
}

#[derive(Clone)]
struct Scenario {
    motion: MotionFn,
    psi0_rad: f64,
    duration_s: f64,
    imu_hz: f64,
    gnss_hz: f64,
    gyro_bias_rad_s: f64,
    accel_bias_m_s2: [f64; 2],
    gnss_pos_std_m: f64,
    gnss_vel_std_m_s: f64,
    dual_antenna_std_rad: Option<f64>,
    latency_s: f64,
    /// GNSS samples with time of validity in [from, to) are not delivered.
    dropout_s: Option<(f64, f64)>,
    /// IMU samples with time in [from, to) are not delivered.
    imu_gap_s: Option<(f64, f64)>,
    /// Offset of the GNSS samples' times from the IMU grid, s.
    gnss_phase_s: f64,
    /// The receiver gives position only.
    no_gnss_velocity: bool,
    seed: u64,
    config: NavConfig,
}

impl Scenario {
    fn new(motion: MotionFn) -> Self {
        Self {
            motion,
            psi0_rad: 0.7,
            duration_s: 60.0,
            imu_hz: 50.0,
            gnss_hz: 5.0,
            gyro_bias_rad_s: 0.01,
            accel_bias_m_s2: [0.05, -0.03],
            gnss_pos_std_m: 0.02,
            gnss_vel_std_m_s: 0.02,
            dual_antenna_std_rad: Some(0.01),
            latency_s: 0.0,
            dropout_s: None,
            imu_gap_s: None,
            gnss_phase_s: 0.0,
            no_gnss_velocity: false,
            seed: 7,
            config: NavConfig::default(),
        }
    }
}

/// An input in order of arrival.
#[derive(Clone, Copy, Debug)]
enum Input {
    Imu(ImuSample),
    Gnss(GnssSample),
}

/// Truth at an IMU time.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Truth {
    t: f64,
    s: VesselState,
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// Integrates the kinematics with RK4 at 1 ms and samples the sensors.
fn generate(sc: &Scenario) -> (Vec<Input>, Vec<Truth>) {
    let mut rng = ChaCha8Rng::seed_from_u64(sc.seed);
    let h = 1.0e-3;
    let steps = (sc.duration_s / h).round() as usize;
    let imu_every = (1.0 / (sc.imu_hz * h)).round() as usize;
    let gnss_every = (1.0 / (sc.gnss_hz * h)).round() as usize;
    let phase = (sc.gnss_phase_s / h).round() as usize;
    let deriv = |t: f64, y: [f64; 3]| {
        let k = (sc.motion)(t);
        let (s, c) = y[2].sin_cos();
        [c * k.u - s * k.v, s * k.u + c * k.v, k.r]
    };
    let mut y = [0.0, 0.0, sc.psi0_rad];
    let cfg = &sc.config;
    let gyro_sd = cfg.gyro_noise_rad_s_sqrt_hz * sc.imu_hz.sqrt();
    let accel_sd = cfg.accel_noise_m_s2_sqrt_hz * sc.imu_hz.sqrt();
    let lever = Vector2::from(cfg.gnss_antenna_body_m);
    let mut arrivals: Vec<(f64, usize, Input)> = Vec::new();
    let mut truth = Vec::new();
    for i in 0..=steps {
        let t = i as f64 * h;
        let k = (sc.motion)(t);
        let state = VesselState {
            north_m: y[0],
            east_m: y[1],
            psi_rad: y[2],
            u_m_s: k.u,
            v_m_s: k.v,
            r_rad_s: k.r,
        };
        if i.is_multiple_of(imu_every) {
            let imu = ImuSample {
                time_s: t,
                gyro_z_rad_s: k.r + sc.gyro_bias_rad_s + gyro_sd * normal(&mut rng),
                accel_fwd_m_s2: k.u_dot - k.v * k.r
                    + sc.accel_bias_m_s2[0]
                    + accel_sd * normal(&mut rng),
                accel_stbd_m_s2: k.v_dot
                    + k.u * k.r
                    + sc.accel_bias_m_s2[1]
                    + accel_sd * normal(&mut rng),
            };
            let gap = sc.imu_gap_s.is_some_and(|(a, b)| t >= a && t < b);
            if !gap {
                arrivals.push((t, arrivals.len(), Input::Imu(imu)));
                truth.push(Truth { t, s: state });
            }
        }
        if i >= phase && (i - phase).is_multiple_of(gnss_every) {
            let rot = rotation(y[2]);
            let ant = Vector2::new(y[0], y[1]) + rot * lever;
            let v_ant = state.velocity_ne() + k.r * Vector2::new(-(rot * lever).y, (rot * lever).x);
            let g = GnssSample {
                time_s: t,
                north_m: ant.x + sc.gnss_pos_std_m * normal(&mut rng),
                east_m: ant.y + sc.gnss_pos_std_m * normal(&mut rng),
                horizontal_accuracy_m: sc.gnss_pos_std_m,
                velocity_ne_m_s: Some([
                    v_ant.x + sc.gnss_vel_std_m_s * normal(&mut rng),
                    v_ant.y + sc.gnss_vel_std_m_s * normal(&mut rng),
                ]),
                speed_accuracy_m_s: sc.gnss_vel_std_m_s,
                heading_rad: sc
                    .dual_antenna_std_rad
                    .map(|sd| wrap_pi(y[2] + sd * normal(&mut rng))),
            };
            let g = if sc.no_gnss_velocity {
                GnssSample {
                    velocity_ne_m_s: None,
                    ..g
                }
            } else {
                g
            };
            let dropped = sc.dropout_s.is_some_and(|(a, b)| t >= a && t < b);
            if !dropped {
                arrivals.push((t + sc.latency_s, arrivals.len(), Input::Gnss(g)));
            }
        }
        // RK4 step.
        let k1 = deriv(t, y);
        let k2 = deriv(t + h / 2.0, [0, 1, 2].map(|j| y[j] + h / 2.0 * k1[j]));
        let k3 = deriv(t + h / 2.0, [0, 1, 2].map(|j| y[j] + h / 2.0 * k2[j]));
        let k4 = deriv(t + h, [0, 1, 2].map(|j| y[j] + h * k3[j]));
        for j in 0..3 {
            y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        }
    }
    // Arrival order; at equal arrival times the sample generated first first.
    arrivals.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    (arrivals.into_iter().map(|a| a.2).collect(), truth)
}

/// One estimate per IMU sample, at that sample's time, after everything
/// that arrived by then.
struct Run {
    nav: Estimator,
    points: Vec<(Truth, Option<NavEstimate>, NavHealth)>,
}

fn run(sc: &Scenario) -> Run {
    run_reading(sc, |nav, t| nav.estimate(t))
}

/// As [`run`], with `read` giving the estimate recorded at each IMU sample.
fn run_reading(sc: &Scenario, read: impl Fn(&Estimator, f64) -> Option<NavEstimate>) -> Run {
    let (inputs, truth) = generate(sc);
    let mut nav = Estimator::new(sc.config.clone()).unwrap();
    let mut points = Vec::with_capacity(truth.len());
    let mut ti = 0;
    for input in inputs {
        match input {
            Input::Imu(s) => {
                nav.predict_imu(&s).unwrap();
                let tr = truth[ti];
                ti += 1;
                assert_eq!(tr.t, s.time_s);
                points.push((tr, read(&nav, s.time_s), nav.health(s.time_s)));
            }
            Input::Gnss(g) => {
                nav.update_gnss(&g).unwrap();
            }
        }
    }
    Run { nav, points }
}

/// Error statistics over the points with t in [from, to): position and
/// velocities as per-axis RMS, angles and rates as plain RMS; maxima 2-D.
#[derive(Debug)]
struct Stats {
    pos_rms_m: f64,
    pos_max_m: f64,
    heading_rms_rad: f64,
    heading_max_rad: f64,
    vel_ne_rms_m_s: f64,
    uv_rms_m_s: f64,
    r_rms_rad_s: f64,
    n: usize,
}

fn stats(run: &Run, from: f64, to: f64) -> Stats {
    let mut s = Stats {
        pos_rms_m: 0.0,
        pos_max_m: 0.0,
        heading_rms_rad: 0.0,
        heading_max_rad: 0.0,
        vel_ne_rms_m_s: 0.0,
        uv_rms_m_s: 0.0,
        r_rms_rad_s: 0.0,
        n: 0,
    };
    for (tr, est, _) in &run.points {
        if tr.t < from || tr.t >= to {
            continue;
        }
        let e = est.expect("estimate after the first fix");
        let dp = (e.state.position() - tr.s.position()).norm();
        let dpsi = wrap_pi(e.state.psi_rad - tr.s.psi_rad).abs();
        let dv = (Vector2::from(e.velocity_ne_m_s) - tr.s.velocity_ne()).norm();
        let duv = Vector2::new(e.state.u_m_s - tr.s.u_m_s, e.state.v_m_s - tr.s.v_m_s).norm();
        s.pos_rms_m += dp * dp;
        s.pos_max_m = s.pos_max_m.max(dp);
        s.heading_rms_rad += dpsi * dpsi;
        s.heading_max_rad = s.heading_max_rad.max(dpsi);
        s.vel_ne_rms_m_s += dv * dv;
        s.uv_rms_m_s += duv * duv;
        s.r_rms_rad_s += (e.state.r_rad_s - tr.s.r_rad_s).powi(2);
        s.n += 1;
    }
    // Per-axis RMS (the 2-D sum over two axes), comparable with the
    // per-axis GNSS sigmas.
    let n = 2.0 * s.n as f64;
    s.pos_rms_m = (s.pos_rms_m / n).sqrt();
    s.heading_rms_rad = (2.0 * s.heading_rms_rad / n).sqrt();
    s.vel_ne_rms_m_s = (s.vel_ne_rms_m_s / n).sqrt();
    s.uv_rms_m_s = (s.uv_rms_m_s / n).sqrt();
    s.r_rms_rad_s = (2.0 * s.r_rms_rad_s / n).sqrt();
    s
}

fn at(run: &Run, t: f64) -> &(Truth, Option<NavEstimate>, NavHealth) {
    run.points
        .iter()
        .min_by(|a, b| (a.0.t - t).abs().total_cmp(&(b.0.t - t).abs()))
        .unwrap()
}

/// Converged from here on, s (biases and heading settle within ~10 s).
const SETTLED_S: f64 = 20.0;
/// RMS of the per-sample yaw-rate noise of the unfiltered gyro at 50 Hz:
/// sqrt(q / dt) = 1e-3 * sqrt(50) = 7.1e-3 rad/s. (It was the noise after
/// the 0.05 s low-pass, 3.2e-3, when r was filtered; the filter's delay in
/// the control loop was the fault, so r is now the gyro itself.)
const R_NOISE_RAD_S: f64 = 7.1e-3;

// ---------------------------------------------------------------- accuracy

#[test]
fn static_boat_position_rms_below_gnss_sigma() {
    let sc = Scenario::new(still);
    let r = run(&sc);
    let s = stats(&r, SETTLED_S, sc.duration_s);
    eprintln!("static: {s:?}");
    // Fusing 5 Hz fixes must beat one fix (2 cm per axis = 2.8 cm 2-D).
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert!(s.heading_rms_rad < 0.01, "dual antenna is 0.01 rad: {s:?}");
    assert!(s.vel_ne_rms_m_s < sc.gnss_vel_std_m_s, "{s:?}");
    assert!(s.r_rms_rad_s < 2.0 * R_NOISE_RAD_S, "{s:?}");
    assert_eq!(r.points.last().unwrap().2, NavHealth::Ok);
}

#[test]
fn straight_line_with_dual_antenna_tracks_within_gnss_noise() {
    let sc = Scenario::new(straight);
    let r = run(&sc);
    let s = stats(&r, SETTLED_S, sc.duration_s);
    eprintln!("straight dual: {s:?}");
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert!(s.heading_rms_rad < 0.01, "{s:?}");
    assert!(s.vel_ne_rms_m_s < sc.gnss_vel_std_m_s, "{s:?}");
    // u, v error = velocity error plus heading error times 1.5 m/s.
    assert!(s.uv_rms_m_s < sc.gnss_vel_std_m_s + 1.5 * 0.01, "{s:?}");
}

/// Regression: the first course over ground used to set the heading, so a
/// boat already moving at constant velocity aligned at once. That velocity
/// may be drift in a current (see `drift_in_a_current_never_aligns_the_heading`):
/// without a speed-up under own thrust the heading stays unaligned.
#[test]
fn constant_velocity_without_dual_antenna_does_not_align() {
    let mut sc = Scenario::new(straight);
    sc.dual_antenna_std_rad = None;
    sc.duration_s = 20.0;
    let r = run(&sc);
    let last = r.points.last().unwrap();
    assert_eq!(
        last.2,
        NavHealth::Initialising {
            waiting_for: InitStage::Heading
        }
    );
    assert!(!last.1.unwrap().heading_aligned);
}

#[test]
fn weaving_with_dual_antenna_tracks_within_gnss_noise() {
    let sc = Scenario::new(weaving);
    let r = run(&sc);
    let s = stats(&r, SETTLED_S, sc.duration_s);
    eprintln!("weaving dual: {s:?}");
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert!(s.heading_rms_rad < 0.01, "{s:?}");
    assert!(s.vel_ne_rms_m_s < sc.gnss_vel_std_m_s, "{s:?}");
    assert!(s.uv_rms_m_s < sc.gnss_vel_std_m_s + 1.5 * 0.01, "{s:?}");
    assert!(s.r_rms_rad_s < 2.0 * R_NOISE_RAD_S, "{s:?}");
}

#[test]
fn weaving_without_dual_antenna_heading_error_below_sideslip() {
    let mut sc = Scenario::new(weaving_after_run_up);
    sc.dual_antenna_std_rad = None;
    let r = run(&sc);
    let s = stats(&r, SETTLED_S, sc.duration_s);
    // Largest true sideslip angle of the run.
    let max_slip = r
        .points
        .iter()
        .map(|(t, _, _)| t.s.v_m_s.atan2(t.s.u_m_s).abs())
        .fold(0.0, f64::max);
    eprintln!("weaving course: {s:?}, max sideslip {max_slip:.3} rad");
    // Course differs from heading by the sideslip, which the filter cannot
    // see; the heading error must stay below it.
    assert!(s.heading_max_rad < max_slip, "{s:?}");
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert!(s.vel_ne_rms_m_s < sc.gnss_vel_std_m_s, "{s:?}");
}

#[test]
fn circle_with_antenna_lever_arm_tracks_within_gnss_noise() {
    let mut sc = Scenario::new(circle);
    sc.config.gnss_antenna_body_m = [-0.5, 0.3];
    let r = run(&sc);
    let s = stats(&r, SETTLED_S, sc.duration_s);
    eprintln!("circle lever: {s:?}");
    // Unmodelled, the 0.58 m lever arm would show as 0.58 m of position error.
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert!(s.heading_rms_rad < 0.01, "{s:?}");
    assert!(s.vel_ne_rms_m_s < sc.gnss_vel_std_m_s, "{s:?}");
}

#[test]
fn gyro_bias_converges() {
    for motion in [still as MotionFn, weaving] {
        let sc = Scenario::new(motion);
        let r = run(&sc);
        let e = r.points.last().unwrap().1.unwrap();
        let err = (e.gyro_bias_rad_s - sc.gyro_bias_rad_s).abs();
        let sd = e.covariance[(5, 5)].sqrt();
        eprintln!(
            "gyro bias {:.5} true {:.5} err {err:.2e}",
            e.gyro_bias_rad_s, sc.gyro_bias_rad_s
        );
        // 0.01 rad/s bias known to better than 5e-4 rad/s (0.03 deg/s) after
        // 60 s of 0.01 rad dual-antenna heading at 5 Hz.
        assert!(err < 5.0e-4, "bias error {err}");
        assert!(sd < R_NOISE_RAD_S * 1.5, "r std {sd}");
    }
}

#[test]
fn accel_bias_converges_when_manoeuvring() {
    let mut sc = Scenario::new(weaving);
    sc.duration_s = 120.0;
    let r = run(&sc);
    let e = r.points.last().unwrap().1.unwrap();
    let err = (Vector2::from(e.accel_bias_m_s2) - Vector2::from(sc.accel_bias_m_s2)).norm();
    eprintln!(
        "accel bias {:?} true {:?}",
        e.accel_bias_m_s2, sc.accel_bias_m_s2
    );
    // Bias of 0.058 m/s^2 known to a fifth of itself.
    assert!(err < 0.012, "accel bias error {err}");
}

// ------------------------------------------------------------- dead reckoning

#[test]
fn ten_second_dropout_dead_reckons_within_bound_and_recovers() {
    let mut sc = Scenario::new(weaving);
    sc.duration_s = 70.0;
    sc.dropout_s = Some((40.0, 50.0));
    let r = run(&sc);
    let mut last_std = 0.0;
    let mut worst_ratio: f64 = 0.0;
    let mut worst_err: f64 = 0.0;
    for (tr, est, health) in &r.points {
        if tr.t < 40.05 || tr.t >= 49.95 {
            continue;
        }
        let e = est.unwrap();
        assert!(
            e.position_std_m >= last_std,
            "std must grow in a dropout: t {} {} < {}",
            tr.t,
            e.position_std_m,
            last_std
        );
        last_std = e.position_std_m;
        let err = (e.state.position() - tr.s.position()).norm();
        worst_err = worst_err.max(err);
        worst_ratio = worst_ratio.max(err / e.position_std_m);
        if tr.t > 41.5 {
            assert!(
                matches!(health, NavHealth::DeadReckoning { since_s } if (since_s - 39.8).abs() < 1e-9),
                "t {}: {health:?}",
                tr.t
            );
            assert!(
                e.dead_reckoning,
                "t {}: estimate flags dead reckoning",
                tr.t
            );
        }
    }
    eprintln!(
        "dropout: worst error {worst_err:.3} m, final std {last_std:.3} m, worst error/std {worst_ratio:.2}"
    );
    // Accelerometer noise alone gives 0.03 * sqrt(10^3 / 3) = 0.55 m per
    // axis after 10 s; the error must be consistent with the reported std
    // (3-D... 2-D error within 3.5 sigma of the worst axis).
    assert!(worst_err < 1.0, "dead reckoning error {worst_err} m");
    assert!(worst_ratio < 3.5, "error/std {worst_ratio}");
    assert!(
        last_std < sc.config.limits.max_position_std_m,
        "10 s stays below the failsafe limit: {last_std}"
    );
    // Recovery within a second of the first fix back.
    let s = stats(&r, 51.0, 70.0);
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "after recovery: {s:?}");
    assert_eq!(at(&r, 51.0).2, NavHealth::Ok);
    assert!(!at(&r, 51.0).1.unwrap().dead_reckoning);
}

#[test]
fn long_dropout_becomes_uncertain_then_recovers() {
    let mut sc = Scenario::new(weaving);
    sc.duration_s = 100.0;
    sc.dropout_s = Some((30.0, 80.0));
    let r = run(&sc);
    let first_uncertain = r
        .points
        .iter()
        .find(|p| matches!(p.2, NavHealth::Uncertain { .. }))
        .expect("a 50 s dropout must pass the 1 m limit");
    let e = first_uncertain.1.unwrap();
    eprintln!(
        "uncertain at t {:.2} s, std {:.3} m",
        first_uncertain.0.t, e.position_std_m
    );
    assert!(first_uncertain.0.t > 40.0 && first_uncertain.0.t < 80.0);
    assert!(
        (e.position_std_m - 1.0).abs() < 0.01,
        "turns Uncertain as the std crosses 1 m"
    );
    assert!(first_uncertain.2.is_failsafe());
    assert!(matches!(at(&r, 79.9).2, NavHealth::Uncertain { .. }));
    // First fix back at 80.0 s is accepted (the covariance is large).
    assert_eq!(at(&r, 80.5).2, NavHealth::Ok);
    assert!(stats(&r, 82.0, 100.0).pos_rms_m < sc.gnss_pos_std_m);
}

#[test]
fn failsafe_threshold_can_be_given_per_call() {
    let mut sc = Scenario::new(weaving);
    sc.duration_s = 40.0;
    sc.dropout_s = Some((30.0, 41.0));
    let r = run(&sc);
    let t = 40.0;
    let std = r.nav.estimate(t).unwrap().position_std_m;
    let strict = NavLimits {
        max_position_std_m: std / 2.0,
        ..NavLimits::default()
    };
    let h = r.nav.health(t);
    assert!(matches!(h, NavHealth::DeadReckoning { .. }), "{h:?}");
    let h = r.nav.health_with(t, &strict);
    assert!(
        matches!(h, NavHealth::Uncertain { position_std_m, .. } if position_std_m == std),
        "{h:?} std {std}"
    );
}

// ------------------------------------------------------------------- latency

#[test]
fn gnss_latency_is_replayed_exactly() {
    let base = Scenario::new(weaving);
    let mut late = base.clone();
    late.latency_s = 0.13;
    let a = run(&base);
    let b = run(&late);
    // Same final estimate as receiving every fix without latency.
    let ea = a.nav.estimate(base.duration_s).unwrap();
    let eb = b.nav.estimate(base.duration_s).unwrap();
    let dp = (ea.state.position() - eb.state.position()).norm();
    eprintln!("latency replay difference {dp:e} m");
    assert!(dp < 1e-9 && (ea.state.psi_rad - eb.state.psi_rad).abs() < 1e-9);
    assert!(stats(&b, SETTLED_S, base.duration_s).pos_rms_m < base.gnss_pos_std_m);
}

#[test]
fn gnss_between_imu_samples_is_fused_at_its_time() {
    let mut sc = Scenario::new(weaving);
    sc.gnss_phase_s = 0.007;
    sc.latency_s = 0.0; // arrives before the IMU passes it: queued
    let r = run(&sc);
    let s = stats(&r, SETTLED_S, sc.duration_s);
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    let mut late = sc.clone();
    late.latency_s = 0.1; // arrives after: inserted in the log
    let rl = run(&late);
    let d = (r.nav.estimate(60.0).unwrap().state.position()
        - rl.nav.estimate(60.0).unwrap().state.position())
    .norm();
    assert!(d < 1e-9, "queued and replayed paths must agree: {d}");
}

#[test]
fn gnss_older_than_the_latency_buffer_is_refused() {
    let mut sc = Scenario::new(still);
    sc.duration_s = 5.0;
    let mut r = run(&sc);
    let g = GnssSample {
        time_s: 5.0 - 0.8,
        north_m: 0.0,
        east_m: 0.0,
        horizontal_accuracy_m: 0.02,
        velocity_ne_m_s: None,
        speed_accuracy_m_s: 0.0,
        heading_rad: None,
    };
    let before = r.nav.clone();
    let err = r.nav.update_gnss(&g).unwrap_err();
    assert!(
        matches!(err, NavError::TooLate { input: NavInput::Gnss, time_s, .. } if time_s == 4.2),
        "{err}"
    );
    assert!(r.nav == before, "a refused sample changes nothing");
}

#[test]
fn duplicate_gnss_is_refused() {
    let mut sc = Scenario::new(still);
    sc.duration_s = 5.0;
    let (inputs, _) = generate(&sc);
    let mut nav = Estimator::new(sc.config.clone()).unwrap();
    let mut last_g = None;
    for i in &inputs {
        match i {
            Input::Imu(s) => nav.predict_imu(s).unwrap(),
            Input::Gnss(g) => {
                nav.update_gnss(g).unwrap();
                last_g = Some(*g);
            }
        }
    }
    let err = nav.update_gnss(&last_g.unwrap()).unwrap_err();
    assert!(
        matches!(
            err,
            NavError::OutOfOrder {
                input: NavInput::Gnss,
                ..
            }
        ),
        "{err}"
    );
}

// ------------------------------------------------------------ health, errors

#[test]
fn fresh_estimator_waits_for_imu_then_fix() {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    assert_eq!(
        nav.health(0.0),
        NavHealth::Initialising {
            waiting_for: InitStage::Imu
        }
    );
    assert!(nav.estimate(0.0).is_none());
    nav.predict_imu(&ImuSample {
        time_s: 0.0,
        gyro_z_rad_s: 0.0,
        accel_fwd_m_s2: 0.0,
        accel_stbd_m_s2: 0.0,
    })
    .unwrap();
    assert_eq!(
        nav.health(0.0),
        NavHealth::Initialising {
            waiting_for: InitStage::GnssFix
        }
    );
    assert!(nav.estimate(0.0).is_none());
}

#[test]
fn static_without_dual_antenna_waits_for_heading() {
    let mut sc = Scenario::new(still);
    sc.dual_antenna_std_rad = None;
    sc.duration_s = 10.0;
    let r = run(&sc);
    let last = r.points.last().unwrap();
    assert_eq!(
        last.2,
        NavHealth::Initialising {
            waiting_for: InitStage::Heading
        }
    );
    let e = last.1.unwrap();
    assert!(!e.heading_aligned);
    // Position is still good.
    assert!((e.state.position() - last.0.s.position()).norm() < 3.0 * sc.gnss_pos_std_m);
}

#[test]
fn stale_imu_is_named_and_recovers() {
    let mut sc = Scenario::new(weaving);
    sc.duration_s = 40.0;
    sc.imu_gap_s = Some((30.0, 32.0));
    let (inputs, truth) = generate(&sc);
    let mut nav = Estimator::new(sc.config.clone()).unwrap();
    let mut saw_stale = false;
    for input in &inputs {
        match input {
            Input::Imu(s) => nav.predict_imu(s).unwrap(),
            Input::Gnss(g) => {
                nav.update_gnss(g).unwrap();
                if g.time_s > 30.3 && g.time_s < 32.0 {
                    let h = nav.health(g.time_s);
                    assert!(
                        matches!(h, NavHealth::Stale { input: NavInput::Imu, age_s } if age_s > 0.2),
                        "t {}: {h:?}",
                        g.time_s
                    );
                    assert!(h.is_failsafe() && h.to_string().contains("IMU"));
                    // GNSS keeps the position alive while the IMU is away.
                    let e = nav.estimate(g.time_s).unwrap();
                    assert!(e.state.north_m.is_finite() && e.position_std_m < 0.1);
                    saw_stale = true;
                }
            }
        }
    }
    assert!(saw_stale);
    assert_eq!(nav.health(40.0), NavHealth::Ok);
    let tr = truth.last().unwrap();
    let e = nav.estimate(tr.t).unwrap();
    assert!((e.state.position() - tr.s.position()).norm() < 3.0 * sc.gnss_pos_std_m);
}

#[test]
fn nan_imu_sample_is_refused_naming_the_field() {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    let s = ImuSample {
        time_s: 1.0,
        gyro_z_rad_s: f64::NAN,
        accel_fwd_m_s2: 0.0,
        accel_stbd_m_s2: 0.0,
    };
    let err = nav.predict_imu(&s).unwrap_err();
    assert!(
        matches!(
            err,
            NavError::NonFinite {
                input: NavInput::Imu,
                field: "gyro_z_rad_s",
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("IMU") && err.to_string().contains("gyro_z_rad_s"));
    assert_eq!(
        nav.last_imu_time_s(),
        None,
        "refused sample leaves no trace"
    );
}

#[test]
fn nan_gnss_sample_is_refused_naming_the_field() {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    let g = GnssSample {
        time_s: 1.0,
        north_m: 0.0,
        east_m: f64::INFINITY,
        horizontal_accuracy_m: 0.02,
        velocity_ne_m_s: None,
        speed_accuracy_m_s: 0.0,
        heading_rad: None,
    };
    let err = nav.update_gnss(&g).unwrap_err();
    assert!(
        matches!(
            err,
            NavError::NonFinite {
                input: NavInput::Gnss,
                field: "east_m",
                ..
            }
        ),
        "{err}"
    );
    let g2 = GnssSample {
        east_m: 0.0,
        velocity_ne_m_s: Some([0.0, f64::NAN]),
        ..g
    };
    let err = nav.update_gnss(&g2).unwrap_err();
    assert!(
        matches!(
            err,
            NavError::NonFinite {
                input: NavInput::Gnss,
                field: "velocity_ne_m_s[1]",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn absurd_samples_are_refused_as_out_of_range() {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    let s = ImuSample {
        time_s: 1.0,
        gyro_z_rad_s: 0.0,
        accel_fwd_m_s2: 500.0,
        accel_stbd_m_s2: 0.0,
    };
    let err = nav.predict_imu(&s).unwrap_err();
    assert!(
        matches!(err, NavError::OutOfRange { input: NavInput::Imu, field: "accel_fwd_m_s2", value, .. } if value == 500.0),
        "{err}"
    );
    // Heading given in centidegrees by mistake (GPS_INPUT's unit).
    let g = GnssSample {
        time_s: 1.0,
        north_m: 0.0,
        east_m: 0.0,
        horizontal_accuracy_m: 0.02,
        velocity_ne_m_s: None,
        speed_accuracy_m_s: 0.0,
        heading_rad: Some(9000.0),
    };
    let err = nav.update_gnss(&g).unwrap_err();
    assert!(
        matches!(
            err,
            NavError::OutOfRange {
                input: NavInput::Gnss,
                field: "heading_rad",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn imu_sample_not_after_the_previous_is_refused() {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    let s = ImuSample {
        time_s: 1.0,
        gyro_z_rad_s: 0.0,
        accel_fwd_m_s2: 0.0,
        accel_stbd_m_s2: 0.0,
    };
    nav.predict_imu(&s).unwrap();
    let err = nav.predict_imu(&s).unwrap_err();
    assert!(
        matches!(err, NavError::OutOfOrder { input: NavInput::Imu, time_s, last_time_s } if time_s == 1.0 && last_time_s == 1.0),
        "{err}"
    );
}

#[test]
fn gnss_outlier_is_gated_then_position_reset_after_persistent_jump() {
    let mut sc = Scenario::new(still);
    sc.duration_s = 30.0;
    let (inputs, _) = generate(&sc);
    let mut nav = Estimator::new(sc.config.clone()).unwrap();
    let mut outcomes = Vec::new();
    for input in &inputs {
        match input {
            Input::Imu(s) => nav.predict_imu(s).unwrap(),
            Input::Gnss(g) => {
                let mut g = *g;
                if g.time_s >= 20.0 {
                    g.north_m += 5.0; // the receiver jumps 5 m (wrong RTK fix) and stays
                }
                outcomes.push((g.time_s, nav.update_gnss(&g).unwrap()));
            }
        }
    }
    let jumped: Vec<_> = outcomes
        .iter()
        .filter(|(t, _)| *t >= 20.0)
        .map(|o| o.1)
        .collect();
    let count = sc.config.gnss_reject_reset_count as usize;
    for o in &jumped[..count - 1] {
        assert!(
            matches!(
                o,
                GnssOutcome::Fused {
                    position_gated: true,
                    ..
                }
            ),
            "{o:?}"
        );
    }
    assert_eq!(jumped[count - 1], GnssOutcome::Reinitialised);
    let e = nav.estimate(30.0).unwrap();
    assert!(
        (e.state.north_m - 5.0).abs() < 0.05,
        "follows the receiver after the reset: {}",
        e.state.north_m
    );
}

#[test]
fn invalid_config_is_refused_naming_the_field() {
    let cfg = NavConfig {
        accel_noise_m_s2_sqrt_hz: -1.0,
        ..NavConfig::default()
    };
    let err = Estimator::new(cfg).unwrap_err();
    assert!(
        matches!(
            err,
            NavError::InvalidConfig {
                field: "accel_noise_m_s2_sqrt_hz",
                ..
            }
        ),
        "{err}"
    );
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    let err = nav
        .set_limits(NavLimits {
            max_position_std_m: f64::NAN,
            ..NavLimits::default()
        })
        .unwrap_err();
    assert!(
        matches!(
            err,
            NavError::InvalidConfig {
                field: "limits.max_position_std_m",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn config_reads_from_toml_with_defaults() {
    let cfg: NavConfig =
        toml::from_str("gnss_antenna_body_m = [-0.4, 0.0]\n[limits]\nmax_position_std_m = 0.5\n")
            .unwrap();
    assert_eq!(cfg.gnss_antenna_body_m, [-0.4, 0.0]);
    assert_eq!(cfg.limits.max_position_std_m, 0.5);
    assert_eq!(cfg.limits.imu_timeout_s, NavLimits::default().imu_timeout_s);
    assert!(
        toml::from_str::<NavConfig>("gyro_noise = 1.0\n").is_err(),
        "unknown keys are refused"
    );
}

#[test]
fn reset_returns_to_initialising() {
    let mut sc = Scenario::new(still);
    sc.duration_s = 5.0;
    let mut r = run(&sc);
    assert_eq!(r.nav.health(5.0), NavHealth::Ok);
    r.nav.reset();
    assert_eq!(
        r.nav.health(5.0),
        NavHealth::Initialising {
            waiting_for: InitStage::Imu
        }
    );
    assert!(r.nav.estimate(5.0).is_none());
    assert!(
        r.nav == Estimator::new(sc.config.clone()).unwrap(),
        "reset equals new"
    );
    let json = serde_json::to_string(&r.nav).unwrap();
    assert!(
        serde_json::from_str::<Estimator>(&json).unwrap() == r.nav,
        "a fresh estimator snapshots too"
    );
}

// --------------------------------------------------------------- determinism

#[test]
fn same_inputs_give_identical_outputs() {
    let mut sc = Scenario::new(weaving);
    sc.latency_s = 0.1;
    sc.duration_s = 30.0;
    let a = run(&sc);
    let b = run(&sc);
    assert!(a.nav == b.nav, "identical estimator state");
    for (pa, pb) in a.points.iter().zip(&b.points) {
        assert_eq!(pa.1, pb.1);
        assert_eq!(pa.2, pb.2);
    }
}

#[test]
fn snapshot_round_trip_continues_identically() {
    let mut sc = Scenario::new(weaving);
    sc.latency_s = 0.1;
    sc.duration_s = 20.0;
    let (inputs, _) = generate(&sc);
    let feed = |nav: &mut Estimator, i: &Input| match i {
        Input::Imu(s) => nav.predict_imu(s).map(|_| ()),
        Input::Gnss(g) => nav.update_gnss(g).map(|_| ()),
    };
    let half = inputs.len() / 2;
    let mut a = Estimator::new(sc.config.clone()).unwrap();
    for i in &inputs[..half] {
        feed(&mut a, i).unwrap();
    }
    let json = serde_json::to_string(&a).unwrap();
    let mut b: Estimator = serde_json::from_str(&json).unwrap();
    assert!(a == b, "the snapshot restores the estimator exactly");
    for i in &inputs[half..] {
        feed(&mut a, i).unwrap();
        feed(&mut b, i).unwrap();
    }
    assert!(a == b, "and it continues identically");
    assert_eq!(a.estimate(20.0), b.estimate(20.0));
}

#[test]
fn estimate_extrapolates_only_up_to_the_imu_timeout() {
    let mut sc = Scenario::new(straight);
    sc.duration_s = 10.0;
    let r = run(&sc);
    let e0 = r.nav.estimate(10.0).unwrap();
    let e1 = r.nav.estimate(10.1).unwrap();
    let e9 = r.nav.estimate(19.0).unwrap();
    let moved = (e1.state.position() - e0.state.position()).norm();
    assert!((moved - 0.15).abs() < 0.01, "0.1 s at 1.5 m/s: {moved}");
    let limit = sc.config.limits.imu_timeout_s;
    let held = (e9.state.position() - e0.state.position()).norm();
    assert!(
        (held - 1.5 * limit).abs() < 0.02,
        "held at the timeout: {held}"
    );
    assert!(matches!(
        r.nav.health(19.0),
        NavHealth::Stale {
            input: NavInput::Imu,
            ..
        }
    ));
}

#[test]
fn covariance_is_symmetric_and_matches_the_reported_stds() {
    let sc = Scenario::new(weaving);
    let r = run(&sc);
    let e = r.nav.estimate(sc.duration_s).unwrap();
    let c = e.covariance;
    assert!((c - c.transpose()).abs().max() < 1e-15);
    assert!((c[(2, 2)].sqrt() - e.heading_std_rad).abs() < 1e-12);
    assert!(e.position_std_m >= c[(0, 0)].sqrt() && e.position_std_m >= c[(1, 1)].sqrt());
    assert!(c.diagonal().iter().all(|d| *d > 0.0));
}

#[test]
fn health_text_fits_one_statustext() {
    let all = [
        NavHealth::Ok,
        NavHealth::Initialising {
            waiting_for: InitStage::Imu,
        },
        NavHealth::Initialising {
            waiting_for: InitStage::GnssFix,
        },
        NavHealth::Initialising {
            waiting_for: InitStage::Heading,
        },
        NavHealth::DeadReckoning { since_s: 123456.7 },
        NavHealth::Stale {
            input: NavInput::Imu,
            age_s: f64::MAX,
        },
        NavHealth::Uncertain {
            position_std_m: 1.0e9,
            heading_std_rad: std::f64::consts::PI,
        },
    ];
    for h in all {
        let text = h.to_string();
        assert!(text.len() <= 50, "{text:?} is {} characters", text.len());
    }
}

#[test]
fn gnss_queued_for_an_imu_that_stops_is_still_fused() {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    let imu = |t: f64| ImuSample {
        time_s: t,
        gyro_z_rad_s: 0.0,
        accel_fwd_m_s2: 0.0,
        accel_stbd_m_s2: 0.0,
    };
    let fix = |t: f64, north_m: f64| GnssSample {
        time_s: t,
        north_m,
        east_m: 0.0,
        horizontal_accuracy_m: 0.02,
        velocity_ne_m_s: Some([0.0, 0.0]),
        speed_accuracy_m_s: 0.02,
        heading_rad: Some(0.0),
    };
    for k in 0..=50 {
        nav.predict_imu(&imu(k as f64 * 0.02)).unwrap();
    }
    nav.update_gnss(&fix(1.0, 0.0)).unwrap();
    // Ahead of the IMU by less than its timeout: queued; then the IMU stops.
    assert_eq!(
        nav.update_gnss(&fix(1.1, 0.0)).unwrap(),
        GnssOutcome::Queued
    );
    // Next fix finds the IMU stale: the queued one is fused first, by coasting.
    assert!(matches!(
        nav.update_gnss(&fix(1.3, 0.0)).unwrap(),
        GnssOutcome::Fused { .. }
    ));
    assert_eq!(nav.last_gnss_fused_time_s(), Some(1.3));
    assert!(matches!(
        nav.health(1.3),
        NavHealth::Stale {
            input: NavInput::Imu,
            ..
        }
    ));
    assert!(nav.update_gnss(&fix(1.1, 0.0)).is_err(), "fused once only");
}

#[test]
fn gyro_bias_converges_without_dual_antenna_when_moving() {
    let mut sc = Scenario::new(moving_off);
    sc.dual_antenna_std_rad = None;
    sc.duration_s = 120.0;
    let r = run(&sc);
    let e = r.points.last().unwrap().1.unwrap();
    let err = (e.gyro_bias_rad_s - sc.gyro_bias_rad_s).abs();
    let sd = r.nav.core.p[(ekf::BG, ekf::BG)].sqrt();
    eprintln!("course-only gyro bias error {err:.2e}, reported std {sd:.2e}");
    // Only the course (0.1 rad per fix) observes heading: a bias of
    // 0.01 rad/s must still be known to a tenth of itself in 2 min, and the
    // error must agree with the reported std.
    assert!(err < 1.0e-3, "bias error {err}");
    assert!(err < 3.0 * sd, "error {err} vs std {sd}");
}

#[test]
fn gyro_bias_without_dual_antenna_absorbs_little_of_the_sideslip_rate() {
    let mut sc = Scenario::new(weaving_after_run_up);
    sc.dual_antenna_std_rad = None;
    sc.duration_s = 120.0;
    let r = run(&sc);
    let e = r.points.last().unwrap().1.unwrap();
    let err = (e.gyro_bias_rad_s - sc.gyro_bias_rad_s).abs();
    // Course = heading + sideslip beta(t); the filter cannot tell d(beta)/dt
    // from a gyro bias. Largest |d beta / dt| of the run, by differences:
    let beta: Vec<f64> = r
        .points
        .iter()
        .map(|p| p.0.s.v_m_s.atan2(p.0.s.u_m_s))
        .collect();
    let dt = r.points[1].0.t - r.points[0].0.t;
    let max_beta_rate = beta
        .windows(2)
        .map(|w| ((w[1] - w[0]) / dt).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "course-only weaving gyro bias error {err:.2e}, max sideslip rate {max_beta_rate:.3} rad/s"
    );
    // The bias estimate takes up less than a tenth of that rate.
    assert!(err < 0.1 * max_beta_rate, "bias error {err}");
}

#[test]
fn position_only_gnss_still_tracks() {
    let mut sc = Scenario::new(weaving);
    sc.no_gnss_velocity = true;
    let r = run(&sc);
    let s = stats(&r, SETTLED_S, sc.duration_s);
    eprintln!("position only: {s:?}");
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert!(s.heading_rms_rad < 0.01, "{s:?}");
    // Velocity from differentiated 2 cm fixes at 5 Hz plus the IMU: within
    // twice the RTK velocity noise.
    assert!(s.vel_ne_rms_m_s < 2.0 * sc.gnss_vel_std_m_s, "{s:?}");
}

#[test]
fn heading_aligns_once_the_boat_speeds_up_under_thrust() {
    let mut sc = Scenario::new(moving_off);
    sc.dual_antenna_std_rad = None;
    let r = run(&sc);
    assert_eq!(
        at(&r, 9.0).2,
        NavHealth::Initialising {
            waiting_for: InitStage::Heading
        }
    );
    let first_ok = r
        .points
        .iter()
        .find(|p| p.2 == NavHealth::Ok)
        .expect("aligns when moving");
    // Aligned by the speed-up: 0.3 m/s of velocity change is first seen at
    // the 5 Hz fix 0.6 s into the run-up (u(10.6) = 0.31 m/s).
    eprintln!("heading aligned, health ok at t {:.2} s", first_ok.0.t);
    assert!(
        first_ok.0.t > 10.5 && first_ok.0.t < 11.0,
        "t {}",
        first_ok.0.t
    );
    let s = stats(&r, 30.0, sc.duration_s);
    eprintln!("moving off: {s:?}");
    assert!(s.heading_rms_rad < 0.02, "{s:?}");
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert_eq!(r.points.last().unwrap().2, NavHealth::Ok);
}

// ------------------------------------------------- single-antenna alignment

/// Regression: the course of a boat drifting in a current set its heading
/// (90 degrees wrong here: the drift is across the bow).
#[test]
fn drift_in_a_current_never_aligns_the_heading() {
    let mut sc = Scenario::new(drifting);
    sc.dual_antenna_std_rad = None;
    sc.duration_s = 30.0;
    let r = run(&sc);
    // From the first fix on (t = 0) and the first IMU step.
    assert!(
        r.points.iter().filter(|p| p.0.t > 0.1).all(|p| p.2
            == NavHealth::Initialising {
                waiting_for: InitStage::Heading
            }),
        "drift at 0.6 m/s must never align the heading"
    );
}

#[test]
fn speed_up_under_thrust_in_a_cross_current_aligns_within_10_deg() {
    let mut sc = Scenario::new(moving_off_in_cross_current);
    sc.dual_antenna_std_rad = None;
    sc.duration_s = 20.0;
    let r = run(&sc);
    let first = r
        .points
        .iter()
        .find(|p| p.1.is_some_and(|e| e.heading_aligned))
        .expect("the run-up aligns the heading");
    let e = first.1.unwrap();
    let err = wrap_pi(e.state.psi_rad - first.0.s.psi_rad).abs();
    // The course then is about 60 deg off the bow; the velocity change is
    // not: it is the hull's own acceleration. What is left is the unknown
    // accelerometer bias (0.058 m/s^2 here) over the 0.6 s span and 0.3 m/s:
    // 0.12 rad at most.
    eprintln!(
        "aligned at t {:.2} s, heading error {:.2} deg, course off the bow {:.1} deg",
        first.0.t,
        err.to_degrees(),
        first.0.s.v_m_s.atan2(first.0.s.u_m_s).to_degrees()
    );
    assert!(
        err < 10f64.to_radians(),
        "heading error {} deg",
        err.to_degrees()
    );
    // Honest std: the error within 3 sigma.
    assert!(
        err < 3.0 * e.heading_std_rad,
        "error {err} vs std {}",
        e.heading_std_rad
    );
    assert!(first.0.t > 10.0 && first.0.t < 11.0, "t {}", first.0.t);
}

#[test]
fn push_from_abeam_does_not_align_the_heading() {
    let mut sc = Scenario::new(pushed_sideways);
    sc.dual_antenna_std_rad = None;
    sc.duration_s = 20.0;
    let r = run(&sc);
    // 0.6 m/s of velocity change, but sideways: not a speed-up under thrust.
    assert_eq!(
        r.points.last().unwrap().2,
        NavHealth::Initialising {
            waiting_for: InitStage::Heading
        }
    );
}

// ------------------------------------------------------- yaw rate, IMU rate

/// The state's r is the bias-corrected gyro of the newest sample, with no
/// filter delay; the low-passed copy is reported separately.
#[test]
fn yaw_rate_is_the_unfiltered_bias_corrected_gyro() {
    let sc = Scenario::new(still);
    let mut sc = sc;
    sc.duration_s = 20.0;
    let r = run(&sc);
    let mut nav = r.nav;
    let bias = nav.estimate(20.0).unwrap().gyro_bias_rad_s;
    let step = ImuSample {
        time_s: 20.02,
        gyro_z_rad_s: 0.5,
        accel_fwd_m_s2: 0.0,
        accel_stbd_m_s2: 0.0,
    };
    nav.predict_imu(&step).unwrap();
    let e = nav.estimate(20.02).unwrap();
    assert!(
        (e.state.r_rad_s - (0.5 - e.gyro_bias_rad_s)).abs() < 1e-12,
        "r {} for gyro 0.5 and bias {}",
        e.state.r_rad_s,
        e.gyro_bias_rad_s
    );
    assert!((e.gyro_bias_rad_s - bias).abs() < 1e-6);
    // The display copy lags: one 0.02 s step of a 0.05 s low-pass is 33 %.
    let lag = 1.0 - (-0.02f64 / 0.05).exp();
    assert!(
        (e.yaw_rate_filtered_rad_s - lag * 0.5).abs() < 0.02,
        "filtered {}",
        e.yaw_rate_filtered_rad_s
    );
}

/// A 5 Hz IMU (the paper's platform rate) is integrated, not taken for a
/// string of gaps: with 0.1 s as the only step limit every 0.2 s step used
/// to be coasted.
#[test]
fn five_hz_imu_is_integrated_not_coasted() {
    let mut sc = Scenario::new(weaving);
    sc.imu_hz = 5.0;
    let r = run(&sc);
    assert!(
        (r.nav.imu_period_s().unwrap() - 0.2).abs() < 1e-9,
        "observed period"
    );
    assert!(
        r.nav.imu_step_limit_s() >= 0.2 * 2.0,
        "limit {}",
        r.nav.imu_step_limit_s()
    );
    assert!(
        r.points
            .iter()
            .filter(|p| p.0.t > 1.0)
            .all(|p| p.2 == NavHealth::Ok),
        "never stale between 5 Hz samples"
    );
    let s = stats(&r, SETTLED_S, sc.duration_s);
    eprintln!("5 Hz IMU weaving: {s:?}");
    assert!(s.pos_rms_m < sc.gnss_pos_std_m, "{s:?}");
    assert!(s.heading_rms_rad < 0.01, "{s:?}");
    assert!(s.vel_ne_rms_m_s < 1.5 * sc.gnss_vel_std_m_s, "{s:?}");
    // Per-sample gyro noise at 5 Hz: 1e-3 * sqrt(5) = 2.2e-3 rad/s.
    assert!(s.r_rms_rad_s < 2.0 * 2.3e-3, "{s:?}");
}

/// Two lost samples in a row of a 5 Hz IMU are a gap: coasted, not one step.
#[test]
fn imu_step_limit_follows_the_observed_rate_and_is_capped() {
    let mut nav = Estimator::new(NavConfig::default()).unwrap();
    assert_eq!(nav.imu_step_limit_s(), NavConfig::default().imu_max_step_s);
    for k in 0..20 {
        nav.predict_imu(&ImuSample {
            time_s: 0.2 * f64::from(k),
            gyro_z_rad_s: 0.0,
            accel_fwd_m_s2: 0.0,
            accel_stbd_m_s2: 0.0,
        })
        .unwrap();
    }
    assert!((nav.imu_step_limit_s() - 0.5).abs() < 1e-9);
    assert!((nav.imu_timeout_s(&NavLimits::default()) - 0.5).abs() < 1e-9);
    // A 1 Hz IMU would need 2.5 s: capped at 0.5 s.
    let mut slow = Estimator::new(NavConfig::default()).unwrap();
    for k in 0..20 {
        slow.predict_imu(&ImuSample {
            time_s: f64::from(k),
            gyro_z_rad_s: 0.0,
            accel_fwd_m_s2: 0.0,
            accel_stbd_m_s2: 0.0,
        })
        .unwrap();
    }
    assert!((slow.imu_step_limit_s() - 0.5).abs() < 1e-9);
}

// ------------------------------------------------------------ smoothed output

/// [`run`] on the steering estimate of a loop ticking every `loop_period_s`.
fn run_steering(sc: &Scenario, loop_period_s: f64) -> Run {
    run_reading(sc, |nav, t| nav.steering_estimate(t, loop_period_s))
}

/// After settling, the RMS change of the velocity over ground from the
/// tick of a fix to the next one (the fix is fused in between).
fn velocity_step_at_fixes(r: &Run, gnss_period_s: f64) -> f64 {
    let tail: Vec<_> = r.points.iter().filter(|p| p.0.t >= SETTLED_S).collect();
    let at_fix = |t: f64| ((t / gnss_period_s) - (t / gnss_period_s).round()).abs() < 1e-6;
    let steps: Vec<f64> = tail
        .windows(2)
        // The fix at w[0]'s time arrives after that tick's estimate.
        .filter(|w| at_fix(w[0].0.t))
        .map(|w| {
            let v = |p: &(Truth, Option<NavEstimate>, NavHealth)| {
                Vector2::from(p.1.expect("estimate after the first fix").velocity_ne_m_s)
            };
            (v(w[1]) - v(w[0])).norm_squared()
        })
        .collect();
    (steps.iter().sum::<f64>() / steps.len() as f64).sqrt()
}

#[test]
fn steering_estimate_spreads_each_fix_over_the_ticks_between_fixes() {
    // 50 Hz control on 5 Hz GNSS: ten ticks per fix.
    let sc = Scenario::new(weaving);
    let (raw, steer) = (run(&sc), run_steering(&sc, 0.02));
    let gnss_period_s = 1.0 / sc.gnss_hz;
    let (raw_step, step) = (
        velocity_step_at_fixes(&raw, gnss_period_s),
        velocity_step_at_fixes(&steer, gnss_period_s),
    );
    let (a, b) = (
        stats(&raw, SETTLED_S, sc.duration_s),
        stats(&steer, SETTLED_S, sc.duration_s),
    );
    eprintln!("velocity step at a fix {raw_step:.4} -> {step:.4} m/s; {a:?} -> {b:?}");
    // Across a fix the filter's output jumps by the correction (about
    // 0.02 m/s here) on top of one tick's IMU noise (about 0.008 m/s, the
    // same at every other tick); the steering output is continuous there
    // and moves by the IMU step and a fifth of the previous offset only.
    assert!(step < 0.6 * raw_step, "{step} vs {raw_step}");
    // The delay costs little: still within the GNSS noise, as the filter.
    assert!(
        b.pos_rms_m < sc.gnss_pos_std_m && b.pos_rms_m < 1.2 * a.pos_rms_m,
        "{b:?} vs {a:?}"
    );
    assert!(
        b.vel_ne_rms_m_s < sc.gnss_vel_std_m_s && b.vel_ne_rms_m_s < 1.2 * a.vel_ne_rms_m_s,
        "{b:?} vs {a:?}"
    );
}

#[test]
fn steering_estimate_is_the_filter_when_the_loop_is_as_slow_as_the_fixes() {
    // 5 Hz control on 5 Hz GNSS: every tick is a fix, nothing to spread.
    let sc = Scenario::new(weaving);
    assert_eq!(run(&sc).points, run_steering(&sc, 0.2).points);
    // Smoothing off: the same at 50 Hz.
    let mut off = Scenario::new(weaving);
    off.config.fix_smoothing_s = 0.0;
    assert_eq!(run(&off).points, run_steering(&off, 0.02).points);
}
