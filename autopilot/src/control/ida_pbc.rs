//! The paper's energy-based (IDA-PBC) trajectory tracker, as corrected in
//! docs/paper-notes.md, "Control law (eqs. 33-38), corrected".
//!
//! A look-ahead point p_r = p + delta [cos psi, sin psi] is steered onto the
//! tracked point p_t(t) in two directions by surge force and yaw moment; the
//! sway velocity is left to its own damped zero dynamics (S22's middle entry
//! is 0). The closed loop is port-Hamiltonian (eq. 39) with desired energy
//! H_d = 1/2 p~^T M^-1 p~ + zeta^T Kd zeta (eq. 40), non-increasing without
//! saturation and disturbance.
//!
//! ## Kd1 = Kd2 is enforced
//! The kinematics give zeta_dot a term -S(r) zeta, which is energy-neutral
//! for V_d = zeta^T Kd zeta only when Kd1 = Kd2 (zeta^T Kd S(r) zeta =
//! (Kd2 - Kd1) r zeta1 zeta2, docs/paper-notes.md). The general coupling form (an extra
//! (Kd2/Kd1 - 1) r zeta2 in u_d, which makes S11 skew for any Kd) was tried:
//! it is right in continuous time but feeds r_dot, hence tau_r, into tau_u,
//! and from the paper's start ([2, -4], yaw moment 3e4 N m in the first
//! sample) it diverges at 50 Hz with Kd = (1.0, 1.3), where the law below
//! converges. So [`IdaPbcGains::validate`] refuses Kd1 != Kd2 and the law
//! is exactly docs/paper-notes.md's.
//!
//! ## CG compensation (docs/paper-notes.md, what the code adds)
//! With the look-ahead point on p_d, the CG sits delta behind the reference.
//! With `cg_comp` the tracked point is p_t = p_d + delta w(s) t_hat, t_hat =
//! pd_dot / |pd_dot|, s = |pd_dot|, so the look-ahead point leads the
//! reference by delta along the path and the CG (delta behind the look-ahead
//! point along the heading) lands on p_d when the heading follows the path.
//! w(s) is a C2 smootherstep from 0 at s <= v_min/2 to 1 at s >= v_min: no
//! shift (and no division) for a slow or stopped reference. Velocity and
//! acceleration of p_t are analytic (they need the reference's jerk).
//!
//! The heading does not follow the path tangent in a turn: the hull slips
//! (course - heading = beta, a sway velocity outward). With the tangent shift
//! alone the CG then misses the path by about 2 delta sin(beta/2) (0.14 m on
//! the paper's bow). With `cg_comp_sideslip` the shift is taken along the
//! heading a hull moving exactly on the reference would have, psi_t = chi -
//! beta, where beta follows the sway row of eq. 6 along the reference
//! ([`sideslip_rates`], integrated by the controller with Heun's method, so
//! the controller then has state and uses `dt_s`). Then the look-ahead point
//! on p_t and the CG on p_d are one consistent motion of the hull, and the
//! stable zero dynamics (docs/paper-notes.md) bring the boat onto it.
//!
//! ## Feasible heading for the shift (`cg_comp_yaw_frac`)
//! The heading chi - beta of a hull on the reference can ask more yaw moment
//! than the thrusters have: on the `bow` scenario in its 0.3 m/s current the
//! lobe ends need up to 180 N m and 2.1 rad/s from a 73.6 N m boat. Shifting
//! along that heading then drags the tracked point around faster than any
//! hull can turn, the yaw moment saturates, and the look-ahead error grows.
//! With `cg_comp_yaw_frac` = k > 0 the shift is taken along a heading psi_s
//! that follows chi - beta through a critically damped second-order filter
//! (bandwidth `cg_comp_heading_bw_rad_s`, with the raw heading's rate and
//! acceleration fed forward, so psi_s = chi - beta exactly wherever that is
//! feasible) whose acceleration is limited to what k times the largest yaw
//! moment gives a hull with yaw damping: |m33 psi_s_ddot + d33 psi_s_dot| <=
//! k tau_r,max. The tracked point stays C2 (its velocity and acceleration
//! come from the filter state), the law is unchanged, and where the
//! reference is infeasible the CG leaves p_d by the least turn it must.
//! The filter runs in sub-steps of w h <= 0.1 within a period, so that at
//! 5 Hz it has no sample-to-sample mode of its own
//! (`IdaPbcController::heading_interval`).
//!
//! ## Bounded potential (`zeta_sat_m`)
//! The quadratic potential zeta^T Kd zeta asks a desired speed and turn
//! rate that grow without bound with the look-ahead error: from 15 m behind,
//! r_d is tens of rad/s, the yaw moment saturates, yaw priority leaves
//! 53 N of surge and the boat never catches a 1 m/s reference (a relay at
//! full yaw). With L = `zeta_sat_m` > 0 the potential is
//! V = 2 Kd L^2 (sqrt(1 + |zeta|^2 / L^2) - 1) ([`bounded_gradient`]):
//! the same near the path, radial (the energy argument of eq. 41 holds
//! unchanged, H_d = kinetic + V), and its gradient is bounded by 2 Kd L,
//! so the law asks at most 2 Kd L m/s of catch-up speed and 2 Kd L / delta
//! rad/s of turn rate: it turns toward the point and runs at it.
//!
//! ## Pivot turn when far and facing away
//! With the point far behind the boat (|zeta| > [`PIVOT_ENTER_L`] L,
//! zeta_1 > 0) the bounded gradient points backwards: the law asks up to
//! 2 Kd L m/s astern and, the point lying near the boat's axis, almost no
//! turn (sigma_2 ~ 0 straight astern), so the boat backs towards it at the
//! reverse thrust limit before it turns round. There the gradient's
//! sideways part is set to its bound, sigma_2 = +-L (the turn rate it asks
//! anyway once the point is abeam, where the switch is continuous), and the
//! surge demand is held at u_d >= 0: the boat turns on the spot and then
//! runs forward, as a rover autopilot's pivot turn (ArduPilot's
//! WP_PIVOT_ANGLE). The turn is towards the side the point is on, and
//! changes side only once the point is [`PIVOT_SIDE_BAND_L`] L on the
//! other (sensor noise on a point dead astern cannot flip it). Turning
//! towards where the point will be (its body-frame velocity times
//! |zeta| / (2 Kd L)) was measured and is worse: it meets a circling
//! reference head-on. The pivot ends when the point is abeam or ahead
//! (zeta_1 <= 0) or within [`PIVOT_EXIT_L`] L. Near the path (every
//! tracking figure, the sampled-data check) it never acts. Circle from
//! 25 m facing away: 25.7 -> 24.8 s to within 0.5 m of p_d at 50 Hz
//! (docs/paper-notes.md, "Far starts on circle").

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use super::{ControlError, ControlInput, ControlOutput, Controller, ControllerKind};
use crate::guidance::RefSample;
use crate::model::VesselParams;
use crate::state::{rotation, skew, wrap_pi};

/// Tunable gains of the IDA-PBC tracker. JSON/TOML names are the field names.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdaPbcGains {
    /// Kd1, potential gain along the body x axis (eq. 30), 1/s. Range (0, 50].
    pub kd1: f64,
    /// Kd2, potential gain along the body y axis (eq. 30), 1/s. Range (0, 50];
    /// must equal `kd1` (module docs: the energy argument of eq. 40 needs it).
    pub kd2: f64,
    /// S22_11, surge damping injection (eq. 38), N s/m, < 0. Also bounded by
    /// the loop rate: 1 + s22_u Ts / m11 in (-1, 1) (see `crate::params`).
    pub s22_u: f64,
    /// S22_33, yaw damping injection (eq. 38), N m s, < 0. Loop-rate bound as for surge.
    pub s22_r: f64,
    /// delta, distance of the look-ahead point ahead of the CG, m. Range (0, 10].
    /// Positive: the sway zero dynamics are stable in forward motion (docs/paper-notes.md).
    pub delta_m: f64,
    /// Track p_d + delta t_hat so the CG, not the look-ahead point, lands on the path.
    pub cg_comp: bool,
    /// Reference speed above which the CG shift is complete, m/s (it fades
    /// smoothly to zero at half this speed). Range [0.01, 10].
    pub cg_comp_min_speed_m_s: f64,
    /// With `cg_comp`: take the shift along the reference motion's heading
    /// (tangent minus the modelled sideslip) instead of the tangent.
    pub cg_comp_sideslip: bool,
    /// With `cg_comp`: fraction of the largest yaw moment the shift heading
    /// may ask (module docs, "Feasible heading"), [0, 1]; 0 turns the limit off.
    pub cg_comp_yaw_frac: f64,
    /// Bandwidth of the shift-heading filter, rad/s, [0.5, 50].
    pub cg_comp_heading_bw_rad_s: f64,
    /// L, the look-ahead error at which the potential's gradient bends
    /// (module docs, "Bounded potential"), m, [0, 100]; 0 keeps the
    /// paper's quadratic potential.
    pub zeta_sat_m: f64,
}

impl Default for IdaPbcGains {
    /// Gains for the default boat with thrust limits that pass the
    /// sampled-data check ([`super::stability`]) at every loop rate from 5 to
    /// 50 Hz up to 0.9 of the top speed: Kd 1.0, S22 diag(-500, 0, -25),
    /// delta 0.6 m, CG compensation with the sideslip model, the shift
    /// heading limited to 0.8 of the largest yaw moment (bandwidth 4 rad/s),
    /// and the bounded potential at L = 2 m. Chosen on a grid scored on `bow`
    /// and `circle` at 50 and 5 Hz with 0.1 and 0.35 s thruster lag (the
    /// grid and the figures are in the `bow` scenario file and
    /// docs/paper-notes.md, "Sampled-data stability").
    fn default() -> Self {
        Self {
            kd1: 1.0,
            kd2: 1.0,
            s22_u: -500.0,
            s22_r: -25.0,
            delta_m: 0.6,
            cg_comp: true,
            cg_comp_min_speed_m_s: 0.2,
            cg_comp_sideslip: true,
            cg_comp_yaw_frac: 0.8,
            cg_comp_heading_bw_rad_s: 4.0,
            zeta_sat_m: 2.0,
        }
    }
}

impl IdaPbcGains {
    /// The paper's simulation gains (sec. 5.1): Kd = diag(0.65, 0.65),
    /// S22 = diag(-500, 0, -1700), no CG compensation. The paper does not
    /// give delta; 0.5 m is a third of the 1.5 m hull, the value of docs/paper-notes.md's
    /// numerical check (look-ahead RMS 1.5e-3 m at 50 Hz, reproduced by the
    /// tests here), and any delta > 0 keeps the sway zero dynamics stable in
    /// forward motion (docs/paper-notes.md). The shift-heading limit is off (the paper's
    /// thrusters are ideal).
    pub fn paper() -> Self {
        Self {
            kd1: 0.65,
            kd2: 0.65,
            s22_u: -500.0,
            s22_r: -1700.0,
            delta_m: 0.5,
            cg_comp: false,
            // Ideal thrusters: no yaw-moment budget to respect.
            cg_comp_yaw_frac: 0.0,
            // The paper's quadratic potential.
            zeta_sat_m: 0.0,
            ..Self::default()
        }
    }

    /// Range checks against the parameter table, and Kd1 = Kd2; the loop-rate
    /// check is in [`crate::params::Params::validate`].
    pub fn validate(&self) -> Result<(), ControlError> {
        let p = crate::params::Params {
            ida_pbc: *self,
            ..crate::params::Params::default()
        };
        crate::params::check_section(&p, "ida_pbc.")?;
        if self.kd2 != self.kd1 {
            return Err(ControlError::BadGain {
                gain: "kd2",
                value: self.kd2,
                reason: "must equal kd1: H_d of eq. 40 is non-increasing only for Kd1 = Kd2 (docs/paper-notes.md)",
            });
        }
        Ok(())
    }
}

/// Every intermediate of one IDA-PBC step, for logging and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct IdaPbcTerms {
    /// Tracked point p_t (p_d, or p_d shifted by the CG compensation), N-E, m.
    pub tracked_pos_m: Vector2<f64>,
    /// Look-ahead point p_r = p + delta [cos psi, sin psi], N-E, m.
    pub lookahead_pos_m: Vector2<f64>,
    /// zeta = R^T (p_r - p_t), body frame, m.
    pub zeta_m: Vector2<f64>,
    /// zeta_dot, m/s.
    pub zeta_dot_m_s: Vector2<f64>,
    /// Side of the pivot turn under way (+1 starboard, -1 port; module
    /// docs, "Pivot turn when far and facing away"), `None` without one.
    pub pivot_side: Option<f64>,
    /// Desired surge u_d (eq. 34), m/s.
    pub u_d_m_s: f64,
    /// Desired yaw rate r_d (eq. 34), rad/s.
    pub r_d_rad_s: f64,
    /// Analytic u_d_dot, m/s^2.
    pub u_d_dot_m_s2: f64,
    /// Analytic r_d_dot, rad/s^2.
    pub r_d_dot_rad_s2: f64,
    /// Surge force tau_u (eq. 38), N.
    pub tau_u_n: f64,
    /// Yaw moment tau_r (eq. 38), N m.
    pub tau_r_n_m: f64,
    /// Kinetic part 1/2 p~^T M^-1 p~ of H_d, J.
    pub hd_kinetic_j: f64,
    /// Potential part zeta^T Kd zeta of H_d, J.
    pub hd_potential_j: f64,
}

/// The IDA-PBC tracker (eqs. 33-40, corrected). The law itself is a static
/// function of the input; the only state is the reference-motion sideslip of
/// the CG compensation (integrated over `dt_s`, in (0, 0.5] s; other values
/// hold it). `reset` clears it and the logged terms.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IdaPbcController {
    gains: IdaPbcGains,
    model: VesselParams,
    slip: Option<SideslipState>,
    #[serde(default)]
    head: Option<ShiftHeading>,
    /// Heading the CG shift rests along when the reference stops: the
    /// shift heading last used under way, or the boat's heading at the
    /// first tick (CG compensation only).
    #[serde(default)]
    rest_heading_rad: Option<f64>,
    #[serde(skip)]
    last: Option<IdaPbcTerms>,
}

/// The pivot turn after this tick, given the one before and the look-ahead
/// error `zeta` (module docs, "Pivot turn when far and facing away"): the
/// turn side, +1 starboard / -1 port, or `None`. Off without the bounded
/// potential (`l_m` = `zeta_sat_m` = 0).
fn pivot_after(before: Option<f64>, zeta: &Vector2<f64>, l_m: f64) -> Option<f64> {
    let dist = zeta.norm();
    // The side the point is on (starboard: -zeta_2 > 0), if beyond `band`.
    let side_of = |band: f64| -> Option<f64> {
        if -zeta.y > band {
            Some(1.0)
        } else if -zeta.y < -band {
            Some(-1.0)
        } else {
            None
        }
    };
    match before {
        _ if l_m <= 0.0 || zeta.x <= 0.0 => None,
        Some(side) if dist > PIVOT_EXIT_L * l_m => {
            Some(side_of(PIVOT_SIDE_BAND_L * l_m).unwrap_or(side))
        }
        None if dist > PIVOT_ENTER_L * l_m => Some(side_of(0.0).unwrap_or(1.0)),
        _ => None,
    }
}

/// A pivot turn starts when the look-ahead error exceeds this many `zeta_sat_m`
/// with the point behind the boat.
pub const PIVOT_ENTER_L: f64 = 4.0;
/// A pivot turn ends within this many `zeta_sat_m` (or with the point abeam or ahead).
pub const PIVOT_EXIT_L: f64 = 3.0;
/// A pivot turn changes side only when the point is this many `zeta_sat_m`
/// on the other side of the boat's axis (sensor noise on a point dead astern
/// does not flip it; a reference that moves across does).
pub const PIVOT_SIDE_BAND_L: f64 = 0.5;

impl IdaPbcController {
    /// New tracker; refuses gains outside their ranges (error names the gain).
    pub fn new(gains: IdaPbcGains, model: VesselParams) -> Result<Self, ControlError> {
        gains.validate()?;
        Ok(Self {
            gains,
            model,
            slip: None,
            head: None,
            rest_heading_rad: None,
            last: None,
        })
    }

    /// Gains in use.
    pub fn gains(&self) -> &IdaPbcGains {
        &self.gains
    }

    /// Replaces the gains after validating them (the old ones stay on error).
    pub fn set_gains(&mut self, gains: IdaPbcGains) -> Result<(), ControlError> {
        gains.validate()?;
        self.gains = gains;
        Ok(())
    }

    /// Terms of the last successful step.
    pub fn last_terms(&self) -> Option<IdaPbcTerms> {
        self.last
    }

    /// Sideslip state of the CG compensation (`None` when off or slow).
    pub fn sideslip(&self) -> Option<SideslipState> {
        self.slip
    }

    /// State of the feasible shift heading (`None` when off or slow).
    pub fn shift_heading(&self) -> Option<ShiftHeading> {
        self.head
    }

    /// The heading chi - beta of a hull on the reference, with rate and
    /// acceleration; `None` when the shift is off or the reference slow.
    fn raw_heading(&self, reference: &RefSample, tau2_n: f64) -> Option<(f64, f64, f64)> {
        let vmin = 0.5 * self.gains.cg_comp_min_speed_m_s;
        let beta = self
            .slip
            .and_then(|st| {
                sideslip_rates(&self.model, reference, st.beta_rad, tau2_n, vmin)
                    .map(|(b_dot, b_ddot)| (st.beta_rad, b_dot, b_ddot))
            })
            .unwrap_or((0.0, 0.0, 0.0));
        let (chi, chi_dot, chi_ddot) = course(reference, vmin)?;
        Some((chi - beta.0, chi_dot - beta.1, chi_ddot - beta.2))
    }

    /// Acceleration of the shift-heading filter toward `raw`, limited by the
    /// yaw-moment budget (module docs, "Feasible heading").
    fn heading_accel(&self, h: &ShiftHeading, raw: (f64, f64, f64)) -> f64 {
        let g = &self.gains;
        let m = &self.model;
        let w = g.cg_comp_heading_bw_rad_s;
        let a = raw.2 + 2.0 * w * (raw.1 - h.rate_rad_s) + w * w * wrap_pi(raw.0 - h.psi_rad);
        let budget = g.cg_comp_yaw_frac * m.max_yaw_moment_n_m();
        let damp = m.d33_n_m_s * h.rate_rad_s + m.d33q_n_m_s2 * h.rate_rad_s.abs() * h.rate_rad_s;
        a.clamp(
            (-budget - damp) / m.m33_kg_m2,
            (budget - damp) / m.m33_kg_m2,
        )
    }

    /// The shift heading one interval `dt_s` on. Within it the filter is
    /// driven by the raw heading it last saw, extrapolated with its rate and
    /// acceleration, in steps of at most w h = [`HEADING_STEP_WT`]: one step
    /// of 0.2 s at 4 rad/s (w Ts = 0.8, 5 Hz) gives the discrete filter a
    /// mode at -0.49, a sample-to-sample oscillation the continuous filter
    /// does not have, and with the sway estimate in the raw heading it locked
    /// a light, heavily damped hull into a full-moment relay (5.6 m on
    /// `circle`). The first step uses the acceleration set last tick, so with
    /// one step (w Ts <= 0.1: 4 rad/s at 50 Hz) nothing changes.
    fn heading_interval(&self, mut h: ShiftHeading, dt_s: f64) -> ShiftHeading {
        let w = self.gains.cg_comp_heading_bw_rad_s;
        let n = (dt_s * w / HEADING_STEP_WT).ceil().clamp(1.0, 64.0);
        let step = dt_s / n;
        let (psi0, rate0, accel0) = h.raw;
        for j in 0..n as usize {
            if j > 0 {
                let t = j as f64 * step;
                let raw = (
                    psi0 + t * rate0 + 0.5 * t * t * accel0,
                    rate0 + t * accel0,
                    accel0,
                );
                h.accel_rad_s2 = self.heading_accel(&h, raw);
            }
            h.psi_rad =
                wrap_pi(h.psi_rad + step * h.rate_rad_s + 0.5 * step * step * h.accel_rad_s2);
            h.rate_rad_s += step * h.accel_rad_s2;
        }
        h.accel_rad_s2 = 0.0;
        h
    }

    /// Advances the feasible shift heading over `dt_s`
    /// ([`Self::heading_interval`]), then sets its acceleration toward the
    /// new raw heading; started on the raw heading.
    fn advance_heading(&mut self, input: &ControlInput, dt_s: f64) {
        let g = &self.gains;
        if !(g.cg_comp && g.cg_comp_yaw_frac > 0.0) || input.check().is_err() {
            self.head = None;
            return;
        }
        let Some(raw) = self.raw_heading(&input.reference, input.disturbance_n.y) else {
            self.head = None;
            return;
        };
        let mut h = match self.head {
            Some(h) if dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.5 => {
                self.heading_interval(h, dt_s)
            }
            Some(h) => h,
            None => ShiftHeading {
                psi_rad: raw.0,
                rate_rad_s: raw.1,
                ..ShiftHeading::default()
            },
        };
        h.accel_rad_s2 = self.heading_accel(&h, raw);
        h.raw = raw;
        self.head = Some(h);
    }

    /// Advances the reference-motion sideslip to the current reference
    /// (Heun's method over `dt_s`); started at its quasi-steady value.
    fn advance_sideslip(&mut self, input: &ControlInput, dt_s: f64) {
        let g = &self.gains;
        if !(g.cg_comp && g.cg_comp_sideslip) || input.check().is_err() {
            self.slip = None;
            return;
        }
        let vmin = 0.5 * g.cg_comp_min_speed_m_s;
        let tau2 = input.disturbance_n.y;
        let rates = |b: f64| sideslip_rates(&self.model, &input.reference, b, tau2, vmin);
        let beta = match self.slip {
            Some(st) if dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.5 => {
                let pred =
                    (st.beta_rad + dt_s * st.beta_dot_rad_s).clamp(-BETA_MAX_RAD, BETA_MAX_RAD);
                match rates(pred) {
                    Some((f_pred, _)) => st.beta_rad + 0.5 * dt_s * (st.beta_dot_rad_s + f_pred),
                    None => {
                        self.slip = None;
                        return;
                    }
                }
            }
            Some(st) => st.beta_rad,
            None => {
                // Quasi-steady start (beta_dot = 0, linear damping).
                let r = &input.reference;
                let s = r.vel_m_s.norm();
                if s.is_nan() || s <= vmin {
                    return;
                }
                let chi_dot = (r.vel_m_s.x * r.acc_m_s2.y - r.vel_m_s.y * r.acc_m_s2.x) / (s * s);
                let u_dot = r.vel_m_s.dot(&r.acc_m_s2) / s;
                let m = &self.model;
                (-m.m11_kg * s * chi_dot + tau2).atan2(m.d22_n_s_m * s + m.m22_kg * u_dot)
            }
        }
        .clamp(-BETA_MAX_RAD, BETA_MAX_RAD);
        self.slip = rates(beta).map(|(b_dot, _)| SideslipState {
            beta_rad: beta,
            beta_dot_rad_s: b_dot,
        });
    }

    /// The point the look-ahead point tracks, with velocity and acceleration:
    /// p_d itself, or p_d + delta w(s) h(chi - beta) with CG compensation
    /// (beta = 0 without the sideslip part). `tau2_n` is the sway disturbance
    /// estimate the sideslip model uses.
    pub fn tracked_point(
        &self,
        reference: &RefSample,
        tau2_n: f64,
    ) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>) {
        if !self.gains.cg_comp {
            return (reference.pos_m, reference.vel_m_s, reference.acc_m_s2);
        }
        let heading = match (self.head, self.gains.cg_comp_yaw_frac > 0.0) {
            (Some(h), true) => Some((h.psi_rad, h.rate_rad_s, h.accel_rad_s2)),
            _ => self.raw_heading(reference, tau2_n),
        };
        let rest = self
            .rest_heading_rad
            .map_or(Vector2::zeros(), |p| Vector2::new(p.cos(), p.sin()));
        let (g, g_dot, g_ddot) = cg_shift_towards(
            reference,
            self.gains.delta_m,
            self.gains.cg_comp_min_speed_m_s,
            heading,
            rest,
        );
        (
            reference.pos_m + g,
            reference.vel_m_s + g_dot,
            reference.acc_m_s2 + g_ddot,
        )
    }

    /// Remembers the heading the CG shift rests along once the reference
    /// stops: the shift heading while the reference is at full speed, else
    /// (never under way yet) the boat's own heading.
    fn latch_rest_heading(&mut self, input: &ControlInput, dt_s: f64) {
        if !self.gains.cg_comp {
            return;
        }
        let moving = input.reference.vel_m_s.norm() >= self.gains.cg_comp_min_speed_m_s;
        let shift_heading = match (self.head, self.gains.cg_comp_yaw_frac > 0.0) {
            (Some(h), true) => Some(h.psi_rad),
            _ => self
                .raw_heading(&input.reference, input.disturbance_n.y)
                .map(|h| h.0),
        };
        let psi = input.state.psi_rad;
        match (moving, shift_heading, self.rest_heading_rad) {
            (true, Some(h), _) if h.is_finite() => self.rest_heading_rad = Some(h),
            _ if self.rest_heading_rad.is_none() && psi.is_finite() => {
                self.rest_heading_rad = Some(psi)
            }
            // Stopped: the rest direction follows the boat's own heading
            // slowly, so a boat that weathervanes in a current still has
            // its CG, not a point 2 delta away, on the end point.
            (false, _, Some(rest)) if psi.is_finite() && dt_s.is_finite() && dt_s > 0.0 => {
                let k = -(-dt_s / REST_FOLLOW_S).exp_m1();
                self.rest_heading_rad = Some(wrap_pi(rest + k * wrap_pi(psi - rest)));
            }
            _ => {}
        }
    }

    /// Resets, then primes the CG-compensation states on a straight
    /// reference north at `speed_m_s` with the boat on it (the
    /// linearisation of [`super::stability`]: those states follow the
    /// reference only).
    pub(crate) fn reset_for(&mut self, speed_m_s: f64) {
        self.reset();
        let input = ControlInput {
            state: crate::VesselState {
                u_m_s: speed_m_s,
                ..Default::default()
            },
            reference: RefSample {
                vel_m_s: Vector2::new(speed_m_s, 0.0),
                ..Default::default()
            },
            disturbance_n: nalgebra::Vector3::zeros(),
        };
        for _ in 0..3 {
            self.step(&input, 0.02);
        }
    }

    /// The control law; `None` on a non-finite input.
    pub fn compute(&self, input: &ControlInput) -> Option<IdaPbcTerms> {
        input.check().ok()?;
        let IdaPbcGains {
            kd1,
            kd2,
            s22_u,
            s22_r,
            delta_m: delta,
            ..
        } = self.gains;
        let m = &self.model;
        let s = &input.state;
        let nu = s.nu();
        let (u, v, r) = (nu.x, nu.y, nu.z);
        let tauhat = input.disturbance_n;

        let (pt, pt_dot, pt_ddot) = self.tracked_point(&input.reference, tauhat.y);
        let rt = rotation(s.psi_rad).transpose();
        let heading = Vector2::new(s.psi_rad.cos(), s.psi_rad.sin());
        // Look-ahead point and its body-frame error (sec. 4.2, Appendix A corrected).
        let pr = s.position() + delta * heading;
        let zeta = rt * (pr - pt);
        // w = R^T pt_dot and d/dt w = -S(r) w + R^T pt_ddot.
        let w = rt * pt_dot;
        let w_dot = -skew(r) * w + rt * pt_ddot;
        // zeta_dot = -S(r) zeta + [u, v + delta r] - R^T pt_dot (docs/paper-notes.md).
        let zeta_dot = -skew(r) * zeta + Vector2::new(u, v + delta * r) - w;
        // f = -C(nu) nu - D(nu) nu; sway row of eq. 6 (no sway thrust) gives v_dot.
        let f = m.drift_force(&nu);
        let v_dot = (f.y + tauhat.y) / m.m22_kg;

        // The potential's gradient / (2 Kd): zeta itself (eq. 40), or its
        // bounded form sigma (module docs, "Bounded potential"), with its rate.
        let (mut sigma, mut sigma_dot, potential_j) =
            bounded_gradient(&zeta, &zeta_dot, self.gains.zeta_sat_m, kd1);
        let before = self.last.and_then(|t| t.pivot_side);
        let pivot = pivot_after(before, &zeta, self.gains.zeta_sat_m);
        if let Some(side) = pivot {
            // Pivot turn (module docs): full turn to the latched side, no
            // astern demand (u_d = -2 Kd sigma_1 + w_1 >= 0).
            sigma.y = -side * self.gains.zeta_sat_m;
            sigma_dot.y = 0.0;
            let cap = w.x / (2.0 * kd1);
            if sigma.x > cap {
                sigma.x = cap;
                sigma_dot.x = w_dot.x / (2.0 * kd1);
            }
        }

        // Desired yaw rate (eq. 34) and its analytic derivative.
        let r_d = (-2.0 * kd2 * sigma.y - v + w.y) / delta;
        let r_d_dot = (-2.0 * kd2 * sigma_dot.y - v_dot + w_dot.y) / delta;
        // Yaw row of eq. 38: [C nu + D nu]_3 - tauhat_3 + m33 r_d_dot - 2 delta Kd2 zeta2 + S22_33 r~.
        let tau_r = -f.z - tauhat.z + m.m33_kg_m2 * r_d_dot - 2.0 * delta * kd2 * sigma.y
            + s22_r * (r - r_d);

        // Desired surge (eq. 34) and its analytic derivative.
        let u_d = -2.0 * kd1 * sigma.x + w.x;
        let u_d_dot = -2.0 * kd1 * sigma_dot.x + w_dot.x;
        // Surge row of eq. 38: [C nu + D nu]_1 - tauhat_1 + m11 u_d_dot - 2 Kd1 zeta1 + S22_11 u~.
        let tau_u = -f.x - tauhat.x + m.m11_kg * u_d_dot - 2.0 * kd1 * sigma.x + s22_u * (u - u_d);

        // Desired Hamiltonian (eq. 40); p~ = M [u - u_d, 0, r - r_d] (v_d = v).
        let hd_kinetic = 0.5 * (m.m11_kg * (u - u_d).powi(2) + m.m33_kg_m2 * (r - r_d).powi(2));
        let hd_potential = potential_j;
        let terms = IdaPbcTerms {
            tracked_pos_m: pt,
            lookahead_pos_m: pr,
            zeta_m: zeta,
            zeta_dot_m_s: zeta_dot,
            pivot_side: pivot,
            u_d_m_s: u_d,
            r_d_rad_s: r_d,
            u_d_dot_m_s2: u_d_dot,
            r_d_dot_rad_s2: r_d_dot,
            tau_u_n: tau_u,
            tau_r_n_m: tau_r,
            hd_kinetic_j: hd_kinetic,
            hd_potential_j: hd_potential,
        };
        [tau_u, tau_r, hd_kinetic]
            .iter()
            .all(|x| x.is_finite())
            .then_some(terms)
    }
}

impl Controller for IdaPbcController {
    fn step(&mut self, input: &ControlInput, dt_s: f64) -> ControlOutput {
        self.advance_sideslip(input, dt_s);
        self.advance_heading(input, dt_s);
        self.latch_rest_heading(input, dt_s);
        self.last = self.compute(input);
        match self.last {
            Some(t) => ControlOutput {
                tau_u_n: t.tau_u_n,
                tau_r_n_m: t.tau_r_n_m,
                tracking_error_m: t.zeta_m,
                hd_j: t.hd_kinetic_j + t.hd_potential_j,
            },
            None => ControlOutput::default(),
        }
    }

    fn reset(&mut self) {
        self.slip = None;
        self.head = None;
        self.rest_heading_rad = None;
        self.last = None;
    }

    fn kind(&self) -> ControllerKind {
        ControllerKind::IdaPbc
    }
}

/// The potential V(zeta) of H_d (eq. 40) through its gradient: returns
/// (sigma, sigma_dot, V) with grad V = 2 Kd sigma.
///
/// With `l_m` = L > 0, V = 2 Kd L^2 (sqrt(1 + |zeta|^2 / L^2) - 1), so
/// sigma = zeta / q, q = sqrt(1 + |zeta|^2 / L^2), |sigma| < L, and
/// sigma_dot = (zeta_dot - zeta (zeta . zeta_dot) / (L^2 + |zeta|^2)) / q.
/// V equals zeta^T Kd zeta to second order, is radial (so the -S(r) zeta
/// term stays energy-neutral for Kd1 = Kd2) and grows only linearly far
/// away. With L = 0: sigma = zeta, V = Kd |zeta|^2 (the paper).
pub fn bounded_gradient(
    zeta: &Vector2<f64>,
    zeta_dot: &Vector2<f64>,
    l_m: f64,
    kd: f64,
) -> (Vector2<f64>, Vector2<f64>, f64) {
    if l_m <= 0.0 {
        return (*zeta, *zeta_dot, kd * zeta.norm_squared());
    }
    let l2 = l_m * l_m;
    let z2 = zeta.norm_squared();
    let q = (1.0 + z2 / l2).sqrt();
    let sigma = zeta / q;
    let sigma_dot = (zeta_dot - zeta * (zeta.dot(zeta_dot) / (l2 + z2))) / q;
    (sigma, sigma_dot, 2.0 * kd * l2 * (q - 1.0))
}

/// Feasible heading the CG shift is taken along (module docs, "Feasible heading").
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShiftHeading {
    /// Heading psi_s, rad, in (-pi, pi].
    pub psi_rad: f64,
    /// psi_s_dot, rad/s.
    pub rate_rad_s: f64,
    /// psi_s_ddot commanded for the next interval, rad/s^2.
    pub accel_rad_s2: f64,
    /// The raw heading chi - beta (rad, rad/s, rad/s^2) that acceleration
    /// was set from; it drives the filter through the next interval.
    pub raw: (f64, f64, f64),
}

/// Largest w h of one step of the shift-heading filter (bandwidth w, step
/// h); see `IdaPbcController::heading_interval`.
pub const HEADING_STEP_WT: f64 = 0.1;

/// Sideslip of the reference motion, for the CG compensation (module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SideslipState {
    /// beta = course - heading of a hull moving exactly along the reference, rad.
    pub beta_rad: f64,
    /// d beta / dt at the last step, rad/s.
    pub beta_dot_rad_s: f64,
}

/// Time constant with which the rest direction of the CG shift follows the
/// boat's heading while the reference is stopped, s: slow against the yaw
/// loop (so the tracked point barely moves), fast against station keeping.
const REST_FOLLOW_S: f64 = 4.0;

/// Largest sideslip the reference model may take, rad (60 degrees).
const BETA_MAX_RAD: f64 = 1.047;

/// CG-compensation shift g = delta w(s) h(psi_t), h = [cos, sin], with
/// psi_t = chi - beta the heading of a hull moving along the reference
/// (chi = atan2(pd_dot) the course, beta its sideslip, rad, with first and
/// second derivatives `beta` = (beta, beta_dot, beta_ddot); zero gives the
/// plain tangent shift delta w(s) t_hat), and the first two time derivatives:
/// g_dot = delta (w' s_dot h + w psi_t_dot h_perp),
/// g_ddot = delta ((w'' s_dot^2 + w' s_ddot - w psi_t_dot^2) h + (2 w' s_dot psi_t_dot + w psi_t_ddot) h_perp),
/// with s = |pd_dot|, s_dot = v.a / s, s_ddot = (a.a + v.j - s_dot^2) / s,
/// chi_dot = (v x a) / s^2, chi_ddot = (v x j) / s^2 - 2 (v x a)(v.a) / s^4.
/// Zero (with zero derivatives) at or below half of `min_speed_m_s`.
pub fn cg_shift(
    reference: &RefSample,
    delta_m: f64,
    min_speed_m_s: f64,
    beta: (f64, f64, f64),
) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>) {
    match course(reference, 0.5 * min_speed_m_s) {
        Some((chi, chi_dot, chi_ddot)) => cg_shift_along(
            reference,
            delta_m,
            min_speed_m_s,
            (chi - beta.0, chi_dot - beta.1, chi_ddot - beta.2),
        ),
        None => (Vector2::zeros(), Vector2::zeros(), Vector2::zeros()),
    }
}

/// Course chi = atan2(pd_dot) of the reference with chi_dot = (v x a) / s^2
/// and chi_ddot = (v x j) / s^2 - 2 (v x a)(v.a) / s^4, rad, rad/s, rad/s^2;
/// `None` at or below `min_speed_m_s` (or a NaN speed).
pub fn course(reference: &RefSample, min_speed_m_s: f64) -> Option<(f64, f64, f64)> {
    let (v, a, j) = (reference.vel_m_s, reference.acc_m_s2, reference.jerk_m_s3);
    let s2 = v.norm_squared();
    if s2.is_nan() || s2.sqrt() <= min_speed_m_s {
        return None;
    }
    let cross = |p: &Vector2<f64>, q: &Vector2<f64>| p.x * q.y - p.y * q.x;
    Some((
        v.y.atan2(v.x),
        cross(&v, &a) / s2,
        cross(&v, &j) / s2 - 2.0 * cross(&v, &a) * v.dot(&a) / (s2 * s2),
    ))
}

/// As [`cg_shift`], along a given heading `heading` = (psi, psi_dot,
/// psi_ddot) (rad, rad/s, rad/s^2) instead of chi - beta.
pub fn cg_shift_along(
    reference: &RefSample,
    delta_m: f64,
    min_speed_m_s: f64,
    heading: (f64, f64, f64),
) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>) {
    cg_shift_towards(
        reference,
        delta_m,
        min_speed_m_s,
        Some(heading),
        Vector2::zeros(),
    )
}

/// As [`cg_shift_along`], but below the fade speed the shift goes to
/// delta `rest` (a unit vector, or zero) instead of to nothing:
/// g = delta (w h + (1 - w) rest). With `rest` the heading the boat last
/// had while under way, a reference that stops (end of a mission, station
/// keeping) leaves the CG on the point instead of delta behind it.
/// `heading` None (reference too slow to have a course) gives delta `rest`.
pub fn cg_shift_towards(
    reference: &RefSample,
    delta_m: f64,
    min_speed_m_s: f64,
    heading: Option<(f64, f64, f64)>,
    rest: Vector2<f64>,
) -> (Vector2<f64>, Vector2<f64>, Vector2<f64>) {
    let (v, a, j) = (reference.vel_m_s, reference.acc_m_s2, reference.jerk_m_s3);
    let s = v.norm();
    let (s_lo, s_hi) = (0.5 * min_speed_m_s, min_speed_m_s);
    let at_rest = (delta_m * rest, Vector2::zeros(), Vector2::zeros());
    // Also catches a NaN speed.
    let Some((psi, psi_dot, psi_ddot)) = heading else {
        return at_rest;
    };
    if s.is_nan() || s <= s_lo {
        return at_rest;
    }
    // Smootherstep w(x) = 6x^5 - 15x^4 + 10x^3 on x = (s - s_lo) / (s_hi - s_lo).
    let width = s_hi - s_lo;
    let (w, w1, w2) = if s >= s_hi {
        (1.0, 0.0, 0.0)
    } else {
        let x = (s - s_lo) / width;
        (
            x * x * x * (x * (6.0 * x - 15.0) + 10.0),
            30.0 * x * x * (1.0 - x) * (1.0 - x) / width,
            60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (width * width),
        )
    };
    let s_dot = v.dot(&a) / s;
    let s_ddot = (a.dot(&a) + v.dot(&j) - s_dot * s_dot) / s;
    let h = Vector2::new(psi.cos(), psi.sin());
    let hp = Vector2::new(-psi.sin(), psi.cos());
    let g = delta_m * (w * h + (1.0 - w) * rest);
    let g_dot = delta_m * (w1 * s_dot * (h - rest) + w * psi_dot * hp);
    let g_ddot = delta_m
        * ((w2 * s_dot * s_dot + w1 * s_ddot) * (h - rest) - w * psi_dot * psi_dot * h
            + (2.0 * w1 * s_dot * psi_dot + w * psi_ddot) * hp);
    (g, g_dot, g_ddot)
}

/// Sideslip dynamics of a hull moving exactly along the reference (sway row
/// of eq. 6 with u = U cos beta, v = U sin beta, r = chi_dot - beta_dot):
/// beta_dot = [-m11 U cos(b) chi_dot - D22(v) v + tau2 - m22 U_dot sin(b)] / ((m22 - m11) U cos(b)),
/// stable (d beta_dot / d beta ~ -d22 / (m22 - m11)) when m22 > m11.
/// Returns (beta_dot, beta_ddot) for the sideslip `b`, `tau2` the sway
/// disturbance estimate; `None` below `min_speed_m_s` or when m22 <= m11.
pub fn sideslip_rates(
    model: &VesselParams,
    reference: &RefSample,
    b: f64,
    tau2_n: f64,
    min_speed_m_s: f64,
) -> Option<(f64, f64)> {
    let (v, a, j) = (reference.vel_m_s, reference.acc_m_s2, reference.jerk_m_s3);
    let s = v.norm();
    let dm = model.m22_kg - model.m11_kg;
    if s.is_nan() || s <= min_speed_m_s || dm <= 0.0 {
        return None;
    }
    let cross = |p: &Vector2<f64>, q: &Vector2<f64>| p.x * q.y - p.y * q.x;
    let s2 = s * s;
    let u_dot = v.dot(&a) / s;
    let u_ddot = (a.dot(&a) + v.dot(&j) - u_dot * u_dot) / s;
    let chi_dot = cross(&v, &a) / s2;
    let chi_ddot = cross(&v, &j) / s2 - 2.0 * cross(&v, &a) * v.dot(&a) / (s2 * s2);
    let (sb, cb) = b.sin_cos();
    let (m11, m22) = (model.m11_kg, model.m22_kg);
    let sway = s * sb;
    let d22 = model.d22_n_s_m + model.d22q_n_s2_m2 * sway.abs();
    let d22_slope = model.d22_n_s_m + 2.0 * model.d22q_n_s2_m2 * sway.abs();
    let num = -m11 * s * cb * chi_dot - d22 * sway + tau2_n - m22 * u_dot * sb;
    let den = dm * s * cb;
    let b_dot = num / den;
    let sway_dot = u_dot * sb + s * cb * b_dot;
    let num_dot = -m11 * (u_dot * cb * chi_dot - s * sb * b_dot * chi_dot + s * cb * chi_ddot)
        - d22_slope * sway_dot
        - m22 * (u_ddot * sb + u_dot * cb * b_dot);
    let den_dot = dm * (u_dot * cb - s * sb * b_dot);
    let b_ddot = (num_dot * den - num * den_dot) / (den * den);
    (b_dot.is_finite() && b_ddot.is_finite()).then_some((b_dot, b_ddot))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::VesselState;
    use crate::allocation::{Allocator, ThrusterLag};
    use crate::control::test_plant::{Feed, Loop, Row, bow, half_bow_run, paper_disturbance, rms};
    use crate::guidance::RefSample;
    use crate::observer::DisturbanceObserver;
    use nalgebra::Vector3;

    fn paper_start() -> VesselState {
        VesselState {
            north_m: 2.0,
            east_m: -4.0,
            ..Default::default()
        }
    }

    /// The paper's scenario (sec. 5.1) on the RK4 nominal plant: ideal
    /// thrusters, exact state, eq. 49 disturbance, observer alpha = 500.
    fn paper_run(gains: IdaPbcGains, ctrl_hz: f64, duration_s: f64, with_dist: bool) -> Vec<Row> {
        let model = VesselParams::default();
        let mut ctrl = IdaPbcController::new(gains, model.clone()).unwrap();
        let zero = |_t: f64| Vector3::zeros();
        let dist: &dyn Fn(f64) -> Vector3<f64> = if with_dist { &paper_disturbance } else { &zero };
        let reference = |t: f64| bow(t, 1.0);
        let mut lp = Loop {
            feed: Feed::Interval,
            model: model.clone(),
            ctrl: &mut ctrl,
            observer: with_dist
                .then(|| DisturbanceObserver::new(Vector3::repeat(500.0), model.clone()).unwrap()),
            allocator: Allocator::ideal(&model),
            lag: ThrusterLag::ideal(),
            ctrl_dt_s: 1.0 / ctrl_hz,
            plant_dt_s: 1e-3,
            reference: &reference,
            disturbance: dist,
        };
        lp.run(paper_start(), duration_s)
    }

    /// Regression: a reference that stops (end of a mission) used to leave
    /// the CG delta behind the end point, because the CG shift faded to
    /// zero with the reference speed. It now rests along the last heading.
    #[test]
    fn cg_lands_on_the_end_point_of_a_reference_that_stops() {
        let model = VesselParams::default();
        let gains = IdaPbcGains::default();
        let mut ctrl = IdaPbcController::new(gains, model.clone()).unwrap();
        // 10 m north at 1 m/s with a smooth (quintic) start and stop, then rest.
        let reference = |t: f64| {
            let tau = (t / 12.0).clamp(0.0, 1.0);
            let (s, sd, sdd, sddd) = (
                tau.powi(3) * (10.0 - 15.0 * tau + 6.0 * tau * tau),
                30.0 * tau * tau * (1.0 - tau).powi(2) / 12.0,
                60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / 144.0,
                60.0 * (1.0 - 6.0 * tau + 6.0 * tau * tau) / 1728.0,
            );
            let inside = t > 0.0 && t < 12.0;
            RefSample {
                pos_m: Vector2::new(10.0 * s, 0.0),
                vel_m_s: Vector2::new(if inside { 10.0 * sd } else { 0.0 }, 0.0),
                acc_m_s2: Vector2::new(if inside { 10.0 * sdd } else { 0.0 }, 0.0),
                jerk_m_s3: Vector2::new(if inside { 10.0 * sddd } else { 0.0 }, 0.0),
            }
        };
        let zero = |_t: f64| Vector3::zeros();
        let mut lp = Loop {
            feed: Feed::Interval,
            model: model.clone(),
            ctrl: &mut ctrl,
            observer: None,
            allocator: Allocator::new(&model),
            lag: ThrusterLag::new(&model),
            ctrl_dt_s: 0.02,
            plant_dt_s: 1e-3,
            reference: &reference,
            disturbance: &zero,
        };
        let rows = lp.run(VesselState::default(), 40.0);
        let end = rows.last().unwrap();
        // A 1 cm bound: the hull is at rest on the point, not delta = 0.5 m short of it.
        assert!(
            end.cg_error_m() < 0.01,
            "CG {} m from the end point",
            end.cg_error_m()
        );
    }

    #[test]
    fn paper_case_50hz_lookahead_rms_below_5mm() {
        let g = IdaPbcGains::paper();
        let rows = paper_run(g, 50.0, 60.0, true);
        assert!(
            rows.iter().all(|r| !r.saturated),
            "ideal thrusters never saturate"
        );
        let e = rms(&rows, 20.0, |r| r.lookahead_error_m(g.delta_m));
        // Floor (docs/paper-notes.md, acceptance floors): 0.005 m; the study measured 1.5e-3 m at 50 Hz.
        assert!(e <= 0.005, "look-ahead RMS after 20 s at 50 Hz: {e} m");
        eprintln!("paper 50 Hz: look-ahead RMS {e:.3e} m");
    }

    #[test]
    fn paper_case_1khz_lookahead_rms_below_2e_4() {
        let g = IdaPbcGains::paper();
        let rows = paper_run(g, 1000.0, 40.0, true);
        let e = rms(&rows, 20.0, |r| r.lookahead_error_m(g.delta_m));
        // docs/paper-notes.md: 8e-5 m at 1 kHz; the sampling error scales with Ts, so
        // 20x smaller than the 50 Hz floor is the bound.
        assert!(e <= 2.5e-4, "look-ahead RMS after 20 s at 1 kHz: {e} m");
        eprintln!("paper 1 kHz: look-ahead RMS {e:.3e} m");
    }

    #[test]
    fn observer_error_small_in_paper_case() {
        let rows = paper_run(IdaPbcGains::paper(), 50.0, 40.0, true);
        let e = rms(&rows, 20.0, |r| (r.tauhat - r.tau_d).norm());
        // Acceptance floor (docs/paper-notes.md): rms_observer_error_n <= 1e-3 N.
        assert!(e <= 1e-3, "observer RMS error: {e} N");
        eprintln!("paper 50 Hz: observer RMS error {e:.3e} N");
    }

    /// Ideal run without disturbance or observer (the H_d and Kd claims).
    fn ideal_run(gains: IdaPbcGains, ctrl_hz: f64, duration_s: f64) -> Vec<Row> {
        paper_run(gains, ctrl_hz, duration_s, false)
    }

    /// Largest one-sample rise of H_d over rows with t >= from_s, J.
    fn max_hd_rise(rows: &[Row], from_s: f64) -> f64 {
        rows.windows(2)
            .filter(|w| w[0].t_s >= from_s)
            .map(|w| w[1].out.hd_j - w[0].out.hd_j)
            .fold(f64::MIN, f64::max)
    }

    #[test]
    fn hd_non_increasing_at_1khz_ideal() {
        let rows = ideal_run(IdaPbcGains::paper(), 1000.0, 30.0);
        let rise = max_hd_rise(&rows, 0.0);
        let h0 = rows[0].out.hd_j;
        eprintln!("1 kHz: H_d(0) = {h0:.3e} J, largest one-sample rise {rise:.3e} J");
        // eq. 41: dH_d/dt = -4 zeta^T Kd^2 zeta + nu~^T S22 nu~ <= 0 in continuous
        // time. Sampled and held, the loop settles on an O(Ts) residual
        // (look-ahead 8e-5 m) in which H_d (1e-7..6e-6 J) moves by O(Ts^3) per
        // sample: the force error of the hold is O(Ts), p~ is O(Ts), and it acts
        // for Ts. Tolerance 1e-7 J (1.5e-11 of H_d(0) = 6.7e3 J), from t = 0.
        assert!(rise <= 1e-7, "H_d rose by {rise} J in one sample");
        assert!(rows.last().unwrap().out.hd_j < 1e-5 * h0);
    }

    #[test]
    fn hd_non_increasing_at_50hz_after_first_second() {
        let rows = paper_run(IdaPbcGains::paper(), 50.0, 40.0, true);
        let rise = max_hd_rise(&rows, 1.0);
        eprintln!("50 Hz with observer: largest one-sample rise of H_d after 1 s {rise:.3e} J");
        // Same O(Ts^3) argument scaled from 1 kHz: 1e-7 J (20 ms / 1 ms)^3 = 8e-4 J.
        // Before 1 s the first samples ask 2.9e4 N m with |S22_r| Ts / m33 = 0.76:
        // the sampled loop is far from the continuous one and H_d may rise by a
        // few per cent per sample (measured 0.8 J at 53 J), hence the start at 1 s.
        assert!(
            rise <= 1e-7 * 20f64.powi(3),
            "H_d rose by {rise} J in one sample"
        );
    }

    #[test]
    fn sway_zero_dynamics_stay_bounded() {
        let model = VesselParams::default();
        let rows = paper_run(IdaPbcGains::paper(), 50.0, 60.0, true);
        assert!(rows.iter().all(|r| r.state.is_finite()));
        // Sway row of eq. 6: m22 v_dot = -m11 u r - d22 v + tau_d2, a stable first-order
        // filter of the Coriolis input: |v| <= sup(m11 |u r| + |tau_d2|) / d22
        // once the state at 5 s has decayed (time constant m22/d22 = 1 s, 5 s -> e^-5).
        let late: Vec<&Row> = rows.iter().filter(|r| r.t_s >= 5.0).collect();
        let sup_ur = late
            .iter()
            .map(|r| (r.state.u_m_s * r.state.r_rad_s).abs())
            .fold(0.0, f64::max);
        let v5 = late[0].state.v_m_s.abs();
        let bound = (model.m11_kg * sup_ur + 0.01) / model.d22_n_s_m + v5 * (-5.0f64).exp();
        let vmax = rows
            .iter()
            .filter(|r| r.t_s >= 10.0)
            .map(|r| r.state.v_m_s.abs())
            .fold(0.0, f64::max);
        eprintln!("sway: max |v| after 10 s {vmax:.3} m/s, bound {bound:.3} m/s");
        assert!(
            vmax <= bound,
            "sway {vmax} m/s exceeds the zero-dynamics bound {bound} m/s"
        );
    }

    #[test]
    fn cg_compensation_brings_cg_onto_the_path() {
        let off = IdaPbcGains::paper();
        let tangent = IdaPbcGains {
            cg_comp: true,
            cg_comp_sideslip: false,
            ..off
        };
        let full = IdaPbcGains {
            cg_comp: true,
            cg_comp_sideslip: true,
            ..off
        };
        let cg = |rows: &[Row]| rms(rows, 20.0, |r| r.cg_error_m());
        let la = |rows: &[Row]| rms(rows, 20.0, |r| r.out.tracking_error_m.norm());
        let rows_off = paper_run(off, 50.0, 60.0, true);
        let rows_tan = paper_run(tangent, 50.0, 60.0, true);
        let rows_full = paper_run(full, 50.0, 60.0, true);
        // The tangent shift leaves the CG off by the sideslip angle beta =
        // atan2(v, u): 2 delta sin(beta / 2), plus the look-ahead error.
        let slip = rms(&rows_tan, 20.0, |r| {
            2.0 * off.delta_m * (r.state.v_m_s.atan2(r.state.u_m_s) / 2.0).sin()
        });
        let (c_off, c_tan, c_full) = (cg(&rows_off), cg(&rows_tan), cg(&rows_full));
        let (l_tan, l_full) = (la(&rows_tan), la(&rows_full));
        eprintln!(
            "paper bow 50 Hz, CG RMS: {c_off:.4} m plain, {c_tan:.4} m tangent shift (sideslip term {slip:.4}, \
             look-ahead {l_tan:.4}), {c_full:.4} m with sideslip model (look-ahead {l_full:.4} m)"
        );
        // Without: the CG sits delta behind by construction.
        assert!((c_off - off.delta_m).abs() < 0.01, "{c_off}");
        // Tangent shift: no more than the sideslip term plus the look-ahead error.
        assert!(
            c_tan <= slip + l_tan + 1e-3,
            "tangent shift: CG RMS {c_tan} m"
        );
        // With the sideslip model the CG follows the path about as well as the
        // look-ahead point follows its point: within 3x its error.
        assert!(
            c_full <= 3.0 * l_full,
            "sideslip model: CG RMS {c_full} m vs look-ahead {l_full} m"
        );
    }

    /// Steps the controller along the paper's bow (frequency scale `fs`) at
    /// 50 Hz from rest at the origin and returns, per step, the shift heading
    /// state and the raw heading chi - beta.
    fn shift_headings(gains: IdaPbcGains, fs: f64) -> Vec<(ShiftHeading, (f64, f64, f64))> {
        let mut c = IdaPbcController::new(gains, VesselParams::default()).unwrap();
        (0..3000)
            .filter_map(|k| {
                let input = ControlInput {
                    state: VesselState::default(),
                    reference: bow(k as f64 * 0.02, fs),
                    disturbance_n: Vector3::zeros(),
                };
                c.step(&input, 0.02);
                let raw = c.raw_heading(&input.reference, 0.0)?;
                Some((c.shift_heading()?, raw))
            })
            .collect()
    }

    #[test]
    fn shift_heading_is_the_raw_heading_where_feasible() {
        // Half-frequency bow in still water: the hull on the reference needs
        // at most 58 N m (< 0.9 x 73.6 N m), so the limit never acts and the
        // filter, started on the raw heading with its rate and acceleration
        // fed forward, reproduces it up to the 50 Hz integration error.
        let g = IdaPbcGains {
            cg_comp_yaw_frac: 0.9,
            ..IdaPbcGains::default()
        };
        let rows = shift_headings(g, 0.5);
        assert!(rows.len() > 2900);
        let worst = rows
            .iter()
            .map(|(h, raw)| wrap_pi(h.psi_rad - raw.0).abs())
            .fold(0.0, f64::max);
        // The acceleration fed forward is held over each step, so it lags the
        // raw one by about Ts/2: an acceleration error Ts |psi'''| / 2, which
        // the critically damped filter turns into a heading error
        // Ts |psi'''| / (2 w^2) (w = 4 rad/s). psi''' by differencing the raw
        // acceleration; bound: twice that estimate.
        let jerk = rows
            .windows(2)
            .map(|w| ((w[1].1).2 - (w[0].1).2).abs() / 0.02)
            .fold(0.0, f64::max);
        let bw = g.cg_comp_heading_bw_rad_s;
        let bound = 2.0 * 0.02 * jerk / (2.0 * bw * bw);
        eprintln!(
            "feasible bow: largest |psi_s - (chi - beta)| {worst:.2e} rad, max heading jerk {jerk:.2} rad/s^3, bound {bound:.2e} rad"
        );
        assert!(worst <= bound, "{worst} rad > {bound} rad");
    }

    #[test]
    fn shift_heading_filter_is_critically_damped_at_5_hz() {
        // A 0.02 rad step of the raw heading (inside the yaw budget) at 5 Hz,
        // w Ts = 0.8: the continuous filter's rate is e0 w^2 t e^{-w t}, one
        // hump. One explicit step per period gave 0.064 rad/s after the
        // first period against 0.029 exact, then alternated (a mode at -0.49).
        let c = IdaPbcController::new(IdaPbcGains::default(), VesselParams::default()).unwrap();
        let w = c.gains.cg_comp_heading_bw_rad_s;
        let (e0, ts) = (0.02, 0.2);
        let raw = (e0, 0.0, 0.0);
        let mut h = ShiftHeading::default();
        h.accel_rad_s2 = c.heading_accel(&h, raw);
        h.raw = raw;
        let mut rates = vec![0.0];
        let mut worst = 0.0f64;
        for k in 1..=20 {
            h = c.heading_interval(h, ts);
            h.accel_rad_s2 = c.heading_accel(&h, raw);
            let t = k as f64 * ts;
            let exact = e0 * w * w * t * (-w * t).exp();
            worst = worst.max((h.rate_rad_s - exact).abs());
            rates.push(h.rate_rad_s);
        }
        let peak = e0 * w / std::f64::consts::E;
        let turns = rates
            .windows(3)
            .filter(|r| (r[1] - r[0]) * (r[2] - r[1]) < 0.0)
            .count();
        eprintln!(
            "5 Hz step: rate error {worst:.2e} rad/s of a {peak:.2e} rad/s peak, {turns} turn(s)"
        );
        assert_eq!(turns, 1, "rate not one hump: {rates:?}");
        assert!(
            worst <= 0.1 * peak,
            "{worst} rad/s off the continuous filter"
        );
    }

    #[test]
    fn shift_heading_respects_the_yaw_budget_where_infeasible() {
        // The paper's full-speed bow asks far more turn than 0.5 x 73.6 N m
        // gives: the filter's acceleration stays inside the budget, and it
        // lags the raw heading (the limit acts).
        let m = VesselParams::default();
        let g = IdaPbcGains {
            cg_comp_yaw_frac: 0.5,
            ..IdaPbcGains::default()
        };
        let budget = 0.5 * m.max_yaw_moment_n_m();
        let rows = shift_headings(g, 1.0);
        let mut lag = 0.0f64;
        for (h, raw) in &rows {
            let moment = m.m33_kg_m2 * h.accel_rad_s2 + m.d33_n_m_s * h.rate_rad_s;
            assert!(moment.abs() <= budget + 1e-9, "{moment} N m > {budget} N m");
            lag = lag.max(wrap_pi(h.psi_rad - raw.0).abs());
        }
        eprintln!("infeasible bow: largest lag of the shift heading {lag:.3} rad");
        assert!(lag > 0.05, "the budget never acted: lag {lag} rad");
    }

    #[test]
    fn cg_shift_with_sideslip_matches_finite_differences() {
        // beta(t) = 0.2 sin(0.7 t) with analytic derivatives, on the paper's bow.
        let beta = |t: f64| {
            (
                0.2 * (0.7 * t).sin(),
                0.14 * (0.7 * t).cos(),
                -0.098 * (0.7 * t).sin(),
            )
        };
        let h = 1e-5;
        for t in [0.7, 3.3, 12.1] {
            let (_, gd, gdd) = cg_shift(&bow(t, 1.0), 0.5, 0.2, beta(t));
            let (gp, gdp, _) = cg_shift(&bow(t + h, 1.0), 0.5, 0.2, beta(t + h));
            let (gm, gdm, _) = cg_shift(&bow(t - h, 1.0), 0.5, 0.2, beta(t - h));
            assert!(
                ((gp - gm) / (2.0 * h) - gd).norm() < 1e-6,
                "g_dot at t = {t}"
            );
            assert!(
                ((gdp - gdm) / (2.0 * h) - gdd).norm() < 1e-5,
                "g_ddot at t = {t}"
            );
        }
    }

    #[test]
    fn sideslip_second_derivative_matches_finite_differences() {
        // beta_ddot = d/dt F(beta(t), t) along beta_dot = F: central difference
        // with beta(t +- h) = beta -+ h F (exact to O(h^2)).
        let m = VesselParams {
            d22q_n_s2_m2: 20.0,
            ..VesselParams::default()
        };
        let h = 1e-5;
        for (t, b) in [(0.7, 0.05), (3.3, -0.2), (12.1, 0.3)] {
            let (f, f_dot) = sideslip_rates(&m, &bow(t, 1.0), b, 0.3, 0.1).unwrap();
            let (fp, _) = sideslip_rates(&m, &bow(t + h, 1.0), b + h * f, 0.3, 0.1).unwrap();
            let (fm, _) = sideslip_rates(&m, &bow(t - h, 1.0), b - h * f, 0.3, 0.1).unwrap();
            assert!(
                ((fp - fm) / (2.0 * h) - f_dot).abs() < 1e-5 * (1.0 + f_dot.abs()),
                "t = {t}"
            );
        }
    }

    #[test]
    fn sideslip_points_the_bow_into_the_turn() {
        // Steady starboard turn (clockwise circle, 5 m radius, 1 m/s): the bow
        // points inside the turn, sway is outward: beta < 0 (course left of heading).
        let m = VesselParams::default();
        let (w, rad) = (0.2, 5.0);
        let c = |t: f64| RefSample {
            pos_m: Vector2::new(rad * (w * t).sin(), -rad * (w * t).cos()),
            vel_m_s: Vector2::new(rad * w * (w * t).cos(), rad * w * (w * t).sin()),
            acc_m_s2: Vector2::new(-rad * w * w * (w * t).sin(), rad * w * w * (w * t).cos()),
            jerk_m_s3: Vector2::new(
                -rad * w * w * w * (w * t).cos(),
                -rad * w * w * w * (w * t).sin(),
            ),
        };
        let mut ctrl = IdaPbcController::new(IdaPbcGains::default(), m.clone()).unwrap();
        for k in 0..1000 {
            let input = ControlInput {
                state: VesselState::default(),
                reference: c(k as f64 * 0.02),
                disturbance_n: Vector3::zeros(),
            };
            ctrl.step(&input, 0.02);
        }
        let b = ctrl.sideslip().unwrap().beta_rad;
        // Quasi-steady sway of eq. 6: v = -m11 U r / d22 with r = U / R.
        let expect = (-m.m11_kg * 1.0 * 0.2 / m.d22_n_s_m).atan2(1.0);
        assert!(
            b < 0.0 && (b - expect).abs() < 1e-3,
            "beta {b} rad, quasi-steady {expect} rad"
        );
    }

    #[test]
    fn sideslip_state_cleared_by_reset_and_at_rest() {
        let mut ctrl =
            IdaPbcController::new(IdaPbcGains::default(), VesselParams::default()).unwrap();
        let mut input = ControlInput {
            state: VesselState::default(),
            reference: bow(1.0, 1.0),
            disturbance_n: Vector3::zeros(),
        };
        ctrl.step(&input, 0.02);
        assert!(ctrl.sideslip().is_some());
        ctrl.reset();
        assert!(ctrl.sideslip().is_none());
        input.reference = RefSample::default();
        let out = ctrl.step(&input, 0.02);
        assert!(ctrl.sideslip().is_none() && out.tau_u_n.is_finite());
    }

    #[test]
    fn observer_fed_the_command_misreads_lagging_thrusters() {
        // Thrusters with 0.1 s lag. Fed the thruster model's applied thrust
        // (mean and end values) the estimate matches the true push; fed the
        // command, it books the lag's thrust deficit as "disturbance". (docs/paper-notes.md
        // reports divergence for that case on its realistic scenario; on this
        // nominal plant it stays bounded and only the estimate is wrong.)
        let model = VesselParams::default();
        let run = |feed: Feed| {
            let mut c = IdaPbcController::new(IdaPbcGains::default(), model.clone()).unwrap();
            let obs = DisturbanceObserver::new(Vector3::repeat(50.0), model.clone()).unwrap();
            let rows = half_bow_run(&mut c, Some(obs), feed, 60.0);
            let la = rms(&rows, 20.0, |r| r.out.tracking_error_m.norm());
            let obs_err = rms(&rows, 20.0, |r| (r.tauhat - r.tau_d).norm());
            (la, obs_err)
        };
        let (la_i, oe_i) = run(Feed::Interval);
        let (la_m, oe_m) = run(Feed::Mean);
        let (la_c, oe_c) = run(Feed::Commanded);
        eprintln!(
            "lagging thrusters, alpha 50: look-ahead / observer RMS: interval {la_i:.4} m / {oe_i:.2e} N, \
             mean only {la_m:.4} m / {oe_m:.2e} N, commanded {la_c:.4} m / {oe_c:.2e} N"
        );
        // Exact discretisation plus the end-corrected quadrature: the only
        // error left is O(Ts^4) and the 1/alpha lag of a constant push (none).
        assert!(oe_i < 1e-2, "interval feed: observer RMS {oe_i} N");
        // Mean only: the end correction assumes a held thrust, a small error.
        assert!(oe_m < 0.1, "mean feed: observer RMS {oe_m} N");
        // Command: off by the lag's deficit, tens of newtons.
        assert!(oe_c > 10.0, "commanded feed: observer RMS {oe_c} N");
    }

    #[test]
    fn larger_kd_converges_faster() {
        // docs/paper-notes.md: time to 0.1 m is 9.1 s at Kd 0.25 and 0.9 s at Kd 2.5 (unlimited thrust).
        let settle = |kd: f64| -> f64 {
            let rows = ideal_run(
                IdaPbcGains {
                    kd1: kd,
                    kd2: kd,
                    ..IdaPbcGains::paper()
                },
                1000.0,
                20.0,
            );
            let last_bad = rows
                .iter()
                .rposition(|r| r.lookahead_error_m(0.5) > 0.1)
                .unwrap_or(0);
            rows[(last_bad + 1).min(rows.len() - 1)].t_s
        };
        let (slow, fast) = (settle(0.25), settle(2.5));
        eprintln!("time to 0.1 m: {slow:.2} s at Kd 0.25, {fast:.2} s at Kd 2.5");
        assert!(fast < slow / 3.0, "Kd 2.5: {fast} s, Kd 0.25: {slow} s");
    }

    #[test]
    fn cg_shift_derivatives_match_finite_differences() {
        let h = 1e-5;
        for t in [0.7, 3.3, 12.1] {
            let (_, gd, gdd) = cg_shift(&bow(t, 1.0), 0.5, 0.2, (0.0, 0.0, 0.0));
            let (gp, gdp, _) = cg_shift(&bow(t + h, 1.0), 0.5, 0.2, (0.0, 0.0, 0.0));
            let (gm, gdm, _) = cg_shift(&bow(t - h, 1.0), 0.5, 0.2, (0.0, 0.0, 0.0));
            assert!(
                ((gp - gm) / (2.0 * h) - gd).norm() < 1e-6,
                "g_dot at t = {t}"
            );
            assert!(
                ((gdp - gdm) / (2.0 * h) - gdd).norm() < 1e-5,
                "g_ddot at t = {t}"
            );
        }
    }

    /// Straight line along north-east accelerating from rest at 0.1 m/s^2.
    fn ramp(t: f64) -> RefSample {
        let d = Vector2::new(0.6, 0.8);
        RefSample {
            pos_m: d * 0.05 * t * t,
            vel_m_s: d * 0.1 * t,
            acc_m_s2: d * 0.1,
            jerk_m_s3: Vector2::zeros(),
        }
    }

    #[test]
    fn cg_shift_fades_smoothly_through_the_speed_threshold() {
        let h = 1e-5;
        // Speed 0.1 t crosses the fade band [0.1, 0.2] m/s for t in [1, 2] s.
        for t in [0.5, 1.0 + 1e-3, 1.3, 1.5, 1.9, 2.5] {
            let (g, gd, gdd) = cg_shift(&ramp(t), 0.5, 0.2, (0.0, 0.0, 0.0));
            let (gp, gdp, _) = cg_shift(&ramp(t + h), 0.5, 0.2, (0.0, 0.0, 0.0));
            let (gm, gdm, _) = cg_shift(&ramp(t - h), 0.5, 0.2, (0.0, 0.0, 0.0));
            assert!(g.norm() <= 0.5 + 1e-12);
            assert!(
                ((gp - gm) / (2.0 * h) - gd).norm() < 1e-6,
                "g_dot at t = {t}"
            );
            assert!(
                ((gdp - gdm) / (2.0 * h) - gdd).norm() < 1e-4,
                "g_ddot at t = {t}"
            );
        }
        let (g0, _, _) = cg_shift(&ramp(0.0), 0.5, 0.2, (0.0, 0.0, 0.0));
        assert_eq!(g0, Vector2::zeros(), "no shift (and no NaN) at rest");
        let (g3, _, _) = cg_shift(&ramp(3.0), 0.5, 0.2, (0.0, 0.0, 0.0));
        assert!(
            (g3 - Vector2::new(0.3, 0.4)).norm() < 1e-12,
            "full shift delta t_hat above the threshold"
        );
    }

    #[test]
    fn non_finite_input_gives_zero_force() {
        let mut c = IdaPbcController::new(IdaPbcGains::default(), VesselParams::default()).unwrap();
        let mut input = ControlInput {
            state: paper_start(),
            reference: bow(0.0, 1.0),
            disturbance_n: Vector3::zeros(),
        };
        input.state.r_rad_s = f64::NAN;
        assert_eq!(c.step(&input, 0.02), ControlOutput::default());
        assert!(c.last_terms().is_none());
        assert!(matches!(
            input.check(),
            Err(ControlError::NonFinite {
                input: "state.r_rad_s",
                ..
            })
        ));
    }

    #[test]
    fn unequal_kd_is_refused_naming_kd2() {
        let g = IdaPbcGains {
            kd1: 1.0,
            kd2: 1.3,
            ..IdaPbcGains::default()
        };
        let e = IdaPbcController::new(g, VesselParams::default()).unwrap_err();
        assert!(
            matches!(e, ControlError::BadGain { gain: "kd2", value, .. } if value == 1.3),
            "{e}"
        );
    }

    #[test]
    fn positive_damping_injection_is_refused() {
        let g = IdaPbcGains {
            s22_r: 10.0,
            ..IdaPbcGains::default()
        };
        let e = g.validate().unwrap_err();
        assert!(
            matches!(
                e,
                ControlError::Param(crate::params::ParamError::OutOfRange {
                    name: "IDA_S22_R",
                    ..
                })
            ),
            "{e}"
        );
    }

    #[test]
    fn far_behind_the_boat_pivots_towards_the_point_instead_of_backing_up() {
        // Boat at the origin facing north, the point at rest 25 m astern and
        // 0.3 m to starboard: the bounded gradient alone asks ~2 Kd L astern
        // and almost no turn. (No CG compensation: its rest-heading state
        // would move the tracked point between the steps compared.)
        let g = IdaPbcGains {
            cg_comp: false,
            ..IdaPbcGains::default()
        };
        let m = VesselParams::default();
        let input = |east_m: f64, north_m: f64| ControlInput {
            state: VesselState::default(),
            reference: RefSample {
                pos_m: Vector2::new(north_m, east_m),
                ..Default::default()
            },
            disturbance_n: Vector3::zeros(),
        };
        // zeta = p_r - p_t in the body frame (x north, y east here).
        let zeta = Vector2::new(25.0, -0.3);
        let (sigma, _, _) = bounded_gradient(&zeta, &Vector2::zeros(), g.zeta_sat_m, g.kd1);
        let (u_d, r_d) = (-2.0 * g.kd1 * sigma.x, -2.0 * g.kd2 * sigma.y / g.delta_m);
        assert!(u_d < -3.0 && r_d.abs() < 0.2, "u_d {u_d}, r_d {r_d}");
        let mut c = IdaPbcController::new(g, m).unwrap();
        c.step(&input(0.3, -25.0), 0.02);
        let t = c.last_terms().unwrap();
        let full = 2.0 * g.kd1 * g.zeta_sat_m / g.delta_m;
        assert!(t.u_d_m_s.abs() < 1e-9, "no astern demand: {t:?}");
        assert!(
            (t.r_d_rad_s - full).abs() < 1e-9,
            "full turn to starboard: {t:?}"
        );
        // Noise puts the point 0.3 m to port: the side stays.
        c.step(&input(-0.3, -25.0), 0.02);
        assert!((c.last_terms().unwrap().r_d_rad_s - full).abs() < 1e-9);
        // A point that has moved 5 m to port: the turn follows it.
        c.step(&input(-5.0, -25.0), 0.02);
        assert!((c.last_terms().unwrap().r_d_rad_s + full).abs() < 1e-9);
        // The point abeam of the look-ahead point: the pivot ends, the law
        // is the gradient's again.
        let abeam = input(-25.0, g.delta_m + 0.1);
        c.step(&abeam, 0.02);
        let fresh = IdaPbcController::new(g, VesselParams::default()).unwrap();
        assert_eq!(c.last_terms().unwrap(), fresh.compute(&abeam).unwrap());
        // Within PIVOT_EXIT_L L the law backs up as before (near the path).
        let near = -(PIVOT_EXIT_L * g.zeta_sat_m - 1.0);
        c.step(&input(0.3, near), 0.02);
        assert_eq!(
            c.last_terms().unwrap(),
            fresh.compute(&input(0.3, near)).unwrap()
        );
    }

    #[test]
    fn law_balances_at_equilibrium() {
        // On the path with the desired velocities, only the model terms remain:
        // straight line north at 1 m/s with the look-ahead point on p_d: tau_u = d11 u.
        let m = VesselParams::default();
        let g = IdaPbcGains {
            cg_comp: false,
            ..IdaPbcGains::default()
        };
        let c = IdaPbcController::new(g, m.clone()).unwrap();
        let input = ControlInput {
            state: VesselState {
                north_m: -g.delta_m,
                u_m_s: 1.0,
                ..Default::default()
            },
            reference: RefSample {
                vel_m_s: Vector2::new(1.0, 0.0),
                ..Default::default()
            },
            disturbance_n: Vector3::zeros(),
        };
        let t = c.compute(&input).unwrap();
        assert!(t.zeta_m.norm() < 1e-12 && t.hd_kinetic_j < 1e-20);
        assert!(
            (t.tau_u_n - m.d11_n_s_m).abs() < 1e-9 && t.tau_r_n_m.abs() < 1e-9,
            "{t:?}"
        );
    }
}
