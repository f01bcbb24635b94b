//! `usv tune` end to end on a small problem CI can afford (an 8 s circle,
//! a +-15 % box, eight draws per candidate, three generations of six,
//! 64 held-out draws;
//! lockstep simulated time):
//! the tuned gains beat the shipped ones on held-out draws, what is written
//! passes the validation and loads back through `usv sim --params`, the
//! result is the same for a seed whatever `--jobs`, and a bad vessel file
//! exits 2 naming the file and the problem with nothing written.
//!
//! The full floor run (the 30 %-off boat with a 0.25 s lag on the real bow)
//! is `full_floor_tune_beats_the_shipped_gains_on_the_floor_boat`, ignored
//! here: it takes minutes in release (figures in docs/tuning.md).

use std::path::{Path, PathBuf};

use autopilot::model::VesselParams;
use autopilot::params::Params;
use serde_json::Value;

mod common;
use common::usv;

/// The floor boat: the default boat 30 % off (every mass, inertia and
/// linear damping x1.3: a loaded, draggier hull) with a 0.25 s thruster
/// lag. The shipped gains are refused on its model (sampled-loop radius
/// 0.916 > 0.9 at 0.59 m/s), so "shipped" is the shipped configuration:
/// the scenario's gains on the default model, flown on this boat.
const VESSEL: &str = "[pipeline.model]\n\
    m11_kg = 85.15\nm22_kg = 185.25\nm33_kg_m2 = 57.85\n\
    d11_n_s_m = 100.88\nd22_n_s_m = 185.25\nd33_n_m_s = 57.85\n\
    thruster_tau_s = 0.25\n";

/// The CI's boat: the same hull as identified with the default 0.1 s lag
/// (so the small search below starts nearer the accepted region).
const CI_VESSEL: &str = "[pipeline.model]\n\
    m11_kg = 85.15\nm22_kg = 185.25\nm33_kg_m2 = 57.85\n\
    d11_n_s_m = 100.88\nd22_n_s_m = 185.25\nd33_n_m_s = 57.85\n\
    thruster_tau_s = 0.1\n";

/// An 8 s circle started on the reference, with the bow's disturbances
/// and sensors (the 50 Hz loop): a CG RMS that is tracking, not catching up.
const SHORT_CIRCLE: &str = "name = \"short-circle\"\nduration_s = 8.0\nsettle_s = 3.0\n\
    state = \"estimator\"\n\
    [initial]\npsi_deg = 90.0\nu_m_s = 1.2\n\
    [reference]\nkind = \"circle\"\nradius_m = 8.0\nspeed_m_s = 1.2\n\
    center = { north = -8.0, east = 0.0 }\n\
    [pipeline.params.observer]\ncurrent_gain_per_s = 0.1\n\
    [world.environment.current]\nspeed_m_s = 0.3\ntowards_deg = 45.0\n\
    [world.environment.wind]\nforce_n = 5.0\ntowards_deg = 120.0\ngust_std_n = 1.0\n\
    [world.environment.waves]\namplitude_n = 2.0\nperiod_s = 3.0\ntowards_deg = 60.0\n\
    [world.sensors.gnss]\ndual_antenna_heading = true\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Runs the small tune into `dir` with `jobs`; returns the JSON summary.
fn tune(dir: &Path, vessel: &Path, scenario: &Path, jobs: &str) -> Value {
    let out = dir.join("tuned.parm");
    let o = usv(&[
        "tune",
        "--vessel",
        vessel.to_str().unwrap(),
        "--scenario",
        scenario.to_str().unwrap(),
        "--uncertainty",
        "0.15",
        "--runs",
        "8",
        // 64 held-out draws: the p90 of 16 is the second-worst draw, and
        // two outlier draws (0.20-0.26 m for any gains) decide it (16 gave
        // p90 0.224 tuned against 0.200 shipped while the tuned mean was
        // 20 % lower; 64 give 0.082 against 0.106).
        "--holdout",
        "64",
        "--generations",
        "3",
        "--population",
        "6",
        "--seed",
        "3",
        "--jobs",
        jobs,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "usv tune failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    for ext in ["parm", "params", "svg", "json", "md"] {
        assert!(out.with_extension(ext).exists(), "{ext} written");
    }
    serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap()).unwrap()
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?} in {v}"))
}

#[test]
fn small_tune_beats_shipped_on_held_out_draws_is_deterministic_and_loads_back() {
    let dir = tempfile::tempdir().unwrap();
    let vessel = write(dir.path(), "vessel.toml", CI_VESSEL);
    let scenario = write(dir.path(), "short-circle.toml", SHORT_CIRCLE);
    // The same with the vessel as nominal model, for `usv sim --params`
    // below: the file's gains are validated against the boat they are for.
    let on_vessel = write(
        dir.path(),
        "short-circle-vessel.toml",
        &format!("{SHORT_CIRCLE}{CI_VESSEL}"),
    );
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let ja = tune(&a, &vessel, &scenario, "1");
    let jb = tune(&b, &vessel, &scenario, "2");

    // Same seed, other --jobs: the same gains, the same figures.
    let parm = std::fs::read_to_string(a.join("tuned.parm")).unwrap();
    assert_eq!(parm, std::fs::read_to_string(b.join("tuned.parm")).unwrap());
    for key in [
        "optimise_p90_m",
        "holdout_shipped",
        "holdout_tuned",
        "gains",
    ] {
        assert_eq!(ja[key], jb[key], "{key}");
    }

    // Held-out draws (never optimised on): tuned p90 <= shipped p90, and
    // the search found something better on its own draws.
    let shipped = num(&ja, &["holdout_shipped", "p90_m"]);
    let tuned = num(&ja, &["holdout_tuned", "p90_m"]);
    assert!(
        tuned <= shipped,
        "held-out p90 tuned {tuned} > shipped {shipped}"
    );
    assert!(
        num(&ja, &["optimise_p90_m", "tuned"]) < num(&ja, &["optimise_p90_m", "shipped"]),
        "{ja}"
    );
    assert!(
        parm.contains("IDA_KD1 ") && parm.contains("IDA_KD2 "),
        "{parm}"
    );

    // What is written passes the whole validation on the vessel (range and
    // the sampled-data check at the scenario's 50 Hz): never a refused set.
    let model: VesselParams =
        toml::from_str::<toml::Value>(CI_VESSEL).unwrap()["pipeline"]["model"]
            .clone()
            .try_into()
            .unwrap();
    let mut p = Params::default();
    p.observer.current_gain_per_s = 0.1;
    for l in autopilot::param_text::parse_lines(&parm).unwrap() {
        p.set_in_range(&l.name, l.value).unwrap();
    }
    p.validate(&model)
        .expect("written gains pass the validation");

    // It loads back through --params and flies with exactly those values.
    let run = dir.path().join("run");
    let o = usv(&[
        "sim",
        "--scenario",
        on_vessel.to_str().unwrap(),
        "--params",
        a.join("tuned.parm").to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let effective = std::fs::read_to_string(run.join("params.params")).unwrap();
    for l in autopilot::param_text::parse_lines(&parm).unwrap() {
        let got = autopilot::param_text::parse_lines(&effective)
            .unwrap()
            .into_iter()
            .find(|e| e.name == l.name)
            .unwrap_or_else(|| panic!("{} in params.params", l.name));
        assert_eq!(got.value_f32, l.value_f32, "{}", l.name);
    }
    // The QGroundControl copy holds the same values.
    let qgc = std::fs::read_to_string(a.join("tuned.params")).unwrap();
    assert_eq!(
        autopilot::param_text::parse_lines(&qgc).unwrap().len(),
        autopilot::param_text::parse_lines(&parm).unwrap().len()
    );
}

#[test]
fn bad_vessel_files_exit_2_naming_file_and_problem_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("missing.toml", None, "cannot read"),
        ("garbage.toml", Some("m11_kg = = 3\n"), "garbage.toml"),
        (
            "unknown.toml",
            Some("[pipeline.model]\nmass = 60.0\n"),
            "unknown field `mass`",
        ),
        (
            "negative.toml",
            Some("[pipeline.model]\nm11_kg = -5.0\n"),
            "m11_kg",
        ),
    ];
    for (name, text, problem) in cases {
        let path = dir.path().join(name);
        if let Some(t) = text {
            std::fs::write(&path, t).unwrap();
        }
        let out_dir = dir.path().join(format!("out-{name}"));
        let o = usv(&[
            "tune",
            "--vessel",
            path.to_str().unwrap(),
            "--out",
            out_dir.join("tuned.parm").to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(name), "{name}: names the file: {err}");
        assert!(err.contains(problem), "{name}: says `{problem}`: {err}");
        assert!(!out_dir.exists(), "{name}: nothing written");
    }
}

/// The floor: `usv tune` for the 30 %-off boat with a 0.25 s lag, then
/// `bow` flown on that boat (its truth is the vessel file, with the bow's
/// couplings, deadband, disturbances and seed) with the tuned gains at
/// <= 0.9x the shipped gains' CG RMS, or <= 0.08 m. Minutes in release:
/// `cargo test --release -p usv --test tune_cli -- --ignored`.
#[test]
#[ignore = "minutes in release; the CI runs the small tune above"]
fn full_floor_tune_beats_the_shipped_gains_on_the_floor_boat() {
    let dir = tempfile::tempdir().unwrap();
    let vessel = write(dir.path(), "vessel.toml", VESSEL);
    let out = dir.path().join("tuned.parm");
    let o = usv(&[
        "tune",
        "--vessel",
        vessel.to_str().unwrap(),
        "--scenario",
        "bow",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("json")).unwrap())
            .unwrap();
    let shipped = j["centre_rms_cg_error_m"]["shipped"][0].as_f64().unwrap();
    let tuned = j["centre_rms_cg_error_m"]["tuned"][0].as_f64().unwrap();
    assert!(
        tuned <= 0.9 * shipped || tuned <= 0.08,
        "bow on the floor boat: tuned {tuned} m, shipped {shipped} m"
    );
    assert!(num(&j, &["wall_s"]) <= 600.0, "{j}");
}
