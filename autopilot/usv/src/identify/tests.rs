//! Identification on the truth boat, open loop in thrust, from the
//! estimator's state (never the truth): lockstep, in-process.

use super::fit::{self, FitSetup, Segment, ix};
use super::*;
use crate::sim::scenario::Scenario;
use autopilot::nav::{GnssSample, ImuSample};
use autopilot::pipeline::Pipeline;

/// Which manoeuvres the open-loop schedule flies.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Schedule {
    /// Surge steps, 20/20 zig-zag, turning circles both ways.
    Full,
    /// Surge steps only (no sway, no yaw).
    SurgeOnly,
}

/// Truth multipliers on the default boat's totals (the nominal model):
/// [m11, m22, m33, d11, d22, d33, lag]; the rest of the truth boat of `bow`
/// (couplings, quadratic damping, deadband, scales, current, wind, waves) stays.
pub(crate) type Truth = [f64; 7];

fn scenario(truth: &Truth, seed: u64) -> Scenario {
    let base = Scenario::load("bow", &[]).unwrap();
    let h = &base.world.hull;
    let d = VesselParams::default();
    // Totals m11 = m - X_udot, m22 = m - Y_vdot share the rigid mass: it is
    // kept below both and the added masses make up the rest.
    let m11 = d.m11_kg * truth[0];
    let m22 = d.m22_kg * truth[1];
    let m33 = d.m33_kg_m2 * truth[2];
    let rigid = h.rigid_mass_kg.min(0.9 * m11).min(0.9 * m22);
    let iz = h.yaw_inertia_kg_m2.min(0.5 * m33);
    let sets = vec![
        // Identification runs are flown on a calm day: the fit models a
        // current, not wind or waves (they stay in the residual).
        "world.environment.wind.force_n=0.0".to_string(),
        "world.environment.wind.gust_std_n=0.0".to_string(),
        "world.environment.waves.amplitude_n=0.0".to_string(),
        format!("world.seed={seed}"),
        format!("world.hull.rigid_mass_kg={rigid}"),
        format!("world.hull.added_mass_surge_kg={}", m11 - rigid),
        format!("world.hull.added_mass_sway_kg={}", m22 - rigid),
        format!("world.hull.yaw_inertia_kg_m2={iz}"),
        format!("world.hull.added_inertia_yaw_kg_m2={}", m33 - iz),
        format!("world.hull.d11_n_s_m={}", d.d11_n_s_m * truth[3]),
        format!("world.hull.d22_n_s_m={}", d.d22_n_s_m * truth[4]),
        format!("world.hull.d33_n_m_s={}", d.d33_n_m_s * truth[5]),
        format!(
            "world.thrusters.time_constant_s={}",
            d.thruster_tau_s * truth[6]
        ),
    ];
    Scenario::load("bow", &sets).unwrap()
}

/// The truth values the fit should find: [m11, m22, m33, d11, d22, d33, lag].
pub(crate) fn truth_values(s: &Scenario) -> [f64; 7] {
    let m = s.world.hull.total_inertia();
    [
        m.x,
        m.y,
        m.z,
        s.world.hull.d11_n_s_m,
        s.world.hull.d22_n_s_m,
        s.world.hull.d33_n_m_s,
        s.world.thrusters.time_constant_s,
    ]
}

/// Flies the schedule open loop in thrust on the scenario's world and logs
/// the estimator's state at the control rate.
pub(crate) fn fly(s: &Scenario, schedule: Schedule) -> Segment {
    let mut pipeline = Pipeline::new(s.pipeline.clone()).unwrap();
    let mut plant = physics::Plant::new(s.world.clone(), physics::BodyState::default()).unwrap();
    let dt = s.pipeline.dt_s();
    let end = match schedule {
        Schedule::Full => 150.0,
        Schedule::SurgeOnly => 60.0,
    };
    let steps = (end / dt).round() as usize;
    let mut seg = Segment {
        source: "open-loop".into(),
        ..Default::default()
    };
    let mut zig = 1.0;
    let mut psi0 = None;
    let mut hold = None;
    for k in 0..=steps {
        let t = k as f64 * dt;
        let readings = plant.drain_sensor_readings();
        for imu in &readings.imu {
            let _ = pipeline.on_imu(&ImuSample {
                time_s: imu.time_of_validity_s,
                gyro_z_rad_s: imu.yaw_rate_rad_s,
                accel_fwd_m_s2: imu.accel_forward_m_s2,
                accel_stbd_m_s2: imu.accel_starboard_m_s2,
            });
        }
        let g = &s.world.sensors.gnss;
        for r in &readings.gnss {
            let _ = pipeline.on_gnss(&GnssSample {
                time_s: r.time_of_validity_s,
                north_m: r.north_m,
                east_m: r.east_m,
                horizontal_accuracy_m: g.position_sigma_m,
                velocity_ne_m_s: Some([r.velocity_north_m_s, r.velocity_east_m_s]),
                speed_accuracy_m_s: g.velocity_sigma_m_s,
                heading_rad: r.heading_rad,
            });
        }
        let est = pipeline.steering_estimate(t).map(|e| e.state);
        // Surge steps are flown on a held heading (the helmsman's or the
        // autopilot's): differential thrust from the heading and yaw rate.
        let (psi, r) = est.map_or((0.0, 0.0), |e| (e.psi_rad, e.r_rad_s));
        let p_hold = *hold.get_or_insert(psi);
        let hold_n =
            (-60.0 * autopilot::state::wrap_pi(psi - p_hold) - 40.0 * r).clamp(-25.0, 25.0);
        let held = |f: f64| [f + hold_n, f - hold_n];
        // The schedule (surge steps, 20/20 zig-zag on the estimated heading, circles).
        let cmd: [f64; 2] = if t < 4.0 {
            [0.0, 0.0]
        } else if t < 14.0 {
            held(60.0)
        } else if t < 24.0 {
            held(90.0)
        } else if t < 30.0 {
            held(15.0)
        } else if t < 40.0 || schedule == Schedule::SurgeOnly {
            if t < 40.0 {
                held(75.0)
            } else if t < 50.0 {
                held(35.0)
            } else {
                held(85.0)
            }
        } else if t < 90.0 {
            let psi = est.map_or(0.0, |e| e.psi_rad);
            let p0 = *psi0.get_or_insert(psi);
            let dev = autopilot::state::wrap_pi(psi - p0);
            if zig > 0.0 && dev > 20f64.to_radians() {
                zig = -1.0;
            } else if zig < 0.0 && dev < -20f64.to_radians() {
                zig = 1.0;
            }
            [70.0 + zig * 40.0, 70.0 - zig * 40.0]
        } else if t < 115.0 {
            [110.0, 10.0]
        } else if t < 140.0 {
            [10.0, 110.0]
        } else {
            [0.0, 0.0]
        };
        if let Some(e) = est {
            seg.t_s.push(t);
            seg.psi_rad.push(e.psi_rad);
            seg.nu.push([e.u_m_s, e.v_m_s, e.r_rad_s]);
            seg.cmd_n.push(cmd);
        }
        if k < steps {
            plant.step(cmd[0], cmd[1], dt).unwrap();
        }
    }
    seg
}

fn report(label: &str, truth: &[f64; 7], f: &fit::Fit) -> [f64; 7] {
    let got = [
        f.value[ix::M11],
        f.value[ix::M22],
        f.value[ix::M33],
        f.value[ix::D11],
        f.value[ix::D22],
        f.value[ix::D33],
        f.value[ix::TAU],
    ];
    let err: Vec<f64> = (0..7).map(|i| got[i] / truth[i] - 1.0).collect();
    eprintln!(
        "{label}: errors m11 {:+.1} %, m22 {:+.1} %, m33 {:+.1} %, d11 {:+.1} %, d22 {:+.1} %, d33 {:+.1} %, lag {:+.1} %\n{}",
        100.0 * err[0],
        100.0 * err[1],
        100.0 * err[2],
        100.0 * err[3],
        100.0 * err[4],
        100.0 * err[5],
        100.0 * err[6],
        table(f)
    );
    let mut e = [0.0; 7];
    e.copy_from_slice(&err);
    e
}

/// The floor: m11, m33, d11, d33 and the lag within 10 %, m22 and d22 within 20 %.
/// Returns what misses it.
fn floor_misses(label: &str, e: &[f64; 7]) -> Vec<String> {
    let bound = [0.10, 0.20, 0.10, 0.10, 0.20, 0.10, 0.10];
    let names = ["m11", "m22", "m33", "d11", "d22", "d33", "thruster lag"];
    (0..7)
        .filter(|&i| e[i].abs() > bound[i])
        .map(|i| {
            format!(
                "{label}: {} off by {:+.1} % (floor {:.0} %)",
                names[i],
                100.0 * e[i],
                100.0 * bound[i]
            )
        })
        .collect()
}

fn assert_floor(label: &str, e: &[f64; 7]) {
    let misses = floor_misses(label, e);
    assert!(misses.is_empty(), "{}", misses.join("; "));
}

fn identify_point(label: &str, truth: &Truth, seed: u64) -> [f64; 7] {
    let s = scenario(truth, seed);
    let seg = fly(&s, Schedule::Full);
    let (f, _) = identify_segments(&[seg], &FitSetup::nominal(), false)
        .unwrap_or_else(|e| panic!("{label}: refused: {e}"));
    report(label, &truth_values(&s), &f)
}

#[test]
fn identifies_a_truth_boat_40_percent_off_from_the_estimate() {
    // Heavier and less damped in surge, lighter and more damped in sway,
    // more yaw inertia and damping, faster motors; the truth boat's
    // couplings, quadratic damping, deadband, unequal propellers, current.
    let truth = [1.4, 0.7, 1.2, 0.6, 1.3, 1.4, 0.7];
    let e = identify_point("point 3", &truth, 12);
    assert_floor("point 3", &e);
}

#[test]
#[ignore = "six more truth points, ~1 min in a release build (minutes in debug); all meet the floor, point 4 nearest (d22 +15.6 %, d33 +8.6 %)"]
fn identifies_truth_boats_across_the_box() {
    let points: [(&str, Truth); 6] = [
        ("point A", [1.4, 1.35, 0.65, 0.7, 1.4, 1.3, 1.4]),
        ("point 1", [0.6, 0.6, 1.4, 1.4, 0.6, 0.7, 0.6]),
        ("point 2", [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
        ("point 4", [0.7, 1.4, 0.6, 1.3, 0.7, 0.6, 1.3]),
        ("point 5", [1.2, 1.2, 1.4, 0.8, 0.8, 0.6, 1.2]),
        ("point 6", [0.8, 0.65, 0.7, 1.4, 1.4, 1.2, 0.8]),
    ];
    let seeds = [3, 10, 11, 13, 14, 15];
    let mut misses = Vec::new();
    for ((label, t), seed) in points.iter().zip(seeds) {
        let e = identify_point(label, t, seed);
        misses.extend(floor_misses(label, &e));
    }
    assert!(misses.is_empty(), "{}", misses.join("\n"));
}

/// Writes a segment as a log with run.csv's column names.
fn write_log(path: &std::path::Path, seg: &Segment) {
    let mut text = String::from(
        "t_s,est_north_m,est_east_m,est_psi_rad,est_u_m_s,est_v_m_s,est_r_rad_s,cmd_left_n,cmd_right_n,neutral\n",
    );
    for k in 0..seg.len() {
        let [u, v, r] = seg.nu[k];
        let [l, rr] = seg.cmd_n[k];
        text += &format!(
            "{},0,0,{},{u},{v},{r},{l},{rr},false\n",
            seg.t_s[k], seg.psi_rad[k]
        );
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn surge_steps_alone_are_refused_naming_m22_and_nothing_is_written() {
    let s = scenario(&[1.0; 7], 5);
    let seg = fly(&s, Schedule::SurgeOnly);
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("surge.csv");
    write_log(&log, &seg);
    let out = dir.path().join("vessel.toml");
    let e = run_identify(&IdentifyArgs {
        logs: vec![log.clone()],
        out: Some(out.clone()),
        plot: None,
        fix: vec![],
    })
    .unwrap_err();
    let msg = e.to_string();
    assert_eq!(e.exit_code(), 2, "{msg}");
    assert!(msg.contains(&log.display().to_string()), "{msg}");
    assert!(
        msg.contains("m22 not identifiable: too little sway; run a zig-zag"),
        "{msg}"
    );
    assert!(!out.exists(), "a refused log writes no vessel");
}

#[test]
fn written_vessel_loads_through_config_scenario_and_vessel_loader() {
    let mut value = FitSetup::nominal().start;
    value[ix::M11] = 80.125;
    value[ix::M22] = 171.5;
    value[ix::D22Q] = -0.5;
    value[ix::TAU] = 0.1375;
    let f = fit::Fit {
        value,
        ci95: [0.1; ix::N],
        fixed: [false; ix::N],
        scale_gauge: true,
        spacing_m: 0.8,
        limits_n: [110.0, 60.0],
        rms: [0.01; 3],
        correlation_inflation: 1.0,
        speed95: [2.0, 0.3, 0.6],
        samples: 1000,
        evaluations: 1,
    };
    let (_, base) =
        setup_from_fixes(&["thrust_fwd_max_n=110".into(), "thrust_rev_max_n=60".into()]).unwrap();
    let vessel = f.vessel(&base);
    assert_eq!(
        vessel.d22q_n_s2_m2, 0.0,
        "negative quadratic damping written as 0"
    );
    assert_eq!(vessel.thrust_fwd_max_n, 110.0);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("vessel.toml");
    let text = vessel_toml(&f, &vessel, std::slice::from_ref(&path)).unwrap();
    std::fs::write(&path, &text).unwrap();
    // `--config FILE` (usv sitl / usv run).
    let cfg = crate::config::UsvConfig::load(Some(&path)).unwrap();
    assert_eq!(cfg.pipeline.model, vessel);
    // A scenario with the file appended: its `pipeline.model`.
    let (_, bow) = crate::sim::scenario::BUILT_IN
        .iter()
        .find(|(n, _)| *n == "bow")
        .unwrap();
    let scen = dir.path().join("mine.toml");
    std::fs::write(&scen, format!("{bow}\n{text}")).unwrap();
    let sc = Scenario::load(scen.to_str().unwrap(), &[]).unwrap();
    assert_eq!(sc.pipeline.model, vessel);
    // The vessel loader (bare fields or [pipeline.model]).
    assert_eq!(load_vessel_toml(&path).unwrap(), vessel);
    let bare = dir.path().join("bare.toml");
    std::fs::write(&bare, toml::to_string(&vessel).unwrap()).unwrap();
    assert_eq!(load_vessel_toml(&bare).unwrap(), vessel);
}
