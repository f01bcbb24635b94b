//! The parameter file: every parameter's value, persisted so a restart keeps
//! what the ground station set.
//!
//! Format: one `NAME VALUE` per line (what MAVProxy's `param save` writes and
//! `param load` reads; `#` starts a comment). Read also: QGroundControl's
//! `.params` export, tab-separated `VEHICLE_ID COMPONENT_ID NAME VALUE TYPE`
//! under `#` header lines, and ArduPilot's `NAME,VALUE`. Written atomically: the new
//! content goes to a temporary file in the same folder, is fsynced, then
//! renamed over the old file and the folder fsynced, so a crash at any point
//! leaves either the old or the new file, never a torn one.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// Errors reading or writing the parameter file.
#[derive(Debug, Error)]
pub enum ParamFileError {
    /// The file could not be read or written.
    #[error("parameter file {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A line is not `NAME VALUE` (nor QGroundControl's five columns).
    #[error(
        "parameter file {path}, line {line}: `{text}` is not `NAME VALUE` (a name of 1..=16 characters and a finite number) nor QGroundControl's `VEHICLE_ID COMPONENT_ID NAME VALUE TYPE`"
    )]
    Syntax {
        /// The path.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The offending line.
        text: String,
    },
}

/// Reads a parameter file. A missing file is an empty table.
pub fn load(path: &Path) -> Result<BTreeMap<String, f32>, ParamFileError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(source) => {
            return Err(ParamFileError::Io {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    parse(&text, path)
}

/// Reads a `--params FILE` given by the user: unlike [`load`] a missing
/// file is an error, and every line keeps its number. Each name and value
/// is checked against the parameter table (known name, finite, in range,
/// whole for integer kinds; the cross-checks come when the set is
/// applied); the message names the file, the line and the parameter.
pub fn load_user_file(path: &Path) -> Result<Vec<ParamLine>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("parameter file {}: {e}", path.display()))?;
    let lines = parse_lines(&text, path).map_err(|e| e.to_string())?;
    let mut scratch = autopilot::params::Params::default();
    for l in &lines {
        scratch
            .set_in_range(&l.name, l.value)
            .map_err(|e| at_line(path, l, e))?;
    }
    Ok(lines)
}

/// "parameter file F, line N: {error}" for an error about line `l`.
pub fn at_line(path: &Path, l: &ParamLine, error: impl std::fmt::Display) -> String {
    format!(
        "parameter file {}, line {}: {error}",
        path.display(),
        l.line
    )
}

pub use autopilot::param_text::ParamLine;

/// Parses `NAME VALUE` lines (also `NAME,VALUE`, as ArduPilot's .parm files).
pub fn parse(text: &str, path: &Path) -> Result<BTreeMap<String, f32>, ParamFileError> {
    Ok(parse_lines(text, path)?
        .into_iter()
        .map(|l| (l.name, l.value_f32))
        .collect())
}

/// Parses every parameter line with its number, in file order
/// ([`autopilot::param_text::parse_lines`]: `NAME VALUE`, `NAME,VALUE` or
/// QGroundControl's five columns); the error names the file.
pub fn parse_lines(text: &str, path: &Path) -> Result<Vec<ParamLine>, ParamFileError> {
    autopilot::param_text::parse_lines(text).map_err(|e| ParamFileError::Syntax {
        path: path.to_path_buf(),
        line: e.line,
        text: e.text,
    })
}

/// MAV_PARAM_TYPE_REAL32: every parameter goes over MAVLink as REAL32.
const QGC_TYPE_REAL32: u8 = 9;

/// Formats a table as QGroundControl's `.params` export (what its "Save to
/// file" writes and "Load from file" reads): `#` header lines, then
/// `VEHICLE_ID<TAB>COMPONENT_ID<TAB>NAME<TAB>VALUE<TAB>TYPE` per parameter.
pub fn format_qgc(params: &BTreeMap<String, f32>, system_id: u8, component_id: u8) -> String {
    let mut s = format!(
        "# Onboard parameters for Vehicle {system_id}\n#\n# Vehicle-Id Component-Id Name Value Type\n"
    );
    for (k, v) in params {
        s.push_str(&format!(
            "{system_id}\t{component_id}\t{k}\t{v}\t{QGC_TYPE_REAL32}\n"
        ));
    }
    s
}

/// Formats a table as `NAME VALUE` lines, sorted by name.
pub fn format(params: &BTreeMap<String, f32>) -> String {
    let mut s =
        String::from("# usv parameters (NAME VALUE); written atomically by the autopilot\n");
    for (k, v) in params {
        // `{}` prints the shortest string that parses back to the same f32.
        s.push_str(&format!("{k} {v}\n"));
    }
    s
}

/// Writes the table atomically (temp file + fsync + rename + fsync of the folder).
pub fn save(path: &Path, params: &BTreeMap<String, f32>) -> Result<(), ParamFileError> {
    write_atomic(path, format(params).as_bytes())
}

/// Replaces the file at `path` with `bytes` atomically: a reader sees the
/// old content or the new, never a part (temp file + fsync + rename + fsync
/// of the folder). Used for the parameters and the stored mission.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ParamFileError> {
    // One writer at a time in this process: saves share the temp file name.
    static SAVING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = SAVING.lock().unwrap_or_else(|e| e.into_inner());
    let err = |source| ParamFileError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(err)?;
    let file_name = path
        .file_name()
        .map_or_else(|| "params".into(), |n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(".{file_name}.tmp-{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp).map_err(err)?;
        f.write_all(bytes).map_err(err)?;
        f.sync_all().map_err(err)?;
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(e));
    }
    // The rename itself is durable only once the folder is synced.
    if let Ok(d) = std::fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> BTreeMap<String, f32> {
        [
            ("IDA_KD1".to_string(), 0.65f32),
            ("FS_TIMEOUT".to_string(), 5.0),
            ("WP_SPEED".to_string(), 1.1),
        ]
        .into_iter()
        .collect()
    }

    #[test]
    fn save_then_load_gives_the_same_values_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("params.parm");
        save(&p, &table()).unwrap();
        let back = load(&p).unwrap();
        assert_eq!(back.len(), 3);
        for (k, v) in table() {
            assert_eq!(back[&k].to_bits(), v.to_bits(), "{k}");
        }
    }

    #[test]
    fn save_leaves_no_temporary_file_and_replaces_the_old_content() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("params.parm");
        save(&p, &table()).unwrap();
        let mut t = table();
        t.insert("WP_SPEED".into(), 2.0);
        save(&p, &t).unwrap();
        assert_eq!(load(&p).unwrap()["WP_SPEED"], 2.0);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "left behind: {names:?}");
    }

    #[test]
    fn a_crash_before_rename_keeps_the_old_file_intact() {
        // Simulate the crash: a torn temp file exists next to the real one.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("params.parm");
        save(&p, &table()).unwrap();
        std::fs::write(dir.path().join(".params.parm.tmp-999"), "IDA_KD1 0.").unwrap();
        assert_eq!(load(&p).unwrap(), table());
    }

    #[test]
    fn missing_file_is_an_empty_table() {
        let dir = tempfile::tempdir().unwrap();
        assert!(load(&dir.path().join("none")).unwrap().is_empty());
    }

    #[test]
    fn bad_line_names_its_number() {
        let e = parse("A 1\nB\n", Path::new("f")).unwrap_err();
        assert!(matches!(e, ParamFileError::Syntax { line: 2, .. }), "{e}");
        let e = parse("A nan\n", Path::new("f")).unwrap_err();
        assert!(matches!(e, ParamFileError::Syntax { line: 1, .. }));
    }

    #[test]
    fn qgc_export_written_by_us_parses_back_bit_for_bit() {
        let text = format_qgc(&table(), 1, 1);
        assert!(text.starts_with("# Onboard parameters for Vehicle 1\n"));
        assert!(text.contains("1\t1\tIDA_KD1\t0.65\t9\n"), "{text}");
        let back = parse(&text, Path::new("f.params")).unwrap();
        assert_eq!(back.len(), 3);
        for (k, v) in table() {
            assert_eq!(back[&k].to_bits(), v.to_bits(), "{k}");
        }
    }

    #[test]
    fn qgc_lines_keep_their_numbers_and_a_four_column_line_is_refused() {
        let text = "# Onboard parameters for Vehicle 1\n#\n# Vehicle-Id Component-Id Name Value Type\n\
                    1\t1\tIDA_KD1\t0.700000000000000000\t9\n1\t1\tWP_SPEED\t1.5\t9\n";
        let l = parse_lines(text, Path::new("f")).unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!(
            (l[0].line, l[0].name.as_str(), l[0].value),
            (4, "IDA_KD1", 0.7)
        );
        assert_eq!(
            (l[1].line, l[1].name.as_str(), l[1].value),
            (5, "WP_SPEED", 1.5)
        );
        let e = parse_lines("1\t1\tIDA_KD1\t0.7\n", Path::new("f")).unwrap_err();
        assert!(matches!(e, ParamFileError::Syntax { line: 1, .. }), "{e}");
    }

    #[test]
    fn mavproxy_and_ardupilot_forms_parse() {
        let t = parse("# c\nA 1.5\nB,2\n  C\t3 # note\n", Path::new("f")).unwrap();
        assert_eq!(t["A"], 1.5);
        assert_eq!(t["B"], 2.0);
        assert_eq!(t["C"], 3.0);
    }
}
