//! Truth hull: rigid-body and added mass, Coriolis and damping (Fossen 2021,
//! ch. 6.3-6.4 and 10.3), in the body frame at the centre of gravity (CG).
//!
//! The 3-DOF model in relative velocity nu_r = nu - nu_c (Fossen 2021,
//! eq. 10.138, constant irrotational current, C_RB parametrized independently
//! of linear velocity, Property 10.1):
//! M nu_r_dot + C(nu_r) nu_r + D(nu_r) nu_r = tau, M = diag(m11, m22, m33).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::error::{PhysicsError, check_positive, check_range};

/// Truth parameters of the hull.
///
/// These are the truth defaults of the simulated world, deliberately separate
/// from the controller's nominal model (`autopilot::model::VesselParams`) so
/// that model mismatch can be tested. The defaults reproduce the same default
/// boat (totals m11 = 65.5 kg, m22 = 142.5 kg, m33 = 44.5 kg m^2, d11 = 77.6
/// N s/m, d22 = 142.5 N s/m, d33 = 44.5 N m s, no quadratic damping) split
/// into a 60 kg rigid body plus added mass: X_udot = -5.5 kg (~0.09 m; Otter
/// uses 0.1 m), Y_vdot = -82.5 kg (~1.4 m; Otter uses 1.5 m), rigid yaw
/// inertia Iz = 16.5 kg m^2 (radius of gyration 0.52 m) and N_rdot = -28.0
/// kg m^2 (about 1.7 Iz, Otter's ratio).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HullParams {
    /// Rigid-body mass m, kg. Range (0, 10000]. This is what the shore's
    /// contacts push against.
    pub rigid_mass_kg: f64,
    /// Rigid-body yaw inertia Iz about the CG, kg m^2. Range (0, 10000].
    pub yaw_inertia_kg_m2: f64,
    /// Surge added mass -X_udot, kg. Range [0, 10000].
    pub added_mass_surge_kg: f64,
    /// Sway added mass -Y_vdot, kg. Range [0, 10000].
    pub added_mass_sway_kg: f64,
    /// Yaw added inertia -N_rdot, kg m^2. Range [0, 10000].
    pub added_inertia_yaw_kg_m2: f64,
    /// Linear surge damping -X_u, N s/m. Range [0, 10000].
    pub d11_n_s_m: f64,
    /// Linear sway damping -Y_v, N s/m. Range [0, 10000].
    pub d22_n_s_m: f64,
    /// Linear yaw damping -N_r, N m s. Range [0, 10000].
    pub d33_n_m_s: f64,
    /// Quadratic surge damping -X_|u|u, N s^2/m^2. Range [0, 10000].
    pub d11q_n_s2_m2: f64,
    /// Quadratic sway damping -Y_|v|v, N s^2/m^2. Range [0, 10000].
    pub d22q_n_s2_m2: f64,
    /// Quadratic yaw damping -N_|r|r, N m s^2. Range [0, 10000].
    pub d33q_n_m_s2: f64,
    /// Length overall of the collider outline, m. Range (0, 100].
    pub length_m: f64,
    /// Beam of the collider outline, m. Range (0, 50], at most `length_m`.
    pub beam_m: f64,
}

impl Default for HullParams {
    fn default() -> Self {
        Self {
            rigid_mass_kg: 60.0,
            yaw_inertia_kg_m2: 16.5,
            added_mass_surge_kg: 5.5,
            added_mass_sway_kg: 82.5,
            added_inertia_yaw_kg_m2: 28.0,
            d11_n_s_m: 77.6,
            d22_n_s_m: 142.5,
            d33_n_m_s: 44.5,
            d11q_n_s2_m2: 0.0,
            d22q_n_s2_m2: 0.0,
            d33q_n_m_s2: 0.0,
            length_m: 1.5,
            beam_m: 1.0,
        }
    }
}

impl HullParams {
    /// Checks every field against its documented range; the error names the field.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        check_positive("rigid_mass_kg", self.rigid_mass_kg, 1e4)?;
        check_positive("yaw_inertia_kg_m2", self.yaw_inertia_kg_m2, 1e4)?;
        check_range("added_mass_surge_kg", self.added_mass_surge_kg, 0.0, 1e4)?;
        check_range("added_mass_sway_kg", self.added_mass_sway_kg, 0.0, 1e4)?;
        check_range(
            "added_inertia_yaw_kg_m2",
            self.added_inertia_yaw_kg_m2,
            0.0,
            1e4,
        )?;
        check_range("d11_n_s_m", self.d11_n_s_m, 0.0, 1e4)?;
        check_range("d22_n_s_m", self.d22_n_s_m, 0.0, 1e4)?;
        check_range("d33_n_m_s", self.d33_n_m_s, 0.0, 1e4)?;
        check_range("d11q_n_s2_m2", self.d11q_n_s2_m2, 0.0, 1e4)?;
        check_range("d22q_n_s2_m2", self.d22q_n_s2_m2, 0.0, 1e4)?;
        check_range("d33q_n_m_s2", self.d33q_n_m_s2, 0.0, 1e4)?;
        check_positive("length_m", self.length_m, 100.0)?;
        check_positive("beam_m", self.beam_m, 50.0)?;
        if self.beam_m > self.length_m {
            return Err(PhysicsError::field(
                "beam_m",
                self.beam_m,
                "must not exceed length_m (the outline is a capsule along the hull)",
            ));
        }
        Ok(())
    }

    /// Diagonal of the total inertia M = M_RB + M_A: [m11 kg, m22 kg, m33 kg m^2]
    /// (Fossen 2021, eq. 6.21).
    pub fn total_inertia(&self) -> Vector3<f64> {
        Vector3::new(
            self.rigid_mass_kg + self.added_mass_surge_kg,
            self.rigid_mass_kg + self.added_mass_sway_kg,
            self.yaw_inertia_kg_m2 + self.added_inertia_yaw_kg_m2,
        )
    }

    /// Coriolis and centripetal force C(nu) nu = [-m22 v r, m11 u r, (m22 - m11) u v]
    /// with total masses (Fossen 2021, eqs. 6.43 and 6.51, CG at the origin).
    pub fn coriolis_force(&self, nu: &Vector3<f64>) -> Vector3<f64> {
        let m = self.total_inertia();
        let (u, v, r) = (nu.x, nu.y, nu.z);
        Vector3::new(-m.y * v * r, m.x * u * r, (m.y - m.x) * u * v)
    }

    /// Damping force D(nu) nu, linear plus quadratic (Fossen 2021, eq. 6.60 ff.).
    pub fn damping_force(&self, nu: &Vector3<f64>) -> Vector3<f64> {
        let (u, v, r) = (nu.x, nu.y, nu.z);
        Vector3::new(
            (self.d11_n_s_m + self.d11q_n_s2_m2 * u.abs()) * u,
            (self.d22_n_s_m + self.d22q_n_s2_m2 * v.abs()) * v,
            (self.d33_n_m_s + self.d33q_n_m_s2 * r.abs()) * r,
        )
    }

    /// Hydrodynamic drift f(nu) = -C(nu) nu - D(nu) nu, N / N m.
    pub fn drift_force(&self, nu: &Vector3<f64>) -> Vector3<f64> {
        -self.coriolis_force(nu) - self.damping_force(nu)
    }

    /// Relative acceleration nu_r_dot = M^-1 (tau + f(nu_r)) (Fossen 2021, eq. 10.138).
    pub fn relative_acceleration(&self, nu_r: &Vector3<f64>, tau: &Vector3<f64>) -> Vector3<f64> {
        let m = self.total_inertia();
        (self.drift_force(nu_r) + tau).component_div(&m)
    }

    /// Steady surge speed in still water under a total surge force `force_n` >= 0, m/s.
    pub fn steady_speed_m_s(&self, force_n: f64) -> f64 {
        let (a, b) = (self.d11q_n_s2_m2, self.d11_n_s_m);
        if a > 0.0 {
            (-b + (b * b + 4.0 * a * force_n).sqrt()) / (2.0 * a)
        } else if b > 0.0 {
            force_n / b
        } else {
            f64::INFINITY
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_hull_totals_match_the_default_boat() {
        let h = HullParams::default();
        h.validate().unwrap();
        let m = h.total_inertia();
        assert!((m.x - 65.5).abs() < 1e-12);
        assert!((m.y - 142.5).abs() < 1e-12);
        assert!((m.z - 44.5).abs() < 1e-12);
    }

    #[test]
    fn coriolis_force_does_no_work() {
        // nu^T C(nu) nu = 0 (Fossen 2021, Property 6.2: C skew-symmetric).
        let h = HullParams::default();
        let nu = Vector3::new(1.1, -0.3, 0.8);
        assert!(nu.dot(&h.coriolis_force(&nu)).abs() < 1e-12);
    }

    #[test]
    fn negative_added_mass_is_rejected_by_name() {
        let h = HullParams {
            added_mass_sway_kg: -1.0,
            ..Default::default()
        };
        match h.validate().unwrap_err() {
            PhysicsError::InvalidField { field, value, .. } => {
                assert_eq!(field, "added_mass_sway_kg");
                assert_eq!(value, "-1");
            }
            e => panic!("unexpected error {e}"),
        }
    }

    #[test]
    fn beam_wider_than_length_is_rejected() {
        let h = HullParams {
            beam_m: 2.0,
            ..Default::default()
        };
        assert!(
            matches!(h.validate(), Err(PhysicsError::InvalidField { field, .. }) if field == "beam_m")
        );
    }
}
