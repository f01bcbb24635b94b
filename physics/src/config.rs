//! The whole world in one TOML-loadable, validated value.
//!
//! ```toml
//! time_step_s = 0.005
//! seed = 42
//! [hull]
//! rigid_mass_kg = 60.0
//! [thrusters]
//! ideal = false
//! [environment.current]
//! speed_m_s = 0.3
//! towards_deg = 90.0
//! [sensors.gnss]
//! latency_s = 0.1
//! [[shore.polygon]]
//! name = "pier"
//! points = [[10.0, -2.0], [10.0, 2.0], [14.0, 2.0], [14.0, -2.0]]
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::environment::EnvironmentConfig;
use crate::error::PhysicsError;
use crate::hull::HullParams;
use crate::sensors::SensorConfig;
use crate::shore::ShoreMap;
use crate::thrusters::ThrusterParams;

/// Everything the simulated world needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// Internal physics step h, s. Range [0.0001, 0.02]. Default 0.005 (200 Hz):
    /// 20x below the fastest hull time constant (m11/d11 = 0.84 s) and 20 steps
    /// per thruster time constant.
    pub time_step_s: f64,
    /// Seed of every random source (gusts, wave phases, sensor noise).
    pub seed: u64,
    /// Truth hull.
    pub hull: HullParams,
    /// Truth thrusters.
    pub thrusters: ThrusterParams,
    /// Current, wind, waves, prescribed disturbance.
    pub environment: EnvironmentConfig,
    /// GNSS and IMU.
    pub sensors: SensorConfig,
    /// Static obstacles.
    pub shore: ShoreMap,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            time_step_s: 0.005,
            seed: 0,
            hull: HullParams::default(),
            thrusters: ThrusterParams::default(),
            environment: EnvironmentConfig::default(),
            sensors: SensorConfig::default(),
            shore: ShoreMap::default(),
        }
    }
}

impl WorldConfig {
    /// The paper's simulation world (sec. 5.1): ideal thrusters (no limits,
    /// no lag), tau_d of eq. 49, no current, wind, waves or shore.
    pub fn paper() -> Self {
        Self {
            thrusters: ThrusterParams::ideal(),
            environment: EnvironmentConfig {
                prescribed: crate::environment::PrescribedConfig::paper_eq49(),
                ..Default::default()
            },
            ..Default::default()
        }
    }

    /// Checks every section; the error names the field with its section path
    /// (e.g. `hull.rigid_mass_kg`).
    pub fn validate(&self) -> Result<(), PhysicsError> {
        crate::error::check_range("time_step_s", self.time_step_s, 1e-4, 0.02)?;
        self.hull.validate().map_err(|e| e.in_section("hull"))?;
        self.thrusters
            .validate()
            .map_err(|e| e.in_section("thrusters"))?;
        self.environment
            .validate()
            .map_err(|e| e.in_section("environment"))?;
        self.sensors
            .validate()
            .map_err(|e| e.in_section("sensors"))?;
        self.shore.validate()?;
        Ok(())
    }

    /// Parses and validates a world from TOML text (missing keys take defaults,
    /// unknown keys are an error naming them).
    pub fn from_toml_str(text: &str) -> Result<Self, PhysicsError> {
        let c: Self = toml::from_str(text).map_err(|e| PhysicsError::Parse {
            origin: "world config".into(),
            message: e.to_string(),
        })?;
        c.validate()?;
        Ok(c)
    }

    /// Reads, parses and validates a world file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, PhysicsError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| PhysicsError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let c: Self = toml::from_str(&text).map_err(|e| PhysicsError::Parse {
            origin: path.display().to_string(),
            message: e.to_string(),
        })?;
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn module_doc_example_loads() {
        let c = WorldConfig::from_toml_str(
            r#"
            time_step_s = 0.005
            seed = 42
            [hull]
            rigid_mass_kg = 60.0
            [thrusters]
            ideal = false
            [environment.current]
            speed_m_s = 0.3
            towards_deg = 90.0
            [sensors.gnss]
            latency_s = 0.1
            [[shore.polygon]]
            name = "pier"
            points = [[10.0, -2.0], [10.0, 2.0], [14.0, 2.0], [14.0, -2.0]]
            "#,
        )
        .unwrap();
        assert_eq!(c.seed, 42);
        assert_eq!(c.environment.current.speed_m_s, 0.3);
        assert_eq!(c.shore.polygon[0].name, "pier");
    }

    #[test]
    fn paper_world_is_valid_and_ideal() {
        let c = WorldConfig::paper();
        c.validate().unwrap();
        assert!(c.thrusters.ideal);
        assert_eq!(c.environment.prescribed.amplitude, [0.01; 3]);
    }

    #[test]
    fn plant_can_move_to_another_thread() {
        fn is_send<T: Send>() {}
        is_send::<crate::Plant>();
    }

    #[test]
    fn nested_bad_value_names_the_full_field_path() {
        let e = WorldConfig::from_toml_str("[sensors.gnss]\nrate_hz = -5.0").unwrap_err();
        match e {
            PhysicsError::InvalidField { field, value, .. } => {
                assert_eq!(field, "sensors.gnss.rate_hz");
                assert_eq!(value, "-5");
            }
            e => panic!("unexpected {e}"),
        }
    }

    #[test]
    fn unknown_key_is_rejected_naming_it() {
        let e = WorldConfig::from_toml_str("[hull]\nmass_kg = 60.0").unwrap_err();
        assert!(
            matches!(&e, PhysicsError::Parse { message, .. } if message.contains("mass_kg")),
            "{e}"
        );
    }

    #[test]
    fn time_step_out_of_range_is_rejected_by_name() {
        let c = WorldConfig {
            time_step_s: 0.1,
            ..Default::default()
        };
        assert!(
            matches!(c.validate(), Err(PhysicsError::InvalidField { field, .. }) if field == "time_step_s")
        );
    }

    #[test]
    fn environment_field_is_prefixed() {
        let e = WorldConfig::from_toml_str("[environment.waves]\nperiod_s = 0.0").unwrap_err();
        assert!(
            matches!(e, PhysicsError::InvalidField { field, .. } if field == "environment.waves.period_s")
        );
    }
}
