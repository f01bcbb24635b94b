//! Past runs: each subdirectory of the runs directory is one run, its
//! regular files with a known extension (CSV, .tlog, SVG, JSON) are served.
//!
//! Path traversal is impossible by construction: an id or file name must be
//! a plain name (letters, digits, `.`, `_`, `-`, not starting with `.`), and
//! the file must be one the listing shows.

use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::error::ApiError;

/// Largest length of a run id or file name, characters.
pub const MAX_NAME_LEN: usize = 128;

/// A file of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunFileInfo {
    /// File name, e.g. `run.csv`, `session.tlog`, `trajectory.svg`.
    pub name: String,
    /// Size, bytes.
    pub size_bytes: u64,
    /// MIME type it is served with.
    pub content_type: String,
}

/// One run folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunInfo {
    /// Run id: the folder name.
    pub id: String,
    /// Last modification of the folder, seconds since the Unix epoch.
    pub modified_unix_s: Option<f64>,
    /// Servable files, sorted by name.
    pub files: Vec<RunFileInfo>,
}

/// MIME type for a servable file name, `None` for ones never served.
pub fn content_type_of(name: &str) -> Option<&'static str> {
    let ext = name.rsplit_once('.')?.1.to_ascii_lowercase();
    Some(match ext.as_str() {
        "csv" => "text/csv; charset=utf-8",
        "tlog" => "application/octet-stream",
        "svg" => "image/svg+xml",
        "json" => "application/json",
        "txt" | "log" => "text/plain; charset=utf-8",
        "toml" => "text/plain; charset=utf-8",
        _ => return None,
    })
}

/// Checks that `value` is a plain name: 1..=128 of `[A-Za-z0-9._-]`, not
/// starting with `.` (so neither `..` nor hidden files).
pub fn check_plain_name(field: &'static str, value: &str) -> Result<(), ApiError> {
    let ok = !value.is_empty()
        && value.len() <= MAX_NAME_LEN
        && !value.starts_with('.')
        && value
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(ApiError::BadPath {
            field,
            value: value.chars().take(MAX_NAME_LEN).collect(),
        })
    }
}

/// A directory of run folders.
#[derive(Clone, Debug)]
pub struct RunsDir {
    root: PathBuf,
}

impl RunsDir {
    /// Runs under `root` (need not exist yet: then there are no runs).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Every run, newest first (by modification time, then id).
    pub fn list(&self) -> Result<Vec<RunInfo>, ApiError> {
        let entries = match std::fs::read_dir(&self.root) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(ApiError::Internal(format!("reading runs directory: {e}"))),
        };
        let mut runs = Vec::new();
        for entry in entries.flatten() {
            let Ok(name) = entry.file_name().into_string() else {
                continue;
            };
            // symlink_metadata: a symlink is never followed out of the root.
            let Ok(meta) = entry.path().symlink_metadata() else {
                continue;
            };
            if !meta.is_dir() || check_plain_name("id", &name).is_err() {
                continue;
            }
            runs.push(RunInfo {
                files: list_files(&entry.path()),
                modified_unix_s: meta
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
                    .map(|d| d.as_secs_f64()),
                id: name,
            });
        }
        runs.sort_by(|a, b| {
            b.modified_unix_s
                .partial_cmp(&a.modified_unix_s)
                .unwrap_or(std::cmp::Ordering::Equal)
                .then_with(|| b.id.cmp(&a.id))
        });
        Ok(runs)
    }

    /// Path and MIME type of file `file` of run `id`, after checking both are
    /// plain names, the type is servable and the file is a regular file
    /// (not a symlink) inside the root.
    pub fn locate(&self, id: &str, file: &str) -> Result<(PathBuf, &'static str), ApiError> {
        check_plain_name("id", id)?;
        check_plain_name("file", file)?;
        let ctype = content_type_of(file)
            .ok_or_else(|| ApiError::NotFound(format!("run {id} has no servable file {file}")))?;
        let dir = self.root.join(id);
        match dir.symlink_metadata() {
            Ok(m) if m.is_dir() => {}
            _ => return Err(ApiError::NotFound(format!("no run {id}"))),
        }
        let path = dir.join(file);
        match path.symlink_metadata() {
            Ok(m) if m.is_file() => Ok((path, ctype)),
            _ => Err(ApiError::NotFound(format!("run {id} has no file {file}"))),
        }
    }
}

fn list_files(dir: &Path) -> Vec<RunFileInfo> {
    let mut files: Vec<RunFileInfo> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            check_plain_name("file", &name).ok()?;
            let ctype = content_type_of(&name)?;
            let meta = e.path().symlink_metadata().ok()?;
            meta.is_file().then(|| RunFileInfo {
                name,
                size_bytes: meta.len(),
                content_type: ctype.into(),
            })
        })
        .collect();
    files.sort_by(|a, b| a.name.cmp(&b.name));
    files
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> (tempfile::TempDir, RunsDir) {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("runs").join("2026-12-13T16-00-00");
        std::fs::create_dir_all(&run).unwrap();
        std::fs::write(run.join("run.csv"), "t,x\n0,1\n").unwrap();
        std::fs::write(run.join("session.tlog"), [0u8, 1, 2]).unwrap();
        std::fs::write(run.join("trajectory.svg"), "<svg/>").unwrap();
        std::fs::write(run.join("secret.key"), "nope").unwrap();
        std::fs::write(dir.path().join("outside.csv"), "secret").unwrap();
        let rd = RunsDir::new(dir.path().join("runs"));
        (dir, rd)
    }

    #[test]
    fn lists_only_servable_files() {
        let (_d, rd) = fixture();
        let runs = rd.list().unwrap();
        assert_eq!(runs.len(), 1);
        let names: Vec<_> = runs[0].files.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["run.csv", "session.tlog", "trajectory.svg"]);
    }

    #[test]
    fn missing_root_means_no_runs() {
        let rd = RunsDir::new("/nonexistent/usv-runs");
        assert!(rd.list().unwrap().is_empty());
    }

    #[test]
    fn traversal_names_are_refused() {
        let (_d, rd) = fixture();
        for (id, file) in [
            ("..", "outside.csv"),
            ("2026-12-13T16-00-00", "../../outside.csv"),
            ("2026-12-13T16-00-00/..", "run.csv"),
            ("2026-12-13T16-00-00", ".hidden.csv"),
            ("", "run.csv"),
            ("2026-12-13T16-00-00", "run.csv\0"),
        ] {
            let e = rd.locate(id, file).unwrap_err();
            assert!(
                matches!(e, ApiError::BadPath { .. }),
                "{id:?}/{file:?}: {e:?}"
            );
        }
    }

    #[test]
    fn symlink_out_of_the_root_is_not_served() {
        let (d, rd) = fixture();
        let run = d.path().join("runs").join("2026-12-13T16-00-00");
        std::os::unix::fs::symlink(d.path().join("outside.csv"), run.join("link.csv")).unwrap();
        let e = rd.locate("2026-12-13T16-00-00", "link.csv").unwrap_err();
        assert!(matches!(e, ApiError::NotFound(_)), "{e:?}");
        let runs = rd.list().unwrap();
        assert!(runs[0].files.iter().all(|f| f.name != "link.csv"));
    }

    #[test]
    fn unknown_extension_is_not_found() {
        let (_d, rd) = fixture();
        let e = rd.locate("2026-12-13T16-00-00", "secret.key").unwrap_err();
        assert!(matches!(e, ApiError::NotFound(_)));
        let (p, ct) = rd.locate("2026-12-13T16-00-00", "trajectory.svg").unwrap();
        assert!(p.ends_with("trajectory.svg"));
        assert_eq!(ct, "image/svg+xml");
    }
}
