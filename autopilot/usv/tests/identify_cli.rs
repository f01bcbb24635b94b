//! `usv identify` as a user runs it: a log it cannot use is refused with
//! exit 2, a message naming the file and the problem, and nothing written.

use std::path::Path;

mod common;
use common::usv;

const HEADER: &str = "t_s,north_m,east_m,psi_rad,u_m_s,v_m_s,r_rad_s,est_north_m,est_east_m,est_psi_rad,est_u_m_s,est_v_m_s,est_r_rad_s,cmd_left_n,cmd_right_n,applied_left_n,applied_right_n,neutral\n";

fn row(k: usize) -> String {
    let t = k as f64 * 0.02;
    format!("{t},0,0,0,1,0,0,0,0,0,1,0,0,50,50,50,50,false\n")
}

/// Runs `usv identify FILE --out OUT --plot DIR` and checks the refusal.
fn refused(dir: &Path, file: &Path, problem: &str) {
    let out = dir.join("vessel.toml");
    let plots = dir.join("plots");
    let o = usv(&[
        "identify",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "exit code; stderr: {err}");
    assert!(
        err.contains(&file.display().to_string()),
        "the message names the file: {err}"
    );
    assert!(err.contains(problem), "the message says `{problem}`: {err}");
    assert!(!out.exists(), "no vessel file written");
    assert!(!plots.exists(), "no plot folder written");
}

#[test]
fn empty_file_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("empty.csv");
    std::fs::write(&f, "").unwrap();
    refused(d.path(), &f, "empty file");
}

#[test]
fn file_truncated_mid_row_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("run.csv");
    let mut text = HEADER.to_string();
    for k in 0..2000 {
        text += &row(k);
    }
    // Cut in the middle of the last row, as a log is when the power goes.
    text.truncate(text.len() - 20);
    std::fs::write(&f, &text).unwrap();
    refused(d.path(), &f, "truncated");
    // Cut mid-row but with a line end (a copy that lost the rest of the line).
    text.push('\n');
    std::fs::write(&f, &text).unwrap();
    refused(d.path(), &f, "truncated or malformed at line 2001");
}

#[test]
fn foreign_csv_is_refused_naming_the_missing_columns() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("weather.csv");
    std::fs::write(&f, "date,temperature_c,wind_m_s\n2024-01-01,3.5,7\n").unwrap();
    refused(
        d.path(),
        &f,
        "not a usv log: missing columns t_s, est_psi_rad",
    );
}

#[test]
fn binary_file_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("flight.bin");
    let bytes: Vec<u8> = (0..4096u32).map(|i| (i * 37 % 256) as u8).collect();
    std::fs::write(&f, bytes).unwrap();
    refused(d.path(), &f, "not a CSV log (binary data)");
}

#[test]
fn missing_file_and_too_short_log_are_refused() {
    let d = tempfile::tempdir().unwrap();
    refused(d.path(), &d.path().join("nope.csv"), "cannot read");
    let f = d.path().join("short.csv");
    let mut text = HEADER.to_string();
    for k in 0..250 {
        text += &row(k);
    }
    std::fs::write(&f, text).unwrap();
    refused(d.path(), &f, "only 5.0 s of usable log");
}

#[test]
fn unknown_fix_key_is_a_usage_error() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("run.csv");
    std::fs::write(&f, HEADER.to_string() + &row(0)).unwrap();
    let o = usv(&["identify", f.to_str().unwrap(), "--fix", "m44_kg=3"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("unknown key `m44_kg`") && err.contains("m22_kg"),
        "{err}"
    );
}

/// `usv sim --scenario ident` on the truth boat (docs/truth-boat.md: every
/// mass, inertia and damping 10-20 % off the default, lag +50 %, couplings,
/// quadratic damping, deadband, unequal propellers, wind and waves), then
/// `usv identify` on its run.csv: the estimator's columns, not the truth.
#[test]
fn ident_scenario_log_identifies_the_truth_boat_and_writes_a_loadable_vessel() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    let o = usv(&["sim", "--scenario", "ident", "--out", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = run.join("run.csv");
    let vessel = d.path().join("vessel.toml");
    let o = usv(&[
        "identify",
        log.to_str().unwrap(),
        "--out",
        vessel.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{}\n{stdout}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(&vessel).unwrap();
    let tree: toml::Value = toml::from_str(&text).unwrap();
    let model = &tree["pipeline"]["model"];
    let get = |k: &str| {
        model[k]
            .as_float()
            .unwrap_or_else(|| panic!("{k} in {text}"))
    };
    // Truth totals: m11 = 66 + 6.6, m22 = 66 + 99, m33 = 19 + 34.5.
    for (key, truth, floor) in [
        ("m11_kg", 72.6, 0.10),
        ("m22_kg", 165.0, 0.20),
        ("m33_kg_m2", 53.5, 0.10),
        ("d11_n_s_m", 70.0, 0.10),
        ("d22_n_s_m", 120.0, 0.20),
        ("d33_n_m_s", 42.7, 0.10),
        ("thruster_tau_s", 0.15, 0.10),
    ] {
        let got = get(key);
        assert!(
            (got / truth - 1.0).abs() <= floor,
            "{key} = {got}, truth {truth}, floor {:.0} %\n{stdout}",
            100.0 * floor
        );
    }
    // The table names every parameter with its interval.
    assert!(
        stdout.contains("m22_kg") && stdout.contains("95 % CI"),
        "{stdout}"
    );
    // --plot: held out, three plots and the held-out error.
    let plots = d.path().join("plots");
    let o = usv(&[
        "identify",
        log.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["identify_u.svg", "identify_v.svg", "identify_r.svg"] {
        let svg = std::fs::read_to_string(plots.join(f)).unwrap();
        assert!(svg.contains("<svg") && svg.contains("predicted"), "{f}");
    }
    assert!(stdout.contains("held-out last 20 %"), "{stdout}");
}

/// The default boat (the nominal model): m11, m22, m33, d11, d22, d33,
/// thruster lag.
fn default_boat() -> [f64; 7] {
    let d = autopilot::model::VesselParams::default();
    [
        d.m11_kg,
        d.m22_kg,
        d.m33_kg_m2,
        d.d11_n_s_m,
        d.d22_n_s_m,
        d.d33_n_m_s,
        d.thruster_tau_s,
    ]
}
/// The floor: m11, m33, d11, d33 and the lag within 10 %, m22 and d22 within 20 %.
const FLOOR: [f64; 7] = [0.10, 0.20, 0.10, 0.10, 0.20, 0.10, 0.10];
const KEYS: [&str; 7] = [
    "m11_kg",
    "m22_kg",
    "m33_kg_m2",
    "d11_n_s_m",
    "d22_n_s_m",
    "d33_n_m_s",
    "thruster_tau_s",
];

/// `usv sim --scenario ident` on the truth boat with its masses, inertia,
/// dampings and lag set to `mult` x the default boat (its couplings,
/// quadratic dampings, deadband, propellers, wind and waves kept), then
/// `usv identify`: the relative errors against that truth.
fn identify_truth_point(dir: &Path, mult: [f64; 7], seed: u64) -> Result<[f64; 7], String> {
    let truth: Vec<f64> = default_boat()
        .iter()
        .zip(mult)
        .map(|(d, m)| d * m)
        .collect();
    // The scenario's rigid mass and yaw inertia, kept below the totals.
    let scenario: toml::Value = toml::from_str(include_str!("../scenarios/ident.toml")).unwrap();
    let hull = &scenario["world"]["hull"];
    let rigid = hull["rigid_mass_kg"]
        .as_float()
        .unwrap()
        .min(0.9 * truth[0])
        .min(0.9 * truth[1]);
    let iz = hull["yaw_inertia_kg_m2"]
        .as_float()
        .unwrap()
        .min(0.5 * truth[2]);
    let sets = [
        format!("world.seed={seed}"),
        format!("world.hull.rigid_mass_kg={rigid}"),
        format!("world.hull.added_mass_surge_kg={}", truth[0] - rigid),
        format!("world.hull.added_mass_sway_kg={}", truth[1] - rigid),
        format!("world.hull.yaw_inertia_kg_m2={iz}"),
        format!("world.hull.added_inertia_yaw_kg_m2={}", truth[2] - iz),
        format!("world.hull.d11_n_s_m={}", truth[3]),
        format!("world.hull.d22_n_s_m={}", truth[4]),
        format!("world.hull.d33_n_m_s={}", truth[5]),
        format!("world.thrusters.time_constant_s={}", truth[6]),
    ];
    let run = dir.join(format!("run-{seed}"));
    let mut args = vec!["sim", "--scenario", "ident", "--out", run.to_str().unwrap()];
    for s in &sets {
        args.extend(["--set", s.as_str()]);
    }
    let o = usv(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let vessel = run.join("vessel.toml");
    let o = usv(&[
        "identify",
        run.join("run.csv").to_str().unwrap(),
        "--out",
        vessel.to_str().unwrap(),
    ]);
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr).into_owned());
    }
    let tree: toml::Value = toml::from_str(&std::fs::read_to_string(&vessel).unwrap()).unwrap();
    let model = &tree["pipeline"]["model"];
    Ok(std::array::from_fn(|k| {
        model[KEYS[k]].as_float().unwrap() / truth[k] - 1.0
    }))
}

/// Panics naming the misses when the truth point `mult` (world `seed`) does
/// not meet the floor.
fn assert_identified(mult: [f64; 7], seed: u64) {
    let d = tempfile::tempdir().unwrap();
    if let Some(m) = floor_misses(mult, &identify_truth_point(d.path(), mult, seed)) {
        panic!("{m}");
    }
}

fn floor_misses(mult: [f64; 7], got: &Result<[f64; 7], String>) -> Option<String> {
    match got {
        Err(e) => Some(format!("{mult:?} refused: {e}")),
        Ok(e) => {
            let miss: Vec<String> = (0..7)
                .filter(|&k| e[k].abs() > FLOOR[k])
                .map(|k| format!("{} {:+.1} %", KEYS[k], 100.0 * e[k]))
                .collect();
            (!miss.is_empty()).then(|| format!("{mult:?}: {}", miss.join(", ")))
        }
    }
}

/// A light hull with heavy sway damping on the `ident` scenario: with one
/// pair of turning circles it barely swayed (95th percentile |v| 0.061 m/s)
/// and m22, d22, d22q were refused; the full-thrust pair sways it enough.
#[test]
fn ident_scenario_identifies_a_light_boat_with_heavy_sway_damping() {
    assert_identified([0.65, 1.16, 1.12, 1.39, 1.26, 0.83, 0.91], 700);
}

/// A box corner with a 0.06 s thruster lag (three log samples) on a light
/// surge and yaw axis: an early pass drove the log-mapped lag towards 0,
/// where it has no gradient, and the lag was refused as "no information";
/// each pass now starts it from at least a quarter of its start value.
#[test]
fn ident_scenario_identifies_a_short_thruster_lag_at_a_corner() {
    assert_identified([0.6, 1.4, 0.6, 0.6, 0.6, 1.4, 0.6], 100);
}

/// The log carries the filter's estimate, not the controller's steering
/// output: that one takes each GNSS fix's correction over
/// `fix_smoothing_s`, and a fit on it read the lag as the hull's (this
/// corner gave thruster lag -21.7 %, m22 -22.2 %, m33 +10.9 %; on the
/// filter's estimate every floored number is within 6 %).
#[test]
fn ident_log_is_the_filters_estimate_so_smoothing_does_not_bias_the_fit() {
    assert_identified([0.6, 1.4, 0.6, 0.6, 1.4, 0.6, 1.4], 103);
}

/// A heavy boat on a light, heavily damped yaw axis with slow motors: with
/// 3 s prediction windows the estimator's slow sway error pulled the fit to
/// m33 +16.5 %, lag -24.1 %, m22 +18.7 % (with the truth's v in the log
/// instead, every number within 4 %); the 1.5 s windows' fitted starts take
/// it up.
#[test]
fn ident_windows_take_up_the_estimates_slow_sway_error() {
    assert_identified([1.4, 1.4, 0.6, 0.6, 1.4, 1.4, 1.4], 118);
}

/// Points across the box of the floor (every multiplier in [0.6, 1.4]),
/// through the CLI as a user runs it; among them the two points a single
/// pair of turning circles left at d22 +20.5 % and d33 +14.0 %, and a
/// light, weakly damped hull with slow motors whose deadband once slid to 0
/// in an early pass (refused as "no information", 3 N truth).
#[test]
#[ignore = "ten sim + identify runs, ~30 s in a release build; docs/identification.md, random truth points"]
fn ident_scenario_identifies_truth_boats_across_the_box() {
    let d = tempfile::tempdir().unwrap();
    let points = [
        [1.01, 1.1, 1.23, 0.68, 0.84, 0.67, 1.25],
        [1.05, 0.96, 0.75, 1.19, 0.7, 1.11, 0.69],
        [0.81, 1.22, 0.86, 0.84, 0.66, 0.67, 1.07],
        [0.61, 1.02, 0.65, 0.75, 0.79, 0.62, 0.97],
        [1.28, 0.6, 0.77, 1.33, 0.98, 1.38, 0.92],
        [0.94, 0.77, 0.82, 1.38, 1.24, 0.84, 1.31],
        [0.61, 1.33, 1.16, 1.37, 0.62, 1.11, 0.99],
        [1.18, 0.86, 1.4, 0.66, 1.04, 1.19, 1.32],
        [1.4, 0.7, 1.2, 0.6, 1.3, 1.4, 0.7],
        [0.7, 1.4, 0.6, 1.3, 0.7, 0.6, 1.3],
    ];
    let misses: Vec<String> = points
        .iter()
        .enumerate()
        .filter_map(|(k, &m)| floor_misses(m, &identify_truth_point(d.path(), m, 1200 + k as u64)))
        .collect();
    assert!(misses.is_empty(), "{}", misses.join("\n"));
}
