//! The Monte-Carlo draws `usv tune` scores gains on: a truth boat inside the
//! uncertainty box around the vessel file, and the scenario's disturbances
//! and seed.
//!
//! The box multiplies the vessel's nine hydrodynamic numbers (m11, m22, m33,
//! d11, d22, d33 and the quadratic dampings), its thruster time constant and
//! the thrust scale of each side by independent factors uniform in
//! [1 - u, 1 + u]. The world's seed (sensor noise, gusts) is drawn, and the
//! directions of the current, the wind and the waves are uniform on the
//! circle; their strengths stay the scenario's. What the vessel file cannot
//! hold stays the scenario's truth: the sway-yaw couplings, the ESC deadband,
//! the thrust limits and the sensors, so every draw keeps the structural
//! mismatch of a real hull (docs/truth-boat.md).

use autopilot::model::VesselParams;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::sim::scenario::Scenario;

/// One draw: which scenario, the truth's factors, the world's seed and the
/// disturbance directions.
#[derive(Clone, Debug, PartialEq)]
pub struct Draw {
    /// Index of the scenario flown.
    pub scenario: usize,
    /// Factors on the vessel's numbers: m11, m22, m33, d11, d22, d33, the
    /// three quadratic dampings, the thruster lag, thrust left and right.
    pub factors: [f64; 12],
    /// `world.seed`.
    pub seed: u64,
    /// Current, wind and wave directions (towards), deg.
    pub towards_deg: [f64; 3],
}

/// Streams of the draw generator: the optimisation never sees the held-out draws.
#[derive(Clone, Copy, Debug)]
pub enum Set {
    /// What the optimiser scores candidates on.
    Optimise,
    /// Fresh draws for the before/after report.
    HeldOut,
    /// Draws the final choice among the search's candidates is also scored
    /// on (neither optimised on nor reported as held out).
    Validation,
}

/// `n` draws for `scenarios` scenarios (round robin), seeded: the same
/// seed and set give the same draws.
pub fn draws(n: usize, scenarios: usize, uncertainty: f64, seed: u64, set: Set) -> Vec<Draw> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(match set {
        Set::Optimise => 1,
        Set::HeldOut => 2,
        Set::Validation => 3,
    });
    (0..n)
        .map(|i| Draw {
            scenario: i % scenarios.max(1),
            factors: std::array::from_fn(|_| 1.0 + uncertainty * (2.0 * rng.random::<f64>() - 1.0)),
            seed: rng.random::<u32>() as u64,
            towards_deg: std::array::from_fn(|_| 360.0 * rng.random::<f64>()),
        })
        .collect()
}

/// The truth boat of the vessel file itself in scenario `scenario`: factors
/// of one, the scenario's own seed and disturbances (what the floor flies).
pub fn centre(scenario: usize, base: &Scenario) -> Draw {
    let env = &base.world.environment;
    Draw {
        scenario,
        factors: [1.0; 12],
        seed: base.world.seed,
        towards_deg: [
            env.current.towards_deg,
            env.wind.towards_deg,
            env.waves.towards_deg,
        ],
    }
}

/// `n` runs of the vessel file's own boat in each scenario of `bases`
/// (factors of one, the scenario's disturbance directions) with world seeds
/// of their own stream, not the scenario's: what the choice among the
/// search's candidates reads for "this boat", without fitting one seed's
/// noise and gusts.
pub fn centre_runs(n: usize, bases: &[&Scenario], seed: u64) -> Vec<Draw> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Streams 1-3 are the sets of [`draws`].
    rng.set_stream(4);
    bases
        .iter()
        .enumerate()
        .flat_map(|(i, b)| {
            let mut d = centre(i, b);
            (0..n)
                .map(|_| {
                    d.seed = rng.random::<u32>() as u64;
                    d.clone()
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The scenario `base` on the truth of draw `d` around `vessel`. The
/// controller's nominal model (`pipeline.model`) is the vessel; only the
/// world changes.
pub fn apply(base: &Scenario, vessel: &VesselParams, d: &Draw) -> Scenario {
    let mut s = base.clone();
    s.pipeline.model = vessel.clone();
    let f = &d.factors;
    let (m11, m22, m33) = (
        vessel.m11_kg * f[0],
        vessel.m22_kg * f[1],
        vessel.m33_kg_m2 * f[2],
    );
    let h = &mut s.world.hull;
    // Split the totals into rigid body and added mass in the scenario's
    // truth proportions (only contacts see the split).
    let rigid_share = h.rigid_mass_kg / (h.rigid_mass_kg + h.added_mass_surge_kg);
    let rigid = (rigid_share * m11).min(0.99 * m22).min(m11);
    h.rigid_mass_kg = rigid;
    h.added_mass_surge_kg = m11 - rigid;
    h.added_mass_sway_kg = m22 - rigid;
    let yaw_share = h.yaw_inertia_kg_m2 / (h.yaw_inertia_kg_m2 + h.added_inertia_yaw_kg_m2);
    h.yaw_inertia_kg_m2 = yaw_share * m33;
    h.added_inertia_yaw_kg_m2 = m33 - h.yaw_inertia_kg_m2;
    h.d11_n_s_m = vessel.d11_n_s_m * f[3];
    h.d22_n_s_m = vessel.d22_n_s_m * f[4];
    h.d33_n_m_s = vessel.d33_n_m_s * f[5];
    h.d11q_n_s2_m2 = vessel.d11q_n_s2_m2 * f[6];
    h.d22q_n_s2_m2 = vessel.d22q_n_s2_m2 * f[7];
    h.d33q_n_m_s2 = vessel.d33q_n_m_s2 * f[8];
    let t = &mut s.world.thrusters;
    t.time_constant_s = vessel.thruster_tau_s * f[9];
    t.thrust_scale_left = (t.thrust_scale_left * f[10]).clamp(0.1, 2.0);
    t.thrust_scale_right = (t.thrust_scale_right * f[11]).clamp(0.1, 2.0);
    s.world.seed = d.seed;
    let env = &mut s.world.environment;
    env.current.towards_deg = d.towards_deg[0];
    env.wind.towards_deg = d.towards_deg[1];
    env.waves.towards_deg = d.towards_deg[2];
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_seeded_inside_the_box_and_held_out_differs() {
        let a = draws(20, 2, 0.3, 7, Set::Optimise);
        assert_eq!(a, draws(20, 2, 0.3, 7, Set::Optimise));
        let b = draws(20, 2, 0.3, 7, Set::HeldOut);
        assert!(a.iter().zip(&b).all(|(x, y)| x.factors != y.factors));
        for d in &a {
            assert!(d.factors.iter().all(|f| (0.7..=1.3).contains(f)));
        }
        assert_eq!(a.iter().filter(|d| d.scenario == 1).count(), 10);
    }

    #[test]
    fn the_centre_draw_flies_the_vessel_file_as_truth() {
        let base = Scenario::load("bow", &[]).unwrap();
        let v = VesselParams {
            m11_kg: 85.0,
            m22_kg: 100.0,
            m33_kg_m2: 31.0,
            thruster_tau_s: 0.25,
            ..VesselParams::default()
        };
        let s = apply(&base, &v, &centre(0, &base));
        // The truth is a valid world (the shipped gains may be refused on
        // this model: that is the controller's check, not the world's).
        s.world.validate().unwrap();
        let h = &s.world.hull;
        assert!((h.rigid_mass_kg + h.added_mass_surge_kg - 85.0).abs() < 1e-9);
        assert!((h.rigid_mass_kg + h.added_mass_sway_kg - 100.0).abs() < 1e-9);
        assert!((h.yaw_inertia_kg_m2 + h.added_inertia_yaw_kg_m2 - 31.0).abs() < 1e-9);
        assert_eq!(s.world.thrusters.time_constant_s, 0.25);
        assert_eq!(s.pipeline.model, v);
        // What the vessel file cannot say stays the scenario's truth.
        assert_eq!(h.d23_n_s, base.world.hull.d23_n_s);
        assert_eq!(s.world.seed, base.world.seed);
    }
}
