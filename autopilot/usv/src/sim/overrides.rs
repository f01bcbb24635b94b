//! `--set key=value` overrides applied to a scenario's TOML tree before it is typed.
//!
//! Overriding the tree (not the typed struct) means every key of the scenario
//! file can be set from the command line, and a misspelt key is reported by
//! the same `deny_unknown_fields` check that guards the file itself.

use toml::Value;

use super::CliError;

/// Applies one `dotted.key=value` override to `root`.
///
/// The value is parsed as a TOML value (number, bool, string, array, inline
/// table); a bare word that is not valid TOML is taken as a string, so
/// `--set controller=los-pid` works without quotes.
pub fn apply(root: &mut Value, assignment: &str) -> Result<(), CliError> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| CliError::Usage(format!("--set `{assignment}`: expected key=value")))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(CliError::Usage(format!(
            "--set `{assignment}`: empty key segment"
        )));
    }
    let value = parse_value(raw.trim());
    let mut node = root;
    let mut parts = key.split('.').peekable();
    while let Some(part) = parts.next() {
        let table = node.as_table_mut().ok_or_else(|| {
            CliError::Usage(format!(
                "--set `{key}`: `{part}` is inside a value that is not a table"
            ))
        })?;
        if parts.peek().is_none() {
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .entry(part.to_string())
            .or_insert_with(|| Value::Table(Default::default()));
    }
    unreachable!("split always yields at least one segment")
}

fn parse_value(raw: &str) -> Value {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| Value::String(raw.to_string())),
        Err(_) => Value::String(raw.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_key_is_created_and_typed() {
        let mut v = Value::Table(Default::default());
        apply(&mut v, "params.kd1=2.5").unwrap();
        apply(&mut v, "controller=los-pid").unwrap();
        assert_eq!(v["params"]["kd1"].as_float(), Some(2.5));
        assert_eq!(v["controller"].as_str(), Some("los-pid"));
    }

    #[test]
    fn missing_equals_is_a_usage_error() {
        let mut v = Value::Table(Default::default());
        let e = apply(&mut v, "params.kd1").unwrap_err();
        assert!(e.to_string().contains("expected key=value"), "{e}");
    }

    #[test]
    fn setting_inside_a_scalar_is_refused() {
        let mut v: Value = toml::from_str("duration_s = 10").unwrap();
        assert!(apply(&mut v, "duration_s.x=1").is_err());
    }
}
