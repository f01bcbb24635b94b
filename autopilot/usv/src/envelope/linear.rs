//! Is the shipped IDA-PBC loop linearly stable on the truth of a point?
//!
//! The sampled-data check of `Params::validate`
//! (`autopilot::control::stability`) linearises the loop on the nominal
//! model only. Here the same linearisation runs with the point's truth as
//! the plant (`stability::TruthPlant`: its total masses, linear and
//! quadratic dampings, sway-yaw couplings m23, d23, d32, thruster lag and
//! mean thrust scale) under the
//! scenario's law, observer and loop rate, which keep the nominal model. A
//! normalised radius >= 1 means the loop itself diverges from small errors
//! on that boat: a failure there is the controller's, not a missing force
//! (that is [`super::feasibility`]'s verdict).
//!
//! With ALLOC_LAG_EST > 0 the controller's thruster model takes the
//! truth's time constant (what the estimate from the measured thrust
//! converges to, `autopilot::allocation::LagEstimator`); the law and the
//! observer's masses and dampings stay nominal.
//!
//! The straight runs are at the reference's mean and peak over-ground
//! speeds after settle_s, each capped at 0.9 of the truth's top speed. The
//! current, the deadband and the per-side thrust imbalance are left out of
//! the linearisation.
//!
//! Also reported: the hull's own directional (sway-yaw) pole at the peak
//! speed, the largest real part of the eigenvalues of A = -M_b^-1 N(u),
//! M_b = [[m22, m23], [m23, m33]], N(u) = [[d22, m11 u + d23],
//! [(m22 - m11) u + d32, m23 u + d33]] (the truth's sway and yaw rows
//! linearised at constant surge u, no thrust; without the couplings the
//! rows of eq. 6): positive means the bare hull does not
//! hold a straight course and the loop must stabilise it through the
//! thruster lag, the physics behind a large radius.

use autopilot::control::stability::{LoopSpec, SwayYawCoupling, TruthPlant, radius_at};
use autopilot::guidance::Reference;
use autopilot::model::VesselParams;

use crate::sim::scenario::Scenario;

/// Fraction of the truth's top speed the straight runs are capped at.
const TOP_SPEED_CAP: f64 = 0.9;
/// Time step the reference's speeds are read at, s.
const STEP_S: f64 = 0.1;

/// The verdict for one point.
#[derive(Clone, Copy, Debug)]
pub struct LinearLoop {
    /// Largest normalised spectral radius (per 0.2 s) over the straight runs.
    pub radius: f64,
    /// Speed of the worst straight run, m/s.
    pub speed_m_s: f64,
    /// Largest real part of the bare hull's sway-yaw eigenvalues at the
    /// peak speed, 1/s (> 0: directionally unstable).
    pub hull_yaw_pole_per_s: f64,
}

impl LinearLoop {
    /// The loop diverges from small errors on this truth (radius >= 1).
    pub fn is_unstable(&self) -> bool {
        self.radius >= 1.0
    }

    /// What a failure line adds when the loop is linearly unstable here
    /// (empty otherwise).
    pub fn unstable_note(&self) -> String {
        if self.is_unstable() {
            format!(
                "; the linearised IDA-PBC loop on this truth is unstable (radius {:.3} at {:.2} m/s, \
                 hull yaw pole {:+.2} /s)",
                self.radius, self.speed_m_s, self.hull_yaw_pole_per_s
            )
        } else {
            String::new()
        }
    }

    /// Nothing to report (ideal thrusters, or not IDA-PBC's loop).
    pub fn none() -> Self {
        Self {
            radius: f64::NAN,
            speed_m_s: f64::NAN,
            hull_yaw_pole_per_s: f64::NAN,
        }
    }
}

/// The truth of scenario `s` as the linearisation's plant.
fn truth_of(s: &Scenario) -> TruthPlant {
    let h = &s.world.hull;
    let t = &s.world.thrusters;
    let m = h.total_inertia();
    TruthPlant {
        hull: VesselParams {
            m11_kg: m.x,
            m22_kg: m.y,
            m33_kg_m2: m.z,
            d11_n_s_m: h.d11_n_s_m,
            d22_n_s_m: h.d22_n_s_m,
            d33_n_m_s: h.d33_n_m_s,
            d11q_n_s2_m2: h.d11q_n_s2_m2,
            d22q_n_s2_m2: h.d22q_n_s2_m2,
            d33q_n_m_s2: h.d33q_n_m_s2,
            thruster_spacing_m: t.spacing_m,
            thrust_fwd_max_n: t.forward_max_n,
            thrust_rev_max_n: t.reverse_max_n,
            thruster_tau_s: t.time_constant_s,
            ..s.pipeline.model.clone()
        },
        thrust_scale: 0.5 * (t.thrust_scale_left + t.thrust_scale_right),
        coupling: SwayYawCoupling {
            m23_kg_m: h.added_mass_sway_yaw_kg_m,
            d23_n_s: h.d23_n_s,
            d32_n_s: h.d32_n_s,
        },
    }
}

/// Largest real part of the linear sway-yaw eigenvalues of `h` with the
/// couplings `c` at surge `u`, 1/s (module docs).
pub fn hull_yaw_pole(h: &VesselParams, c: &SwayYawCoupling, u: f64) -> f64 {
    let (m22, m23, m33) = (h.m22_kg, c.m23_kg_m, h.m33_kg_m2);
    let n = [
        [h.d22_n_s_m, h.m11_kg * u + c.d23_n_s],
        [(h.m22_kg - h.m11_kg) * u + c.d32_n_s, m23 * u + h.d33_n_m_s],
    ];
    let det_m = m22 * m33 - m23 * m23;
    // A = -M_b^-1 N, M_b^-1 = [[m33, -m23], [-m23, m22]] / det_m.
    let a11 = -(m33 * n[0][0] - m23 * n[1][0]) / det_m;
    let a12 = -(m33 * n[0][1] - m23 * n[1][1]) / det_m;
    let a21 = -(m22 * n[1][0] - m23 * n[0][0]) / det_m;
    let a22 = -(m22 * n[1][1] - m23 * n[0][1]) / det_m;
    let (tr, det) = (a11 + a22, a11 * a22 - a12 * a21);
    let disc = tr * tr / 4.0 - det;
    if disc >= 0.0 {
        tr / 2.0 + disc.sqrt()
    } else {
        tr / 2.0
    }
}

/// Analyses scenario `s` (already moved to the point) on `reference`.
pub fn analyse(s: &Scenario, reference: &dyn Reference) -> LinearLoop {
    let p = &s.pipeline.params;
    if s.world.thrusters.ideal || p.controller != autopilot::control::ControllerKind::IdaPbc {
        return LinearLoop::none();
    }
    let truth = truth_of(s);
    let t = &s.world.thrusters;
    let top = s
        .world
        .hull
        .steady_speed_m_s(2.0 * t.forward_max_n * t.thrust_scale_left.min(t.thrust_scale_right));
    let (mut sum, mut peak, mut n) = (0.0_f64, 0.0_f64, 0usize);
    let mut tt = s.settle_s;
    while tt <= s.duration_s + 1e-9 {
        let v = reference.sample(tt).vel_m_s.norm();
        sum += v;
        peak = peak.max(v);
        n += 1;
        tt += STEP_S;
    }
    let cap = |v: f64| v.min(TOP_SPEED_CAP * top).max(0.1);
    let mean = sum / n.max(1) as f64;
    let speeds = [cap(mean), cap(peak)];
    // With ALLOC_LAG_EST the thruster model learns the real time constant
    // from the board's measured thrust (within seconds): the loop as flown
    // leads and observes with the truth's lag, so it is linearised so.
    let mut model = s.pipeline.model.clone();
    if p.alloc_lag_est_s > 0.0 {
        model.thruster_tau_s = t.time_constant_s;
    }
    let spec = LoopSpec {
        truth: Some(truth.clone()),
        ..p.loop_spec(&model)
    };
    let r = radius_at(&spec, &speeds);
    LinearLoop {
        radius: r.normalised,
        speed_m_s: r.speed_m_s,
        hull_yaw_pole_per_s: hull_yaw_pole(&truth.hull, &truth.coupling, speeds[1]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_hull_turns_directionally_unstable_near_top_speed() {
        // Stable iff d22 d33 > m11 (m22 - m11) u^2: 6341 vs 5044 u^2, so the
        // crossing is at 1.12 m/s on the nominal model.
        let h = VesselParams::default();
        let none = SwayYawCoupling::default();
        assert!(hull_yaw_pole(&h, &none, 1.0) < 0.0);
        assert!(hull_yaw_pole(&h, &none, 1.3) > 0.0);
        assert!(hull_yaw_pole(&h, &none, 0.0) < 0.0);
    }

    /// The `bow` truth (couplings m23, d23, d32, quadratic damping) at an
    /// envelope corner: the light hull with light damping.
    fn bow_truth() -> (Scenario, TruthPlant) {
        let mut s = Scenario::load("bow", &[]).unwrap();
        let h = &mut s.world.hull;
        h.rigid_mass_kg *= 0.7;
        h.added_mass_sway_kg *= 0.7;
        h.d22_n_s_m *= 0.7;
        let t = truth_of(&s);
        assert!(t.coupling.m23_kg_m != 0.0 && t.coupling.d23_n_s != 0.0);
        (s, t)
    }

    #[test]
    fn the_linearised_plant_moves_as_the_simulated_hull() {
        let (s, t) = bow_truth();
        for (nu, tau) in [
            ([1.2, 0.3, -0.4], [80.0, 0.0, 15.0]),
            ([0.4, -0.5, 1.1], [-20.0, 0.0, -40.0]),
        ] {
            let (nu, tau) = (nalgebra::Vector3::from(nu), nalgebra::Vector3::from(tau));
            let want = s.world.hull.relative_acceleration(&nu, &tau);
            let got = t.coupling.acceleration(&t.hull, &nu, &tau);
            assert!((got - want).norm() < 1e-9 * want.norm(), "{got} vs {want}");
        }
    }

    #[test]
    fn the_hull_yaw_pole_is_the_simulated_hulls_sway_yaw_eigenvalue() {
        // Jacobian of the simulated hull's sway and yaw accelerations in
        // (v, r) at straight surge u, by central differences.
        let (s, t) = bow_truth();
        for u in [0.5, 1.2, 1.8] {
            let acc = |v: f64, r: f64| {
                s.world
                    .hull
                    .relative_acceleration(&nalgebra::Vector3::new(u, v, r), &Default::default())
            };
            let e = 1e-6;
            let dv = (acc(e, 0.0) - acc(-e, 0.0)) / (2.0 * e);
            let dr = (acc(0.0, e) - acc(0.0, -e)) / (2.0 * e);
            let a = nalgebra::Matrix2::new(dv.y, dr.y, dv.z, dr.z);
            let want = a
                .complex_eigenvalues()
                .iter()
                .map(|z| z.re)
                .fold(f64::NEG_INFINITY, f64::max);
            let got = hull_yaw_pole(&t.hull, &t.coupling, u);
            assert!((got - want).abs() < 1e-5, "u {u}: {got} vs {want}");
        }
    }
}
