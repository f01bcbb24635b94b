//! What `usv tune` writes: the parameter files, the SVG and the summaries.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use autopilot::control::ControllerKind;
use plotters::prelude::*;

use super::{Outcome, Problem, TuneArgs, percentile, sibling};
use crate::param_file;
use crate::sim::CliError;

const SHIPPED: RGBColor = RGBColor(214, 39, 40);
const TUNED: RGBColor = RGBColor(31, 119, 180);

fn io(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::Io(format!("cannot write {}: {e}", path.display()))
}

/// Every tuned parameter with its value, as the file holds it.
pub fn table(problem: &Problem, values: &[f64]) -> BTreeMap<String, f32> {
    let mut t = BTreeMap::new();
    for (k, v) in problem.knobs.iter().zip(values) {
        for n in k.names {
            t.insert((*n).to_string(), *v as f32);
        }
        // Kd1 = Kd2 is structural (eq. 40): the file sets both.
        if k.names == ["IDA_KD1"] {
            t.insert("IDA_KD2".into(), *v as f32);
        }
    }
    t
}

fn stats(xs: &[f64]) -> serde_json::Value {
    let finite: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let mean = finite.iter().sum::<f64>() / finite.len().max(1) as f64;
    let num = |x: f64| {
        if x.is_finite() {
            serde_json::json!(x)
        } else {
            serde_json::Value::Null
        }
    };
    serde_json::json!({
        "p50_m": num(percentile(xs, 50.0)),
        "p90_m": num(percentile(xs, 90.0)),
        "max_m": num(percentile(xs, 100.0)),
        "mean_finite_m": num(mean),
        "failed_runs": xs.len() - finite.len(),
    })
}

/// The summary as JSON.
fn json(
    args: &TuneArgs,
    problem: &Problem,
    controller: ControllerKind,
    jobs: usize,
    o: &Outcome,
) -> serde_json::Value {
    let gains: Vec<serde_json::Value> = problem
        .knobs
        .iter()
        .zip(o.shipped.iter().zip(&o.values))
        .map(|(k, (s, t))| serde_json::json!({"name": k.names.join(","), "shipped": s, "tuned": t}))
        .collect();
    serde_json::json!({
        "controller": controller.name(),
        "vessel": args.vessel.display().to_string(),
        "scenarios": problem.bases.iter().map(|b| b.scenario.name.clone()).collect::<Vec<_>>(),
        "uncertainty": args.uncertainty,
        "runs": args.runs,
        "holdout": o.holdout_shipped.len(),
        "seed": args.seed,
        "jobs": jobs,
        "generations": o.generations,
        "refused_candidates": o.refused,
        "runs_flown": o.runs_flown,
        "wall_s": o.wall_s,
        "optimise_p90_m": {"shipped": o.shipped_p90, "tuned": o.tuned_p90},
        "shipped_gains_on_vessel": match &o.shipped_on_vessel {
            Ok(p90) => serde_json::json!({"accepted": true, "optimise_p90_m": p90}),
            Err(why) => serde_json::json!({"accepted": false, "reason": why}),
        },
        "holdout_shipped": stats(&o.holdout_shipped),
        "holdout_tuned": stats(&o.holdout_tuned),
        "holdout_p90_ratio": holdout_p90_ratio(o),
        "centre_rms_cg_error_m": {"shipped": o.centre_shipped, "tuned": o.centre_tuned},
        "gains": gains,
    })
}

/// The printed (and markdown) summary.
pub fn text(
    args: &TuneArgs,
    problem: &Problem,
    controller: ControllerKind,
    jobs: usize,
    o: &Outcome,
) -> String {
    let mut s = String::new();
    let names: Vec<&str> = problem
        .bases
        .iter()
        .map(|b| b.scenario.name.as_str())
        .collect();
    let _ = writeln!(
        s,
        "# usv tune: {} on {} for {}\n",
        controller.name(),
        names.join(", "),
        args.vessel.display()
    );
    let _ = writeln!(
        s,
        "Truth box +-{:.0} % around the vessel file, {} draws per candidate, {} held-out draws, \
         seed {}, {} generations, {} candidates refused by the validation, {} runs flown in \
         {:.1} s with {jobs} job(s).\n",
        100.0 * args.uncertainty,
        args.runs,
        o.holdout_shipped.len(),
        args.seed,
        o.generations,
        o.refused,
        o.runs_flown,
        o.wall_s
    );
    let _ = writeln!(
        s,
        "shipped = the scenario's gains on its own nominal model (the shipped configuration); \
         tuned = the tuned gains on the vessel file's model.\n"
    );
    match &o.shipped_on_vessel {
        Ok(p90) => {
            let _ = writeln!(
                s,
                "The shipped gains on the vessel's model: p90 {p90:.4} m on the optimisation draws.\n"
            );
        }
        Err(why) => {
            let _ = writeln!(
                s,
                "The shipped gains on the vessel's model are refused by the validation: {why}\n"
            );
        }
    }
    let _ = writeln!(s, "| CG RMS (m) | shipped | tuned |");
    let _ = writeln!(s, "|---|---|---|");
    let _ = writeln!(
        s,
        "| p90, optimisation draws | {:.4} | {:.4} |",
        o.shipped_p90, o.tuned_p90
    );
    for (label, p) in [("p50", 50.0), ("p90", 90.0), ("max", 100.0)] {
        let _ = writeln!(
            s,
            "| {label}, held-out draws | {:.4} | {:.4} |",
            percentile(&o.holdout_shipped, p),
            percentile(&o.holdout_tuned, p)
        );
    }
    for (i, n) in names.iter().enumerate() {
        let _ = writeln!(
            s,
            "| {n} on the vessel file's boat | {:.4} | {:.4} |",
            o.centre_shipped[i], o.centre_tuned[i]
        );
    }
    let _ = writeln!(s, "\n| gain | shipped | tuned |");
    let _ = writeln!(s, "|---|---|---|");
    for (k, (a, b)) in problem.knobs.iter().zip(o.shipped.iter().zip(&o.values)) {
        let _ = writeln!(s, "| {} | {a} | {b} |", k.names.join(", "));
    }
    let ratio = holdout_p90_ratio(o);
    let _ = writeln!(s, "\nheld-out p90 tuned / shipped = {ratio:.3}");
    if let Some(w) = holdout_warning(ratio) {
        let _ = writeln!(s, "\n{w}");
    }
    s
}

/// p90 of the tuned gains over p90 of the shipped configuration on the held-out draws.
fn holdout_p90_ratio(o: &Outcome) -> f64 {
    percentile(&o.holdout_tuned, 90.0) / percentile(&o.holdout_shipped, 90.0)
}

/// The report's warning when the tuned gains' worst tenth of the held-out
/// draws is worse than the shipped configuration's (ratio of their p90s
/// above 1): the choice favours the vessel file's own boat, and a p90 over
/// a few dozen draws is noisy (docs/tuning.md).
fn holdout_warning(ratio: f64) -> Option<String> {
    (ratio > 1.0).then(|| {
        format!(
            "WARNING: on the held-out draws the tuned gains' p90 is {ratio:.2}x the shipped \
             configuration's: they fly the vessel file's boat as reported above, but the worst \
             tenth of the uncertainty box worse. More --runs (or another --seed) may find a set \
             that is not."
        )
    })
}

/// Writes the `.parm`, `.params`, `.svg`, `.json` and `.md` files.
pub fn write_all(
    args: &TuneArgs,
    problem: &Problem,
    controller: ControllerKind,
    jobs: usize,
    o: &Outcome,
) -> Result<(), CliError> {
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    }
    let t = table(problem, &o.values);
    let mut parm = format!(
        "# usv tune: {} gains for {} (load: MAVProxy `param load FILE`, usv --params FILE)\n",
        controller.name(),
        args.vessel.display()
    );
    // param_file::format's first line is its own header.
    parm.extend(
        param_file::format(&t)
            .lines()
            .skip(1)
            .map(|l| format!("{l}\n")),
    );
    std::fs::write(&args.out, parm).map_err(|e| io(&args.out, e))?;
    let qgc = sibling(&args.out, "params");
    std::fs::write(&qgc, param_file::format_qgc(&t, 1, 1)).map_err(|e| io(&qgc, e))?;
    let js = sibling(&args.out, "json");
    let body = serde_json::to_string_pretty(&json(args, problem, controller, jobs, o))
        .map_err(|e| io(&js, e))?;
    std::fs::write(&js, body + "\n").map_err(|e| io(&js, e))?;
    let md = sibling(&args.out, "md");
    std::fs::write(&md, text(args, problem, controller, jobs, o)).map_err(|e| io(&md, e))?;
    let svg = sibling(&args.out, "svg");
    plot(&svg, problem, o).map_err(|e| io(&svg, e))
}

/// Sorted values with their cumulative share (the empirical CDF).
fn ecdf(xs: &[f64], cap: f64) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = xs.iter().map(|x| x.min(cap)).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    v.iter()
        .enumerate()
        .flat_map(|(i, x)| [(*x, i as f64 / n), (*x, (i + 1) as f64 / n)])
        .collect()
}

fn plot(path: &Path, problem: &Problem, o: &Outcome) -> Result<(), Box<dyn std::error::Error>> {
    let finite = o
        .holdout_shipped
        .iter()
        .chain(&o.holdout_tuned)
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    let x_max = (finite * 1.1).max(0.01);
    let root = SVGBackend::new(path, (820, 360)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(540);
    let mut chart = ChartBuilder::on(&left)
        .caption(
            "CG RMS on held-out truth draws (empirical CDF)",
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..x_max, 0.0..1.0)?;
    chart
        .configure_mesh()
        .x_desc("CG RMS after settle_s (m)")
        .y_desc("share of draws")
        .draw()?;
    for (xs, colour, label) in [
        (&o.holdout_shipped, SHIPPED, "shipped gains"),
        (&o.holdout_tuned, TUNED, "tuned gains"),
    ] {
        let p90 = percentile(xs, 90.0).min(x_max);
        chart
            .draw_series(LineSeries::new(ecdf(xs, x_max), colour.stroke_width(2)))?
            .label(format!("{label} (p90 {p90:.3} m)"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
        chart.draw_series(DashedLineSeries::new(
            [(p90, 0.0), (p90, 0.9)],
            4,
            3,
            colour.stroke_width(1),
        ))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    let font = ("monospace", 12).into_font();
    right.draw(&Text::new("gain: shipped -> tuned", (5, 20), font.clone()))?;
    for (i, (k, (a, b))) in problem
        .knobs
        .iter()
        .zip(o.shipped.iter().zip(&o.values))
        .enumerate()
    {
        right.draw(&Text::new(
            format!("{:<14} {a:>8.4} -> {b:.4}", k.names[0]),
            (5, 42 + 18 * i as i32),
            font.clone(),
        ))?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::holdout_warning;

    #[test]
    fn a_less_robust_tuned_set_is_flagged_with_its_ratio() {
        let w = holdout_warning(1.432).expect("a ratio above 1 warns");
        assert!(w.contains("1.43x"), "{w}");
        assert!(w.contains("--runs"), "{w}");
        assert_eq!(holdout_warning(0.68), None);
        assert_eq!(holdout_warning(1.0), None);
    }
}
