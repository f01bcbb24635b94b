//! `usv identify`: fits the nominal vessel model to logged estimates and
//! asked thrust (docs/identification.md).
//!
//! Reads every LOG (run.csv of `usv sim`, flight log of `usv sitl` / `usv
//! run`) as separate segments, fits by output-error least squares
//! ([`fit::fit`]), prints each parameter with its 95 % confidence interval,
//! refuses (exit 2) what the log does not excite, and writes the vessel TOML
//! (`[pipeline.model]`, the `VesselParams` field names) and the held-out plots.

// Index loops run over parallel per-channel arrays (u, v, r) and samples.
#[allow(clippy::needless_range_loop)]
pub mod fit;
pub mod log;
#[cfg(test)]
mod tests;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use autopilot::model::VesselParams;
use clap::Args;

use crate::sim::CliError;
use crate::sim::plot::{Layout, Series, write_svg};
use fit::{Fit, FitSetup, PARAMS, Segment, ix};

/// Share of the log (its end) held out from the fit for the `--plot` validation.
pub const HOLD_OUT: f64 = 0.2;
/// Shortest log worth fitting, s of usable samples.
pub const MIN_DURATION_S: f64 = 20.0;

/// Flags of `usv identify` (a contract for outside tests).
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Logs to fit (run.csv of `usv sim`, flight logs of `usv sitl`/`usv run`); each is a separate segment.
    #[arg(required = true, value_name = "LOG")]
    pub logs: Vec<PathBuf>,
    /// Write the identified vessel as TOML (`[pipeline.model]`, loadable by `--config` and scenarios).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Folder for the SVG plots of measured vs predicted u, v, r on the held-out last 20 % of the log.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Pin a parameter instead of fitting it, e.g. `--fix m11_kg=72` or
    /// `--fix current_north_m_s=0`; also sets geometry and limits
    /// (`thruster_spacing_m`, `thrust_fwd_max_n`, ...) of the written vessel.
    #[arg(long = "fix", value_name = "KEY=VALUE")]
    pub fix: Vec<String>,
}

/// Other VesselParams fields `--fix` may set (not fitted: geometry and limits).
const GEOMETRY: [&str; 5] = [
    "thruster_spacing_m",
    "thrust_fwd_max_n",
    "thrust_rev_max_n",
    "length_m",
    "beam_m",
];

/// Parses the `--fix` list into the fit setup and the base vessel.
pub fn setup_from_fixes(fixes: &[String]) -> Result<(FitSetup, VesselParams), CliError> {
    let mut setup = FitSetup::nominal();
    let mut base = VesselParams::default();
    for f in fixes {
        let (k, v) = f
            .split_once('=')
            .ok_or_else(|| CliError::Usage(format!("--fix `{f}`: expected key=value")))?;
        let (k, v) = (k.trim(), v.trim());
        let value: f64 = v
            .parse()
            .ok()
            .filter(|x: &f64| x.is_finite())
            .ok_or_else(|| CliError::Usage(format!("--fix `{f}`: `{v}` is not a finite number")))?;
        if let Some(i) = fit::param_index(k) {
            let positive = PARAMS[i].kind == fit::Kind::Positive;
            let nonneg = i == ix::TAU || PARAMS[i].kind == fit::Kind::Deadband;
            if (positive && !nonneg && value <= 0.0) || (nonneg && value < 0.0) {
                return Err(CliError::Usage(format!(
                    "--fix `{f}`: {} must be positive",
                    PARAMS[i].field
                )));
            }
            setup.start[i] = value;
            setup.fixed[i] = true;
        } else if GEOMETRY.contains(&k) {
            match k {
                "thruster_spacing_m" => {
                    base.thruster_spacing_m = value;
                    setup.spacing_m = value;
                }
                "thrust_fwd_max_n" => {
                    base.thrust_fwd_max_n = value;
                    setup.limits_n[0] = value;
                }
                "thrust_rev_max_n" => {
                    base.thrust_rev_max_n = value;
                    setup.limits_n[1] = value;
                }
                "length_m" => base.length_m = value,
                _ => base.beam_m = value,
            }
        } else {
            let keys: Vec<&str> = PARAMS
                .iter()
                .map(|p| p.field)
                .chain(GEOMETRY.iter().copied())
                .collect();
            return Err(CliError::Usage(format!(
                "--fix `{f}`: unknown key `{k}`; use one of {}",
                keys.join(", ")
            )));
        }
    }
    base.validate()
        .map_err(|e| CliError::Usage(format!("--fix: {e}")))?;
    Ok((setup, base))
}

/// Splits the segments into the fitted part and the held-out last `share` of all samples.
pub fn split_hold_out(segments: &[Segment], share: f64) -> (Vec<Segment>, Vec<Segment>) {
    let total: usize = segments.iter().map(Segment::len).sum();
    let cut = ((1.0 - share) * total as f64).round() as usize;
    let (mut fit, mut held) = (Vec::new(), Vec::new());
    let mut seen = 0;
    for s in segments {
        let n = s.len();
        if seen + n <= cut {
            fit.push(s.clone());
        } else if seen >= cut {
            held.push(s.clone());
        } else {
            let k = cut - seen;
            // A piece of fewer than 2 samples carries no dynamics.
            if k >= 2 {
                fit.push(s.slice(0, k));
            }
            if n - k >= 2 {
                held.push(s.slice(k, n));
            }
        }
        seen += n;
    }
    (fit, held)
}

fn duration_s(segments: &[Segment]) -> f64 {
    segments
        .iter()
        .map(|s| s.t_s.last().unwrap_or(&0.0) - s.t_s.first().unwrap_or(&0.0))
        .sum()
}

/// The parameter table printed on stdout.
pub fn table(fit: &Fit) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<22} {:>10} {:>12} {:>8}  unit",
        "parameter", "value", "95 % CI +-", "rel"
    );
    for (i, p) in PARAMS.iter().enumerate() {
        let v = fit.value[i];
        let note = if fit.fixed[i] {
            "  (fixed)".to_string()
        } else if fit.scale_gauge && (i == ix::KL || i == ix::KR) {
            "  (mean of both sides held at 1)".to_string()
        } else {
            String::new()
        };
        let ci = fit.ci95[i];
        let rel = if fit.fixed[i] || v.abs() < 1e-9 {
            "-".to_string()
        } else {
            format!("{:.1} %", 100.0 * ci / v.abs())
        };
        let _ = writeln!(
            s,
            "{:<22} {:>10.4} {:>12.4} {:>8}  {}{note}",
            p.field, v, ci, rel, p.unit
        );
    }
    let _ = writeln!(
        s,
        "fit: {} samples ({} model runs), output-error RMS u {:.4} m/s, v {:.4} m/s, r {:.4} rad/s; CIs widened x{:.1} for correlated residuals; 95th-percentile |u| {:.2} m/s, |v| {:.2} m/s, |r| {:.2} rad/s",
        fit.samples,
        fit.evaluations,
        fit.rms[0],
        fit.rms[1],
        fit.rms[2],
        fit.correlation_inflation.sqrt(),
        fit.speed95[0],
        fit.speed95[1],
        fit.speed95[2]
    );
    s
}

/// The vessel TOML: a `[pipeline.model]` table with the `VesselParams`
/// field names (what `--config` and a scenario's `pipeline.model` load),
/// the fit's confidence intervals and the fitted non-vessel terms as comments.
pub fn vessel_toml(fit: &Fit, vessel: &VesselParams, logs: &[PathBuf]) -> Result<String, CliError> {
    #[derive(serde::Serialize)]
    struct Doc<'a> {
        pipeline: Pipe<'a>,
    }
    #[derive(serde::Serialize)]
    struct Pipe<'a> {
        model: &'a VesselParams,
    }
    let body = toml::to_string(&Doc {
        pipeline: Pipe { model: vessel },
    })
    .map_err(|e| CliError::Io(format!("cannot write the vessel TOML: {e}")))?;
    let mut s = String::new();
    let names: Vec<String> = logs
        .iter()
        .map(|p| {
            p.file_name()
                .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
        })
        .collect();
    let _ = writeln!(
        s,
        "# Vessel identified by `usv identify` from {}.",
        names.join(", ")
    );
    let _ = writeln!(
        s,
        "# Load it with `usv sitl --config FILE`, or append it to a scenario file (its [pipeline.model])."
    );
    let _ = writeln!(
        s,
        "# 95 % confidence intervals (output-error least squares):"
    );
    for (i, p) in PARAMS.iter().enumerate() {
        let tag = if fit.fixed[i] { " (fixed)" } else { "" };
        let _ = writeln!(
            s,
            "#   {} = {:.4} +- {:.4}{tag}",
            p.field, fit.value[i], fit.ci95[i]
        );
    }
    let _ = writeln!(
        s,
        "# thrust_scale_*, thrust_deadband_n, current_*, the couplings m23, d23, d32 and the wind_* are not vessel fields: the controller's disturbance observer takes them up."
    );
    s.push_str(&body);
    Ok(s)
}

/// Loads a vessel TOML: a `[pipeline.model]` table (as `usv identify` writes
/// it, or a whole `--config` file) or the bare `VesselParams` fields.
pub fn load_vessel_toml(path: &Path) -> Result<VesselParams, CliError> {
    let name = path.display();
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::Config(format!("{name}: cannot read: {e}")))?;
    let tree: toml::Value =
        toml::from_str(&text).map_err(|e| CliError::Config(format!("{name}: {e}")))?;
    let model = match tree.get("pipeline").and_then(|p| p.get("model")) {
        Some(m) => m.clone(),
        None => tree,
    };
    let v: VesselParams = model
        .try_into()
        .map_err(|e| CliError::Config(format!("{name}: {e}")))?;
    v.validate()
        .map_err(|e| CliError::Config(format!("{name}: {e}")))?;
    Ok(v)
}

#[allow(clippy::needless_range_loop)] // parallel per-channel arrays
fn write_plots(dir: &Path, fit: &Fit, held: &[Segment]) -> Result<(), CliError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::Io(format!("cannot create {}: {e}", dir.display())))?;
    let mut measured: [Vec<(f64, f64)>; 3] = Default::default();
    let mut predicted: [Vec<(f64, f64)>; 3] = Default::default();
    for seg in held {
        let pred = fit::predict(&fit.value, fit.spacing_m, fit.limits_n, seg);
        for k in 0..seg.len() {
            for c in 0..3 {
                measured[c].push((seg.t_s[k], seg.nu[k][c]));
                predicted[c].push((seg.t_s[k], pred[k][c]));
            }
        }
        // A break between segments (NaN points are skipped, lines are not joined across them).
        for c in 0..3 {
            measured[c].push((f64::NAN, f64::NAN));
            predicted[c].push((f64::NAN, f64::NAN));
        }
    }
    for (c, (file, what, unit)) in [
        ("identify_u.svg", "surge u", "u (m/s)"),
        ("identify_v.svg", "sway v", "v (m/s)"),
        ("identify_r.svg", "yaw rate r", "r (rad/s)"),
    ]
    .iter()
    .enumerate()
    {
        let title = format!("Held-out last 20 %: {what}, estimate vs model");
        write_svg(
            &dir.join(file),
            &Layout {
                title: &title,
                x_label: "time (s)",
                y_label: unit,
                equal_axes: false,
            },
            &[
                Series::solid("estimated (log)", measured[c].clone(), 0),
                Series::dashed("predicted (identified model)", predicted[c].clone(), 1),
            ],
            &[],
        )?;
    }
    Ok(())
}

/// RMS of the held-out prediction error [u, v, r].
#[allow(clippy::needless_range_loop)] // parallel per-channel arrays
pub fn hold_out_rms(fit: &Fit, held: &[Segment]) -> [f64; 3] {
    let mut s = [0.0; 3];
    let mut n = 0usize;
    for seg in held {
        let pred = fit::predict(&fit.value, fit.spacing_m, fit.limits_n, seg);
        for k in 1..seg.len() {
            for c in 0..3 {
                s[c] += (pred[k][c] - seg.nu[k][c]).powi(2);
            }
            n += 1;
        }
    }
    s.map(|x| (x / n.max(1) as f64).sqrt())
}

/// Reads, fits and judges the logs; nothing is written.
pub fn identify_logs(
    logs: &[PathBuf],
    setup: &FitSetup,
    hold_out: bool,
) -> Result<(Fit, Vec<Segment>), CliError> {
    let mut segments = Vec::new();
    for path in logs {
        segments.extend(log::read_log(path).map_err(CliError::Config)?);
    }
    identify_segments(&segments, setup, hold_out)
}

/// Fits segments already read; refuses (Config error, exit 2) a log too
/// short or one that does not excite a free parameter.
pub fn identify_segments(
    segments: &[Segment],
    setup: &FitSetup,
    hold_out: bool,
) -> Result<(Fit, Vec<Segment>), CliError> {
    let total = duration_s(segments);
    if total < MIN_DURATION_S {
        return Err(CliError::Config(format!(
            "{}: only {total:.1} s of usable log (estimate present); identification needs at least {MIN_DURATION_S} s of manoeuvres",
            source_names(segments)
        )));
    }
    let (fit_part, held) = if hold_out {
        split_hold_out(segments, HOLD_OUT)
    } else {
        (segments.to_vec(), Vec::new())
    };
    let fit = fit::fit(&fit_part, setup);
    #[cfg(test)]
    eprintln!("{}", table(&fit));
    let bad = fit.not_identifiable();
    if !bad.is_empty() {
        let lines: Vec<String> = bad.iter().map(ToString::to_string).collect();
        return Err(CliError::Config(format!(
            "{}: {}",
            source_names(segments),
            lines.join("\n  ")
        )));
    }
    Ok((fit, held))
}

fn source_names(segments: &[Segment]) -> String {
    let mut names: Vec<&str> = segments.iter().map(|s| s.source.as_str()).collect();
    names.dedup();
    if names.is_empty() {
        "log".into()
    } else {
        names.join(", ")
    }
}

/// `usv identify`.
pub fn run_identify(args: &IdentifyArgs) -> Result<(), CliError> {
    let (setup, base) = setup_from_fixes(&args.fix)?;
    let (fit, held) = identify_logs(&args.logs, &setup, args.plot.is_some())?;
    let vessel = fit.vessel(&base);
    vessel
        .validate()
        .map_err(|e| CliError::Config(format!("the identified vessel is not valid: {e}")))?;
    print!("{}", table(&fit));
    if args.plot.is_some() {
        let h = hold_out_rms(&fit, &held);
        println!(
            "held-out last {:.0} % (not fitted): prediction RMS u {:.4} m/s, v {:.4} m/s, r {:.4} rad/s",
            100.0 * HOLD_OUT,
            h[0],
            h[1],
            h[2]
        );
    }
    if let Some(out) = &args.out {
        let text = vessel_toml(&fit, &vessel, &args.logs)?;
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .map_err(|e| CliError::Io(format!("cannot create {}: {e}", parent.display())))?;
        }
        std::fs::write(out, text)
            .map_err(|e| CliError::Io(format!("cannot write {}: {e}", out.display())))?;
    }
    if let Some(dir) = &args.plot {
        write_plots(dir, &fit, &held)?;
    }
    Ok(())
}
