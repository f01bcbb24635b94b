//! The text of a parameter file, parsed the one way every door reads it
//! (`usv --params`, the stored parameter file, REST `PUT /api/params/file`):
//! one `NAME VALUE` per line (MAVProxy's `param save` / `param load`),
//! `NAME,VALUE` (ArduPilot's `.parm`) or QGroundControl's tab-separated
//! `VEHICLE_ID COMPONENT_ID NAME VALUE TYPE`; `#` starts a comment.
//! Names and values are checked against the parameter table by the caller
//! (`Params::set_in_range`); here only the syntax.

/// One parameter line of a file.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamLine {
    /// 1-based line number.
    pub line: usize,
    /// MAVLink name as written.
    pub name: String,
    /// The value as written, in f64 (`usv sim` uses it unrounded).
    pub value: f64,
    /// The value as MAVLink's REAL32, parsed from the text.
    pub value_f32: f32,
}

/// A line that is none of the formats.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "line {line}: `{text}` is not `NAME VALUE` (a name of 1..=16 characters and a finite number) nor QGroundControl's `VEHICLE_ID COMPONENT_ID NAME VALUE TYPE`"
)]
pub struct SyntaxError {
    /// 1-based line number.
    pub line: usize,
    /// The offending line.
    pub text: String,
}

/// Parses every parameter line with its number, in file order.
pub fn parse_lines(text: &str) -> Result<Vec<ParamLine>, SyntaxError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let bad = || SyntaxError {
            line: i + 1,
            text: raw.to_string(),
        };
        let parts: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .collect();
        let is_int = |s: &str| s.parse::<u32>().is_ok();
        let (name, value) = match parts[..] {
            [name, value] => (name, value),
            [sys, comp, name, value, kind] if is_int(sys) && is_int(comp) && is_int(kind) => {
                (name, value)
            }
            _ => return Err(bad()),
        };
        let value_f32: f32 = value.parse().map_err(|_| bad())?;
        let value_f64: f64 = value.parse().map_err(|_| bad())?;
        if name.len() > 16 || !value_f32.is_finite() || !value_f64.is_finite() {
            return Err(bad());
        }
        out.push(ParamLine {
            line: i + 1,
            name: name.to_string(),
            value: value_f64,
            value_f32,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_three_formats_and_comments_parse_with_their_line_numbers() {
        let text = "# header\nIDA_KD1 1.5\n\nIDA_DELTA,0.7 # comment\n1\t1\tOBS_ALPHA_U\t2.5\t9\n";
        let l = parse_lines(text).unwrap();
        let got: Vec<(usize, &str, f64)> = l
            .iter()
            .map(|l| (l.line, l.name.as_str(), l.value))
            .collect();
        assert_eq!(
            got,
            [
                (2, "IDA_KD1", 1.5),
                (4, "IDA_DELTA", 0.7),
                (5, "OBS_ALPHA_U", 2.5)
            ]
        );
    }

    #[test]
    fn a_bad_line_is_named_by_number() {
        for bad in [
            "IDA_KD1",
            "IDA_KD1 x",
            "IDA_KD1 1 2",
            "IDA_KD1 inf",
            "A_NAME_LONGER_THAN_16 1",
        ] {
            let e = parse_lines(&format!("OBS_ALPHA_U 1\n{bad}\n")).unwrap_err();
            assert_eq!(e.line, 2, "{bad}");
            assert!(e.to_string().starts_with("line 2: `"), "{e}");
        }
    }
}
