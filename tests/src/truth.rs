//! The plant's truth CSV from a run folder, and the cross-track error of a
//! flown mission computed from it.
//!
//! Columns are found by name, so the reader survives added columns: time
//! (`t_s`), true CG position north/east in metres about the home point
//! (`north_m`, `east_m`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};

use crate::geo::cross_track_m;

/// One truth sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthSample {
    /// Vehicle time, s.
    pub t_s: f64,
    /// True CG north of the local origin, m.
    pub north_m: f64,
    /// True CG east of the local origin, m.
    pub east_m: f64,
    /// True speed through the water hypot(u, v), m/s (`None` without u/v columns).
    pub speed_m_s: Option<f64>,
}

/// Finds the first file under `dir` (recursively) whose name ends in `suffix`.
pub fn find_file(dir: &Path, suffix: &str) -> Option<PathBuf> {
    let mut stack = vec![dir.to_path_buf()];
    let mut found = Vec::new();
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with(suffix))
            {
                found.push(p);
            }
        }
    }
    found.sort();
    found.into_iter().next()
}

fn column(headers: &csv::StringRecord, names: &[&str]) -> Option<usize> {
    headers
        .iter()
        .position(|h| names.iter().any(|n| h.trim().eq_ignore_ascii_case(n)))
}

/// Reads a truth CSV (header row, then one row per plant sample).
pub fn read_truth_csv(path: &Path) -> Result<Vec<TruthSample>> {
    let mut rdr =
        csv::Reader::from_path(path).with_context(|| format!("opening {}", path.display()))?;
    let headers = rdr.headers()?.clone();
    let t = column(&headers, &["t_s", "time_s", "t"])
        .ok_or_else(|| anyhow!("no time column in {headers:?}"))?;
    let n = column(&headers, &["north_m", "x_m", "x"])
        .ok_or_else(|| anyhow!("no north column in {headers:?}"))?;
    let e = column(&headers, &["east_m", "y_m", "y"])
        .ok_or_else(|| anyhow!("no east column in {headers:?}"))?;
    let u = column(&headers, &["u_m_s"]);
    let v = column(&headers, &["v_m_s"]);
    let mut out = Vec::new();
    for rec in rdr.records() {
        let rec = rec?;
        let get = |i: usize| rec.get(i).and_then(|s| s.trim().parse::<f64>().ok());
        if let (Some(t_s), Some(north_m), Some(east_m)) = (get(t), get(n), get(e)) {
            let speed_m_s = match (u.and_then(get), v.and_then(get)) {
                (Some(u), Some(v)) => Some(u.hypot(v)),
                _ => None,
            };
            out.push(TruthSample {
                t_s,
                north_m,
                east_m,
                speed_m_s,
            });
        }
    }
    Ok(out)
}

/// Cross-track error statistics of a flown path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrossTrack {
    /// Root mean square of the distance to the active leg, m.
    pub rms_m: f64,
    /// Largest distance to the active leg, m.
    pub max_m: f64,
    /// Samples used.
    pub samples: usize,
}

/// Cross-track error of `truth` along the legs `points[k] -> points[k+1]`;
/// leg k is active from `leg_start_s[k]` to `leg_start_s[k+1]` (the times
/// the previous waypoint was reached), and the last leg ends at `end_s`.
/// Distances are to the segment (not the infinite line), so a boat that
/// overshoots a corner is charged for it.
pub fn cross_track(
    truth: &[TruthSample],
    points: &[[f64; 2]],
    leg_start_s: &[f64],
    end_s: f64,
) -> Option<CrossTrack> {
    if points.len() < 2 || leg_start_s.len() + 1 != points.len() {
        return None;
    }
    let mut sum2 = 0.0;
    let mut max: f64 = 0.0;
    let mut samples = 0usize;
    for s in truth {
        if s.t_s < leg_start_s[0] || s.t_s > end_s {
            continue;
        }
        let k = leg_start_s.iter().rposition(|t0| s.t_s >= *t0).unwrap_or(0);
        let (d, _) = cross_track_m([s.north_m, s.east_m], points[k], points[k + 1]);
        sum2 += d * d;
        max = max.max(d);
        samples += 1;
    }
    (samples > 0).then(|| CrossTrack {
        rms_m: (sum2 / samples as f64).sqrt(),
        max_m: max,
        samples,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_track_of_a_path_offset_by_one_metre_is_one_metre() {
        // Two legs: north 10 m, then east 10 m; the boat runs 1 m to the side.
        let pts = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]];
        let mut truth = Vec::new();
        for i in 0..=10 {
            truth.push(TruthSample {
                t_s: i as f64,
                north_m: i as f64,
                east_m: 1.0,
                speed_m_s: None,
            });
        }
        for i in 0..=10 {
            truth.push(TruthSample {
                t_s: 11.0 + i as f64,
                north_m: 9.0,
                east_m: i as f64,
                speed_m_s: None,
            });
        }
        let ct = cross_track(&truth, &pts, &[0.0, 10.5], 21.0).expect("samples in range");
        assert!((ct.rms_m - 1.0).abs() < 1e-9, "rms {}", ct.rms_m);
        assert!((ct.max_m - 1.0).abs() < 1e-9);
        assert_eq!(ct.samples, 22);
    }
}
