//! `usv envelope`: where the shipped gains hold on a truth that is not the
//! model.
//!
//! Samples the box of [`space`] (fixed-seed Latin hypercube plus the grouped
//! corners and the centre), flies every point with each controller and the
//! scenario's own gains, on all cores, and reports per point the CG RMS
//! (after the scenario's settle_s), how much of the time the output was at
//! its limits, divergence, and whether the boat could fly the point at all
//! ([`feasibility`]). Writes `envelope.csv` (one row per point and
//! controller) and `envelope.svg`, prints a table and the floor summary.
//!
//! The floors: CG RMS <= 0.15 m at >= 10 Hz and <= 0.20 m at 5 Hz, and
//! IDA-PBC never more than 0.01 m worse than LOS-PID at the same point, at
//! every feasible point. They are reported; `--check` makes a failure at a
//! feasible point exit 1. A point the validation refuses for a controller
//! (e.g. gains unstable at its loop rate) is reported as `refused` with the
//! reason, never a crash.

pub mod feasibility;
pub mod linear;
mod plot;
pub mod space;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use autopilot::control::ControllerKind;
use autopilot::guidance::Limits;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::sim::scenario::Scenario;
use crate::sim::{CliError, simulate};
use feasibility::Feasibility;
use linear::LinearLoop;
use space::{DIMS, Point};

/// CG RMS floor at loop rates of 10 Hz and more, m.
pub const FLOOR_FAST_M: f64 = 0.15;
/// CG RMS floor at 5 Hz, m.
pub const FLOOR_5HZ_M: f64 = 0.20;
/// How much worse than LOS-PID IDA-PBC may be at one point, m.
pub const FLOOR_VS_BASELINE_M: f64 = 0.01;

/// Flags of `usv envelope`.
#[derive(Debug, Args)]
pub struct EnvelopeArgs {
    /// Scenario to fly, repeatable (default: bow and circle).
    #[arg(long = "scenario")]
    pub scenario: Vec<String>,
    /// Controller, repeatable: ida-pbc, los-pid (default: both).
    #[arg(long = "controller")]
    pub controller: Vec<String>,
    /// Latin-hypercube points (the 32 corners and the centre come on top).
    #[arg(long, default_value_t = 64)]
    pub points: usize,
    /// Seed of the Latin hypercube (the world's noise seed stays the scenario's).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Parallel runs (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Folder for envelope.csv and envelope.svg (created).
    #[arg(long, default_value = "runs/envelope")]
    pub out: PathBuf,
    /// Exit 1 when a floor fails at a feasible point.
    #[arg(long)]
    pub check: bool,
    /// Parameter file (MAVLink names, as `usv sim --params`) applied to every
    /// scenario before `--set` and before the box's values: gains to try
    /// over the whole box (e.g. `usv tune`'s `tuned.parm`).
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Override a scenario key for every point, as `usv sim --set`, e.g.
    /// `--set pipeline.model.thruster_tau_s=0.2`. The box's own dimensions
    /// (truth masses, dampings, lag, thrust, current, rate, start, dropout)
    /// are applied after and win.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// How one run ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    /// Flew to the end.
    Ok,
    /// Left the physical bounds (the reason says which).
    Diverged(String),
    /// The controller never drove the motors.
    NeverEngaged,
    /// The configuration was refused (reason), so it did not fly.
    Refused(String),
}

impl Status {
    fn name(&self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Diverged(_) => "diverged",
            Self::NeverEngaged => "never-engaged",
            Self::Refused(_) => "refused",
        }
    }

    fn reason(&self) -> &str {
        match self {
            Self::Diverged(r) | Self::Refused(r) => r,
            Self::NeverEngaged => "motors neutral on every tick",
            Self::Ok => "",
        }
    }
}

/// One point flown by one controller.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Scenario name.
    pub scenario: String,
    /// The point.
    pub point: Point,
    /// Controller.
    pub controller: ControllerKind,
    /// Physical feasibility of the point (the same for both controllers).
    pub feasibility: Feasibility,
    /// The shipped IDA-PBC loop linearised on the point's truth (the same
    /// for both controllers: it is IDA-PBC's loop).
    pub linear: LinearLoop,
    /// How the run ended.
    pub status: Status,
    /// CG RMS after settle_s, m (NaN when refused).
    pub rms_cg_error_m: f64,
    /// Largest CG error after settle_s, m.
    pub max_cg_error_m: f64,
    /// Fraction of ticks with the output at its limits.
    pub saturated_fraction: f64,
    /// Fraction of ticks the controller drove the motors.
    pub engaged_fraction: f64,
    /// RMS change of the command per tick after settle_s, N (the summary's
    /// `rms_command_step_n`).
    pub rms_command_step_n: f64,
}

impl Outcome {
    /// The CG RMS floor at this point's loop rate, m.
    pub fn floor_m(&self) -> f64 {
        if self.point.loop_rate_hz() < 10.0 {
            FLOOR_5HZ_M
        } else {
            FLOOR_FAST_M
        }
    }

    /// Flew, stayed bounded, engaged and met the CG floor.
    pub fn meets_cg_floor(&self) -> bool {
        self.status == Status::Ok && self.rms_cg_error_m <= self.floor_m()
    }
}

fn parse_controllers(names: &[String]) -> Result<Vec<ControllerKind>, CliError> {
    if names.is_empty() {
        return Ok(vec![ControllerKind::IdaPbc, ControllerKind::LosPid]);
    }
    let mut out = Vec::new();
    for n in names {
        let k = match n.as_str() {
            "ida-pbc" => ControllerKind::IdaPbc,
            "los-pid" => ControllerKind::LosPid,
            other => {
                return Err(CliError::Usage(format!(
                    "--controller `{other}`: use ida-pbc or los-pid"
                )));
            }
        };
        if !out.contains(&k) {
            out.push(k);
        }
    }
    Ok(out)
}

/// A scenario ready to sample: its file, the start of its reference.
struct Base {
    scenario: Scenario,
    reference_start_m: [f64; 2],
}

fn load_base(name: &str, params: Option<&Path>, sets: &[String]) -> Result<Base, CliError> {
    let scenario = Scenario::load_with_params(name, params, sets)?;
    let limits = Limits::ceiling_of(&scenario.pipeline.model);
    let reference = scenario
        .reference_spec()?
        .build(&limits, None)
        .map_err(|e| CliError::Config(format!("scenario `{name}`: reference: {e}")))?;
    let p0 = reference.sample(0.0).pos_m;
    Ok(Base {
        scenario,
        reference_start_m: [p0.x, p0.y],
    })
}

fn fly(
    base: &Base,
    point: &Point,
    controller: ControllerKind,
    (feas, linear): &(Feasibility, LinearLoop),
) -> Outcome {
    let mut s = space::apply(&base.scenario, point, base.reference_start_m);
    s.pipeline.params.controller = controller;
    let mut out = Outcome {
        scenario: base.scenario.name.clone(),
        point: point.clone(),
        controller,
        feasibility: feas.clone(),
        linear: *linear,
        status: Status::Ok,
        rms_cg_error_m: f64::NAN,
        max_cg_error_m: f64::NAN,
        saturated_fraction: f64::NAN,
        engaged_fraction: f64::NAN,
        rms_command_step_n: f64::NAN,
    };
    if let Err(e) = s.validate() {
        out.status = Status::Refused(e.to_string());
        return out;
    }
    match simulate(&s) {
        Ok(run) => {
            let m = &run.summary;
            out.rms_cg_error_m = m.rms_cg_error_m;
            out.max_cg_error_m = m.max_cg_error_m;
            out.saturated_fraction = m.saturated_fraction;
            out.engaged_fraction = m.engaged_fraction;
            out.rms_command_step_n = m.rms_command_step_n;
            out.status = if let Some(why) = &m.diverged_reason {
                Status::Diverged(why.clone())
            } else if m.engaged_fraction == 0.0 {
                Status::NeverEngaged
            } else {
                Status::Ok
            };
        }
        Err(e) => out.status = Status::Refused(e.to_string()),
    }
    out
}

/// `usv envelope`: samples, flies, writes, reports; see the module doc.
pub fn run_envelope(args: &EnvelopeArgs) -> Result<(), CliError> {
    let controllers = parse_controllers(&args.controller)?;
    let names: Vec<String> = if args.scenario.is_empty() {
        vec!["bow".into(), "circle".into()]
    } else {
        args.scenario.clone()
    };
    if args.jobs == Some(0) {
        return Err(CliError::Usage("--jobs 0: use at least 1".into()));
    }
    let bases = names
        .iter()
        .map(|n| load_base(n, args.params.as_deref(), &args.set))
        .collect::<Result<Vec<_>, _>>()?;
    let points = space::points(args.points, args.seed);
    let (_, pool) = crate::sim::job_pool(args.jobs)?;

    // Feasibility and IDA-PBC's linear loop depend on the point and the scenario only.
    let feas: Vec<Vec<(Feasibility, LinearLoop)>> = bases
        .iter()
        .map(|b| {
            let limits = Limits::ceiling_of(&b.scenario.pipeline.model);
            points
                .iter()
                .map(|p| {
                    let mut s = space::apply(&b.scenario, p, b.reference_start_m);
                    s.pipeline.params.controller = ControllerKind::IdaPbc;
                    match s
                        .reference_spec()
                        .map_err(|e| e.to_string())
                        .and_then(|r| r.build(&limits, None).map_err(|e| e.to_string()))
                    {
                        Ok(r) => (
                            feasibility::analyse(&s, r.as_ref(), p.get("start_distance_m")),
                            linear::analyse(&s, r.as_ref()),
                        ),
                        Err(e) => (
                            Feasibility {
                                feasible: false,
                                demand: f64::NAN,
                                reason: Some(format!("reference: {e}")),
                            },
                            LinearLoop::none(),
                        ),
                    }
                })
                .collect()
        })
        .collect();

    let mut tasks = Vec::new();
    for (bi, _) in bases.iter().enumerate() {
        for (pi, _) in points.iter().enumerate() {
            for c in &controllers {
                tasks.push((bi, pi, *c));
            }
        }
    }
    let bar = ProgressBar::new(tasks.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} elapsed, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let outcomes: Vec<Outcome> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(bi, pi, c)| {
                let o = fly(&bases[bi], &points[pi], c, &feas[bi][pi]);
                bar.inc(1);
                o
            })
            .collect()
    });
    bar.finish_and_clear();

    std::fs::create_dir_all(&args.out).map_err(|e| io(&args.out, e))?;
    let report = Report::new(&outcomes);
    write_csv(&args.out.join("envelope.csv"), &outcomes, &report)?;
    plot::write(&args.out.join("envelope.svg"), &outcomes)?;
    write_points(&args.out.join("points"), &bases, &points)?;
    print!("{}", table(&outcomes, &report));
    println!();
    print!("{}", report.summary(&outcomes));
    println!(
        "wrote {} and {}",
        args.out.join("envelope.csv").display(),
        args.out.join("envelope.svg").display()
    );
    println!(
        "every point as a scenario: {}/<scenario>-<point>.toml (`usv sim --scenario FILE` flies it)",
        args.out.join("points").display()
    );
    if args.check && !report.failures.is_empty() {
        return Err(CliError::Run(format!(
            "{} floor failure(s) at feasible points, first: {}",
            report.failures.len(),
            report.failures[0]
        )));
    }
    Ok(())
}

/// Writes every point as a scenario file, `points/<scenario>-<point>.toml`,
/// so one row of the table is reproduced (and its run.csv and plots got) by
/// `usv sim --scenario points/bow-24.toml [--controller los-pid] --out DIR`.
fn write_points(dir: &Path, bases: &[Base], points: &[Point]) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    for b in bases {
        for p in points {
            let mut s = space::apply(&b.scenario, p, b.reference_start_m);
            s.pipeline.params.controller = ControllerKind::IdaPbc;
            s.description = format!(
                "usv envelope point {} of `{}` ({}); the box's values are in envelope.csv",
                p.id,
                b.scenario.name,
                p.origin.name()
            );
            let path = dir.join(format!("{}-{}.toml", b.scenario.name, p.id));
            let text = toml::to_string(&s).map_err(|e| io(&path, e))?;
            std::fs::write(&path, text).map_err(|e| io(&path, e))?;
        }
    }
    Ok(())
}

fn io(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::Io(format!("cannot write {}: {e}", path.display()))
}

/// Floor verdicts of a whole envelope.
struct Report {
    /// Per outcome index: meets the floors that apply to it (`None`: not
    /// judged, infeasible or refused).
    meets: Vec<Option<bool>>,
    /// One line per floor failure at a feasible point.
    failures: Vec<String>,
}

impl Report {
    /// The floors are the product's, IDA-PBC's; the baseline is reported
    /// (and judged on the CG floors only when IDA-PBC was not flown).
    fn new(outcomes: &[Outcome]) -> Self {
        let ida_flown = outcomes
            .iter()
            .any(|o| o.controller == ControllerKind::IdaPbc);
        let mut meets = Vec::with_capacity(outcomes.len());
        let mut failures = Vec::new();
        for o in outcomes {
            // A refused product run at a feasible point fails the floor: the
            // boat cannot fly there with the shipped configuration.
            let judged =
                o.feasibility.feasible && (o.controller == ControllerKind::IdaPbc || !ida_flown);
            if !judged {
                meets.push(None);
                continue;
            }
            let mut ok = o.meets_cg_floor();
            if !ok {
                failures.push(format!(
                    "{} point {} ({}, {} Hz) {}: CG RMS {:.3} m > {:.2} m{}{}",
                    o.scenario,
                    o.point.id,
                    o.point.origin.name(),
                    o.point.loop_rate_hz(),
                    o.controller.name(),
                    o.rms_cg_error_m,
                    o.floor_m(),
                    if o.status == Status::Ok {
                        String::new()
                    } else {
                        format!(" ({})", o.status.reason())
                    },
                    o.linear.unstable_note()
                ));
            }
            if o.controller == ControllerKind::IdaPbc
                && let Some(base) = baseline_of(outcomes, o)
                && base.status == Status::Ok
                && (o.status != Status::Ok
                    || o.rms_cg_error_m > base.rms_cg_error_m + FLOOR_VS_BASELINE_M)
            {
                ok = false;
                failures.push(format!(
                    "{} point {} ({} Hz): IDA-PBC CG RMS {:.3} m > LOS-PID {:.3} m + {:.2} m",
                    o.scenario,
                    o.point.id,
                    o.point.loop_rate_hz(),
                    o.rms_cg_error_m,
                    base.rms_cg_error_m,
                    FLOOR_VS_BASELINE_M
                ));
            }
            meets.push(Some(ok));
        }
        Self { meets, failures }
    }

    fn summary(&self, outcomes: &[Outcome]) -> String {
        let mut s = String::new();
        let mut keys: Vec<(String, ControllerKind)> = Vec::new();
        for o in outcomes {
            if !keys.contains(&(o.scenario.clone(), o.controller)) {
                keys.push((o.scenario.clone(), o.controller));
            }
        }
        let _ = writeln!(
            s,
            "floors: CG RMS <= {FLOOR_FAST_M} m at >= 10 Hz, <= {FLOOR_5HZ_M} m at 5 Hz, \
             IDA-PBC <= LOS-PID + {FLOOR_VS_BASELINE_M} m (judged at feasible points)"
        );
        for (scenario, c) in keys {
            for (class, slow) in [("5 Hz", true), (">= 10 Hz", false)] {
                let mine: Vec<(usize, &Outcome)> = outcomes
                    .iter()
                    .enumerate()
                    .filter(|(_, o)| {
                        o.scenario == scenario
                            && o.controller == c
                            && (o.point.loop_rate_hz() < 10.0) == slow
                    })
                    .collect();
                if mine.is_empty() {
                    continue;
                }
                let feasible: Vec<&(usize, &Outcome)> = mine
                    .iter()
                    .filter(|(_, o)| o.feasibility.feasible)
                    .collect();
                let refused = mine
                    .iter()
                    .filter(|(_, o)| matches!(o.status, Status::Refused(_)))
                    .count();
                let diverged = feasible
                    .iter()
                    .filter(|(_, o)| matches!(o.status, Status::Diverged(_)))
                    .count();
                let worst = feasible
                    .iter()
                    .filter(|(_, o)| !matches!(o.status, Status::Refused(_)))
                    .map(|(_, o)| {
                        if o.status == Status::Ok {
                            o.rms_cg_error_m
                        } else {
                            f64::INFINITY
                        }
                    })
                    .fold(f64::NAN, f64::max);
                let judged: Vec<bool> = feasible
                    .iter()
                    .filter_map(|(i, _)| self.meets[*i])
                    .collect();
                let _ = writeln!(
                    s,
                    "{scenario:<8} {:<8} {class:<8}: {} points, {} feasible, {refused} refused, \
                     {diverged} diverged; worst feasible CG RMS {}; {}",
                    c.name(),
                    mine.len(),
                    feasible.len(),
                    fmt_m(worst),
                    if judged.is_empty() {
                        "floors not judged".to_string()
                    } else {
                        format!(
                            "{}/{} meet the floors",
                            judged.iter().filter(|b| **b).count(),
                            judged.len()
                        )
                    }
                );
            }
        }
        if self.failures.is_empty() {
            let _ = writeln!(s, "every judged feasible point meets the floors");
        } else {
            let linear = self
                .failures
                .iter()
                .filter(|f| f.contains("loop on this truth is unstable"))
                .count();
            let _ = writeln!(
                s,
                "{} floor failure(s), {linear} of them where the linearised IDA-PBC loop on the \
                 point's truth is unstable:",
                self.failures.len()
            );
            for f in self.failures.iter().take(20) {
                let _ = writeln!(s, "  {f}");
            }
            if self.failures.len() > 20 {
                let _ = writeln!(s, "  ... (all in envelope.csv, column meets_floors)");
            }
        }
        s
    }
}

fn baseline_of<'a>(outcomes: &'a [Outcome], o: &Outcome) -> Option<&'a Outcome> {
    outcomes.iter().find(|b| {
        b.controller == ControllerKind::LosPid
            && b.scenario == o.scenario
            && b.point.id == o.point.id
    })
}

fn fmt_m(x: f64) -> String {
    if x.is_nan() {
        "-".into()
    } else if x.is_infinite() {
        "diverged".into()
    } else {
        format!("{x:.3} m")
    }
}

fn cell(o: Option<&Outcome>) -> String {
    match o {
        None => "-".into(),
        Some(o) => match &o.status {
            Status::Ok => format!("{:.3}", o.rms_cg_error_m),
            other => other.name().into(),
        },
    }
}

/// The linear loop's radius for the table: `-` when not analysed.
fn fmt_radius(x: f64) -> String {
    if x.is_nan() {
        "-".into()
    } else if x.is_infinite() {
        "inf".into()
    } else {
        format!("{x:.3}")
    }
}

fn table(outcomes: &[Outcome], report: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<8} {:>5} {:<7} {:>5} {:>7} {:<10} {:>6} {:>9} {:>9} {:>6}",
        "scenario",
        "point",
        "origin",
        "Hz",
        "demand",
        "feasible",
        "loop",
        "ida-pbc",
        "los-pid",
        "floors"
    );
    let mut seen: Vec<(String, usize)> = Vec::new();
    for o in outcomes {
        let key = (o.scenario.clone(), o.point.id);
        if seen.contains(&key) {
            continue;
        }
        seen.push(key);
        let pick = |k: ControllerKind| {
            outcomes
                .iter()
                .find(|x| x.scenario == o.scenario && x.point.id == o.point.id && x.controller == k)
        };
        let verdict = outcomes
            .iter()
            .enumerate()
            .filter(|(_, x)| x.scenario == o.scenario && x.point.id == o.point.id)
            .filter_map(|(i, _)| report.meets[i])
            .reduce(|a, b| a && b);
        let _ = writeln!(
            s,
            "{:<8} {:>5} {:<7} {:>5} {:>6.0}% {:<10} {:>6} {:>9} {:>9} {:>6}",
            o.scenario,
            o.point.id,
            o.point.origin.name(),
            o.point.loop_rate_hz(),
            100.0 * o.feasibility.demand,
            if o.feasibility.feasible {
                "yes"
            } else {
                "INFEASIBLE"
            },
            fmt_radius(o.linear.radius),
            cell(pick(ControllerKind::IdaPbc)),
            cell(pick(ControllerKind::LosPid)),
            match verdict {
                Some(true) => "met",
                Some(false) => "FAILED",
                None => "-",
            }
        );
    }
    s
}

fn write_csv(path: &Path, outcomes: &[Outcome], report: &Report) -> Result<(), CliError> {
    let mut w = csv::Writer::from_path(path).map_err(|e| io(path, e))?;
    let mut header: Vec<&str> = vec!["scenario", "point", "origin", "controller"];
    header.extend(DIMS.iter().map(|d| d.name));
    header.extend([
        "rms_cg_error_m",
        "max_cg_error_m",
        "saturated_fraction",
        "diverged",
        "engaged_fraction",
        "status",
        "feasible",
        "demand",
        "truth_loop_radius",
        "truth_loop_speed_m_s",
        "hull_yaw_pole_per_s",
        "floor_m",
        "meets_floors",
        "reason",
        "rms_command_step_n",
    ]);
    w.write_record(&header).map_err(|e| io(path, e))?;
    for (i, o) in outcomes.iter().enumerate() {
        let mut rec: Vec<String> = vec![
            o.scenario.clone(),
            o.point.id.to_string(),
            o.point.origin.name().into(),
            o.controller.name().into(),
        ];
        rec.extend(o.point.values.iter().map(|v| format!("{v}")));
        let reason = match (&o.feasibility.reason, o.status.reason()) {
            (Some(f), "") => format!("infeasible: {f}"),
            (Some(f), r) => format!("infeasible: {f}; {r}"),
            (None, r) => r.to_string(),
        };
        rec.extend([
            format!("{}", o.rms_cg_error_m),
            format!("{}", o.max_cg_error_m),
            format!("{}", o.saturated_fraction),
            matches!(o.status, Status::Diverged(_)).to_string(),
            format!("{}", o.engaged_fraction),
            o.status.name().into(),
            o.feasibility.feasible.to_string(),
            format!("{}", o.feasibility.demand),
            format!("{}", o.linear.radius),
            format!("{}", o.linear.speed_m_s),
            format!("{}", o.linear.hull_yaw_pole_per_s),
            format!("{}", o.floor_m()),
            report.meets[i].map_or(String::new(), |b| b.to_string()),
            reason,
            format!("{}", o.rms_command_step_n),
        ]);
        w.write_record(&rec).map_err(|e| io(path, e))?;
    }
    w.flush().map_err(|e| io(path, e))
}
