//! What a run leaves behind: `run.csv`, `summary.json` and the SVG plots.

use std::fs;
use std::path::Path;

use serde::Serialize;

use autopilot::control::ControllerKind;

use super::plot::{Layout, Series, write_svg};
use super::scenario::{Scenario, StateFrom};
use super::{CliError, Run};
pub use crate::flight_log::Row;

/// A command within this of a thruster limit counts as at the limit, N
/// (the allocator's clamps give the limit to rounding).
const SATURATION_EPS_N: f64 = 1e-6;

impl Row {
    fn observer_error_n(&self) -> f64 {
        let e = [
            self.tau_hat_u_n - self.tau_d_u_n,
            self.tau_hat_v_n - self.tau_d_v_n,
            self.tau_hat_r_n_m - self.tau_d_r_n_m,
        ];
        e.iter().map(|x| x * x).sum::<f64>().sqrt()
    }
}

/// The JSON summary of a run (field names are a contract, docs/architecture.md).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Controller name (`ida-pbc` or `los-pid`).
    pub controller: String,
    /// Seed of the world.
    pub seed: u64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Control ticks simulated.
    pub steps: u64,
    /// Start of the window the error metrics use, s.
    pub settle_s: f64,
    /// RMS distance of the true CG to p_d(t) for t >= settle_s, m.
    pub rms_cg_error_m: f64,
    /// Largest distance of the true CG to p_d(t) for t >= settle_s, m.
    pub max_cg_error_m: f64,
    /// RMS error of the point the controller steers (IDA-PBC: |zeta|, eq. 33) for t >= settle_s, m.
    pub rms_lookahead_error_m: f64,
    /// RMS of |tauhat - tau_d| ([N, N, N m] as one vector) for t >= settle_s.
    pub rms_observer_error_n: f64,
    /// Largest thrust asked of one thruster, N.
    pub max_thrust_n: f64,
    /// RMS change of the commanded thrust from one tick to the next, both
    /// sides pooled, for t >= settle_s, N: how much the command chatters
    /// (what the ESCs and propellers feel; 0 for a steady command).
    pub rms_command_step_n: f64,
    /// Fraction of ticks whose output was at its limits: the allocator
    /// limited the request, or a thruster was commanded at its forward or
    /// reverse limit (the baseline clamps before allocation, so this counts
    /// it too).
    pub saturated_fraction: f64,
    /// Propulsive energy: the work of the applied thrusts on the hull,
    /// sum over ticks of (|F1 (u + B r / 2)| + |F2 (u - B r / 2)|) dt, J.
    pub energy_j: f64,
    /// Contact events with the shore.
    pub collisions: u64,
    /// Ticks with t >= settle_s where H_d (eq. 40) rose by more than
    /// `hd_tolerance_j`. Only where eq. 41 says H_d never increases: IDA-PBC
    /// on the exact state with no output at its limits; `null` otherwise
    /// (sensor noise and saturation make rises expected, not a fault).
    pub hd_increase_count: Option<u64>,
    /// Rise of H_d per tick that counts as an increase: the potential energy
    /// of a 1 mm look-ahead error, min(Kd1, Kd2) (1 mm)^2 (eq. 30). Below it,
    /// rises are the sampled loop's hold error and the observer's residual,
    /// which continuous-time theory does not see.
    pub hd_tolerance_j: f64,
    /// Largest |v| seen, m/s (the sway zero dynamics must stay bounded).
    pub max_sway_m_s: f64,
    /// Any NaN in the logged state or commands.
    pub nan_seen: bool,
    /// The state left physical bounds (see `diverged_reason`); the run stops there.
    pub diverged: bool,
    /// Why the run counts as diverged (`null` when it did not).
    pub diverged_reason: Option<String>,
    /// Fraction of ticks in which the controller drove the motors (not neutral).
    pub engaged_fraction: f64,
    /// Wall-clock time of the simulation (without writing outputs), s.
    pub wall_time_s: f64,
    /// Simulated seconds per wall second.
    pub realtime_factor: f64,
    /// Thruster time constant the thruster model ended the run with: the
    /// estimate from the measured thrust (ALLOC_LAG_EST), or the nominal, s.
    pub thruster_tau_est_s: f64,
}

impl Summary {
    /// Computes the summary from the logged rows.
    pub fn from_rows(
        s: &Scenario,
        rows: &[Row],
        steps: u64,
        wall_time_s: f64,
        thrusters: &physics::ThrusterParams,
        diverged_reason: Option<String>,
    ) -> Self {
        let dt = s.pipeline.dt_s();
        let tail: Vec<&Row> = rows.iter().filter(|r| r.t_s >= s.settle_s - 1e-9).collect();
        let rms = |f: &dyn Fn(&Row) -> f64| {
            if tail.is_empty() {
                return 0.0;
            }
            (tail.iter().map(|r| f(r).powi(2)).sum::<f64>() / tail.len() as f64).sqrt()
        };
        let half_b = thrusters.spacing_m / 2.0;
        let energy_j = rows
            .iter()
            .map(|r| {
                ((r.applied_left_n * (r.u_m_s + half_b * r.r_rad_s)).abs()
                    + (r.applied_right_n * (r.u_m_s - half_b * r.r_rad_s)).abs())
                    * dt
            })
            .sum();
        let ida = &s.pipeline.params.ida_pbc;
        let hd_tolerance_j = ida.kd1.min(ida.kd2) * 1e-6;
        let model = &s.pipeline.model;
        // Output at its limits: what the allocator says, or a command on a
        // thruster limit (the controller's limits; none with ideal thrusters).
        let at_limit = |r: &Row| {
            r.saturated
                || (!s.pipeline.ideal_thrusters
                    && [r.cmd_left_n, r.cmd_right_n].iter().any(|f| {
                        *f >= model.thrust_fwd_max_n - SATURATION_EPS_N
                            || *f <= -model.thrust_rev_max_n + SATURATION_EPS_N
                    }))
        };
        let saturated_ticks = rows.iter().filter(|r| at_limit(r)).count();
        let hd_meaningful = s.state == StateFrom::Exact
            && s.pipeline.params.controller == ControllerKind::IdaPbc
            && saturated_ticks == 0;
        let hd_increase_count = hd_meaningful.then(|| {
            tail.windows(2)
                .filter(|w| w[1].hd_j > w[0].hd_j + hd_tolerance_j)
                .count() as u64
        });
        let nan_seen = rows.iter().any(|r| {
            ![
                r.north_m,
                r.east_m,
                r.psi_rad,
                r.u_m_s,
                r.v_m_s,
                r.r_rad_s,
                r.cmd_left_n,
                r.cmd_right_n,
                r.hd_j,
            ]
            .iter()
            .all(|x| x.is_finite())
        });
        let duration_s = steps as f64 * dt;
        Summary {
            scenario: s.name.clone(),
            controller: s.pipeline.params.controller.name().to_string(),
            seed: s.world.seed,
            duration_s,
            steps,
            settle_s: s.settle_s,
            rms_cg_error_m: rms(&|r| r.cg_error_m),
            max_cg_error_m: tail.iter().map(|r| r.cg_error_m).fold(0.0, f64::max),
            rms_lookahead_error_m: rms(&|r| r.lookahead_error_m),
            rms_observer_error_n: rms(&|r| r.observer_error_n()),
            max_thrust_n: rows
                .iter()
                .map(|r| r.cmd_left_n.abs().max(r.cmd_right_n.abs()))
                .fold(0.0, f64::max),
            rms_command_step_n: rms_command_step_n(&tail),
            saturated_fraction: saturated_ticks as f64 / rows.len().max(1) as f64,
            energy_j,
            collisions: rows.last().map_or(0, |r| r.contacts),
            hd_increase_count,
            hd_tolerance_j,
            max_sway_m_s: rows.iter().map(|r| r.v_m_s.abs()).fold(0.0, f64::max),
            nan_seen,
            diverged: diverged_reason.is_some(),
            diverged_reason,
            engaged_fraction: rows.iter().filter(|r| !r.neutral).count() as f64
                / rows.len().max(1) as f64,
            wall_time_s,
            realtime_factor: if wall_time_s > 0.0 {
                duration_s / wall_time_s
            } else {
                f64::INFINITY
            },
            thruster_tau_est_s: rows.last().map_or(f64::NAN, |r| r.thruster_tau_est_s),
        }
    }
}

/// RMS over consecutive rows of the command's change per side, pooled, N.
fn rms_command_step_n(rows: &[&Row]) -> f64 {
    let steps: Vec<f64> = rows
        .windows(2)
        .flat_map(|w| {
            [
                w[1].cmd_left_n - w[0].cmd_left_n,
                w[1].cmd_right_n - w[0].cmd_right_n,
            ]
        })
        .collect();
    if steps.is_empty() {
        return 0.0;
    }
    (steps.iter().map(|d| d * d).sum::<f64>() / steps.len() as f64).sqrt()
}

fn io(path: &Path, e: impl std::fmt::Display) -> CliError {
    CliError::Io(format!("cannot write {}: {e}", path.display()))
}

fn write_csv(path: &Path, rows: &[Row]) -> Result<(), CliError> {
    let mut w = csv::Writer::from_path(path).map_err(|e| io(path, e))?;
    for r in rows {
        w.serialize(r).map_err(|e| io(path, e))?;
    }
    w.flush().map_err(|e| io(path, e))
}

fn shore_outlines(s: &Scenario) -> Vec<Vec<(f64, f64)>> {
    // Map view: east on the x axis, north on the y axis.
    s.world
        .shore
        .polygon
        .iter()
        .map(|p| p.points.iter().map(|q| (q[1], q[0])).collect())
        .collect()
}

fn pts(rows: &[Row], f: impl Fn(&Row) -> (f64, f64)) -> Vec<(f64, f64)> {
    rows.iter().map(f).collect()
}

/// Writes `run.csv`, `summary.json` and the five SVG plots into `dir`.
pub fn write_run(dir: &Path, s: &Scenario, run: &Run) -> Result<(), CliError> {
    fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    write_csv(&dir.join("run.csv"), &run.rows)?;
    let summary = serde_json::to_string_pretty(&run.summary).map_err(|e| io(dir, e))?;
    fs::write(dir.join("summary.json"), summary + "\n").map_err(|e| io(dir, e))?;
    // The parameters the run used, by MAVLink name, as QGroundControl's
    // export (QGC, MAVProxy `param load` and `usv sim --params` read it).
    let p = &s.pipeline.params;
    let table = autopilot::params::specs()
        .filter_map(|spec| Some((spec.name.to_string(), p.get_f32(spec.name)?)))
        .collect();
    fs::write(
        dir.join("params.params"),
        crate::param_file::format_qgc(&table, 1, 1),
    )
    .map_err(|e| io(dir, e))?;
    let rows = &run.rows;
    let title = |what: &str| format!("{what}: {} ({})", s.name, run.summary.controller);
    write_svg(
        &dir.join("trajectory.svg"),
        &Layout {
            title: &title("Trajectory"),
            x_label: "east (m)",
            y_label: "north (m)",
            equal_axes: true,
        },
        &[
            Series::dashed(
                "reference p_d",
                pts(rows, |r| (r.ref_east_m, r.ref_north_m)),
                1,
            ),
            Series::solid("boat CG", pts(rows, |r| (r.east_m, r.north_m)), 0),
        ],
        &shore_outlines(s),
    )?;
    write_svg(
        &dir.join("errors.svg"),
        &Layout {
            title: &title("Tracking error"),
            x_label: "time (s)",
            y_label: "error (m)",
            equal_axes: false,
        },
        &[
            Series::solid(
                "x error (north)",
                pts(rows, |r| (r.t_s, r.north_m - r.ref_north_m)),
                0,
            ),
            Series::solid(
                "y error (east)",
                pts(rows, |r| (r.t_s, r.east_m - r.ref_east_m)),
                1,
            ),
            Series::dashed(
                "look-ahead |zeta|",
                pts(rows, |r| (r.t_s, r.lookahead_error_m)),
                2,
            ),
        ],
        &[],
    )?;
    write_svg(
        &dir.join("disturbance.svg"),
        &Layout {
            title: &title("Disturbance estimation error"),
            x_label: "time (s)",
            y_label: "tauhat - tau_d (N, N m)",
            equal_axes: false,
        },
        &[
            Series::solid(
                "surge (N)",
                pts(rows, |r| (r.t_s, r.tau_hat_u_n - r.tau_d_u_n)),
                0,
            ),
            Series::solid(
                "sway (N)",
                pts(rows, |r| (r.t_s, r.tau_hat_v_n - r.tau_d_v_n)),
                1,
            ),
            Series::solid(
                "yaw (N m)",
                pts(rows, |r| (r.t_s, r.tau_hat_r_n_m - r.tau_d_r_n_m)),
                2,
            ),
        ],
        &[],
    )?;
    write_svg(
        &dir.join("thrust.svg"),
        &Layout {
            title: &title("Thrust"),
            x_label: "time (s)",
            y_label: "thrust (N)",
            equal_axes: false,
        },
        &[
            Series::dashed("left asked", pts(rows, |r| (r.t_s, r.cmd_left_n)), 0),
            Series::dashed("right asked", pts(rows, |r| (r.t_s, r.cmd_right_n)), 1),
            Series::solid("left applied", pts(rows, |r| (r.t_s, r.applied_left_n)), 0),
            Series::solid(
                "right applied",
                pts(rows, |r| (r.t_s, r.applied_right_n)),
                1,
            ),
        ],
        &[],
    )?;
    write_svg(
        &dir.join("energy.svg"),
        &Layout {
            title: &title("Desired Hamiltonian H_d (eq. 40)"),
            x_label: "time (s)",
            y_label: "H_d (J)",
            equal_axes: false,
        },
        &[Series::solid("H_d", pts(rows, |r| (r.t_s, r.hd_j)), 4)],
        &[],
    )?;
    Ok(())
}

/// Writes `sweep.json`, `sweep_trajectory.svg` and `sweep_errors.svg` into `dir`.
pub fn write_sweep(dir: &Path, runs: &[(String, Scenario, Run)]) -> Result<(), CliError> {
    fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let summaries: Vec<serde_json::Value> = runs
        .iter()
        .map(|(label, _, r)| serde_json::json!({ "label": label, "summary": r.summary }))
        .collect();
    let text = serde_json::to_string_pretty(&summaries).map_err(|e| io(dir, e))?;
    fs::write(dir.join("sweep.json"), text + "\n").map_err(|e| io(dir, e))?;
    let Some((_, first, first_run)) = runs.first() else {
        return Ok(());
    };
    let mut traj = vec![Series::dashed(
        "reference p_d",
        pts(&first_run.rows, |r| (r.ref_east_m, r.ref_north_m)),
        7,
    )];
    let mut errs = Vec::new();
    for (i, (label, _, run)) in runs.iter().enumerate() {
        traj.push(Series::solid(
            label.clone(),
            pts(&run.rows, |r| (r.east_m, r.north_m)),
            i,
        ));
        errs.push(Series::solid(
            label.clone(),
            pts(&run.rows, |r| (r.t_s, r.cg_error_m)),
            i,
        ));
    }
    write_svg(
        &dir.join("sweep_trajectory.svg"),
        &Layout {
            title: &format!("Sweep: {}", first.name),
            x_label: "east (m)",
            y_label: "north (m)",
            equal_axes: true,
        },
        &traj,
        &shore_outlines(first),
    )?;
    write_svg(
        &dir.join("sweep_errors.svg"),
        &Layout {
            title: &format!("Sweep: {} CG error", first.name),
            x_label: "time (s)",
            y_label: "|p - p_d| (m)",
            equal_axes: false,
        },
        &errs,
        &[],
    )
}
