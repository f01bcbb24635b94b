//! Trajectory-tracking controllers: the paper's IDA-PBC and a LOS + PID baseline.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::VesselState;
use crate::guidance::RefSample;

/// Inputs of one control step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlInput {
    /// State estimate of the CG.
    pub state: VesselState,
    /// Reference at the current time.
    pub reference: RefSample,
    /// Disturbance estimate tauhat [N, N, N m] from the observer (zero for none).
    pub disturbance_n: Vector3<f64>,
}

/// Output of one control step: the generalised force asked of the allocator,
/// plus the signals worth logging.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ControlOutput {
    /// Surge force tau_u, N.
    pub tau_u_n: f64,
    /// Yaw moment tau_r, N m.
    pub tau_r_n_m: f64,
    /// Body-frame error of the tracked point (zeta for IDA-PBC), m.
    pub tracking_error_m: Vector2<f64>,
    /// Desired Hamiltonian H_d (eq. 40), J; 0 for controllers without one.
    pub hd_j: f64,
}

/// Which controller a run uses; the names are the CLI's `--controller` values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// The paper's energy-based tracker (eq. 38).
    #[default]
    IdaPbc,
    /// ArduPilot-Rover-style baseline: line-of-sight guidance, PID on speed and yaw rate.
    LosPid,
}
