//! Sampled references: (t, north, east) rows through a C2 cubic spline.
//!
//! Choice: an interpolating cubic spline per axis (position, velocity and
//! acceleration continuous; jerk piecewise constant, jumping at the
//! samples), clamped at both ends with the slope of the parabola through the
//! first (last) three samples, so a log that starts or ends moving is not
//! forced to rest inside its first interval. A quintic (C4) spline would
//! make the jerk continuous too, at the cost of a block-pentadiagonal solve;
//! the jerk here is only used for the CG-offset feed-forward, where a
//! piecewise-constant value is adequate. Outside the sampled range the
//! reference holds the first (last) sample at rest: velocity steps to zero
//! there when the data end moving.
//!
//! Times are shifted so that the first sample is reference time 0.

use nalgebra::Vector2;

use super::spec::{MAX_SAMPLES, SampleRow};
use super::{GuidanceError, Limits, RefSample, Reference, check_range};

/// Largest |coordinate| of a sample, m.
const MAX_COORD_M: f64 = 100_000.0;
/// Largest time of a sample, s.
const MAX_T_S: f64 = 1e7;

/// One cubic piece p(u) = a + b u + c u^2 + d u^3, u = t - t_i in [0, h].
#[derive(Clone, Copy, Debug, PartialEq)]
struct Cubic {
    a: Vector2<f64>,
    b: Vector2<f64>,
    c: Vector2<f64>,
    d: Vector2<f64>,
}

impl Cubic {
    fn eval(&self, u: f64) -> RefSample {
        RefSample {
            pos_m: self.a + u * (self.b + u * (self.c + u * self.d)),
            vel_m_s: self.b + u * (2.0 * self.c + 3.0 * u * self.d),
            acc_m_s2: 2.0 * self.c + 6.0 * u * self.d,
            jerk_m_s3: 6.0 * self.d,
        }
    }
}

/// A reference through samples (see the module docs for the interpolation).
#[derive(Clone, Debug, PartialEq)]
pub struct SampledReference {
    /// Knot times shifted to start at 0, s.
    t: Vec<f64>,
    /// Positions at the knots, m.
    p: Vec<Vector2<f64>>,
    /// One cubic per interval (empty for a single sample).
    pieces: Vec<Cubic>,
}

impl SampledReference {
    /// Validates `rows` (1..=100000 rows, finite values, |north|, |east| <=
    /// 100 km, strictly increasing t) and fits the spline. Errors name the
    /// first offending row and field.
    pub fn from_rows(rows: &[SampleRow]) -> Result<Self, GuidanceError> {
        if rows.is_empty() {
            return Err(GuidanceError::TooFew {
                field: "samples".into(),
                count: 0,
                min: 1,
            });
        }
        if rows.len() > MAX_SAMPLES {
            return Err(GuidanceError::TooMany {
                field: "samples".into(),
                count: rows.len(),
                max: MAX_SAMPLES,
            });
        }
        for (i, r) in rows.iter().enumerate() {
            check_range(
                &format!("samples[{i}].t"),
                r.t,
                -MAX_T_S,
                MAX_T_S,
                "in [-1e7, 1e7] s",
            )?;
            let ex = "within 100 km of the origin";
            check_range(
                &format!("samples[{i}].north"),
                r.north,
                -MAX_COORD_M,
                MAX_COORD_M,
                ex,
            )?;
            check_range(
                &format!("samples[{i}].east"),
                r.east,
                -MAX_COORD_M,
                MAX_COORD_M,
                ex,
            )?;
            if i > 0 && r.t <= rows[i - 1].t {
                return Err(GuidanceError::TimeNotIncreasing {
                    index: i,
                    t_s: r.t,
                    prev_t_s: rows[i - 1].t,
                });
            }
        }
        let t0 = rows[0].t;
        let t: Vec<f64> = rows.iter().map(|r| r.t - t0).collect();
        let p: Vec<Vector2<f64>> = rows.iter().map(|r| Vector2::new(r.north, r.east)).collect();
        let pieces = fit_clamped(&t, &p);
        Ok(Self { t, p, pieces })
    }

    /// Checks every interval's peak speed and acceleration against `limits`;
    /// the error names the interval, e.g. `samples 4..5 (t 2.0..2.5 s)`.
    /// Acceleration is linear on an interval, so its peak is at an end;
    /// speed is checked at 17 points per interval.
    pub fn check_limits(&self, limits: &Limits) -> Result<(), GuidanceError> {
        for (i, c) in self.pieces.iter().enumerate() {
            let h = self.t[i + 1] - self.t[i];
            let at = || {
                format!(
                    "samples {i}..{} (t {}..{} s)",
                    i + 1,
                    self.t[i] + 0.0,
                    self.t[i + 1]
                )
            };
            let v_max = (0..=16)
                .map(|k| c.eval(h * k as f64 / 16.0).vel_m_s.norm())
                .fold(0.0, f64::max);
            if v_max > limits.max_speed_m_s {
                return Err(GuidanceError::SpeedAboveLimit {
                    at: at(),
                    speed_m_s: v_max,
                    limit_m_s: limits.max_speed_m_s,
                });
            }
            let a_max = c.eval(0.0).acc_m_s2.norm().max(c.eval(h).acc_m_s2.norm());
            if a_max > limits.max_accel_m_s2 {
                return Err(GuidanceError::AccelAboveLimit {
                    at: at(),
                    accel_m_s2: a_max,
                    limit_m_s2: limits.max_accel_m_s2,
                });
            }
        }
        Ok(())
    }

    /// Knot times (shifted to start at 0), s.
    pub fn knot_times_s(&self) -> &[f64] {
        &self.t
    }
}

/// Slope at the first knot of the parabola through knots 0, 1, 2 (or the
/// chord for two knots).
fn end_slope(t: [f64; 3], p: [Vector2<f64>; 3]) -> Vector2<f64> {
    let (h0, h1) = (t[1] - t[0], t[2] - t[1]);
    -(2.0 * h0 + h1) / (h0 * (h0 + h1)) * p[0] + (h0 + h1) / (h0 * h1) * p[1]
        - h0 / (h1 * (h0 + h1)) * p[2]
}

/// Clamped cubic spline through (t_i, p_i): solves the tridiagonal system for
/// the knot second derivatives M_i (Thomas algorithm; the matrix is strictly
/// diagonally dominant, so no pivoting is needed).
fn fit_clamped(t: &[f64], p: &[Vector2<f64>]) -> Vec<Cubic> {
    let n = t.len();
    if n < 2 {
        return Vec::new();
    }
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let dd: Vec<Vector2<f64>> = (0..n - 1).map(|i| (p[i + 1] - p[i]) / h[i]).collect();
    let (s0, s1) = if n == 2 {
        (dd[0], dd[0])
    } else {
        let s0 = end_slope([t[0], t[1], t[2]], [p[0], p[1], p[2]]);
        // Mirror the last three knots in time: the slope at the end is minus
        // the "start" slope of the reversed sequence.
        let m = n - 1;
        let s1 = -end_slope([-t[m], -t[m - 1], -t[m - 2]], [p[m], p[m - 1], p[m - 2]]);
        (s0, s1)
    };
    // Rows: sub[i] M_{i-1} + diag[i] M_i + sup[i] M_{i+1} = rhs[i].
    let mut sub = vec![0.0; n];
    let mut diag = vec![0.0; n];
    let mut sup = vec![0.0; n];
    let mut rhs = vec![Vector2::zeros(); n];
    diag[0] = 2.0 * h[0];
    sup[0] = h[0];
    rhs[0] = 6.0 * (dd[0] - s0);
    for i in 1..n - 1 {
        sub[i] = h[i - 1];
        diag[i] = 2.0 * (h[i - 1] + h[i]);
        sup[i] = h[i];
        rhs[i] = 6.0 * (dd[i] - dd[i - 1]);
    }
    sub[n - 1] = h[n - 2];
    diag[n - 1] = 2.0 * h[n - 2];
    rhs[n - 1] = 6.0 * (s1 - dd[n - 2]);
    for i in 1..n {
        let w = sub[i] / diag[i - 1];
        diag[i] -= w * sup[i - 1];
        let prev = rhs[i - 1];
        rhs[i] -= w * prev;
    }
    let mut m = vec![Vector2::zeros(); n];
    m[n - 1] = rhs[n - 1] / diag[n - 1];
    for i in (0..n - 1).rev() {
        m[i] = (rhs[i] - sup[i] * m[i + 1]) / diag[i];
    }
    (0..n - 1)
        .map(|i| Cubic {
            a: p[i],
            b: dd[i] - h[i] * (2.0 * m[i] + m[i + 1]) / 6.0,
            c: m[i] / 2.0,
            d: (m[i + 1] - m[i]) / (6.0 * h[i]),
        })
        .collect()
}

impl Reference for SampledReference {
    fn sample(&self, t_s: f64) -> RefSample {
        let last = self.t.len() - 1;
        if self.pieces.is_empty() || t_s.is_nan() || t_s <= 0.0 {
            return RefSample {
                pos_m: self.p[0],
                ..Default::default()
            };
        }
        if t_s >= self.t[last] {
            return RefSample {
                pos_m: self.p[last],
                ..Default::default()
            };
        }
        let i = self
            .t
            .partition_point(|&x| x <= t_s)
            .saturating_sub(1)
            .min(last - 1);
        self.pieces[i].eval(t_s - self.t[i])
    }

    fn duration_s(&self) -> Option<f64> {
        self.t.last().copied()
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::check_derivatives;
    use super::*;

    fn rows(f: impl Fn(f64) -> (f64, f64), ts: &[f64]) -> Vec<SampleRow> {
        ts.iter()
            .map(|&t| {
                let (n, e) = f(t);
                SampleRow {
                    t,
                    north: n,
                    east: e,
                }
            })
            .collect()
    }

    fn uneven_times() -> Vec<f64> {
        (0..60)
            .map(|k| 10.0 + 0.5 * k as f64 + 0.2 * (k as f64 * 1.7).sin())
            .collect()
    }

    fn wave(t: f64) -> (f64, f64) {
        (3.0 * (0.3 * t).sin(), 2.0 * (0.2 * t).cos() + 0.1 * t)
    }

    #[test]
    fn spline_passes_through_every_sample() {
        let ts = uneven_times();
        let r = SampledReference::from_rows(&rows(wave, &ts)).unwrap();
        for (k, &t) in ts.iter().enumerate() {
            let (n, e) = wave(t);
            let p = r.sample(t - ts[0]).pos_m;
            assert!((p - Vector2::new(n, e)).norm() < 1e-12, "sample {k}: {p}");
        }
    }

    #[test]
    fn spline_derivatives_match_central_differences_between_knots() {
        let ts = uneven_times();
        let r = SampledReference::from_rows(&rows(wave, &ts)).unwrap();
        let knots = r.knot_times_s().to_vec();
        // Midpoints of every interval: at least h/2 > 0.1 s from any knot.
        let mids: Vec<f64> = knots.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
        check_derivatives(&r, &mids, 1e-4, 1e-6);
    }

    #[test]
    fn spline_is_c2_across_knots() {
        let ts = uneven_times();
        let r = SampledReference::from_rows(&rows(wave, &ts)).unwrap();
        for &k in &r.knot_times_s()[1..ts.len() - 1] {
            let (a, b) = (r.sample(k - 1e-9), r.sample(k + 1e-9));
            assert!(
                (a.vel_m_s - b.vel_m_s).norm() < 1e-6,
                "velocity jump at {k}"
            );
            assert!(
                (a.acc_m_s2 - b.acc_m_s2).norm() < 1e-6,
                "acceleration jump at {k}"
            );
        }
    }

    #[test]
    fn spline_reproduces_a_smooth_signal_between_samples() {
        // Interpolation error of a cubic spline ~ (5/384) h^4 |f''''|:
        // h = 0.7, |f''''| <= 3 * 0.3^4 = 0.0243 -> 7.6e-5 m; the estimated
        // end slopes add an O(h^3) error near the ends.
        let ts: Vec<f64> = (0..50).map(|k| 0.7 * k as f64).collect();
        let r = SampledReference::from_rows(&rows(wave, &ts)).unwrap();
        for k in 0..490 {
            let t = 0.07 * k as f64 + 0.01;
            let (n, e) = wave(t);
            let err = (r.sample(t).pos_m - Vector2::new(n, e)).norm();
            assert!(err < 2e-3, "t = {t}: error {err}");
            if (3.0..31.0).contains(&t) {
                assert!(err < 2e-4, "interior t = {t}: error {err}");
            }
        }
    }

    #[test]
    fn two_samples_give_a_straight_constant_speed_segment() {
        let r = SampledReference::from_rows(&[
            SampleRow {
                t: 1.0,
                north: 0.0,
                east: 0.0,
            },
            SampleRow {
                t: 3.0,
                north: 2.0,
                east: 4.0,
            },
        ])
        .unwrap();
        let s = r.sample(0.5);
        assert!((s.vel_m_s - Vector2::new(1.0, 2.0)).norm() < 1e-12);
        assert!(s.acc_m_s2.norm() < 1e-12);
        assert_eq!(r.duration_s(), Some(2.0));
    }

    #[test]
    fn outside_the_range_holds_the_end_points_at_rest() {
        let ts = uneven_times();
        let r = SampledReference::from_rows(&rows(wave, &ts)).unwrap();
        let (n0, e0) = wave(ts[0]);
        let (n1, e1) = wave(*ts.last().unwrap());
        let before = r.sample(-3.0);
        let after = r.sample(1e6);
        assert_eq!(before.pos_m, Vector2::new(n0, e0));
        assert_eq!(after.pos_m, Vector2::new(n1, e1));
        assert_eq!(before.vel_m_s, Vector2::zeros());
        assert_eq!(after.acc_m_s2, Vector2::zeros());
    }

    #[test]
    fn single_sample_is_a_fixed_point() {
        let r = SampledReference::from_rows(&[SampleRow {
            t: 0.0,
            north: 1.0,
            east: 2.0,
        }])
        .unwrap();
        assert_eq!(r.sample(5.0).pos_m, Vector2::new(1.0, 2.0));
        assert_eq!(r.duration_s(), Some(0.0));
    }
}
