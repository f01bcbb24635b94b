//! A geometric path traversed with a jerk-continuous speed profile.
//!
//! The path is a chain of straights and clothoids (curvature linear in arc
//! length), so curvature is continuous and, at constant speed, so is the
//! acceleration. The speed profile along arc length is a chain of cruise
//! phases and speed ramps; each ramp follows the quintic smoothstep
//! v(tau) = v_a + (v_b - v_a) (10 tau^3 - 15 tau^4 + 6 tau^5), whose
//! acceleration peaks at 15/8 |v_b - v_a| / T in mid-ramp and whose
//! acceleration and jerk are zero at both ends: speed, acceleration and
//! jerk are continuous along the whole profile. A ramp with peak
//! acceleration `a` takes T = 15 |dv| / (8 a) and covers
//! 15 |v_b^2 - v_a^2| / (16 a) metres (15/8 of a constant-acceleration ramp).
//!
//! With heading theta(s), tangent T = [cos theta, sin theta] (north, east),
//! normal N = [-sin theta, cos theta] (starboard), curvature kappa (positive
//! turning to starboard) and s(t) with v, a, j its derivatives:
//!
//! ```text
//! pd_dot   = v T
//! pd_ddot  = a T + kappa v^2 N
//! pd_dddot = (j - kappa^2 v^3) T + (3 kappa v a + kappa_s v^3) N
//! ```

use nalgebra::Vector2;

use super::{RefSample, Reference};

/// Ramp duration for a speed change `dv` (m/s) at peak acceleration `accel`
/// (m/s^2), s.
pub fn ramp_duration_s(dv_m_s: f64, accel_m_s2: f64) -> f64 {
    15.0 * dv_m_s.abs() / (8.0 * accel_m_s2)
}

/// Distance covered by a ramp from `v_a` to `v_b` (m/s) at peak acceleration
/// `accel` (m/s^2), m.
pub fn ramp_distance_m(v_a: f64, v_b: f64, accel_m_s2: f64) -> f64 {
    15.0 * (v_b * v_b - v_a * v_a).abs() / (16.0 * accel_m_s2)
}

/// Highest speed reachable from `v_a` within `distance_m` at `accel`, m/s
/// (inverse of [`ramp_distance_m`]).
pub fn reachable_speed_m_s(v_a: f64, distance_m: f64, accel_m_s2: f64) -> f64 {
    (v_a * v_a + 16.0 * accel_m_s2 * distance_m.max(0.0) / 15.0).sqrt()
}

/// One phase of the speed profile: a ramp from `v_a` to `v_b` (smoothstep)
/// or, when they are equal, a cruise.
#[derive(Clone, Debug, PartialEq)]
struct Phase {
    t0: f64,
    dur: f64,
    s0: f64,
    v_a: f64,
    v_b: f64,
}

/// Arc length s(t) and its derivatives; 0 before t = 0, at rest at the end
/// after the last phase.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SpeedProfile {
    phases: Vec<Phase>,
    t_end: f64,
    s_end: f64,
    v_now: f64,
}

impl SpeedProfile {
    /// An empty profile at rest at s = 0, t = 0.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a smoothstep ramp from the current speed to `v_b` (m/s, >= 0)
    /// with peak acceleration `accel_m_s2` (> 0).
    pub fn ramp_to(&mut self, v_b: f64, accel_m_s2: f64) {
        let dur = ramp_duration_s(v_b - self.v_now, accel_m_s2);
        if dur > 0.0 {
            self.push(dur, v_b);
        }
        self.v_now = v_b;
    }

    /// Appends a cruise of `length_m` at the current speed (ignored when the
    /// speed or the length is zero).
    pub fn cruise(&mut self, length_m: f64) {
        if length_m > 0.0 && self.v_now > 0.0 {
            self.push(length_m / self.v_now, self.v_now);
        }
    }

    fn push(&mut self, dur: f64, v_b: f64) {
        let ph = Phase {
            t0: self.t_end,
            dur,
            s0: self.s_end,
            v_a: self.v_now,
            v_b,
        };
        self.t_end += dur;
        self.s_end += dur * 0.5 * (ph.v_a + v_b);
        self.phases.push(ph);
    }

    /// Time at the end of the profile so far, s.
    pub fn end_time_s(&self) -> f64 {
        self.t_end
    }

    /// Arc length at the end of the profile so far, m.
    pub fn end_length_m(&self) -> f64 {
        self.s_end
    }

    /// Start times of all phases, s (where the jerk may change slope).
    pub fn breakpoints_s(&self) -> Vec<f64> {
        self.phases
            .iter()
            .map(|p| p.t0)
            .chain([self.t_end])
            .collect()
    }

    /// [s, v, a, j] at time `t_s`.
    pub fn eval(&self, t_s: f64) -> [f64; 4] {
        if t_s.is_nan() || t_s <= 0.0 || self.phases.is_empty() {
            return [0.0; 4];
        }
        if t_s >= self.t_end {
            return [self.s_end, 0.0, 0.0, 0.0];
        }
        let i = self
            .phases
            .partition_point(|p| p.t0 <= t_s)
            .saturating_sub(1);
        let p = &self.phases[i];
        let tau = ((t_s - p.t0) / p.dur).clamp(0.0, 1.0);
        let dv = p.v_b - p.v_a;
        let (t2, t3) = (tau * tau, tau * tau * tau);
        let h = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
        let h1 = 30.0 * t2 * (1.0 - tau) * (1.0 - tau);
        let h2 = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau);
        let big_h = t2 * t2 * (2.5 - 3.0 * tau + t2);
        [
            p.s0 + p.dur * (p.v_a * tau + dv * big_h),
            p.v_a + dv * h,
            dv * h1 / p.dur,
            dv * h2 / (p.dur * p.dur),
        ]
    }
}

/// 10-point Gauss-Legendre nodes and weights on [-1, 1].
const GL_X: [f64; 5] = [
    0.148_874_338_981_631_2,
    0.433_395_394_129_247_2,
    0.679_409_568_299_024_4,
    0.865_063_366_688_984_5,
    0.973_906_528_517_171_7,
];
const GL_W: [f64; 5] = [
    0.295_524_224_714_752_9,
    0.269_266_719_309_996_3,
    0.219_086_362_515_982,
    0.149_451_349_150_580_6,
    0.066_671_344_308_688_1,
];

/// ∫_0^len [cos, sin](theta0 + k0 x + k1 x^2 / 2) dx by 10-point
/// Gauss-Legendre: for heading changes below 1.6 rad per piece the error is
/// below 1e-12 of the length.
pub(crate) fn clothoid_offset(len: f64, theta0: f64, k0: f64, k1: f64) -> Vector2<f64> {
    let half = 0.5 * len;
    let mut acc = Vector2::zeros();
    for (x, w) in GL_X.iter().zip(GL_W) {
        for sx in [half * (1.0 - x), half * (1.0 + x)] {
            let th = theta0 + k0 * sx + 0.5 * k1 * sx * sx;
            acc += w * Vector2::new(th.cos(), th.sin());
        }
    }
    acc * half
}

/// One piece of a path, starting at arc length `s0_m`.
#[derive(Clone, Debug, PartialEq)]
pub struct Piece {
    /// Arc length at the start of the piece, m.
    pub s0_m: f64,
    /// Length, m (> 0).
    pub len_m: f64,
    /// Start position [north, east], m.
    pub start_m: Vector2<f64>,
    /// Heading at the start, rad from north, clockwise.
    pub theta0_rad: f64,
    /// Curvature at the start, 1/m, positive turning to starboard.
    pub kappa0_1_m: f64,
    /// Rate of curvature along arc length, 1/m^2 (0 for straights and arcs).
    pub kappa_s_1_m2: f64,
}

impl Piece {
    /// A straight from `start_m` with heading `theta_rad`.
    pub fn straight(s0_m: f64, len_m: f64, start_m: Vector2<f64>, theta_rad: f64) -> Self {
        Self {
            s0_m,
            len_m,
            start_m,
            theta0_rad: theta_rad,
            kappa0_1_m: 0.0,
            kappa_s_1_m2: 0.0,
        }
    }

    /// Position at `sigma` metres into the piece.
    pub fn position(&self, sigma: f64) -> Vector2<f64> {
        if self.kappa0_1_m == 0.0 && self.kappa_s_1_m2 == 0.0 {
            let (s, c) = self.theta0_rad.sin_cos();
            self.start_m + sigma * Vector2::new(c, s)
        } else {
            self.start_m
                + clothoid_offset(sigma, self.theta0_rad, self.kappa0_1_m, self.kappa_s_1_m2)
        }
    }

    /// End position.
    pub fn end(&self) -> Vector2<f64> {
        self.position(self.len_m)
    }

    /// Heading at the end, rad.
    pub fn end_heading_rad(&self) -> f64 {
        self.theta0_rad
            + self.kappa0_1_m * self.len_m
            + 0.5 * self.kappa_s_1_m2 * self.len_m.powi(2)
    }
}

/// A chain of [`Piece`]s plus a speed profile over its arc length.
#[derive(Clone, Debug, PartialEq)]
pub struct PathReference {
    pieces: Vec<Piece>,
    start_m: Vector2<f64>,
    start_heading_rad: f64,
    length_m: f64,
    profile: SpeedProfile,
    waypoint_times_s: Vec<f64>,
}

impl PathReference {
    /// A path from `pieces` (contiguous, in order, non-empty lengths) and a
    /// profile whose total length matches; `waypoint_times_s` as reported by
    /// [`Reference::waypoint_times_s`]. An empty `pieces` is a reference at
    /// rest at `start_m`.
    pub fn new(
        start_m: Vector2<f64>,
        start_heading_rad: f64,
        pieces: Vec<Piece>,
        profile: SpeedProfile,
        waypoint_times_s: Vec<f64>,
    ) -> Self {
        let length_m = pieces.last().map_or(0.0, |p| p.s0_m + p.len_m);
        Self {
            pieces,
            start_m,
            start_heading_rad,
            length_m,
            profile,
            waypoint_times_s,
        }
    }

    /// A straight line from `from_m` to `to_m` (distinct) at cruise
    /// `speed_m_s`, starting and ending at rest with smoothstep ramps of peak
    /// acceleration `accel_m_s2`; if the line is too short to reach the cruise
    /// speed the peak speed is sqrt(8 a L / 15).
    pub fn line(from_m: Vector2<f64>, to_m: Vector2<f64>, speed_m_s: f64, accel_m_s2: f64) -> Self {
        let d = to_m - from_m;
        let len = d.norm();
        let theta = d.y.atan2(d.x);
        let v_peak = speed_m_s.min((8.0 * accel_m_s2 * len / 15.0).sqrt());
        let mut profile = SpeedProfile::new();
        profile.ramp_to(v_peak, accel_m_s2);
        profile.cruise(len - 2.0 * ramp_distance_m(0.0, v_peak, accel_m_s2));
        profile.ramp_to(0.0, accel_m_s2);
        let t_end = profile.end_time_s();
        Self::new(
            from_m,
            theta,
            vec![Piece::straight(0.0, len, from_m, theta)],
            profile,
            vec![0.0, t_end],
        )
    }

    /// Times where the jerk may jump (speed-profile phase starts and the
    /// times at which the path changes piece), s: for tests and plots.
    pub fn breakpoints_s(&self) -> Vec<f64> {
        let mut b = self.profile.breakpoints_s();
        // Piece boundaries in time: invert s(t) by bisection.
        for p in &self.pieces {
            let (mut lo, mut hi) = (0.0, self.profile.end_time_s());
            for _ in 0..100 {
                let mid = 0.5 * (lo + hi);
                if self.profile.eval(mid)[0] < p.s0_m {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            b.push(hi);
        }
        b.sort_by(f64::total_cmp);
        b
    }

    /// The pieces of the path.
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    /// Position, heading, curvature and curvature rate at arc length `s`.
    fn geometry(&self, s: f64) -> (Vector2<f64>, f64, f64, f64) {
        if self.pieces.is_empty() {
            return (self.start_m, self.start_heading_rad, 0.0, 0.0);
        }
        let s = s.clamp(0.0, self.length_m);
        let i = self
            .pieces
            .partition_point(|p| p.s0_m <= s)
            .saturating_sub(1);
        let p = &self.pieces[i];
        let sigma = (s - p.s0_m).clamp(0.0, p.len_m);
        let theta = p.theta0_rad + p.kappa0_1_m * sigma + 0.5 * p.kappa_s_1_m2 * sigma * sigma;
        (
            p.position(sigma),
            theta,
            p.kappa0_1_m + p.kappa_s_1_m2 * sigma,
            p.kappa_s_1_m2,
        )
    }
}

impl Reference for PathReference {
    fn sample(&self, t_s: f64) -> RefSample {
        let [s, v, a, j] = self.profile.eval(t_s);
        let (pos, theta, k, ks) = self.geometry(s);
        let (sn, cs) = theta.sin_cos();
        let tan = Vector2::new(cs, sn);
        let nor = Vector2::new(-sn, cs);
        RefSample {
            pos_m: pos,
            vel_m_s: v * tan,
            acc_m_s2: a * tan + k * v * v * nor,
            jerk_m_s3: (j - k * k * v * v * v) * tan + (3.0 * k * v * a + ks * v * v * v) * nor,
        }
    }

    fn duration_s(&self) -> Option<f64> {
        Some(self.profile.end_time_s())
    }

    fn path_length_m(&self) -> Option<f64> {
        Some(self.length_m)
    }

    fn waypoint_times_s(&self) -> &[f64] {
        &self.waypoint_times_s
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::test_util::check_derivatives;
    use super::super::{Limits, PeakDemand};
    use super::*;

    /// Times in (0, T) at least `gap` away from every breakpoint.
    pub(crate) fn smooth_times(r: &PathReference, n: usize, gap: f64) -> Vec<f64> {
        let b = r.breakpoints_s();
        let t_end = r.duration_s().unwrap();
        (1..n)
            .map(|k| t_end * (k as f64 + 0.123) / n as f64)
            .filter(|t| b.iter().all(|bt| (t - bt).abs() > gap))
            .collect()
    }

    #[test]
    fn line_derivatives_match_central_differences() {
        let r = PathReference::line(Vector2::new(1.0, 2.0), Vector2::new(31.0, -38.0), 1.5, 0.5);
        let ts = smooth_times(&r, 200, 1e-3);
        assert!(ts.len() > 150);
        check_derivatives(&r, &ts, 1e-4, 1e-6);
    }

    #[test]
    fn line_starts_and_ends_at_rest_and_respects_limits() {
        let (from, to) = (Vector2::new(0.0, 0.0), Vector2::new(30.0, 40.0));
        let r = PathReference::line(from, to, 2.0, 0.4);
        let t_end = r.duration_s().unwrap();
        // Ramps of 15 * 2 / (8 * 0.4) = 9.375 s, each 9.375 m; cruise 31.25 m.
        assert!(
            (t_end - (2.0 * 9.375 + 31.25 / 2.0)).abs() < 1e-9,
            "{t_end}"
        );
        let s0 = r.sample(0.0);
        assert!((s0.pos_m - from).norm() < 1e-12 && s0.vel_m_s.norm() == 0.0);
        let s1 = r.sample(t_end);
        assert!((s1.pos_m - to).norm() < 1e-9 && s1.vel_m_s.norm() == 0.0);
        assert!((r.sample(t_end + 100.0).pos_m - to).norm() < 1e-9);
        assert!((r.sample(-5.0).pos_m - from).norm() < 1e-12);
        let peak = PeakDemand::scan(&r, 0.0, t_end, 5000);
        assert!(peak.max_speed_m_s <= 2.0 + 1e-9, "{peak:?}");
        assert!(peak.max_accel_m_s2 <= 0.4 + 1e-9, "{peak:?}");
        assert!(
            peak.max_accel_m_s2 > 0.399,
            "the ramp uses the limit: {peak:?}"
        );
        let lim = Limits {
            max_speed_m_s: 2.0,
            max_accel_m_s2: 0.4 + 1e-9,
        };
        assert!(peak.check("line", &lim).is_ok());
        assert_eq!(r.path_length_m(), Some(50.0));
    }

    #[test]
    fn short_line_never_reaches_cruise_speed() {
        let r = PathReference::line(Vector2::zeros(), Vector2::new(1.0, 0.0), 5.0, 1.0);
        let t_end = r.duration_s().unwrap();
        let peak = PeakDemand::scan(&r, 0.0, t_end, 4000);
        let v_expect = (8.0 / 15.0f64).sqrt();
        assert!((peak.max_speed_m_s - v_expect).abs() < 1e-6, "{peak:?}");
        assert!((r.sample(t_end).pos_m.x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn clothoid_quadrature_matches_a_circular_arc() {
        // Constant curvature 0.1 1/m over 10 m: a quarter... 1 rad of a
        // radius-10 circle: offset 10 [sin 1, 1 - cos 1].
        let o = clothoid_offset(10.0, 0.0, 0.1, 0.0);
        let exact = 10.0 * Vector2::new(1f64.sin(), 1.0 - 1f64.cos());
        assert!((o - exact).norm() < 1e-12, "{o} vs {exact}");
    }
}
