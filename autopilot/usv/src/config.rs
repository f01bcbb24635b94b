//! The one typed configuration file of `usv sitl` / `usv run` (`--config FILE`).
//!
//! Every section is optional; unknown keys are errors that name the key.
//!
//! ```toml
//! [pipeline]                 # nominal model, gains, estimator (autopilot::pipeline::PipelineConfig)
//! ideal_thrusters = false
//! [pipeline.model]           # the controller's nominal vessel (autopilot::model::VesselParams)
//! m11_kg = 65.5
//!
//! [params]                   # initial parameter values (then the parameter file wins)
//! CTRL_TYPE = 0              # 0 IDA-PBC, 1 LOS+PID baseline
//! WP_SPEED = 1.2
//!
//! [links]
//! gcs = ["udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760"]  # also "serial:/dev/ttyUSB0:57600"
//! http = "127.0.0.1:8080"    # or "off"
//! signing_key = "/etc/usv/mavlink-passphrase"  # MAVLink 2 signing (as --signing-key FILE)
//! board = "serial:/dev/ttyUSB0:921600"   # usv run only
//!
//! [sitl]
//! home = [53.5650, 10.0050]  # lat, lon, deg
//! board_link = "pty"         # or "udp"
//! lockstep = true
//! initial = [0.0, 0.0, 0.0]  # north m, east m, heading rad
//! unplug_windows_s = [[20.0, 25.0]]  # board unplugged from 20 s to 25 s (simulated)
//! board_resets_s = [40.0]    # board resets (clock restarts, no re-enumeration) at 40 s
//! [sitl.battery]             # the emulated board's battery (board_emulator::BatteryModel)
//! capacity_ah = 40.0
//! [sitl.world]               # the simulated truth (physics::WorldConfig)
//!
//! [log]
//! run_dir = "runs/today"     # default $USV_RUN_DIR or ./runs/<UTC stamp>
//! param_file = "params.parm" # default <run dir>/../params.parm, $USV_PARAM_FILE
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use autopilot::pipeline::PipelineConfig;
use serde::Deserialize;
use thiserror::Error;

/// A configuration problem; the text says what to set.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("config {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The TOML does not fit the schema (the message names the key).
    #[error("config {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line and key.
        message: String,
    },
    /// A value is out of range.
    #[error("config: {key} = {value}: {reason}")]
    Value {
        /// Dotted key, e.g. `sitl.home`.
        key: &'static str,
        /// The value as given.
        value: String,
        /// What to set instead.
        reason: String,
    },
}

/// The whole file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UsvConfig {
    /// Controller, gains and nominal model.
    pub pipeline: PipelineConfig,
    /// Initial parameter values by MAVLink name.
    pub params: BTreeMap<String, f32>,
    /// Ground-station, REST and board links.
    pub links: LinksConfig,
    /// SITL world and board emulator.
    pub sitl: SitlConfig,
    /// Where logs and the parameter file go.
    pub log: LogConfig,
}

/// `[links]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinksConfig {
    /// Ground-station endpoints (used when no `--gcs` is given).
    pub gcs: Vec<String>,
    /// REST address or `off` (used when `--http` is left at its default).
    pub http: Option<String>,
    /// Board link address (`usv run` when `--board` is absent... it is required there).
    pub board: Option<String>,
    /// MAVLink 2 signing: a file holding the passphrase (used when no
    /// `--signing-key` is given; see `signing_key.rs`).
    pub signing_key: Option<PathBuf>,
}

/// How the SITL board emulator talks to the autopilot.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BoardLinkKind {
    /// A pty pair: the autopilot's serial code path runs (default).
    #[default]
    Pty,
    /// UDP on 127.0.0.1 with a free port.
    Udp,
}

/// `[sitl]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SitlConfig {
    /// Home [lat, lon], deg: the local origin (`usv sitl`: overridden by
    /// `--home`, default the Aussenalster, Hamburg; `usv run`: default the
    /// board's first GNSS fix).
    pub home: Option<[f64; 2]>,
    /// Board link kind.
    pub board_link: BoardLinkKind,
    /// Lockstep with the plant (default true).
    pub lockstep: bool,
    /// Initial [north m, east m, heading rad] of the hull.
    pub initial: [f64; 3],
    /// The simulated world; `None` = the embedded default (harbor map, calm water, RTK GNSS, dual antenna).
    pub world: Option<physics::WorldConfig>,
    /// Simulated board unplugs: `[[unplug_s, replug_s], ...]` in simulated time.
    pub unplug_windows_s: Vec<[f64; 2]>,
    /// Simulated board resets without re-enumeration (watchdog, brown-out):
    /// simulated times, s.
    pub board_resets_s: Vec<f64>,
    /// The emulated board's battery (`[sitl.battery]`).
    pub battery: crate::board_emulator::BatteryModel,
}

impl Default for SitlConfig {
    fn default() -> Self {
        Self {
            home: None,
            board_link: BoardLinkKind::Pty,
            lockstep: true,
            initial: [0.0; 3],
            world: None,
            unplug_windows_s: Vec::new(),
            board_resets_s: Vec::new(),
            battery: Default::default(),
        }
    }
}

/// `[log]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Run folder (else `$USV_RUN_DIR`, else `./runs/<UTC stamp>`).
    pub run_dir: Option<PathBuf>,
    /// Parameter file (else `$USV_PARAM_FILE`, else `params.parm` next to the run folders).
    pub param_file: Option<PathBuf>,
}

impl UsvConfig {
    /// Reads and checks a file; `None` gives the defaults.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        let Some(path) = path else {
            return Ok(Self::default());
        };
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses TOML text (`path` only names the source in errors).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let c: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if let Some(h) = c.sitl.home {
            parse_home_values(h[0], h[1]).map_err(|reason| ConfigError::Value {
                key: "sitl.home",
                value: format!("{h:?}"),
                reason,
            })?;
        }
        if c.sitl.initial.iter().any(|x| !x.is_finite()) {
            return Err(ConfigError::Value {
                key: "sitl.initial",
                value: format!("{:?}", c.sitl.initial),
                reason: "set three finite numbers [north_m, east_m, heading_rad]".into(),
            });
        }
        for w in &c.sitl.unplug_windows_s {
            if !(w[0].is_finite() && w[1].is_finite() && 0.0 <= w[0] && w[0] < w[1]) {
                return Err(ConfigError::Value {
                    key: "sitl.unplug_windows_s",
                    value: format!("{w:?}"),
                    reason: "each window is [unplug_s, replug_s] with 0 <= unplug_s < replug_s"
                        .into(),
                });
            }
        }
        for &t in &c.sitl.board_resets_s {
            if !(t.is_finite() && t >= 0.0) {
                return Err(ConfigError::Value {
                    key: "sitl.board_resets_s",
                    value: format!("{t}"),
                    reason: "each reset time is a finite number of simulated seconds >= 0".into(),
                });
            }
        }
        c.sitl
            .battery
            .validate()
            .map_err(|reason| ConfigError::Value {
                key: "sitl.battery",
                value: "(table)".into(),
                reason,
            })?;
        if let Some(w) = &c.sitl.world {
            w.validate().map_err(|e| ConfigError::Value {
                key: "sitl.world",
                value: "(table)".into(),
                reason: e.to_string(),
            })?;
        }
        Ok(c)
    }
}

/// Parses `--home LAT,LON` (degrees).
pub fn parse_home(s: &str) -> Result<[f64; 2], ConfigError> {
    let bad = |reason: String| ConfigError::Value {
        key: "--home",
        value: s.to_string(),
        reason,
    };
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| bad("write LAT,LON in degrees, e.g. 53.5650,10.0050".into()))?;
    let lat: f64 = a
        .trim()
        .parse()
        .map_err(|_| bad(format!("latitude `{a}` is not a number")))?;
    let lon: f64 = b
        .trim()
        .parse()
        .map_err(|_| bad(format!("longitude `{b}` is not a number")))?;
    parse_home_values(lat, lon).map_err(bad)?;
    Ok([lat, lon])
}

fn parse_home_values(lat: f64, lon: f64) -> Result<(), String> {
    if !(lat.is_finite() && lat.abs() <= 89.0) {
        return Err(format!("latitude {lat} must be in [-89, 89] deg"));
    }
    if !(lon.is_finite() && lon.abs() <= 180.0) {
        return Err(format!("longitude {lon} must be in [-180, 180] deg"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn board_resets_and_battery_are_read_and_checked() {
        let c = UsvConfig::from_toml_str(
            "[sitl]\nboard_resets_s = [6.0, 40.5]\n[sitl.battery]\ncapacity_ah = 2.5\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(c.sitl.board_resets_s, vec![6.0, 40.5]);
        assert_eq!(c.sitl.battery.capacity_ah, 2.5);
        assert_eq!(c.sitl.battery.cells, 7, "the rest keeps its defaults");
        for (text, key) in [
            ("[sitl]\nboard_resets_s = [-1.0]\n", "sitl.board_resets_s"),
            ("[sitl.battery]\ninitial_soc = 1.5\n", "sitl.battery"),
        ] {
            let e = UsvConfig::from_toml_str(text, Path::new("x.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{e}");
        }
        let e = UsvConfig::from_toml_str("[sitl.battery]\nvolts = 3\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("volts"), "unknown keys are refused by name: {e}");
    }

    #[test]
    fn empty_file_is_all_defaults() {
        let c = UsvConfig::from_toml_str("", Path::new("x.toml")).unwrap();
        assert!(c.sitl.lockstep);
        assert!(c.links.gcs.is_empty());
    }

    /// The example in this module's documentation, as a user would copy it.
    fn doc_example() -> String {
        let src = include_str!("config.rs");
        let start = src.find("//! ```toml\n").expect("doc example") + "//! ```toml\n".len();
        let len = src[start..].find("//! ```").expect("end of doc example");
        src[start..start + len]
            .lines()
            .map(|l| {
                l.strip_prefix("//! ")
                    .unwrap_or(l.trim_start_matches("//!"))
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn the_documented_example_is_accepted() {
        let text = doc_example();
        let c = UsvConfig::from_toml_str(&text, Path::new("example.toml"))
            .unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(c.links.gcs.len(), 2);
        assert_eq!(c.links.http.as_deref(), Some("127.0.0.1:8080"));
        assert_eq!(c.sitl.unplug_windows_s, vec![[20.0, 25.0]]);
        assert_eq!(c.params.get("CTRL_TYPE"), Some(&0.0));
    }

    #[test]
    fn unknown_key_is_named() {
        let e = UsvConfig::from_toml_str("[links]\ngcss = []\n", Path::new("x.toml")).unwrap_err();
        assert!(e.to_string().contains("gcss"), "{e}");
    }

    #[test]
    fn home_parses_and_range_is_checked() {
        assert_eq!(parse_home("53.565,10.005").unwrap(), [53.565, 10.005]);
        assert!(
            parse_home("95,10")
                .unwrap_err()
                .to_string()
                .contains("latitude")
        );
        assert!(parse_home("53.5").is_err());
    }

    #[test]
    fn links_signing_key_is_a_file_path() {
        let c = UsvConfig::from_toml_str(
            "[links]\nsigning_key = \"keys/pass\"\n",
            Path::new("x.toml"),
        )
        .unwrap();
        assert_eq!(c.links.signing_key, Some(PathBuf::from("keys/pass")));
    }

    #[test]
    fn params_section_reads_names_and_values() {
        let c =
            UsvConfig::from_toml_str("[params]\nWP_SPEED = 1.5\n", Path::new("x.toml")).unwrap();
        assert_eq!(c.params["WP_SPEED"], 1.5);
    }
}
