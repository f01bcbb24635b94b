//! Can the truth boat fly the reference at all? A point that needs more
//! thrust or yaw moment than the thrusters give is physically infeasible: no
//! controller can meet a floor there, and the envelope says so instead of
//! hiding it.
//!
//! Along the reference, over the window the CG RMS is measured on
//! (t >= settle_s), a hull moving exactly on p_d(t) through the water
//! (through-water velocity w = pd_dot - V_c, speed U = |w|, course
//! chi = atan2 w) needs, on the truth hull (Fossen 2021, eq. 10.138 in
//! relative velocity), tau = M nu_dot + C(nu) nu + D(nu) nu with
//! nu = [U cos beta, U sin beta, chi_dot - beta_dot]. A hull with no sway
//! thrust cannot choose its sideslip beta: the sway row of that equation,
//! with zero sway force, decides it. It is integrated along the reference
//! from t = 0 ([`sideslip_rate`]), so the hull turns with the sideslip a
//! turn needs, and the yaw moment includes what that sideslip brings (the
//! Munk moment (m22 - m11) u v, d32 v: in a tight turn more than the yaw
//! damping). Surge X and yaw N then come out of the full model (the
//! physics crate's own M, C and D, with m23, d23, d32 and the quadratic
//! terms), and the two thrusters give them only if F1 = X / 2 + N / B and
//! F2 = X / 2 - N / B (paper eq. 9) lie within each side's limits times its
//! thrust scale. Two refinements keep the check from calling a point
//! infeasible that a boat can fly: below a through-water speed of
//! `HEADING_MIN_SPEED_M_S` the hull need not point along its course (it
//! holds station crabbing; following the course would spin it round where
//! the reference slows to the current's speed), so no yaw is asked there and
//! the sideslip rests at zero; and the demand is averaged over
//! `DEMAND_WINDOW_S`, about the yaw time constant m33 / d33, since a
//! shortfall shorter than that moves the hull little. The demand is the
//! largest windowed F_i / limit_i; above 1 the point is infeasible. Wind
//! and waves are left out (a few N).
//!
//! A far start adds one more physical need: reaching p_d at all by
//! settle_s. The check is optimistic (infeasible only when even a boat at
//! top speed, current behind it and no turn needed, cannot close the gap on
//! the reference's mean speed in time).

use autopilot::guidance::Reference;
use nalgebra::{Vector2, Vector3};
use physics::hull::HullParams;

use crate::sim::scenario::Scenario;

/// Time step of the analysis, s (the references are smooth on this scale).
const STEP_S: f64 = 0.05;
/// Through-water speed below which no heading is asked of the hull, m/s.
const HEADING_MIN_SPEED_M_S: f64 = 0.3;
/// Window the demand is averaged over, s (the yaw time constant m33 / d33 ~ 1.2 s).
const DEMAND_WINDOW_S: f64 = 1.0;

/// Largest sideslip the analysis lets the hull take, rad (60 degrees).
const BETA_MAX_RAD: f64 = 1.047;

/// The through-water path at one instant.
#[derive(Clone, Copy, Debug)]
struct PathPoint {
    /// Through-water speed U, m/s.
    speed: f64,
    /// dU/dt, m/s^2.
    speed_dot: f64,
    /// Course rate chi_dot, rad/s.
    chi_dot: f64,
    /// Course acceleration chi_ddot, rad/s^2.
    chi_ddot: f64,
}

/// beta_dot of a hull with no sway force on the path `p` at sideslip `beta`:
/// the sway row m22 v_dot + m23 r_dot + m11 u r + (d22 + d22q |v|) v + d23 r = 0
/// (Fossen 2021, eq. 6.60 ff., CG at the origin) with v = U sin beta,
/// u = U cos beta, r = chi_dot - beta_dot and r_dot taken as chi_ddot
/// (the m23 beta_ddot term left out: m23 is a tenth of m22), solved for
/// beta_dot. 0 where the denominator (m22 - m11) u - d23 is not positive
/// (backing up: no steady sideslip to follow).
fn sideslip_rate(h: &HullParams, p: &PathPoint, beta: f64) -> f64 {
    let m = h.total_inertia();
    let (u, v) = (p.speed * beta.cos(), p.speed * beta.sin());
    let den = (m.y - m.x) * u - h.d23_n_s;
    if den <= 1e-6 {
        return 0.0;
    }
    let num = -m.y * p.speed_dot * beta.sin()
        - h.added_mass_sway_yaw_kg_m * p.chi_ddot
        - (m.x * u + h.d23_n_s) * p.chi_dot
        - (h.d22_n_s_m + h.d22q_n_s2_m2 * v.abs()) * v;
    num / den
}

/// The verdict for one point.
#[derive(Clone, Debug)]
pub struct Feasibility {
    /// The boat can physically fly it.
    pub feasible: bool,
    /// Largest thrust asked of a side over its (scaled) limit along the reference.
    pub demand: f64,
    /// What is beyond the boat (None when feasible).
    pub reason: Option<String>,
}

/// Analyses scenario `s` (its truth and current) on `reference`, the boat
/// starting `start_distance_m` from p_d(0).
pub fn analyse(s: &Scenario, reference: &dyn Reference, start_distance_m: f64) -> Feasibility {
    let h = &s.world.hull;
    let t = &s.world.thrusters;
    if t.ideal {
        return Feasibility {
            feasible: true,
            demand: 0.0,
            reason: None,
        };
    }
    let c = &s.world.environment.current;
    let towards = c.towards_deg.to_radians();
    let vc = Vector2::new(c.speed_m_s * towards.cos(), c.speed_m_s * towards.sin());
    let through_water = |tt: f64| reference.sample(tt).vel_m_s - vc;
    let heading = |v: Vector2<f64>| v.y.atan2(v.x);
    let unwrap = |a: f64, b: f64| {
        (b - a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
    };
    let limits = |scale: f64| (scale * t.forward_max_n, scale * t.reverse_max_n);
    let (fl, rl) = limits(t.thrust_scale_left);
    let (fr, rr) = limits(t.thrust_scale_right);
    let usage = |f: f64, fwd: f64, rev: f64| {
        if f >= 0.0 {
            f / fwd
        } else if rev > 0.0 {
            -f / rev
        } else {
            f64::INFINITY
        }
    };
    // Pass 1: the hull's through-water velocity nu(t) along the reference,
    // with its sideslip integrated from t = 0 (midpoint rule).
    let moving = |v: Vector2<f64>| v.norm() > HEADING_MIN_SPEED_M_S;
    let path = |tt: f64| -> Option<PathPoint> {
        let (vm, v0, vp) = (
            through_water(tt - STEP_S),
            through_water(tt),
            through_water(tt + STEP_S),
        );
        let speed = v0.norm();
        let speed_dot = (vp.norm() - vm.norm()) / (2.0 * STEP_S);
        if !(moving(vm) && moving(v0) && moving(vp)) {
            return None;
        }
        let (a, b, c2) = (heading(vm), heading(v0), heading(vp));
        let (d1, d2) = (unwrap(a, b), unwrap(b, c2));
        Some(PathPoint {
            speed,
            speed_dot,
            chi_dot: (d1 + d2) / (2.0 * STEP_S),
            chi_ddot: (d2 - d1) / (STEP_S * STEP_S),
        })
    };
    let steps = ((s.duration_s + 1e-9) / STEP_S).floor() as usize;
    let mut nus: Vec<Vector3<f64>> = Vec::with_capacity(steps + 1);
    let mut beta = 0.0_f64;
    for k in 0..=steps {
        let tt = k as f64 * STEP_S;
        match path(tt) {
            Some(p) => {
                let b_dot = sideslip_rate(h, &p, beta);
                nus.push(Vector3::new(
                    p.speed * beta.cos(),
                    p.speed * beta.sin(),
                    p.chi_dot - b_dot,
                ));
                let mid = (beta + 0.5 * STEP_S * b_dot).clamp(-BETA_MAX_RAD, BETA_MAX_RAD);
                let p_mid = path(tt + 0.5 * STEP_S).unwrap_or(p);
                beta = (beta + STEP_S * sideslip_rate(h, &p_mid, mid))
                    .clamp(-BETA_MAX_RAD, BETA_MAX_RAD);
            }
            None => {
                // Slow through the water: crabbing allowed, no heading asked.
                beta = 0.0;
                let speed = through_water(tt).norm();
                nus.push(Vector3::new(speed, 0.0, 0.0));
            }
        }
    }
    // Pass 2: tau = M nu_dot - f(nu) over the window, thrust per side.
    let mass = h.mass_matrix();
    let mut demand: f64 = 0.0;
    let window_len = (DEMAND_WINDOW_S / STEP_S).round() as usize;
    let mut window = std::collections::VecDeque::with_capacity(window_len + 1);
    let mut worst_t = s.settle_s;
    let mut ref_speed_sum = 0.0;
    let mut n = 0usize;
    for k in 1..steps {
        let tt = k as f64 * STEP_S;
        if tt < s.settle_s - 1e-9 {
            continue;
        }
        ref_speed_sum += reference.sample(tt).vel_m_s.norm();
        n += 1;
        let nu = nus[k];
        let nu_dot = (nus[k + 1] - nus[k - 1]) / (2.0 * STEP_S);
        let tau = mass * nu_dot - h.drift_force(&nu);
        let (x, yaw) = (tau.x, tau.z);
        let f1 = x / 2.0 + yaw / t.spacing_m;
        let f2 = x / 2.0 - yaw / t.spacing_m;
        window.push_back(usage(f1, fl, rl).max(usage(f2, fr, rr)));
        if window.len() > window_len {
            window.pop_front();
        }
        let d = window.iter().sum::<f64>() / window.len() as f64;
        if window.len() == window_len && d > demand {
            demand = d;
            worst_t = tt;
        }
    }
    let mut reason = (demand > 1.0).then(|| {
        format!(
            "needs {:.0} % of a thruster's limit (1 s mean) at t = {worst_t:.1} s along the reference",
            100.0 * demand
        )
    });
    if reason.is_none() && start_distance_m > 0.0 {
        let top = h.steady_speed_m_s(fl.min(fr) * 2.0);
        let mean_ref = ref_speed_sum / n.max(1) as f64;
        let closing = top + c.speed_m_s - mean_ref;
        if closing <= 0.0 || start_distance_m / closing > s.settle_s {
            reason = Some(format!(
                "cannot close {start_distance_m:.1} m on the reference by settle_s = {} s \
                 (top speed {top:.2} m/s, reference mean {mean_ref:.2} m/s)",
                s.settle_s
            ));
        }
    }
    Feasibility {
        feasible: reason.is_none(),
        demand,
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use autopilot::guidance::Limits;

    /// The truth hull of `circle`, left alone with constant thrusts
    /// (F1, F2), settles into a steady turn; return its speed over ground,
    /// turn rate and sideslip (still water, RK4 on the physics crate's own
    /// relative acceleration).
    fn steady_turn(h: &HullParams, spacing_m: f64, f1: f64, f2: f64) -> (f64, f64) {
        let tau = Vector3::new(f1 + f2, 0.0, spacing_m * (f1 - f2) / 2.0);
        let mut nu = Vector3::new(0.5, 0.0, 0.0);
        let dt = 0.01;
        for _ in 0..12_000 {
            let k1 = h.relative_acceleration(&nu, &tau);
            let k2 = h.relative_acceleration(&(nu + 0.5 * dt * k1), &tau);
            let k3 = h.relative_acceleration(&(nu + 0.5 * dt * k2), &tau);
            let k4 = h.relative_acceleration(&(nu + dt * k3), &tau);
            nu += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        (nu.xy().norm(), nu.z)
    }

    #[test]
    fn a_steady_turn_the_hull_makes_by_itself_asks_back_the_thrust_that_made_it() {
        // Constant thrusts per side (shares of the limit): a tight slow turn
        // and a wide fast one, where the sideslip's Munk moment is largest.
        let base = Scenario::load("circle", &[]).unwrap();
        let t = base.world.thrusters.clone();
        for (outer, inner) in [(0.7, 0.2), (0.9, 0.7)] {
            let (f1, f2) = (outer * t.forward_max_n, inner * t.forward_max_n);
            let (speed, r) = steady_turn(&base.world.hull, t.spacing_m, f1, f2);
            assert!(r > 0.05, "a real turn: r = {r}");
            let radius = speed / r;
            let s = Scenario::load(
                "circle",
                &[
                    format!("reference.radius_m={radius}"),
                    format!("reference.speed_m_s={speed}"),
                    "world.environment.current.speed_m_s=0.0".into(),
                    "world.thrusters.thrust_scale_left=1.0".into(),
                    "world.thrusters.thrust_scale_right=1.0".into(),
                ],
            )
            .unwrap();
            let reference = s
                .reference_spec()
                .unwrap()
                .build(&Limits::ceiling_of(&s.pipeline.model), None)
                .unwrap();
            let f = analyse(&s, reference.as_ref(), 0.0);
            // The analysis inverts the same model the hull flew: the outer
            // side's share comes back but for the numerical derivatives.
            // Without the sideslip the yaw moment lacks the Munk moment
            // (m22 - m11) u v and d32 v, and the share comes out wrong
            // (0.684 and 0.914 instead of 0.70 and 0.90 here).
            assert!(
                (f.demand - outer).abs() < 0.005,
                "demand {:.4} for a turn flown at {outer} (R {radius:.2} m, U {speed:.2} m/s)",
                f.demand
            );
            assert!(f.feasible);
        }
    }
}
