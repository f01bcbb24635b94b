//! The one error type of the `physics` crate.

use thiserror::Error;

/// Everything that can go wrong building or driving the simulated world.
///
/// Every variant names the offending field (as spelled in TOML, with its
/// section path, e.g. `hull.rigid_mass_kg`) and carries the rejected value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PhysicsError {
    /// A configuration value is out of its documented range or not finite.
    #[error("config field `{field}` = {value} is invalid: {reason}")]
    InvalidField {
        /// Field path as spelled in the TOML file, e.g. `sensors.gnss.rate_hz`.
        field: String,
        /// The rejected value, formatted.
        value: String,
        /// What the value must satisfy.
        reason: String,
    },
    /// A TOML document could not be parsed (syntax, unknown key, wrong type).
    #[error("cannot parse {origin}: {message}")]
    Parse {
        /// Where the text came from (file path or "string").
        origin: String,
        /// The parser's message (names the key and line).
        message: String,
    },
    /// A file could not be read.
    #[error("cannot read `{path}`: {message}")]
    Io {
        /// The path that was asked for.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// A shore polygon or polyline is unusable.
    #[error("shore {kind} #{index} `{name}` is invalid: {reason}")]
    Shore {
        /// `polygon` or `polyline`.
        kind: &'static str,
        /// Zero-based index in its list.
        index: usize,
        /// Its `name` (empty when none was given).
        name: String,
        /// What is wrong, with the bad value.
        reason: String,
    },
    /// An argument of [`crate::Plant::new`] or [`crate::Plant::step`] is invalid.
    #[error("input `{field}` = {value} is invalid: {reason}")]
    InvalidInput {
        /// Argument name, e.g. `dt_s` or `command_left_n`.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// The simulated state stopped being finite (a bug or absurd parameters).
    #[error("plant state became non-finite at t = {time_s} s")]
    Diverged {
        /// Simulation time of the first non-finite state, s.
        time_s: f64,
    },
    /// The initial hull pose overlaps a shore obstacle.
    #[error("initial hull pose ({north_m} m N, {east_m} m E) overlaps shore obstacle `{obstacle}`")]
    StartsInCollision {
        /// Initial north position, m.
        north_m: f64,
        /// Initial east position, m.
        east_m: f64,
        /// Name of the obstacle hit.
        obstacle: String,
    },
}

impl PhysicsError {
    /// Builds an [`PhysicsError::InvalidField`].
    pub(crate) fn field(field: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        Self::InvalidField {
            field: field.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        }
    }

    /// Prefixes the field path of an [`PhysicsError::InvalidField`] with `section.`.
    pub(crate) fn in_section(self, section: &str) -> Self {
        match self {
            Self::InvalidField {
                field,
                value,
                reason,
            } => Self::InvalidField {
                field: format!("{section}.{field}"),
                value,
                reason,
            },
            other => other,
        }
    }
}

/// Checks `lo <= x <= hi` (finite), else an error naming `field`.
pub(crate) fn check_range(field: &str, x: f64, lo: f64, hi: f64) -> Result<(), PhysicsError> {
    if x.is_finite() && x >= lo && x <= hi {
        Ok(())
    } else {
        Err(PhysicsError::field(
            field,
            x,
            &format!("must be finite and in [{lo}, {hi}]"),
        ))
    }
}

/// Checks `0 < x <= hi` (finite), else an error naming `field`.
pub(crate) fn check_positive(field: &str, x: f64, hi: f64) -> Result<(), PhysicsError> {
    if x.is_finite() && x > 0.0 && x <= hi {
        Ok(())
    } else {
        Err(PhysicsError::field(
            field,
            x,
            &format!("must be finite and in (0, {hi}]"),
        ))
    }
}
