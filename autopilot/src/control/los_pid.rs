//! ArduPilot-Rover-style baseline (line-of-sight on the moving reference,
//! PI(D) on speed and yaw rate). Work in progress: this placeholder commands
//! zero force so the crate builds; the controller lands in the next commit.

use serde::{Deserialize, Serialize};

use super::{ControlError, ControlInput, ControlOutput, Controller, ControllerKind};
use crate::model::VesselParams;

/// Gains of the baseline (placeholder: no fields yet).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LosPidGains {}

/// The baseline controller (placeholder: commands zero force).
#[derive(Clone, Debug, PartialEq)]
pub struct LosPidController {
    _gains: LosPidGains,
    _model: VesselParams,
}

impl LosPidController {
    /// New baseline controller.
    pub fn new(gains: LosPidGains, model: VesselParams) -> Result<Self, ControlError> {
        Ok(Self {
            _gains: gains,
            _model: model,
        })
    }
}

impl Controller for LosPidController {
    fn step(&mut self, _input: &ControlInput, _dt_s: f64) -> ControlOutput {
        ControlOutput::default()
    }

    fn reset(&mut self) {}

    fn kind(&self) -> ControllerKind {
        ControllerKind::LosPid
    }
}
