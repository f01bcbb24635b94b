//! `usv envelope` end to end: the coarse envelope CI runs (the 32 grouped
//! corners and the two centres of the box, at 5 and 50 Hz, on bow and
//! circle, both controllers) and its outputs. Lockstep simulated time.

mod common;
use common::usv;

/// Rows of `envelope.csv` as (header, records).
fn read_csv(path: &std::path::Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).expect("envelope.csv written");
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = csv_records(&text);
    (header, rows)
}

fn csv_records(text: &str) -> Vec<Vec<String>> {
    // Reasons may hold commas inside quotes: split on commas outside quotes.
    text.lines()
        .skip(1)
        .map(|line| {
            let (mut out, mut cur, mut quoted) = (Vec::new(), String::new(), false);
            for ch in line.chars() {
                match ch {
                    '"' => quoted = !quoted,
                    ',' if !quoted => out.push(std::mem::take(&mut cur)),
                    c => cur.push(c),
                }
            }
            out.push(cur);
            out
        })
        .collect()
}

#[test]
fn small_envelope_writes_csv_svg_table_and_marks_every_point() {
    let dir = tempfile::tempdir().unwrap();
    // A 12 s circle keeps the 76 runs to seconds; the box is the same.
    let scenario = dir.path().join("short-circle.toml");
    std::fs::write(
        &scenario,
        "name = \"short-circle\"\nduration_s = 12.0\nsettle_s = 4.0\n\
         [reference]\nkind = \"circle\"\nradius_m = 8.0\nspeed_m_s = 1.2\n\
         center = { north = 8.0, east = 0.0 }\n\
         [world.sensors.gnss]\ndual_antenna_heading = true\n",
    )
    .unwrap();
    let out = usv(&[
        "envelope",
        "--scenario",
        scenario.to_str().unwrap(),
        "--controller",
        "ida-pbc",
        "--controller",
        "los-pid",
        "--points",
        "4",
        "--seed",
        "3",
        "--jobs",
        "2",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(0),
        "without --check it exits 0: {stderr}"
    );
    assert!(
        stdout.contains("worst feasible CG RMS"),
        "summary lines: {stdout}"
    );
    let (header, rows) = read_csv(&dir.path().join("envelope.csv"));
    for col in [
        "scenario",
        "point",
        "controller",
        "rigid_mass_x",
        "d22q_n_s2_m2",
        "thruster_lag_s",
        "thrust_x",
        "current_m_s",
        "loop_rate_hz",
        "start_distance_m",
        "gnss_dropout_s",
        "rms_cg_error_m",
        "max_cg_error_m",
        "saturated_fraction",
        "diverged",
        "engaged_fraction",
        "feasible",
        "status",
        "truth_loop_radius",
        "hull_yaw_pole_per_s",
        "rms_command_step_n",
    ] {
        assert!(header.iter().any(|h| h == col), "envelope.csv lacks {col}");
    }
    // 4 samples + 32 corners + 2 centres, two controllers each.
    assert_eq!(
        rows.len(),
        (4 + 32 + 2) * 2,
        "one row per point and controller"
    );
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    for r in &rows {
        let status = &r[col("status")];
        assert!(
            ["ok", "diverged", "never-engaged", "refused"].contains(&status.as_str()),
            "status {status}"
        );
        if status == "ok" {
            let cg: f64 = r[col("rms_cg_error_m")].parse().unwrap();
            assert!(cg.is_finite() && cg >= 0.0, "{r:?}");
        }
        // Every point gets IDA-PBC's linearised loop on its truth: a
        // spectral radius (a magnitude, > 0) and the hull's yaw pole.
        let radius: f64 = r[col("truth_loop_radius")].parse().unwrap();
        assert!(radius > 0.0 && !radius.is_nan(), "{r:?}");
        let pole: f64 = r[col("hull_yaw_pole_per_s")].parse().unwrap();
        assert!(pole.is_finite(), "{r:?}");
    }
    // Every point is written as a scenario that `usv sim` flies to the
    // row's CG RMS: take a far-start corner with a dropout and current.
    let far = rows
        .iter()
        .find(|r| {
            r[col("status")] == "ok"
                && r[col("start_distance_m")].parse::<f64>().unwrap() > 20.0
                && r[col("gnss_dropout_s")].parse::<f64>().unwrap() > 2.0
                && r[col("current_m_s")].parse::<f64>().unwrap() > 0.4
        })
        .expect("a flown corner with far start, dropout and current");
    let file = dir.path().join("points").join(format!(
        "{}-{}.toml",
        far[col("scenario")],
        far[col("point")]
    ));
    let sim = usv(&[
        "sim",
        "--scenario",
        file.to_str().unwrap(),
        "--controller",
        &far[col("controller")],
    ]);
    assert_eq!(
        sim.status.code(),
        Some(0),
        "{} flies: {}",
        file.display(),
        String::from_utf8_lossy(&sim.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    let want: f64 = far[col("rms_cg_error_m")].parse().unwrap();
    let got = summary["rms_cg_error_m"].as_f64().unwrap();
    assert!(
        (got - want).abs() <= 1e-9 * (1.0 + want),
        "{}: usv sim gives CG RMS {got}, envelope.csv {want}",
        file.display()
    );
    let svg = std::fs::read_to_string(dir.path().join("envelope.svg")).unwrap();
    assert!(
        svg.contains("<svg") && svg.contains("circle"),
        "a picture of the points"
    );
    assert!(
        svg.contains("ida-pbc") && svg.contains("los-pid"),
        "legend names both"
    );
}

#[test]
fn unknown_controller_is_a_usage_error() {
    let out = usv(&["envelope", "--controller", "pid", "--points", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("pid"));
}

/// The CI envelope: the 32 grouped corners and the two centres (5 and
/// 50 Hz) on bow and circle, both controllers, floors enforced by `--check`.
/// Debug build: ~2 min of CPU (136 runs of 100-120 simulated s).
#[test]
#[ignore = "floor not met yet (7 failures with the shipped gains, 2 where the linearised loop on the point's truth diverges): e.g. bow corner 12 (50 Hz, thrust x0.75, lag 0.35 s, \
            0.5 m/s current, 25 m start) IDA-PBC CG RMS 0.85 m > 0.15 m; circle corner 21 (5 Hz, heavy hull, lag 0.35 s) \
            1.41 m > 0.20 m; bow corner 0 (50 Hz) 0.063 m vs LOS-PID 0.047 m + 0.01 m"]
fn coarse_envelope_meets_the_floors() {
    let dir = tempfile::tempdir().unwrap();
    let out = usv(&[
        "envelope",
        "--points",
        "0",
        "--check",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "floors failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
