//! `usv sim` end to end: the paper's and the realistic floors (docs/paper-notes.md, acceptance floors),
//! the output files, and the errors a user sees. Lockstep simulated time:
//! nothing here depends on how fast the machine is.

use std::path::Path;

use serde_json::Value;

mod common;
use common::usv;

fn sim(args: &[&str]) -> Value {
    let mut all = vec!["sim"];
    all.extend_from_slice(args);
    let out = usv(&all);
    assert!(
        out.status.success(),
        "usv {all:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("summary is JSON")
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary has no number `{key}`: {v}"))
}

#[test]
fn paper_scenario_meets_the_papers_floors() {
    let s = sim(&["--scenario", "paper"]);
    // docs/paper-notes.md: with ideal thrusters the corrected law drives the look-ahead
    // error to 8e-5 m at 1 kHz; the floor is <= 5 mm.
    assert!(
        f(&s, "rms_lookahead_error_m") <= 0.005,
        "look-ahead error: {s}"
    );
    // The exact observer discretisation tracks eq. 49 (0.01 N, slow) to well below 1 mN.
    assert!(f(&s, "rms_observer_error_n") <= 1e-3, "observer error: {s}");
    // Eq. 41: H_d never rises once converged (tolerance: 1 mm of look-ahead error).
    assert_eq!(
        s["hd_increase_count"].as_u64(),
        Some(0),
        "H_d increased: {s}"
    );
    // The paper's design keeps the look-ahead point on p_d: the CG trails it by delta.
    assert!(
        (f(&s, "rms_cg_error_m") - 0.5).abs() < 0.01,
        "CG should trail by delta = 0.5 m: {s}"
    );
    assert_eq!(s["nan_seen"], Value::Bool(false));
    // Sway, the zero dynamics, stays bounded (peak during the initial transient).
    assert!(f(&s, "max_sway_m_s") < 10.0, "sway unbounded: {s}");
}

/// `--set` overrides that make the truth equal to the nominal model: the
/// default hull and thrusters (empty tables take the defaults) and the GNSS
/// antenna at the CG.
const NOMINAL_TRUTH: &[&str] = &[
    "--set",
    "world.hull={}",
    "--set",
    "world.thrusters={}",
    "--set",
    "world.sensors.gnss.antenna_body_m=[0.0, 0.0]",
    "--set",
    "pipeline.nav.gnss_antenna_body_m=[0.0, 0.0]",
];

#[test]
fn bow_on_the_nominal_boat_meets_the_realistic_floors_and_beats_the_baseline() {
    // The nominal numbers hold: the bow's world (limits, lag, current, wind,
    // waves, sensors) with the truth hull and thrusters equal to the model.
    let mut args = vec!["--scenario", "bow", "--seed", "1"];
    args.extend_from_slice(NOMINAL_TRUTH);
    let ida = sim(&args);
    args.extend_from_slice(&["--controller", "los-pid"]);
    let base = sim(&args);
    assert_eq!(ida["controller"], "ida-pbc");
    assert_eq!(base["controller"], "los-pid");
    for s in [&ida, &base] {
        assert_eq!(s["nan_seen"], Value::Bool(false), "NaN: {s}");
        // Sway is the uncontrolled zero dynamics: bounded by what the hull can do.
        assert!(f(s, "max_sway_m_s") < 1.5, "sway unbounded: {s}");
    }
    let (cg, cg_base) = (f(&ida, "rms_cg_error_m"), f(&base, "rms_cg_error_m"));
    assert!(cg <= 0.20, "IDA-PBC CG RMS {cg} m above 0.20 m: {ida}");
    assert!(
        cg <= 0.8 * cg_base,
        "IDA-PBC CG RMS {cg} m not below 0.8 x baseline {cg_base} m"
    );
    assert!(
        f(&ida, "rms_lookahead_error_m") <= 0.05,
        "look-ahead RMS: {ida}"
    );
    assert!(
        f(&ida, "max_thrust_n") <= 119.7 + 1e-9,
        "thrust above the limit: {ida}"
    );
}

/// The envelope corner that flew a period-two full-moment relay: circle at
/// 5 Hz on the lightest hull (every mass x0.7) with dampings x1.5, maximal
/// quadratic damping and 0.05 s thrusters at x1.1. The one-step
/// shift-heading filter (w Ts = 0.8) had a mode at -0.49 and carried the
/// sway estimate's alternation into the yaw moment: 5.9 m, 99.8 %
/// saturated, against LOS-PID's 0.022 m. The envelope's floors there: CG
/// RMS <= 0.20 m at 5 Hz and <= LOS-PID + 0.01 m.
#[test]
fn circle_at_5_hz_on_the_light_heavily_damped_corner_does_not_relay() {
    let sets = [
        "world.hull.rigid_mass_kg=46.2",
        "world.hull.yaw_inertia_kg_m2=13.3",
        "world.hull.added_mass_surge_kg=4.62",
        "world.hull.added_mass_sway_kg=69.3",
        "world.hull.added_inertia_yaw_kg_m2=24.15",
        "world.hull.d11_n_s_m=105",
        "world.hull.d22_n_s_m=180",
        "world.hull.d33_n_m_s=64.05",
        "world.hull.d11q_n_s2_m2=30",
        "world.hull.d22q_n_s2_m2=80",
        "world.hull.d33q_n_m_s2=20",
        "world.thrusters.time_constant_s=0.05",
        "world.thrusters.thrust_scale_left=1.045",
        "world.thrusters.thrust_scale_right=1.1",
        "world.environment.current.speed_m_s=0",
        "pipeline.params.loop_rate_hz=5",
    ];
    let mut args = vec!["--scenario", "circle", "--seed", "1"];
    for s in &sets {
        args.extend(["--set", s]);
    }
    let ida = sim(&args);
    args.extend(["--controller", "los-pid"]);
    let base = sim(&args);
    let (cg, cg_base) = (f(&ida, "rms_cg_error_m"), f(&base, "rms_cg_error_m"));
    eprintln!(
        "light damped circle at 5 Hz: IDA-PBC {cg:.4} m ({:.3} saturated), LOS-PID {cg_base:.4} m",
        f(&ida, "saturated_fraction")
    );
    assert!(cg <= 0.20, "IDA-PBC CG RMS {cg} m > 0.20 m: {ida}");
    assert!(
        cg <= cg_base + 0.01,
        "IDA-PBC CG RMS {cg} m > LOS-PID {cg_base} m + 0.01 m"
    );
}

#[test]
fn bow_on_the_truth_boat_meets_the_envelope_floor_and_beats_the_baseline() {
    // The shipped bow flies the truth boat (docs/truth-boat.md) at 50 Hz:
    // the envelope's floor there is CG RMS <= 0.15 m.
    let ida = sim(&["--scenario", "bow", "--seed", "1"]);
    let base = sim(&[
        "--scenario",
        "bow",
        "--seed",
        "1",
        "--controller",
        "los-pid",
    ]);
    for s in [&ida, &base] {
        assert_eq!(s["diverged"], Value::Bool(false), "{s}");
        assert!(f(s, "max_sway_m_s") < 1.5, "sway unbounded: {s}");
    }
    let (cg, cg_base) = (f(&ida, "rms_cg_error_m"), f(&base, "rms_cg_error_m"));
    assert!(cg <= 0.15, "IDA-PBC CG RMS {cg} m above 0.15 m: {ida}");
    assert!(
        cg <= 0.8 * cg_base,
        "IDA-PBC CG RMS {cg} m not below 0.8 x baseline {cg_base} m"
    );
}

#[test]
fn truth_boat_is_not_the_nominal_model() {
    // Same bow, same seed: the truth boat's structure (couplings, quadratic
    // damping, deadband, slower and unequal thrusters, antenna lever arm)
    // must show in the motion.
    let truth = sim(&["--scenario", "bow", "--duration", "40"]);
    let mut args = vec!["--scenario", "bow", "--duration", "40"];
    args.extend_from_slice(NOMINAL_TRUTH);
    let nominal = sim(&args);
    let (a, b) = (f(&truth, "energy_j"), f(&nominal, "energy_j"));
    assert!(
        (a - b).abs() > 0.02 * b,
        "energy {a} J vs {b} J: the truth boat flies like the model"
    );
}

#[test]
fn same_seed_gives_the_same_run_and_another_seed_does_not() {
    let a = sim(&["--scenario", "bow", "--duration", "20"]);
    let b = sim(&["--scenario", "bow", "--duration", "20"]);
    let c = sim(&["--scenario", "bow", "--duration", "20", "--seed", "7"]);
    assert_eq!(f(&a, "rms_cg_error_m"), f(&b, "rms_cg_error_m"));
    assert_eq!(f(&a, "energy_j"), f(&b, "energy_j"));
    assert_ne!(f(&a, "energy_j"), f(&c, "energy_j"));
    assert_eq!(c["seed"].as_u64(), Some(7));
}

#[test]
fn beach_scenario_collides_without_tunnelling_or_nan() {
    let s = sim(&["--scenario", "beach"]);
    assert!(
        s["collisions"].as_u64().unwrap() >= 1,
        "no contact counted: {s}"
    );
    assert_eq!(s["nan_seen"], Value::Bool(false));
}

#[test]
fn every_builtin_scenario_runs_with_bounded_sway() {
    for name in ["circle", "harbor"] {
        let s = sim(&["--scenario", name]);
        assert_eq!(s["nan_seen"], Value::Bool(false), "{name}: NaN");
        assert_eq!(
            s["collisions"].as_u64(),
            Some(0),
            "{name}: hit the shore: {s}"
        );
        assert!(f(&s, "max_sway_m_s") < 1.5, "{name}: sway unbounded: {s}");
        // The bow's floor; these references are slower and within the limits.
        // Regression: harbor used to end with the CG delta = 0.5 m short of the last waypoint.
        assert!(f(&s, "rms_cg_error_m") <= 0.20, "{name}: CG RMS: {s}");
    }
}

#[test]
fn out_dir_holds_csv_summary_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let s = sim(&[
        "--scenario",
        "circle",
        "--duration",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    let csv = std::fs::read_to_string(out.join("run.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    for col in [
        "t_s",
        "north_m",
        "ref_north_m",
        "cg_error_m",
        "cmd_left_n",
        "applied_left_n",
        "tau_d_u_n",
        "tau_hat_u_n",
        "hd_j",
    ] {
        assert!(
            header.split(',').any(|c| c == col),
            "run.csv lacks column {col}"
        );
    }
    assert_eq!(
        csv.lines().count() as u64,
        s["steps"].as_u64().unwrap() + 2,
        "one row per tick plus header"
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scenario"], "circle");
    for plot in [
        "trajectory.svg",
        "errors.svg",
        "disturbance.svg",
        "thrust.svg",
        "energy.svg",
    ] {
        let text = std::fs::read_to_string(out.join(plot)).unwrap();
        assert!(
            text.contains("<svg") && text.contains("<polyline"),
            "{plot} is not a plot with lines"
        );
    }
}

#[test]
fn sweep_overlays_runs_in_one_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("kd");
    let o = usv(&[
        "sweep",
        "--scenario",
        "paper",
        "--vary",
        "kd=0.5,2.5",
        "--duration",
        "20",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let runs: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(runs.as_array().unwrap().len(), 2);
    assert!(Path::new(&out.join("sweep_errors.svg")).exists());
    // docs/paper-notes.md: the paper's Kd claim is inverted: a larger Kd converges faster.
    let e = |i: usize| {
        runs[i]["summary"]["rms_lookahead_error_m"]
            .as_f64()
            .unwrap()
    };
    assert!(
        e(1) < e(0),
        "Kd 2.5 should track tighter than Kd 0.5: {runs}"
    );
}

fn fails_with(args: &[&str], needle: &str) {
    let out = usv(args);
    assert_eq!(out.status.code(), Some(2), "usv {args:?} should exit 2");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(needle),
        "usv {args:?}: error `{err}` does not name `{needle}`"
    );
    assert!(!err.contains("panicked"), "usv {args:?} panicked: {err}");
}

#[test]
fn unknown_scenario_is_named_with_exit_code_2() {
    fails_with(&["sim", "--scenario", "atlantis"], "atlantis");
}

#[test]
fn unknown_key_is_named_with_exit_code_2() {
    fails_with(
        &[
            "sim",
            "--scenario",
            "bow",
            "--set",
            "pipeline.params.ida_pbc.kdd=1",
        ],
        "kdd",
    );
}

#[test]
fn out_of_range_value_is_named_with_exit_code_2() {
    fails_with(
        &[
            "sim",
            "--scenario",
            "bow",
            "--set",
            "world.sensors.gnss.rate_hz=-5",
        ],
        "rate_hz",
    );
    fails_with(&["sim", "--scenario", "bow", "--duration=-1"], "duration_s");
}

#[test]
fn gains_unstable_at_the_loop_rate_are_refused_with_the_reason() {
    // docs/paper-notes.md: the paper's S22_r = -1700 is unstable at the real boat's 5 Hz.
    fails_with(
        &["sim", "--scenario", "paper", "--set", "loop_rate_hz=5"],
        "IDA_S22_R",
    );
}

#[test]
fn broken_scenario_file_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.toml");
    std::fs::write(&path, "name = \"x\"\nduration_s = [").unwrap();
    fails_with(
        &["sim", "--scenario", path.to_str().unwrap()],
        "broken.toml",
    );
}

// ------------------------------------------------------------ sensor faults

/// Issue floor: a 3 s GNSS dropout on `bow` adds at most 0.02 m of CG RMS.
/// It used to cut the motors past the 1 s GNSS timeout and reset the
/// observer (0.41 m); now the loop flies on dead reckoning, observer held.
#[test]
fn three_second_gnss_dropout_on_bow_adds_at_most_2_cm() {
    let nominal = sim(&["--scenario", "bow", "--seed", "1"]);
    let dropout = sim(&[
        "--scenario",
        "bow",
        "--seed",
        "1",
        "--set",
        "world.sensors.gnss.dropouts=[[40.0, 43.0]]",
    ]);
    let (a, b) = (f(&nominal, "rms_cg_error_m"), f(&dropout, "rms_cg_error_m"));
    assert!(
        b <= a + 0.02,
        "3 s dropout: CG RMS {b} m vs {a} m without: {dropout}"
    );
    assert!(
        f(&dropout, "max_cg_error_m") <= f(&nominal, "max_cg_error_m") + 0.05,
        "{dropout}"
    );
}

/// Thrusters slower than the nominal model's 0.1 s: the lead and the
/// observer's applied thrust assumed 0.1 s, so at 5 Hz a 0.35 s thruster
/// (lead gain 0.16 instead of 1.3) made the truth bow fly 0.45 m. The board's
/// measured thrust gives the time constant (ALLOC_LAG_EST): the estimate
/// lands within 10 % of the real one and the error falls by a fifth or more
/// (0.28 m measured); ALLOC_LAG_EST = 0 keeps the nominal.
#[test]
fn measured_thrust_gives_the_real_thruster_lag_and_the_5_hz_bow_flies_better() {
    let run = |est: &str| {
        sim(&[
            "--scenario",
            "bow",
            "--seed",
            "1",
            "--set",
            "world.thrusters.time_constant_s=0.35",
            "--set",
            "pipeline.params.loop_rate_hz=5",
            "--set",
            &format!("pipeline.params.alloc_lag_est_s={est}"),
        ])
    };
    let (on, off) = (run("20"), run("0"));
    let t = f(&on, "thruster_tau_est_s");
    assert!(
        (t / 0.35 - 1.0).abs() < 0.1,
        "estimate {t} s of 0.35 s: {on}"
    );
    assert_eq!(f(&off, "thruster_tau_est_s"), 0.1, "{off}");
    let (a, b) = (f(&on, "rms_cg_error_m"), f(&off, "rms_cg_error_m"));
    assert!(
        a <= 0.8 * b,
        "CG RMS {a} m with the estimate vs {b} m without"
    );
    assert_eq!(on["diverged"], Value::Bool(false), "{on}");
}

/// Each 5 Hz fix steps the estimate; at 50 Hz the thruster lead (gain 4.5)
/// turned every step into a command spike. The steering estimate hands the
/// correction out over `fix_smoothing_s`: the command's change per tick
/// drops by more than half (22.8 -> 9.9 N measured) at the same CG error.
#[test]
fn smoothed_fixes_cut_the_command_chatter_at_50_hz_without_costing_tracking() {
    let smoothed = sim(&["--scenario", "bow", "--seed", "1"]);
    let raw = sim(&[
        "--scenario",
        "bow",
        "--seed",
        "1",
        "--set",
        "pipeline.nav.fix_smoothing_s=0",
    ]);
    let (a, b) = (
        f(&raw, "rms_command_step_n"),
        f(&smoothed, "rms_command_step_n"),
    );
    assert!(b < 0.6 * a, "command step {b} N vs {a} N unsmoothed");
    let (a, b) = (f(&raw, "rms_cg_error_m"), f(&smoothed, "rms_cg_error_m"));
    assert!(b <= 1.05 * a, "CG RMS {b} m vs {a} m unsmoothed");
}

/// The paper's platform rates: a 5 Hz loop on a 5 Hz IMU (the estimator
/// integrates 0.2 s IMU steps and feeds the unfiltered gyro rate; the old
/// 0.05 s rate low-pass gave 1.10 m at 5 Hz). The bound is half the issue's
/// 5 Hz floor of 0.20 m on this nominal point. The baseline's rate gains
/// are lowered only so validation accepts 5 Hz; IDA-PBC flies.
#[test]
fn bow_at_5_hz_loop_and_5_hz_imu_tracks_within_10_cm() {
    // The nominal point: truth = model (the truth boat at 5 Hz is the
    // envelope's business).
    let mut args = NOMINAL_TRUTH.to_vec();
    args.extend_from_slice(&[
        "--scenario",
        "bow",
        "--seed",
        "1",
        "--set",
        "loop_rate_hz=5",
        "--set",
        "world.sensors.imu.rate_hz=5",
        "--set",
        "pipeline.params.los_pid.spd_p=20",
        "--set",
        "pipeline.params.los_pid.rat_p=80",
    ]);
    let s = sim(&args);
    assert_eq!(s["controller"], "ida-pbc");
    let cg = f(&s, "rms_cg_error_m");
    assert!(cg <= 0.10, "bow at 5 Hz: CG RMS {cg} m: {s}");
}

/// Single-antenna GNSS in a 0.6 m/s current: the heading is aligned by the
/// straight alignment run under own thrust (velocity matching, blind to
/// the current), never from the drift; it used to align to the course of
/// the drift (about 50 deg wrong here). This seed peaks at 5.7 deg. Over
/// world seeds 1-6 and currents towards 45, 135, 225 and 315 deg, 3 of 24
/// runs go above 10 deg (11.5-14.7 deg), each within 0.2 s of the
/// alignment, and every run stays within 7.8 deg from 3 s after it. With
/// the course's noise model covering 0.3 m/s of current instead of 0.5
/// (`NavConfig::course_current_m_s`) this seed peaked at 9.2 deg and the
/// runs held up to 11.2 deg once aligned.
#[test]
fn single_antenna_in_a_0_6_m_s_current_aligns_under_thrust_within_10_deg() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    sim(&[
        "--scenario",
        "bow",
        "--seed",
        "1",
        "--duration",
        "40",
        "--set",
        "world.sensors.gnss.dual_antenna_heading=false",
        "--set",
        "world.environment.current.speed_m_s=0.6",
        "--out",
        out.to_str().unwrap(),
    ]);
    let csv = std::fs::read_to_string(out.join("run.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let (t, psi, est) = (col("t_s"), col("psi_rad"), col("est_psi_rad"));
    let mut aligned_at = None;
    let mut worst_deg: f64 = 0.0;
    for line in lines {
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.parse().unwrap_or(f64::NAN))
            .collect();
        if v[est].is_nan() {
            continue;
        }
        aligned_at.get_or_insert(v[t]);
        let err = (v[est] - v[psi] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        worst_deg = worst_deg.max(err.abs().to_degrees());
    }
    let aligned_at = aligned_at.expect("the alignment run aligns the heading");
    assert!(aligned_at < 5.0, "aligned only at t {aligned_at} s");
    assert!(
        worst_deg < 10.0,
        "heading error after alignment up to {worst_deg:.1} deg"
    );
}

/// `usv sim` that is expected to fail at run time: exit 1, the summary still
/// on stdout, the reason on stderr.
fn sim_failing(args: &[&str]) -> (Value, String) {
    let mut all = vec!["sim"];
    all.extend_from_slice(args);
    let out = usv(&all);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(
        out.status.code(),
        Some(1),
        "usv {all:?} should exit 1: {err}"
    );
    assert!(!err.contains("panicked"), "usv {all:?} panicked: {err}");
    let summary = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("usv {all:?}: no JSON summary on stdout ({e}); stderr {err}"));
    (summary, err)
}

#[test]
fn a_divergence_is_flagged_stops_the_run_and_exits_1_with_the_reason() {
    // A constant 500 N m yaw moment against at most 73.6 N m of the
    // thrusters spins the hull up to 500 / d33 ~ 12 rad/s: far beyond the
    // 3 x 1.65 rad/s bound (1.65 rad/s: the largest yaw moment over d33).
    let (s, err) = sim_failing(&[
        "--scenario",
        "bow",
        "--set",
        "world.environment.prescribed.amplitude=[0.0, 0.0, 500.0]",
        "--set",
        "world.environment.prescribed.phase_rad=[0.0, 0.0, 1.5707963267948966]",
    ]);
    assert_eq!(s["diverged"], Value::Bool(true), "{s}");
    let why = s["diverged_reason"].as_str().expect("a reason");
    assert!(why.contains("|r|"), "reason names the yaw rate: {why}");
    assert!(
        err.contains("diverged") && err.contains("|r|"),
        "stderr: {err}"
    );
    // The run stops where it diverged, long before the scenario's 100 s.
    assert!(f(&s, "duration_s") < 20.0, "{s}");
}

#[test]
fn a_run_that_never_engages_exits_1_and_says_so() {
    // Without GNSS the estimator never has a position: motors neutral throughout.
    let (s, err) = sim_failing(&[
        "--scenario",
        "bow",
        "--duration",
        "20",
        "--set",
        "world.sensors.gnss.enabled=false",
    ]);
    assert_eq!(f(&s, "engaged_fraction"), 0.0, "{s}");
    assert_eq!(s["diverged"], Value::Bool(false), "{s}");
    assert!(err.contains("never engaged"), "stderr: {err}");
}

#[test]
fn saturation_counts_thrust_at_its_limits_for_both_controllers() {
    // 20 m behind the circle's start: catching a 1.2 m/s reference at a top
    // speed of ~2.6 m/s takes 20 / 1.4 ~ 14 s at full thrust, i.e. at least
    // ~10 % of a 120 s run at the limits, whatever the controller.
    for c in ["ida-pbc", "los-pid"] {
        let s = sim(&[
            "--scenario",
            "circle",
            "--controller",
            c,
            "--set",
            "initial.north_m=-20.0",
        ]);
        assert!(
            f(&s, "saturated_fraction") >= 0.05,
            "{c}: saturated_fraction {} with a 20 m catch-up: {s}",
            f(&s, "saturated_fraction")
        );
        assert!(f(&s, "engaged_fraction") > 0.95, "{c}: {s}");
        assert_eq!(s["diverged"], Value::Bool(false), "{c}: {s}");
    }
}

#[test]
fn hd_increase_count_is_null_where_it_means_nothing() {
    // bow: estimated state with sensor noise, thrust limits: H_d may rise.
    let s = sim(&["--scenario", "bow", "--duration", "40"]);
    assert_eq!(s["hd_increase_count"], Value::Null, "{s}");
    assert_eq!(s["diverged_reason"], Value::Null, "{s}");
    assert!(f(&s, "engaged_fraction") > 0.95, "{s}");
}

/// Far starts: 25 m from p_d(0) at several bearings and headings (pointing
/// away included) on `harbor` and `circle`, shipped gains. The CG must be
/// within 0.5 m of p_d(t) from 25 s on, and stay there without a relay at
/// full yaw (saturated at most a third of the ticks, CG RMS under 0.15 m).
#[test]
fn far_starts_catch_the_reference_within_25_s() {
    // (scenario, north, east, heading): harbor's p_d(0) is (0, 0), circle's (16, 0).
    let cases: [(&str, f64, f64, f64); 5] = [
        ("harbor", -25.0, 0.0, 180.0),
        ("harbor", 0.0, 25.0, 90.0),
        ("circle", 41.0, 0.0, 0.0),
        ("circle", -9.0, 0.0, 180.0),
        // Bearing 20 deg from p_d(0), facing away with the point dead
        // astern: 25.7 s before the pivot turn (it backed up first), 24.6 s.
        ("circle", 39.492, 8.551, 0.0),
    ];
    for (scenario, n, e, psi) in cases {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().to_str().unwrap();
        let sets = [
            format!("initial.north_m={n}"),
            format!("initial.east_m={e}"),
            format!("initial.psi_deg={psi}"),
        ];
        sim(&[
            "--scenario",
            scenario,
            "--duration",
            "50",
            "--out",
            out,
            "--set",
            &sets[0],
            "--set",
            &sets[1],
            "--set",
            &sets[2],
        ]);
        let mut rd = csv::Reader::from_path(dir.path().join("run.csv")).unwrap();
        let h = rd.headers().unwrap().clone();
        let col = |name: &str| h.iter().position(|c| c == name).unwrap();
        let (ti, ei, si) = (col("t_s"), col("cg_error_m"), col("saturated"));
        let rows: Vec<(f64, f64, bool)> = rd
            .records()
            .map(|r| {
                let r = r.unwrap();
                let sat = &r[si];
                (
                    r[ti].parse().unwrap(),
                    r[ei].parse().unwrap(),
                    sat == "true" || sat == "1",
                )
            })
            .collect();
        assert!(
            (rows[0].1 - 25.0).abs() < 0.5,
            "{scenario}: start {} m off",
            rows[0].1
        );
        let last_out = rows
            .iter()
            .filter(|r| r.1 > 0.5)
            .map(|r| r.0)
            .fold(0.0, f64::max);
        assert!(
            last_out <= 25.0,
            "{scenario} from ({n}, {e}) heading {psi}: CG still > 0.5 m off at {last_out} s"
        );
        let late: Vec<&(f64, f64, bool)> = rows.iter().filter(|r| r.0 >= 25.0).collect();
        let sat = late.iter().filter(|r| r.2).count() as f64 / late.len() as f64;
        let rms = (late.iter().map(|r| r.1 * r.1).sum::<f64>() / late.len() as f64).sqrt();
        assert!(
            sat <= 1.0 / 3.0 && rms <= 0.15,
            "{scenario} from ({n}, {e}): after 25 s saturated {sat:.2}, CG RMS {rms:.3} m"
        );
    }
}

/// At rest in a current the CG, not a point 2 delta away, stays on the end
/// point: `harbor` ends heading south with 0.3 m/s of current from astern,
/// and the boat turns to face it (it was 0.99 m off before the rest
/// direction followed the heading).
#[test]
fn at_rest_in_current_the_cg_stays_on_the_end_point() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    sim(&[
        "--scenario",
        "harbor",
        "--duration",
        "200",
        "--out",
        out,
        "--set",
        "world.environment.current.speed_m_s=0.3",
        "--set",
        "world.environment.current.towards_deg=180",
    ]);
    let mut rd = csv::Reader::from_path(dir.path().join("run.csv")).unwrap();
    let h = rd.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (ti, ei) = (col("t_s"), col("cg_error_m"));
    let late: Vec<f64> = rd
        .records()
        .map(|r| r.unwrap())
        .filter(|r| r[ti].parse::<f64>().unwrap() >= 185.0)
        .map(|r| r[ei].parse().unwrap())
        .collect();
    let mean = late.iter().sum::<f64>() / late.len() as f64;
    assert!(mean < 0.1, "CG {mean:.3} m from the end point at rest");
}

/// run.csv carries the estimate the controller used (body velocities and
/// stds), the vehicle mode and arming, and the raw sensor samples, under the
/// column names `usv identify` and the flight log share.
#[test]
fn run_csv_has_the_estimate_mode_and_raw_samples() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let s = sim(&[
        "--scenario",
        "circle",
        "--duration",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    let mut rd = csv::Reader::from_path(out.join("run.csv")).unwrap();
    let h = rd.headers().unwrap().clone();
    let col = |name: &str| {
        h.iter()
            .position(|c| c == name)
            .unwrap_or_else(|| panic!("run.csv lacks column {name}"))
    };
    let est = [
        "est_u_m_s",
        "est_v_m_s",
        "est_r_rad_s",
        "est_pos_std_m",
        "est_psi_std_rad",
    ]
    .map(col);
    let truth = ["u_m_s", "v_m_s", "r_rad_s"].map(col);
    let (mode, armed) = (col("mode"), col("armed"));
    let (gn, imu) = (col("gnss_samples"), col("imu_samples"));
    let gnss_t = col("gnss_t_s");
    let recs: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    assert_eq!(recs.len() as u64, s["steps"].as_u64().unwrap() + 1);
    let num = |r: &csv::StringRecord, i: usize| -> f64 { r[i].parse().unwrap() };
    let mut used = 0;
    let mut r_err2 = 0.0;
    for r in &recs {
        assert_eq!(&r[mode], "AUTO");
        assert_eq!(&r[armed], "true");
        // A GNSS time only on the ticks that received a fix.
        assert_eq!(num(r, gn) > 0.0, num(r, gnss_t).is_finite());
        if num(r, est[0]).is_nan() {
            continue;
        }
        used += 1;
        // The estimate, not the truth: close (RTK, MEMS gyro) but not equal.
        assert!((num(r, est[0]) - num(r, truth[0])).abs() < 0.1);
        assert!((num(r, est[1]) - num(r, truth[1])).abs() < 0.1);
        r_err2 += (num(r, est[2]) - num(r, truth[2])).powi(2);
        let pos_std = num(r, est[3]);
        assert!(
            pos_std > 0.0 && pos_std < 0.1,
            "RTK position std {pos_std} m"
        );
        let psi_std = num(r, est[4]);
        assert!(
            psi_std > 0.0 && psi_std < 0.05,
            "dual-antenna heading std {psi_std} rad"
        );
    }
    assert!(
        used > recs.len() * 9 / 10,
        "estimate on {used} of {} ticks",
        recs.len()
    );
    let r_rms = (r_err2 / used as f64).sqrt();
    assert!(
        r_rms > 0.0 && r_rms < 0.01,
        "yaw-rate estimate error RMS {r_rms} rad/s"
    );
    // 10 s of GNSS at 5 Hz and IMU at 50 Hz, every sample logged once.
    let count = |i: usize| recs.iter().map(|r| num(r, i)).sum::<f64>();
    assert_eq!(count(gn), 50.0);
    assert_eq!(count(imu), 500.0);
}

/// `usv sim --scenario ident` flies the identification manoeuvres open loop
/// on the truth boat: straight surge steps, turning circles both ways at two
/// thrusts and a 20/20 zig-zag switched on the estimated heading, within
/// 60 m of the start.
#[test]
fn ident_scenario_runs_the_manoeuvres_and_excites_surge_sway_and_yaw() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ident");
    let s = sim(&["--scenario", "ident", "--out", out.to_str().unwrap()]);
    assert_eq!(s["diverged"], false);
    let mut rd = csv::Reader::from_path(out.join("run.csv")).unwrap();
    let h = rd.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (ph, mode) = (col("ident_phase"), col("mode"));
    let [n, e, u, v, r, epsi, cl, cr] = [
        "north_m",
        "east_m",
        "u_m_s",
        "v_m_s",
        "r_rad_s",
        "est_psi_rad",
        "cmd_left_n",
        "cmd_right_n",
    ]
    .map(col);
    let recs: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    let num = |rec: &csv::StringRecord, i: usize| -> f64 { rec[i].parse().unwrap() };
    let mut order: Vec<String> = Vec::new();
    for rec in &recs {
        assert_eq!(&rec[mode], "GUIDED");
        if !rec[ph].is_empty() && order.last().map(String::as_str) != Some(&rec[ph]) {
            order.push(rec[ph].to_string());
        }
    }
    assert_eq!(
        order,
        [
            "surge_step",
            "coast",
            "turn_stbd",
            "turn_port",
            "turn_stbd",
            "turn_port",
            "zigzag",
            "coast"
        ]
    );
    let phase = |name: &'static str| recs.iter().filter(move |rec| &rec[ph] == name);
    // Surge: the top step (0.8 of 119.7 N a side, 6 s, time constant about
    // 1 s) reaches within 10 % of its steady speed on the nominal model
    // (d11 u + d11q u^2 = 191.5 N: 2.3 m/s), and the hold keeps it straight.
    let u_top = phase("surge_step").map(|x| num(x, u)).fold(0.0, f64::max);
    assert!(u_top > 1.8, "top surge step reached only {u_top:.2} m/s");
    let r_surge = phase("surge_step")
        .map(|x| num(x, r).abs())
        .fold(0.0, f64::max);
    assert!(r_surge < 0.2, "surge steps turned at {r_surge:.2} rad/s");
    // Turns both ways: yaw rate of each sign above 0.5 rad/s, sway excited.
    let r_stbd = phase("turn_stbd").map(|x| num(x, r)).fold(0.0, f64::max);
    let r_port = phase("turn_port").map(|x| num(x, r)).fold(0.0, f64::min);
    assert!(
        r_stbd > 0.5 && r_port < -0.5,
        "turn rates {r_stbd}, {r_port}"
    );
    let v_max = recs.iter().map(|x| num(x, v).abs()).fold(0.0, f64::max);
    assert!(v_max > 0.1, "sway up to {v_max} m/s only");
    // The second pair (outer thruster at full thrust) sways faster than the
    // first: two sway speeds, so the fit can tell d22 from d22q.
    let mut turn_sway = Vec::new();
    for rec in &recs {
        if rec[ph].starts_with("turn_") {
            let new_turn = turn_sway
                .last()
                .is_none_or(|(p, _): &(String, f64)| *p != rec[ph]);
            if new_turn {
                turn_sway.push((rec[ph].to_string(), 0.0));
            }
            let last = turn_sway.last_mut().unwrap();
            last.1 = last.1.max(num(rec, v).abs());
        }
    }
    assert_eq!(turn_sway.len(), 4, "{turn_sway:?}");
    for k in 0..2 {
        assert!(
            turn_sway[k + 2].1 > 1.3 * turn_sway[k].1,
            "full-thrust turn sways no faster: {turn_sway:?}"
        );
    }
    // Zig-zag: the rudder (sign of F1 - F2) switches 6 times, each when the
    // estimated heading is 20 deg off the approach heading.
    let zz: Vec<&csv::StringRecord> = phase("zigzag").collect();
    // The zig-zag phase starts with the straight approach of IDENT_STEP_T = 6 s.
    let t_s = col("t_s");
    let t_zz = num(zz[0], t_s) + 6.0;
    let approach_end = zz.iter().position(|x| num(x, t_s) >= t_zz - 1e-9).unwrap();
    assert!(
        num(zz[approach_end], cl) > num(zz[approach_end], cr),
        "first rudder to starboard"
    );
    let psi0 = num(zz[approach_end], epsi);
    let mut switches = Vec::new();
    for w in zz[approach_end..].windows(2) {
        let (a, b) = (num(w[0], cl) - num(w[0], cr), num(w[1], cl) - num(w[1], cr));
        if a.signum() != b.signum() {
            let d = (num(w[1], epsi) - psi0 + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            switches.push(d.to_degrees());
        }
    }
    assert_eq!(
        switches.len(),
        5,
        "switches inside the zig-zag: {switches:?}"
    );
    for d in &switches {
        assert!((d.abs() - 20.0).abs() < 2.0, "switched at {d:.1} deg");
    }
    // Open water: within 60 m of the start all along.
    let far = recs
        .iter()
        .map(|x| num(x, n).hypot(num(x, e)))
        .fold(0.0, f64::max);
    assert!(far < 60.0, "went {far:.1} m from the start");
}
