//! Closed-form periodic references: the paper's bow (eq. 48), circle, Lissajous.
//!
//! Each gives position, velocity, acceleration and jerk analytically, defined
//! for every finite t (they are periodic, so "before 0" simply continues the
//! curve backwards).

use std::f64::consts::TAU;

use nalgebra::Vector2;

use super::{RefSample, Reference};

/// One sinusoidal axis x(t) = c + A sin(w t + phi) with its derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sine {
    center_m: f64,
    amplitude_m: f64,
    omega_rad_s: f64,
    phase_rad: f64,
}

impl Sine {
    /// [x, x', x'', x'''] at `t`.
    fn eval(&self, t: f64) -> [f64; 4] {
        let (s, c) = (self.omega_rad_s * t + self.phase_rad).sin_cos();
        let (a, w) = (self.amplitude_m, self.omega_rad_s);
        [
            self.center_m + a * s,
            a * w * c,
            -a * w * w * s,
            -a * w * w * w * c,
        ]
    }
}

fn two_axes(n: &Sine, e: &Sine, t: f64) -> RefSample {
    let (n, e) = (n.eval(t), e.eval(t));
    RefSample {
        pos_m: Vector2::new(n[0], e[0]),
        vel_m_s: Vector2::new(n[1], e[1]),
        acc_m_s2: Vector2::new(n[2], e[2]),
        jerk_m_s3: Vector2::new(n[3], e[3]),
    }
}

/// The paper's bow (eq. 48, generalised):
/// north = c_n + A sin(2 pi t / T), east = c_e - A sin(4 pi t / T).
/// The paper uses A = 5 m, T = 20 s, centre (0, 5) m; its speed then peaks at
/// 3.51 m/s (t = 0), above what the 60 kg boat can do.
#[derive(Clone, Debug, PartialEq)]
pub struct Bow {
    north: Sine,
    east: Sine,
    period_s: f64,
}

impl Bow {
    /// Bow of amplitude `amplitude_m` (m), period `period_s` (s, > 0) around
    /// `center_m` [north, east]. Inputs are validated by [`super::BowSpec`].
    pub fn new(amplitude_m: f64, period_s: f64, center_m: Vector2<f64>) -> Self {
        let w = TAU / period_s;
        Self {
            north: Sine {
                center_m: center_m.x,
                amplitude_m,
                omega_rad_s: w,
                phase_rad: 0.0,
            },
            east: Sine {
                center_m: center_m.y,
                amplitude_m: -amplitude_m,
                omega_rad_s: 2.0 * w,
                phase_rad: 0.0,
            },
            period_s,
        }
    }
}

impl Reference for Bow {
    fn sample(&self, t_s: f64) -> RefSample {
        two_axes(&self.north, &self.east, t_s)
    }
    fn duration_s(&self) -> Option<f64> {
        None
    }
    fn period_s(&self) -> Option<f64> {
        Some(self.period_s)
    }
}

/// A circle traversed at constant speed: the start point sits at bearing
/// `start_angle` from the centre (clockwise from north) and the bearing grows
/// (clockwise, seen from above with north up) or shrinks (counter-clockwise).
#[derive(Clone, Debug, PartialEq)]
pub struct Circle {
    center_m: Vector2<f64>,
    radius_m: f64,
    /// Signed bearing rate, rad/s: positive clockwise.
    omega_rad_s: f64,
    start_rad: f64,
}

impl Circle {
    /// Circle of `radius_m` (m) around `center_m`, one lap every `period_s`
    /// (s, > 0), clockwise when `clockwise`, starting at bearing
    /// `start_angle_rad` from the centre.
    pub fn new(
        center_m: Vector2<f64>,
        radius_m: f64,
        period_s: f64,
        clockwise: bool,
        start_angle_rad: f64,
    ) -> Self {
        let w = TAU / period_s;
        Self {
            center_m,
            radius_m,
            omega_rad_s: if clockwise { w } else { -w },
            start_rad: start_angle_rad,
        }
    }
}

impl Reference for Circle {
    fn sample(&self, t_s: f64) -> RefSample {
        let w = self.omega_rad_s;
        let (s, c) = (self.start_rad + w * t_s).sin_cos();
        let r = self.radius_m;
        // p = c + R [cos b, sin b] with b = b0 + w t.
        RefSample {
            pos_m: self.center_m + r * Vector2::new(c, s),
            vel_m_s: r * w * Vector2::new(-s, c),
            acc_m_s2: -r * w * w * Vector2::new(c, s),
            jerk_m_s3: r * w * w * w * Vector2::new(s, -c),
        }
    }
    fn duration_s(&self) -> Option<f64> {
        None
    }
    fn period_s(&self) -> Option<f64> {
        Some(TAU / self.omega_rad_s.abs())
    }
}

/// A Lissajous curve: north = c_n + A_n sin(2 pi t / T_n + phi_n),
/// east = c_e + A_e sin(2 pi t / T_e + phi_e). The bow is the special case
/// A_e = -A_n, T_e = T_n / 2, phases 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Lissajous {
    north: Sine,
    east: Sine,
    period_s: Option<f64>,
}

impl Lissajous {
    /// Lissajous curve from per-axis amplitude (m), period (s, > 0) and phase
    /// (rad), around `center_m`.
    pub fn new(
        center_m: Vector2<f64>,
        amplitude_m: Vector2<f64>,
        period_s: Vector2<f64>,
        phase_rad: Vector2<f64>,
    ) -> Self {
        Self {
            north: Sine {
                center_m: center_m.x,
                amplitude_m: amplitude_m.x,
                omega_rad_s: TAU / period_s.x,
                phase_rad: phase_rad.x,
            },
            east: Sine {
                center_m: center_m.y,
                amplitude_m: amplitude_m.y,
                omega_rad_s: TAU / period_s.y,
                phase_rad: phase_rad.y,
            },
            period_s: common_period(period_s.x, period_s.y),
        }
    }
}

/// Common period of two periods whose ratio is p/q with p, q <= 16 (to
/// 1e-9 relative), else `None` (the curve never closes exactly).
fn common_period(t1: f64, t2: f64) -> Option<f64> {
    for q in 1..=16u32 {
        let p = t2 / t1 * f64::from(q);
        let pr = p.round();
        if (1.0..=16.0).contains(&pr) && (p - pr).abs() < 1e-9 * p {
            // t2 / t1 = pr / q: the common period is q t2 = pr t1 (lowest
            // q found first, so it is the smallest common multiple).
            return Some(t1 * pr);
        }
    }
    None
}

impl Reference for Lissajous {
    fn sample(&self, t_s: f64) -> RefSample {
        two_axes(&self.north, &self.east, t_s)
    }
    fn duration_s(&self) -> Option<f64> {
        None
    }
    fn period_s(&self) -> Option<f64> {
        self.period_s
    }
    /// The common period, or ten of the longer axis period when the curve
    /// never closes (enough for a preview and for the peak scan to come
    /// within a few percent of the supremum).
    fn preview_span_s(&self) -> f64 {
        self.period_s.unwrap_or_else(|| {
            10.0 * TAU
                / self
                    .north
                    .omega_rad_s
                    .abs()
                    .min(self.east.omega_rad_s.abs())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::check_derivatives;
    use super::*;

    fn times() -> Vec<f64> {
        (0..40).map(|k| -7.3 + 1.37 * k as f64).collect()
    }

    #[test]
    fn bow_derivatives_match_central_differences() {
        let bow = Bow::new(5.0, 20.0, Vector2::new(0.0, 5.0));
        // Central difference error ~ h^2 |x'''| / 6: with h = 1e-4 and
        // |x'''| < 1e2 that is 2e-7; rounding adds 1e-16 / h = 1e-12.
        check_derivatives(&bow, &times(), 1e-4, 1e-6);
    }

    #[test]
    fn bow_matches_paper_eq_48() {
        // Paper eq. 48: x_d = 5 sin(0.1 pi t), y_d = -5 sin(0.2 pi t) + 5.
        let bow = Bow::new(5.0, 20.0, Vector2::new(0.0, 5.0));
        for t in [0.0, 1.3, 4.9, 17.0] {
            let p = bow.sample(t).pos_m;
            let x = 5.0 * (0.1 * std::f64::consts::PI * t).sin();
            let y = -5.0 * (0.2 * std::f64::consts::PI * t).sin() + 5.0;
            assert!((p.x - x).abs() < 1e-12 && (p.y - y).abs() < 1e-12);
        }
        // Speed at t = 0: sqrt((A w)^2 + (2 A w)^2) = 5 pi / 10 sqrt(5) = 3.512 m/s.
        let v0 = bow.sample(0.0).vel_m_s.norm();
        assert!((v0 - 0.5 * std::f64::consts::PI * 5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn circle_derivatives_match_central_differences() {
        for cw in [true, false] {
            let c = Circle::new(Vector2::new(3.0, -2.0), 10.0, 30.0, cw, 0.7);
            check_derivatives(&c, &times(), 1e-4, 1e-6);
        }
    }

    #[test]
    fn circle_keeps_radius_speed_and_direction() {
        let c = Circle::new(Vector2::new(0.0, 0.0), 10.0, 40.0, true, 0.0);
        let s = c.sample(0.0);
        // Starts due north of the centre; clockwise means heading east.
        assert!((s.pos_m - Vector2::new(10.0, 0.0)).norm() < 1e-12);
        assert!(s.vel_m_s.y > 0.0 && s.vel_m_s.x.abs() < 1e-12);
        let speed = TAU * 10.0 / 40.0;
        for t in times() {
            let s = c.sample(t);
            assert!((s.pos_m.norm() - 10.0).abs() < 1e-9);
            assert!((s.vel_m_s.norm() - speed).abs() < 1e-9);
            assert!((s.acc_m_s2.norm() - speed * speed / 10.0).abs() < 1e-9);
        }
        let ccw = Circle::new(Vector2::zeros(), 10.0, 40.0, false, 0.0);
        assert!(
            ccw.sample(0.0).vel_m_s.y < 0.0,
            "counter-clockwise heads west from north"
        );
    }

    #[test]
    fn lissajous_derivatives_match_central_differences() {
        let l = Lissajous::new(
            Vector2::new(1.0, 2.0),
            Vector2::new(4.0, 6.0),
            Vector2::new(30.0, 20.0),
            Vector2::new(0.3, 1.1),
        );
        check_derivatives(&l, &times(), 1e-4, 1e-6);
        assert!(
            (l.period_s().unwrap() - 60.0).abs() < 1e-9,
            "3:2 periods close after 60 s"
        );
    }

    #[test]
    fn lissajous_with_bow_parameters_is_the_bow() {
        let bow = Bow::new(5.0, 40.0, Vector2::new(0.0, 5.0));
        let l = Lissajous::new(
            Vector2::new(0.0, 5.0),
            Vector2::new(5.0, -5.0),
            Vector2::new(40.0, 20.0),
            Vector2::zeros(),
        );
        for t in times() {
            let (a, b) = (bow.sample(t), l.sample(t));
            assert!(
                (a.pos_m - b.pos_m).norm() < 1e-12 && (a.jerk_m_s3 - b.jerk_m_s3).norm() < 1e-12
            );
        }
        assert_eq!(l.period_s(), Some(40.0));
    }

    #[test]
    fn incommensurate_lissajous_has_no_period() {
        assert_eq!(common_period(10.0, 10.0 * 2f64.sqrt()), None);
        let l = Lissajous::new(
            Vector2::zeros(),
            Vector2::new(1.0, 1.0),
            Vector2::new(10.0, 10.0 * 2f64.sqrt()),
            Vector2::zeros(),
        );
        assert_eq!(l.period_s(), None);
        assert!((l.preview_span_s() - 100.0 * 2f64.sqrt()).abs() < 1e-9);
    }
}
