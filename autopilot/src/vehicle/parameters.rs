//! Parameters as the vehicle serves them (PARAM_* and REST): one validation
//! for every change ([`Params::set`], [`Params::validate`]).

use thiserror::Error;

use super::{Severity, Vehicle};
use crate::model::VesselParams;
use crate::params::{ParamError, Params};

/// Why a parameter set was refused (PARAM_SET answers the old value).
#[derive(Clone, Debug, PartialEq, Error)]
#[error("{error}")]
pub struct ParamRefusal {
    /// Parameter name as asked.
    pub name: String,
    /// The value kept (`None` for an unknown name).
    pub old_value: Option<f32>,
    /// The value asked for.
    pub value: f32,
    /// The validation's verdict, naming the parameter, bound and value.
    pub error: ParamError,
}

impl Vehicle {
    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The vessel model the parameters are validated against.
    pub fn model(&self) -> &VesselParams {
        &self.model
    }

    /// Every parameter, MAVLink name and REAL32 value, in the schema's
    /// order (the MAVLink param_index).
    pub fn param_list(&self) -> Vec<(&'static str, f32)> {
        crate::params::specs()
            .map(|s| (s.name, self.params.get_f32(s.name).unwrap_or(0.0)))
            .collect()
    }

    /// One parameter's value.
    pub fn param_get(&self, name: &str) -> Option<f32> {
        self.params.get_f32(name)
    }

    /// Sets a parameter through the one validation ([`Params::set`]).
    /// Returns every parameter that changed (IDA_KD1 and IDA_KD2 move
    /// together); a refusal keeps the old value, is announced by STATUSTEXT
    /// and returned.
    pub fn param_set(
        &mut self,
        t_s: f64,
        name: &str,
        value: f32,
    ) -> Result<Vec<(&'static str, f32)>, ParamRefusal> {
        match self.params.set_f32(name, value, &self.model) {
            Ok(changed) => {
                // Params::set validated the whole set.
                self.params_invalid = None;
                if name.starts_with("WP_") || name == "SPEED_MAX" {
                    self.replan = self.replan || self.mode.is_autonomous();
                }
                Ok(changed.into_iter().map(|(n, v)| (n, v as f32)).collect())
            }
            Err(error) => {
                let r = ParamRefusal {
                    name: name.to_string(),
                    old_value: self.params.get_f32(name),
                    value,
                    error,
                };
                self.say(t_s, Severity::Error, format!("Param refused: {}", r.error));
                Err(r)
            }
        }
    }

    /// Replaces the whole parameter set (REST `PUT /api/gains`) after the
    /// one validation; on refusal nothing changes.
    pub fn replace_params(&mut self, t_s: f64, params: Params) -> Result<(), ParamError> {
        params.validate(&self.model)?;
        self.params = params;
        self.params_invalid = None;
        self.replan = self.replan || self.mode.is_autonomous();
        self.say(t_s, Severity::Info, "Parameters replaced");
        Ok(())
    }
}
