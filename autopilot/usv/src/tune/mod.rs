//! `usv tune`: robust gains for a vessel file.
//!
//! Minimises the p90 of the CG RMS (after each scenario's settle_s) over
//! Monte-Carlo draws of the truth boat inside the uncertainty box around the
//! vessel file and of the scenario's disturbances and seeds ([`draws`]). The
//! controller's nominal model (`pipeline.model`) is the vessel file; the
//! truths differ from it. The optimiser is CMA-ES (the `cmaes` crate, seeded)
//! over the gains of [`knobs`]; a candidate is flown only if every field is
//! in its table range and the whole set passes `Params::validate` on the
//! vessel (velocity-loop poles and the sampled-data spectral-radius check at
//! the scenario's loop rate); a refused candidate costs +inf.
//!
//! Choice: CMA-ES's best individual on the optimisation draws overfits
//! them (a p90 over a few draws is noisy), so the finalists are the
//! [`FINALISTS`] best generation winners, the [`CENTRE_FINALISTS`]
//! candidates that flew the vessel file's own boat best among those whose
//! p90 was no worse than the shipped configuration's (every such candidate
//! also flies that boat with [`CENTRE_RUNS`] world seeds of its own stream,
//! [`draws::centre_runs`]), and the shipped gains on the vessel when those
//! pass the validation. They are flown again on a third, fresh set of draws
//! ([`draws::Set::Validation`], as many as `--runs`). Of those whose p90
//! over both sets is no worse than the shipped configuration's, the one
//! with the lowest mean CG RMS on the vessel file's own boat (the best
//! estimate of the real one; the box is its uncertainty) is written; if
//! none is, the one with the lowest p90. The held-out draws of the report,
//! and the scenario's own seed on the vessel's boat (the report's "centre"
//! figure), are never used to choose.
//!
//! Deterministic for a seed: the draws are fixed before the search (common
//! random numbers: every candidate flies the same draws), each run is a pure
//! function of its scenario, and CMA-ES gets its values back in its own
//! sampling order whatever thread computed them, so `--jobs` changes the
//! wall time only.
//!
//! Writes `--out` (MAVProxy `param load` / ArduPilot `.parm`: `NAME VALUE`)
//! and next to it, with the same stem: `.params` (QGroundControl's "Load
//! from file" format), `.svg` (CG RMS distribution of the shipped and the
//! tuned gains on fresh held-out draws, the chosen gains), `.json` and
//! `.md` (the figures).

pub mod draws;
pub mod knobs;
mod report;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use autopilot::control::ControllerKind;
use autopilot::model::VesselParams;
use autopilot::params::Params;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::identify::load_vessel_toml;
use crate::sim::scenario::Scenario;
use crate::sim::{CliError, simulate};
use draws::{Draw, Set};
use knobs::Knob;

/// Flags of `usv tune` (a contract for outside tests).
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// Vessel TOML (`usv identify --out`): the controller's nominal model.
    #[arg(long)]
    pub vessel: PathBuf,
    /// Scenario to tune on, repeatable: built-in name or TOML file (default: bow).
    #[arg(long = "scenario")]
    pub scenario: Vec<String>,
    /// Half-width of the truth box as a share of each vessel number (0.3: x0.7 to x1.3).
    #[arg(long, default_value_t = 0.3)]
    pub uncertainty: f64,
    /// Monte-Carlo draws every candidate flies.
    #[arg(long, default_value_t = 24)]
    pub runs: usize,
    /// Fresh draws for the before/after report (default: twice --runs).
    #[arg(long)]
    pub holdout: Option<usize>,
    /// CMA-ES generations.
    #[arg(long, default_value_t = 30)]
    pub generations: usize,
    /// CMA-ES population per generation (default: 4 + 3 ln n for n gains).
    #[arg(long)]
    pub population: Option<usize>,
    /// Seed of the draws and of CMA-ES.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Parallel runs (default: every core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Controller to tune: ida-pbc or los-pid (the baseline).
    #[arg(long, default_value = "ida-pbc")]
    pub controller: String,
    /// Parameter file to write (MAVProxy `param load`); the report goes next to it.
    #[arg(long)]
    pub out: PathBuf,
}

/// A scenario to tune on, with the vessel as its nominal model.
struct Base {
    scenario: Scenario,
    /// The scenario's own nominal model: the shipped configuration's.
    shipped_model: VesselParams,
}

/// Everything one search needs: scenarios, vessel, knobs, shipped values.
pub struct Problem {
    bases: Vec<Base>,
    vessel: VesselParams,
    knobs: &'static [Knob],
    shipped: Vec<f64>,
    /// Candidates refused by the validation so far.
    refused: AtomicUsize,
    /// Runs flown so far.
    flown: AtomicUsize,
}

/// CG RMS of one run for the objective: +inf when it diverged, never
/// engaged the motors or failed.
fn run_cost(s: &Scenario) -> f64 {
    match simulate(s) {
        Ok(run) => {
            let m = &run.summary;
            if m.diverged_reason.is_some()
                || m.engaged_fraction == 0.0
                || !m.rms_cg_error_m.is_finite()
            {
                f64::INFINITY
            } else {
                m.rms_cg_error_m
            }
        }
        Err(_) => f64::INFINITY,
    }
}

/// Mean of `xs` (NaN when empty; +inf when any is).
fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// p-th percentile (nearest rank) of `xs`; +inf counts as the largest.
pub fn percentile(xs: &[f64], p: f64) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil().max(1.0) as usize;
    v[rank.min(v.len()) - 1]
}

impl Problem {
    /// Per scenario, the params of the gains at knob values `values`, or why
    /// the validation refuses them.
    pub fn params_at(&self, values: &[f64]) -> Result<Vec<Params>, String> {
        self.bases
            .iter()
            .map(|b| {
                let p = knobs::set(self.knobs, values, &b.scenario.pipeline.params)?;
                p.validate(&self.vessel)
                    .map_err(|e| format!("scenario `{}`: {e}", b.scenario.name))?;
                Ok(p)
            })
            .collect()
    }

    /// The shipped configuration of every scenario: its gains and its own
    /// nominal model (the shipped gains may be refused on the vessel's).
    fn shipped_config(&self) -> Vec<(VesselParams, Params)> {
        self.bases
            .iter()
            .map(|b| (b.shipped_model.clone(), b.scenario.pipeline.params.clone()))
            .collect()
    }

    /// `params` (one per scenario) with the vessel as nominal model.
    fn on_vessel(&self, params: Vec<Params>) -> Vec<(VesselParams, Params)> {
        params
            .into_iter()
            .map(|p| (self.vessel.clone(), p))
            .collect()
    }

    /// CG RMS of every draw flown with `config` (nominal model and params,
    /// one per scenario), in draw order.
    pub fn fly(&self, config: &[(VesselParams, Params)], draws: &[Draw]) -> Vec<f64> {
        let out: Vec<f64> = draws
            .par_iter()
            .map(|d| {
                let base = &self.bases[d.scenario].scenario;
                let mut s = draws::apply(base, &self.vessel, d);
                s.pipeline.model = config[d.scenario].0.clone();
                s.pipeline.params = config[d.scenario].1.clone();
                run_cost(&s)
            })
            .collect();
        self.flown.fetch_add(draws.len(), Ordering::Relaxed);
        out
    }

    /// The objective at the knob `values`: p90 of the CG RMS on `draws`,
    /// +inf if refused; with the configuration flown, if it was.
    fn cost(&self, values: &[f64], draws: &[Draw]) -> (f64, Option<Vec<(VesselParams, Params)>>) {
        match self.params_at(values) {
            Ok(p) => {
                let config = self.on_vessel(p);
                (percentile(&self.fly(&config, draws), 90.0), Some(config))
            }
            Err(_) => {
                self.refused.fetch_add(1, Ordering::Relaxed);
                (f64::INFINITY, None)
            }
        }
    }
}

fn parse_controller(name: &str) -> Result<ControllerKind, CliError> {
    match name {
        "ida-pbc" => Ok(ControllerKind::IdaPbc),
        "los-pid" => Ok(ControllerKind::LosPid),
        other => Err(CliError::Usage(format!(
            "--controller `{other}`: use ida-pbc or los-pid"
        ))),
    }
}

/// The outcome of a search, before it is written.
pub struct Outcome {
    /// Knob values chosen (the shipped ones if nothing beat them).
    pub values: Vec<f64>,
    /// Shipped knob values.
    pub shipped: Vec<f64>,
    /// p90 of the shipped configuration (the scenario's gains and nominal
    /// model) on the optimisation draws.
    pub shipped_p90: f64,
    /// The shipped gains with the vessel as nominal model: p90 on the
    /// optimisation draws, or why the validation refuses them.
    pub shipped_on_vessel: Result<f64, String>,
    /// p90 of the chosen gains on the optimisation draws.
    pub tuned_p90: f64,
    /// CG RMS per held-out draw, shipped configuration.
    pub holdout_shipped: Vec<f64>,
    /// CG RMS per held-out draw, tuned gains.
    pub holdout_tuned: Vec<f64>,
    /// CG RMS on the vessel file's own boat (each scenario's centre draw), shipped.
    pub centre_shipped: Vec<f64>,
    /// The same with the tuned gains.
    pub centre_tuned: Vec<f64>,
    /// Generations run.
    pub generations: usize,
    /// Candidates refused by the validation.
    pub refused: usize,
    /// Simulations flown.
    pub runs_flown: usize,
    /// Wall time, s.
    pub wall_s: f64,
}

/// Checks the flags that need no file.
fn check_args(args: &TuneArgs) -> Result<(), CliError> {
    if !(args.uncertainty.is_finite() && (0.0..0.9).contains(&args.uncertainty)) {
        return Err(CliError::Usage(format!(
            "--uncertainty {}: use a share in [0, 0.9)",
            args.uncertainty
        )));
    }
    if args.runs == 0 || args.holdout == Some(0) {
        return Err(CliError::Usage(
            "--runs and --holdout: use at least 1".into(),
        ));
    }
    if args.jobs == Some(0) {
        return Err(CliError::Usage("--jobs 0: use at least 1".into()));
    }
    if args.generations == 0 {
        return Err(CliError::Usage("--generations 0: use at least 1".into()));
    }
    if args.population.is_some_and(|p| p < 2) {
        return Err(CliError::Usage("--population: use at least 2".into()));
    }
    Ok(())
}

/// Loads the vessel and the scenarios (the vessel as their nominal model).
fn problem(args: &TuneArgs, controller: ControllerKind) -> Result<Problem, CliError> {
    let vessel = load_vessel_toml(&args.vessel)?;
    let names: Vec<String> = if args.scenario.is_empty() {
        vec!["bow".into()]
    } else {
        args.scenario.clone()
    };
    let mut bases = Vec::new();
    for n in &names {
        let mut s = Scenario::load(n, &[])?;
        s.reference_spec()?;
        let shipped_model = s.pipeline.model.clone();
        s.pipeline.model = vessel.clone();
        s.pipeline.params.controller = controller;
        bases.push(Base {
            scenario: s,
            shipped_model,
        });
    }
    let knobs = knobs::of(controller);
    let shipped = knobs::shipped(knobs, &bases[0].scenario.pipeline.params);
    Ok(Problem {
        bases,
        vessel,
        knobs,
        shipped,
        refused: AtomicUsize::new(0),
        flown: AtomicUsize::new(0),
    })
}

/// How many of the generations' best sets are flown on the validation draws.
pub const FINALISTS: usize = 4;

/// How many of the sets that flew the vessel's own boat best, among those no
/// less robust than the shipped configuration, join the finalists.
pub const CENTRE_FINALISTS: usize = 4;

/// World seeds the vessel file's own boat is flown with per scenario, for
/// the choice ([`draws::centre_runs`]).
pub const CENTRE_RUNS: usize = 4;

/// Runs the search on `problem` (no file written); the progress bar is `bar`.
pub fn search(problem: &Problem, args: &TuneArgs, bar: &ProgressBar) -> Result<Outcome, CliError> {
    let started = Instant::now();
    let n_scen = problem.bases.len();
    let opt = draws::draws(
        args.runs,
        n_scen,
        args.uncertainty,
        args.seed,
        Set::Optimise,
    );
    let held = draws::draws(
        args.holdout.unwrap_or(2 * args.runs),
        n_scen,
        args.uncertainty,
        args.seed,
        Set::HeldOut,
    );
    let shipped = problem.shipped_config();
    let shipped_opt = problem.fly(&shipped, &opt);
    let shipped_p90 = percentile(&shipped_opt, 90.0);
    // The shipped gains on the vessel's model: often refused (a heavier or
    // slower boat moves the sampled loop's radius), then CMA-ES starts
    // from an infeasible mean and finds the accepted region around it.
    let shipped_on_vessel = problem
        .params_at(&problem.shipped)
        .map(|p| percentile(&problem.fly(&problem.on_vessel(p), &opt), 90.0));
    bar.set_message(format!("shipped p90 {shipped_p90:.4} m"));

    let dim = problem.knobs.len();
    let mut options = cmaes::CMAESOptions::new(vec![0.0; dim], 1.0)
        .seed(args.seed)
        .max_generations(args.generations);
    if let Some(p) = args.population {
        options = options.population_size(p);
    }
    let centre_runs = draws::centre_runs(
        CENTRE_RUNS,
        &problem
            .bases
            .iter()
            .map(|b| &b.scenario)
            .collect::<Vec<_>>(),
        args.seed,
    );
    // Every candidate at least as robust as the shipped configuration on the
    // optimisation draws, with its mean CG RMS on the vessel file's own boat:
    // the p90 alone says nothing about that boat, and the generations' best
    // need not be good on it.
    let robust_seen: Mutex<Vec<(Vec<f64>, f64)>> = Mutex::new(Vec::new());
    let objective = |x: &cmaes::DVector<f64>| {
        let values = knobs::values(problem.knobs, &problem.shipped, x.as_slice());
        let (p90, config) = problem.cost(&values, &opt);
        if let Some(config) = config
            && p90 <= shipped_p90
        {
            let centre = mean(&problem.fly(&config, &centre_runs));
            robust_seen
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .push((values, centre));
        }
        p90
    };
    let mut cma = options
        .build(objective)
        .map_err(|e| CliError::Usage(format!("CMA-ES options: {e:?}")))?;
    let mut generations = 0;
    // The best of each generation: the finalists are taken from these.
    let mut per_generation: Vec<(Vec<f64>, f64)> = Vec::new();
    loop {
        let done = cma.next_parallel();
        generations += 1;
        if let Some(b) = cma.current_best_individual()
            && b.value.is_finite()
        {
            per_generation.push((b.point.as_slice().to_vec(), b.value));
        }
        let best = cma
            .overall_best_individual()
            .map_or(f64::INFINITY, |b| b.value);
        bar.set_position(generations as u64);
        bar.set_message(format!(
            "best p90 {} (shipped {shipped_p90:.4} m), {} refused",
            fmt_m(best),
            problem.refused.load(Ordering::Relaxed)
        ));
        if done.is_some() {
            break;
        }
    }
    // Finalists: the FINALISTS best generation winners (accepted sets only:
    // a refused one costs inf), plus the shipped gains on the vessel.
    per_generation.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut finalists: Vec<Vec<f64>> = Vec::new();
    for (x, _) in per_generation {
        let values = knobs::values(problem.knobs, &problem.shipped, &x);
        if !finalists.contains(&values) {
            finalists.push(values);
        }
        if finalists.len() == FINALISTS {
            break;
        }
    }
    // Plus the CENTRE_FINALISTS robust ones that flew the vessel's own boat
    // best (sorted by value, then by the values themselves: the order the
    // threads pushed them in must not matter).
    let mut seen = robust_seen
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    seen.sort_by(|a, b| {
        a.1.total_cmp(&b.1).then_with(|| {
            a.0.iter()
                .zip(&b.0)
                .map(|(x, y)| x.total_cmp(y))
                .find(|o| o.is_ne())
                .unwrap_or(std::cmp::Ordering::Equal)
        })
    });
    let mut added = 0;
    for (values, _) in seen {
        if added == CENTRE_FINALISTS {
            break;
        }
        if !finalists.contains(&values) {
            finalists.push(values);
            added += 1;
        }
    }
    if shipped_on_vessel.is_ok() && !finalists.contains(&problem.shipped) {
        finalists.push(problem.shipped.clone());
    }
    if finalists.is_empty() {
        return Err(CliError::Run(format!(
            "no candidate in {generations} generations passed the validation on this vessel \
             (the shipped gains: {}); try more --generations or another --seed",
            shipped_on_vessel.err().unwrap_or_default()
        )));
    }
    bar.set_message(format!("choosing among {} finalists", finalists.len()));
    let validation = draws::draws(
        args.runs,
        n_scen,
        args.uncertainty,
        args.seed,
        Set::Validation,
    );
    let both: Vec<Draw> = opt.iter().chain(validation.iter()).cloned().collect();
    let centres: Vec<Draw> = problem
        .bases
        .iter()
        .enumerate()
        .map(|(i, b)| draws::centre(i, &b.scenario))
        .collect();
    // The shipped configuration has flown the optimisation draws already.
    let shipped_both = percentile(
        &[shipped_opt, problem.fly(&shipped, &validation)].concat(),
        90.0,
    );
    // (values, p90 on the optimisation draws, p90 on both sets, mean CG RMS
    // on the vessel file's own boat).
    let mut scored: Vec<(Vec<f64>, f64, f64, f64)> = Vec::new();
    for values in finalists {
        let Ok(params) = problem.params_at(&values) else {
            continue;
        };
        let config = problem.on_vessel(params);
        let costs = problem.fly(&config, &both);
        let score = percentile(&costs, 90.0);
        let centre = mean(&problem.fly(&config, &centre_runs));
        if score.is_finite() {
            scored.push((values, percentile(&costs[..opt.len()], 90.0), score, centre));
        }
    }
    // The boat the vessel file describes is the best estimate of the real
    // one, the box its uncertainty: among the finalists whose p90 over both
    // sets is no worse than the shipped configuration's, the one that flies
    // that boat best; if none is, the lowest p90.
    let robust: Vec<&(Vec<f64>, f64, f64, f64)> =
        scored.iter().filter(|c| c.2 <= shipped_both).collect();
    let chosen = if robust.is_empty() {
        scored.iter().min_by(|a, b| a.2.total_cmp(&b.2))
    } else {
        robust.into_iter().min_by(|a, b| a.3.total_cmp(&b.3))
    };
    let Some((values, tuned_p90, _, _)) = chosen.cloned() else {
        return Err(CliError::Run(
            "no finalist could be flown on the validation draws".into(),
        ));
    };
    // Checked again as written (the values are already the file's REAL32).
    let tuned = problem.on_vessel(
        problem
            .params_at(&values)
            .map_err(|e| CliError::Run(format!("the chosen gains are refused as written: {e}")))?,
    );
    let holdout_shipped = problem.fly(&shipped, &held);
    let holdout_tuned = problem.fly(&tuned, &held);
    let centre_shipped = problem.fly(&shipped, &centres);
    let centre_tuned = problem.fly(&tuned, &centres);
    Ok(Outcome {
        values,
        shipped: problem.shipped.clone(),
        shipped_p90,
        shipped_on_vessel,
        tuned_p90,
        holdout_shipped,
        holdout_tuned,
        centre_shipped,
        centre_tuned,
        generations,
        refused: problem.refused.load(Ordering::Relaxed),
        runs_flown: problem.flown.load(Ordering::Relaxed),
        wall_s: started.elapsed().as_secs_f64(),
    })
}

fn fmt_m(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.4} m")
    } else {
        "none flown".into()
    }
}

/// The report files next to `out`: same stem, other extensions.
pub fn sibling(out: &Path, ext: &str) -> PathBuf {
    out.with_extension(ext)
}

/// `usv tune`: see the module doc.
pub fn run_tune(args: &TuneArgs) -> Result<(), CliError> {
    check_args(args)?;
    let controller = parse_controller(&args.controller)?;
    let problem = problem(args, controller)?;
    if args.out.extension().is_some_and(|e| e == "params") {
        return Err(CliError::Usage(format!(
            "--out {}: the QGroundControl copy is written as .params next to it; name the file .parm",
            args.out.display()
        )));
    }
    let (jobs, pool) = crate::sim::job_pool(args.jobs)?;
    let bar = ProgressBar::new(args.generations as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} generations, {msg}, {elapsed} elapsed, eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let outcome = pool.install(|| search(&problem, args, &bar))?;
    bar.finish_and_clear();
    report::write_all(args, &problem, controller, jobs, &outcome)?;
    print!(
        "{}",
        report::text(args, &problem, controller, jobs, &outcome)
    );
    Ok(())
}
