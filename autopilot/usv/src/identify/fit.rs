//! Output-error least squares of the nominal 3-DOF model (paper eqs. 6-9,
//! Fossen 2021 eq. 10.138 for the current) on logged velocity estimates and
//! asked thrust, solved by Levenberg-Marquardt (`levenberg-marquardt`).
//!
//! Model simulated per segment from the first logged state, in relative
//! velocity nu_r = nu - nu_c, nu_c = R(psi)^T V_c (V_c constant, earth fixed):
//! M nu_r_dot = tau - C(nu_r) nu_r - D(nu_r) nu_r, M = diag(m11, m22, m33),
//! C(nu) nu = [-m22 v r, m11 u r, (m22 - m11) u v] (eq. 8),
//! D(nu) nu = [(d11 + d11q |u|) u, (d22 + d22q |v|) v, (d33 + d33q |r|) r],
//! tau = [F1 + F2, 0, B (F1 - F2) / 2] (eq. 9), each F_i the asked thrust
//! times the side's scale through a first-order lag T F_dot = k c - F.
//! The predicted over-ground velocity nu_r + nu_c(psi_logged) is compared with
//! the logged estimate; no derivative of noisy data is taken.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use lm_na::{DMatrix, DVector, Dyn, Owned};
use nalgebra_lm as lm_na;

use autopilot::model::VesselParams;

/// One contiguous stretch of log (no differentiation or simulation across its ends).
#[derive(Clone, Debug, Default)]
pub struct Segment {
    /// Where it came from (file name), for messages.
    pub source: String,
    /// Time of each sample, s, strictly increasing.
    pub t_s: Vec<f64>,
    /// Estimated heading, rad (unwrapped or not: only its sine and cosine are used).
    pub psi_rad: Vec<f64>,
    /// Estimated body velocity over ground [u, v, r].
    pub nu: Vec<[f64; 3]>,
    /// Asked thrust [left, right], N, held from this sample to the next.
    pub cmd_n: Vec<[f64; 2]>,
}

impl Segment {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Samples `from..to` as a new segment.
    pub fn slice(&self, from: usize, to: usize) -> Segment {
        Segment {
            source: self.source.clone(),
            t_s: self.t_s[from..to].to_vec(),
            psi_rad: self.psi_rad[from..to].to_vec(),
            nu: self.nu[from..to].to_vec(),
            cmd_n: self.cmd_n[from..to].to_vec(),
        }
    }
}

/// Index of each fitted parameter in [`PARAMS`].
pub mod ix {
    /// Surge inertia.
    pub const M11: usize = 0;
    /// Sway inertia.
    pub const M22: usize = 1;
    /// Yaw inertia.
    pub const M33: usize = 2;
    /// Linear surge damping.
    pub const D11: usize = 3;
    /// Linear sway damping.
    pub const D22: usize = 4;
    /// Linear yaw damping.
    pub const D33: usize = 5;
    /// Quadratic surge damping.
    pub const D11Q: usize = 6;
    /// Quadratic sway damping.
    pub const D22Q: usize = 7;
    /// Quadratic yaw damping.
    pub const D33Q: usize = 8;
    /// Thruster time constant.
    pub const TAU: usize = 9;
    /// Left thrust scale.
    pub const KL: usize = 10;
    /// Right thrust scale.
    pub const KR: usize = 11;
    /// Current, north.
    pub const CN: usize = 12;
    /// Current, east.
    pub const CE: usize = 13;
    /// ESC deadband of the thrust curve.
    pub const DB: usize = 14;
    /// Sway-yaw added mass m23 (not a nominal-model field).
    pub const M23: usize = 15;
    /// Sway force per yaw rate d23 (not a nominal-model field).
    pub const D23: usize = 16;
    /// Yaw moment per sway velocity d32 (not a nominal-model field).
    pub const D32: usize = 17;
    /// Mean wind force, north (earth-fixed; not a nominal-model field).
    pub const WN: usize = 18;
    /// Mean wind force, east.
    pub const WE: usize = 19;
    /// Wind's yaw moment arm: yaw moment per body sway wind force.
    pub const WARM: usize = 20;
    /// Number of parameters.
    pub const N: usize = 21;
}

/// How a parameter is mapped to the optimiser's variable and judged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Positive (mass, linear damping, time constant): p = p0 exp(theta).
    Positive,
    /// Quadratic damping: p = 10 theta, judged against the linear term at the speeds logged.
    Quadratic,
    /// Thrust scale: p = 1 + theta.
    Scale,
    /// Current component, m/s: p = theta.
    Current,
    /// Thrust deadband, N: p = p0 exp(theta) (p0 > 0), judged by its absolute CI.
    Deadband,
    /// Sway-yaw coupling (m23, d23, d32) and the mean wind force (north,
    /// east, yaw arm): p = 10 theta. Fitted so that the diagonal terms do
    /// not absorb them; not judged (the nominal model has none).
    Coupling,
}

/// A fitted parameter: names, unit, and what would excite it.
#[derive(Clone, Copy, Debug)]
pub struct ParamDef {
    /// Short name used in messages (`m22`).
    pub short: &'static str,
    /// Field name (VesselParams where it is one), also the `--fix` key.
    pub field: &'static str,
    /// Unit for the table.
    pub unit: &'static str,
    /// Mapping and identifiability rule.
    pub kind: Kind,
    /// Why it is not identifiable and which manoeuvre would excite it.
    pub remedy: &'static str,
}

/// The fitted parameters, in [`ix`] order.
pub const PARAMS: [ParamDef; ix::N] = [
    ParamDef {
        short: "m11",
        field: "m11_kg",
        unit: "kg",
        kind: Kind::Positive,
        remedy: "too little surge acceleration; run surge steps",
    },
    ParamDef {
        short: "m22",
        field: "m22_kg",
        unit: "kg",
        kind: Kind::Positive,
        remedy: "too little sway; run a zig-zag",
    },
    ParamDef {
        short: "m33",
        field: "m33_kg_m2",
        unit: "kg m^2",
        kind: Kind::Positive,
        remedy: "too little yaw acceleration; run a zig-zag",
    },
    ParamDef {
        short: "d11",
        field: "d11_n_s_m",
        unit: "N s/m",
        kind: Kind::Positive,
        remedy: "too little steady surge; run surge steps",
    },
    ParamDef {
        short: "d22",
        field: "d22_n_s_m",
        unit: "N s/m",
        kind: Kind::Positive,
        remedy: "too little sway; run a zig-zag and turning circles",
    },
    ParamDef {
        short: "d33",
        field: "d33_n_m_s",
        unit: "N m s",
        kind: Kind::Positive,
        remedy: "too little steady yaw; run turning circles both ways",
    },
    ParamDef {
        short: "d11q",
        field: "d11q_n_s2_m2",
        unit: "N s^2/m^2",
        kind: Kind::Quadratic,
        remedy: "too narrow a range of surge speeds; run surge steps up to full thrust",
    },
    ParamDef {
        short: "d22q",
        field: "d22q_n_s2_m2",
        unit: "N s^2/m^2",
        kind: Kind::Quadratic,
        remedy: "too narrow a range of sway speeds; run turning circles at full thrust",
    },
    ParamDef {
        short: "d33q",
        field: "d33q_n_m_s2",
        unit: "N m s^2",
        kind: Kind::Quadratic,
        remedy: "too narrow a range of yaw rates; run turning circles at several thrusts",
    },
    ParamDef {
        short: "thruster_tau",
        field: "thruster_tau_s",
        unit: "s",
        kind: Kind::Positive,
        remedy: "too few sharp thrust changes; run surge steps",
    },
    ParamDef {
        short: "thrust_scale_left",
        field: "thrust_scale_left",
        unit: "",
        kind: Kind::Scale,
        remedy: "too little differential thrust; run turning circles both ways",
    },
    ParamDef {
        short: "thrust_scale_right",
        field: "thrust_scale_right",
        unit: "",
        kind: Kind::Scale,
        remedy: "too little differential thrust; run turning circles both ways",
    },
    ParamDef {
        short: "current_north",
        field: "current_north_m_s",
        unit: "m/s",
        kind: Kind::Current,
        remedy: "too little change of heading; run turning circles",
    },
    ParamDef {
        short: "current_east",
        field: "current_east_m_s",
        unit: "m/s",
        kind: Kind::Current,
        remedy: "too little change of heading; run turning circles",
    },
    ParamDef {
        short: "thrust_deadband",
        field: "thrust_deadband_n",
        unit: "N",
        kind: Kind::Deadband,
        remedy: "too few distinct thrust levels; run surge steps at small and large thrust",
    },
    ParamDef {
        short: "m23",
        field: "m23_kg_m",
        unit: "kg m",
        kind: Kind::Coupling,
        remedy: "too little sway and yaw together; run a zig-zag",
    },
    ParamDef {
        short: "d23",
        field: "d23_n_s",
        unit: "N s",
        kind: Kind::Coupling,
        remedy: "too little sway and yaw together; run turning circles",
    },
    ParamDef {
        short: "d32",
        field: "d32_n_s",
        unit: "N s",
        kind: Kind::Coupling,
        remedy: "too little sway and yaw together; run turning circles",
    },
    ParamDef {
        short: "wind_north",
        field: "wind_north_n",
        unit: "N",
        kind: Kind::Coupling,
        remedy: "too little change of heading; run turning circles",
    },
    ParamDef {
        short: "wind_east",
        field: "wind_east_n",
        unit: "N",
        kind: Kind::Coupling,
        remedy: "too little change of heading; run turning circles",
    },
    ParamDef {
        short: "wind_yaw_arm",
        field: "wind_yaw_arm_m",
        unit: "m",
        kind: Kind::Coupling,
        remedy: "too little change of heading; run turning circles",
    },
];

/// Finds a parameter by short or field name.
pub fn param_index(key: &str) -> Option<usize> {
    PARAMS.iter().position(|p| p.short == key || p.field == key)
}

/// Relative 95 % half-width above which a positive parameter counts as not
/// identified: the log cannot tell it within a factor of about two.
pub const MAX_REL_CI: f64 = 0.5;
/// Largest 95 % half-width of a thrust scale (absolute).
pub const MAX_SCALE_CI: f64 = 0.25;
/// Largest 95 % half-width of the thrust deadband, N.
pub const MAX_DEADBAND_CI_N: f64 = 10.0;
/// Largest 95 % half-width of a current component, m/s.
pub const MAX_CURRENT_CI_M_S: f64 = 0.25;
/// A quadratic damping counts as identified when its 95 % half-width times
/// the 95th-percentile speed of the log is below this share of the linear
/// damping: its force at the speeds logged is known to half the linear one.
pub const MAX_QUAD_CI_SHARE: f64 = 0.5;
/// Sway the log must show (95th percentile of |v| through the water, m/s)
/// before m22 and d22 are judged at all: below it the sway that the fit
/// explains is the size of the estimate's noise.
pub const MIN_SWAY_M_S: f64 = 0.08;
/// Yaw rate the log must show (95th percentile of |r|, rad/s) before m33 and d33 are judged.
pub const MIN_YAW_RAD_S: f64 = 0.1;
/// Weight of the barrier rows per 10 units of negative quadratic damping:
/// -10 N s^2/m^2 costs 9e4, the squared error of some 30000 weighted
/// residuals (a 200 s log), so the minimiser does not trade a negative
/// quadratic term against a large linear one (a drag curve that bends the
/// wrong way, seen with little sway: d22q -587 against d22 +110 %).
const QUAD_BARRIER: f64 = 300.0;
/// Log-mapped parameters whose effect vanishes near 0 (the deadband, the
/// thruster lag: a lag well under one log period changes the prediction by
/// almost nothing), so a pass that drove one there would hold it there for
/// good; each pass after the first restarts them from at least
/// [`RESTART_FLOOR_THETA`].
const RESTARTED_AT_FLOOR: [usize; 2] = [ix::DB, ix::TAU];
/// ln(1/4): a quarter of the start (0.5 N of the 2 N deadband start,
/// 0.025 s of the default 0.1 s lag).
const RESTART_FLOOR_THETA: f64 = -1.386_294_361_119_890_6;
/// 95 % two-sided normal quantile.
const Z95: f64 = 1.96;
/// Velocities the simulation may reach before it counts as blown up (m/s, rad/s):
/// keeps residuals finite so the optimiser rejects the step.
const SIM_CLAMP: f64 = 50.0;

/// What the fit starts from and holds.
#[derive(Clone, Debug)]
pub struct FitSetup {
    /// Start (or pinned) value of every parameter, [`ix`] order.
    pub start: [f64; ix::N],
    /// Pinned parameters (not fitted).
    pub fixed: [bool; ix::N],
    /// Thruster spacing B, m (geometry: not identifiable apart from m33).
    pub spacing_m: f64,
    /// Thrust limits [forward, reverse], N: the thrust curve's full-scale points.
    pub limits_n: [f64; 2],
}

impl FitSetup {
    /// Starts from the default boat (the nominal model), no current, equal propellers.
    pub fn nominal() -> Self {
        let d = VesselParams::default();
        Self {
            start: [
                d.m11_kg,
                d.m22_kg,
                d.m33_kg_m2,
                d.d11_n_s_m,
                d.d22_n_s_m,
                d.d33_n_m_s,
                d.d11q_n_s2_m2,
                d.d22q_n_s2_m2,
                d.d33q_n_m_s2,
                d.thruster_tau_s.max(0.02),
                1.0,
                1.0,
                0.0,
                0.0,
                // Deadband start: 2 N, an ESC's typical neutral band (its
                // log mapping cannot start at 0).
                2.0,
                // Couplings, then the wind (force north, east, yaw arm).
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
            fixed: [false; ix::N],
            spacing_m: d.thruster_spacing_m,
            limits_n: [d.thrust_fwd_max_n, d.thrust_rev_max_n],
        }
    }

    /// True when the overall thrust scale is a gauge: motion alone cannot
    /// tell a stronger propeller from a lighter, less damped boat (all of M,
    /// D and k scale together), so the mean of both scales is held at 1
    /// unless a mass, a damping or a scale is pinned.
    pub fn scale_gauge(&self) -> bool {
        !self.fixed[..=ix::D33Q].iter().any(|&f| f) && !self.fixed[ix::KL] && !self.fixed[ix::KR]
    }
}

/// The result of a fit.
#[derive(Clone, Debug)]
pub struct Fit {
    /// Estimated parameters, [`ix`] order.
    pub value: [f64; ix::N],
    /// 95 % half-width of each (0 for pinned ones; infinite when the log says nothing).
    pub ci95: [f64; ix::N],
    /// Pinned parameters.
    pub fixed: [bool; ix::N],
    /// The thrust scales were normalised to a mean of 1.
    pub scale_gauge: bool,
    /// Thruster spacing used, m.
    pub spacing_m: f64,
    /// Thrust limits used by the thrust curve [forward, reverse], N.
    pub limits_n: [f64; 2],
    /// RMS of the output error [u m/s, v m/s, r rad/s].
    pub rms: [f64; 3],
    /// Factor the covariance was inflated by for correlated residuals.
    pub correlation_inflation: f64,
    /// 95th percentile of |u_r|, |v_r|, |r| over the data (quadratic-damping scale).
    pub speed95: [f64; 3],
    /// Samples fitted.
    pub samples: usize,
    /// Optimiser iterations (residual evaluations).
    pub evaluations: usize,
}

/// A parameter the log does not excite.
#[derive(Clone, Debug, PartialEq)]
pub struct NotIdentifiable {
    /// Index in [`PARAMS`].
    pub index: usize,
    /// 95 % half-width relative to the parameter's scale (may be infinite).
    pub relative_ci: f64,
    /// What the log lacks, when a data check (not the CI) refused it.
    pub lacking: Option<String>,
}

impl std::fmt::Display for NotIdentifiable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = &PARAMS[self.index];
        let ci = if let Some(l) = &self.lacking {
            l.clone()
        } else if self.relative_ci.is_finite() {
            format!("95 % CI +-{:.0} % of its scale", 100.0 * self.relative_ci)
        } else {
            "the log carries no information on it".to_string()
        };
        write!(
            f,
            "{} not identifiable: {} ({ci}; or pin it with --fix {}=VALUE)",
            p.short, p.remedy, p.field
        )
    }
}

impl Fit {
    /// The parameters the log does not pin down, in [`PARAMS`] order.
    pub fn not_identifiable(&self) -> Vec<NotIdentifiable> {
        let mut out = Vec::new();
        for (i, def) in PARAMS.iter().enumerate() {
            if self.fixed[i] || (self.scale_gauge && i == ix::KR) {
                continue;
            }
            let ci = self.ci95[i];
            let v = self.value[i];
            let rel = match def.kind {
                Kind::Positive => ci / v.abs().max(1e-12),
                Kind::Scale => ci / MAX_SCALE_CI * MAX_REL_CI,
                Kind::Current => ci / MAX_CURRENT_CI_M_S * MAX_REL_CI,
                Kind::Deadband => ci / MAX_DEADBAND_CI_N * MAX_REL_CI,
                Kind::Coupling => 0.0,
                Kind::Quadratic => {
                    let (lin, axis) = match i {
                        ix::D11Q => (self.value[ix::D11], 0),
                        ix::D22Q => (self.value[ix::D22], 1),
                        _ => (self.value[ix::D33], 2),
                    };
                    ci * self.speed95[axis] / (lin.abs().max(1e-9) * MAX_QUAD_CI_SHARE) * MAX_REL_CI
                }
            };
            let rel = if rel.is_nan() { f64::INFINITY } else { rel };
            let lacking = match i {
                ix::M22 | ix::D22 | ix::D22Q if self.speed95[1] < MIN_SWAY_M_S => Some(format!(
                    "95th-percentile |v| {:.3} m/s, below {MIN_SWAY_M_S} m/s",
                    self.speed95[1]
                )),
                ix::M33 | ix::D33 | ix::D33Q if self.speed95[2] < MIN_YAW_RAD_S => Some(format!(
                    "95th-percentile |r| {:.3} rad/s, below {MIN_YAW_RAD_S} rad/s",
                    self.speed95[2]
                )),
                _ => None,
            };
            if rel > MAX_REL_CI || lacking.is_some() {
                out.push(NotIdentifiable {
                    index: i,
                    relative_ci: rel,
                    lacking,
                });
            }
        }
        out
    }

    /// The identified vessel: the fitted fields set on `base` (geometry and
    /// limits stay `base`'s). A negative quadratic damping (noise about zero)
    /// is written as 0, the nearest valid value.
    pub fn vessel(&self, base: &VesselParams) -> VesselParams {
        let v = &self.value;
        VesselParams {
            m11_kg: v[ix::M11],
            m22_kg: v[ix::M22],
            m33_kg_m2: v[ix::M33],
            d11_n_s_m: v[ix::D11],
            d22_n_s_m: v[ix::D22],
            d33_n_m_s: v[ix::D33],
            d11q_n_s2_m2: v[ix::D11Q].max(0.0),
            d22q_n_s2_m2: v[ix::D22Q].max(0.0),
            d33q_n_m_s2: v[ix::D33Q].max(0.0),
            thruster_tau_s: v[ix::TAU],
            thruster_spacing_m: self.spacing_m,
            ..base.clone()
        }
    }
}

/// Length of one prediction window, s: the hull state restarts from a
/// fitted start at the beginning of each (the thrust lag runs on). Short
/// against the growth of the sway-yaw instability a twin-hull boat has
/// above about 1 m/s (README, the default boat), which would make a
/// free-running simulation leave the data whatever the parameters, and
/// short enough that the window's fitted start takes up the estimator's
/// slow (coloured) velocity error: with 3 s, 6 of 96 box corners missed the
/// floor (m33 +16 %, lag -24 %), with 1.5 s none; 1 s is too short for the
/// yaw axis (docs/identification.md, "Windows of 1.5 s").
pub const WINDOW_S: f64 = 1.5;

/// Where one prediction window starts: its first sample and the
/// over-ground body velocity the hull restarts from there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowStart {
    /// Sample index.
    pub index: usize,
    /// Starting over-ground velocity [u, v, r].
    pub nu: [f64; 3],
}

/// [`predict`]'s windows of `seg` (sample 0 first, then one every
/// [`WINDOW_S`]), each started from the logged estimate.
pub fn window_starts(seg: &Segment) -> Vec<WindowStart> {
    let mut starts = Vec::new();
    let Some(&t0) = seg.t_s.first() else {
        return starts;
    };
    let at = |k: usize| WindowStart {
        index: k,
        nu: seg.nu[k],
    };
    starts.push(at(0));
    let mut window_start = t0;
    for k in 0..seg.len().saturating_sub(1) {
        if k > 0 && seg.t_s[k] - window_start >= WINDOW_S - 1e-9 {
            window_start = seg.t_s[k];
            starts.push(at(k));
        }
    }
    starts
}

/// Simulates the model with parameters `p` over `seg`, the hull state
/// restarted from the log every [`WINDOW_S`]; returns the predicted
/// over-ground body velocity at every sample (logged at each restart).
pub fn predict(
    p: &[f64; ix::N],
    spacing_m: f64,
    limits_n: [f64; 2],
    seg: &Segment,
) -> Vec<[f64; 3]> {
    predict_from(p, spacing_m, limits_n, seg, &window_starts(seg))
}

/// [`predict`] with the windows' starting velocities given (those of
/// [`window_starts`], moved) instead of read off the log.
pub fn predict_from(
    p: &[f64; ix::N],
    spacing_m: f64,
    limits_n: [f64; 2],
    seg: &Segment,
    starts: &[WindowStart],
) -> Vec<[f64; 3]> {
    let n = seg.len();
    let mut out = Vec::with_capacity(n);
    if n == 0 {
        return out;
    }
    let (m11, m22, m33) = (p[ix::M11], p[ix::M22], p[ix::M33]);
    let (d11, d22, d33) = (p[ix::D11], p[ix::D22], p[ix::D33]);
    let (q11, q22, q33) = (p[ix::D11Q], p[ix::D22Q], p[ix::D33Q]);
    let (kl, kr, tau_s) = (p[ix::KL], p[ix::KR], p[ix::TAU]);
    let (m23, d23, d32) = (p[ix::M23], p[ix::D23], p[ix::D32]);
    // Sway-yaw block [[m22, m23], [m23, m33]]; a non-positive determinant
    // (a trial point only) is held off so the step is rejected, not NaN.
    let det = (m22 * m33 - m23 * m23).max(1e-6 * m22 * m33);
    let half_b = spacing_m / 2.0;
    // Steady thrust of one side for a command c: the side's scale times a
    // curve with an ESC deadband c0 that still reaches the limit at full
    // command, g(c) = sign(c) max(|c| - c0, 0) F_lim / (F_lim - c0).
    let c0 = p[ix::DB].clamp(0.0, 0.45 * limits_n[0].min(limits_n[1].max(1e-9)));
    let curve = |c: f64| {
        let c = c.clamp(-limits_n[1], limits_n[0]);
        let lim = if c >= 0.0 { limits_n[0] } else { limits_n[1] };
        if c0 <= 0.0 || lim <= c0 {
            c
        } else {
            c.signum() * (c.abs() - c0).max(0.0) * lim / (lim - c0)
        }
    };
    // Body-frame current nu_c = R(psi)^T V_c (Fossen 2021, eq. 10.131).
    let current = |psi: f64| {
        let (s, c) = psi.sin_cos();
        [
            c * p[ix::CN] + s * p[ix::CE],
            -s * p[ix::CN] + c * p[ix::CE],
        ]
    };
    // M nu_r_dot = tau - C(nu_r) nu_r - D(nu_r) nu_r (eqs. 6-9, 10.138),
    // with the sway-yaw couplings of Fossen's symmetric 3-DOF model (2021,
    // ch. 6): C(nu) nu = [-(m22 v + m23 r) r, m11 u r, (m22 v + m23 r) u - m11 u v].
    // Mean wind: an earth-fixed force, in the body frame at heading psi,
    // with a yaw moment of arm x sway force (as the plant's wind load).
    let wind = |psi: f64| -> [f64; 3] {
        let (s, c) = psi.sin_cos();
        let fy = -s * p[ix::WN] + c * p[ix::WE];
        [c * p[ix::WN] + s * p[ix::WE], fy, p[ix::WARM] * fy]
    };
    let f = |x: [f64; 3], fl: f64, fr: f64, w: [f64; 3]| -> [f64; 3] {
        let [u, v, r] = x;
        let tu = fl + fr + w[0];
        let tr = half_b * (fl - fr) + w[2];
        let sway_momentum = m22 * v + m23 * r;
        let fy = -m11 * u * r - (d22 + q22 * v.abs()) * v - d23 * r + w[1];
        let fn_ = tr - (sway_momentum - m11 * v) * u - (d33 + q33 * r.abs()) * r - d32 * v;
        [
            (tu + sway_momentum * r - (d11 + q11 * u.abs()) * u) / m11,
            (m33 * fy - m23 * fn_) / det,
            (m22 * fn_ - m23 * fy) / det,
        ]
    };
    let nc0 = current(seg.psi_rad[0]);
    let s0 = starts[0].nu;
    let mut x = [s0[0] - nc0[0], s0[1] - nc0[1], s0[2]];
    let mut thrust = [kl * curve(seg.cmd_n[0][0]), kr * curve(seg.cmd_n[0][1])];
    out.push(s0);
    let mut w = 0;
    for k in 0..n - 1 {
        if starts.get(w + 1).map(|s| s.index) == Some(k) {
            w += 1;
            let c = current(seg.psi_rad[k]);
            let s = starts[w].nu;
            x = [s[0] - c[0], s[1] - c[1], s[2]];
        }
        let h = seg.t_s[k + 1] - seg.t_s[k];
        let target = [kl * curve(seg.cmd_n[k][0]), kr * curve(seg.cmd_n[k][1])];
        // Exact first-order lag under a held command (as the thruster model).
        let lag = |s: f64| -> [f64; 2] {
            let keep = if tau_s > 0.0 { (-s / tau_s).exp() } else { 0.0 };
            [
                target[0] + (thrust[0] - target[0]) * keep,
                target[1] + (thrust[1] - target[1]) * keep,
            ]
        };
        // Explicit midpoint (RK2) over the hold interval: h = 0.02 s is
        // below a tenth of the fastest hull time constant (m/d >= 0.3 s).
        let f0 = lag(0.0);
        let fm = lag(h / 2.0);
        let f1 = lag(h);
        // The logged heading at the start of the hold (the wind turns slowly
        // in the body frame against the 0.02 s step).
        let wk = wind(seg.psi_rad[k]);
        let k1 = f(x, f0[0], f0[1], wk);
        let xm = [
            x[0] + h / 2.0 * k1[0],
            x[1] + h / 2.0 * k1[1],
            x[2] + h / 2.0 * k1[2],
        ];
        let k2 = f(xm, fm[0], fm[1], wk);
        for i in 0..3 {
            x[i] += h * k2[i];
            x[i] = if x[i].is_finite() {
                x[i].clamp(-SIM_CLAMP, SIM_CLAMP)
            } else {
                SIM_CLAMP
            };
        }
        thrust = f1;
        let c = current(seg.psi_rad[k + 1]);
        out.push([x[0] + c[0], x[1] + c[1], x[2]]);
    }
    out
}

/// The optimiser's view: free variables theta mapped onto the parameters.
struct Problem<'a> {
    data: &'a [Segment],
    setup: &'a FitSetup,
    free: Vec<usize>,
    gauge: bool,
    weight: [f64; 3],
    theta: DVector<f64>,
    rows: usize,
    /// Each segment's window starting states ([`predict_from`]), fitted
    /// between the parameter passes ([`Problem::fit_starts`]).
    starts: Vec<Vec<WindowStart>>,
}

impl Problem<'_> {
    fn params(&self, theta: &DVector<f64>) -> [f64; ix::N] {
        let mut p = self.setup.start;
        for (j, &i) in self.free.iter().enumerate() {
            let t = theta[j];
            p[i] = match PARAMS[i].kind {
                Kind::Positive | Kind::Deadband => self.setup.start[i] * t.clamp(-30.0, 30.0).exp(),
                Kind::Quadratic | Kind::Coupling => 10.0 * t,
                Kind::Scale => 1.0 + t,
                Kind::Current => t,
            };
        }
        if self.gauge {
            p[ix::KR] = 2.0 - p[ix::KL];
        }
        p
    }

    /// d p_i / d theta_j of the free variable j (for the covariance).
    fn dp_dtheta(&self, p: &[f64; ix::N], i: usize) -> f64 {
        match PARAMS[i].kind {
            Kind::Positive | Kind::Deadband => p[i],
            Kind::Quadratic | Kind::Coupling => 10.0,
            Kind::Scale | Kind::Current => 1.0,
        }
    }

    /// Weighted output errors; with `barrier`, three more rows that push
    /// a negative quadratic damping back to >= 0 (zero when it is >= 0, so
    /// they never move a physical solution; the covariance leaves them out).
    fn residuals_at(&self, theta: &DVector<f64>, barrier: bool) -> DVector<f64> {
        let p = self.params(theta);
        let mut r = Vec::with_capacity(self.rows + 3);
        if barrier {
            for i in [ix::D11Q, ix::D22Q, ix::D33Q] {
                r.push(QUAD_BARRIER * (p[i] / 10.0).min(0.0));
            }
        }
        for (seg, starts) in self.data.iter().zip(&self.starts) {
            let pred = predict_from(&p, self.setup.spacing_m, self.setup.limits_n, seg, starts);
            for k in 1..seg.len() {
                for c in 0..3 {
                    r.push(self.weight[c] * (pred[k][c] - seg.nu[k][c]));
                }
            }
        }
        DVector::from_vec(r)
    }
}

impl Problem<'_> {
    /// Fits every window's starting over-ground velocity to the window's
    /// samples with the current parameters: [`START_STEPS`] Gauss-Newton
    /// steps. Windows do not interact (the hull state restarts in each; the
    /// thrust lag does not depend on it), so one simulation per velocity
    /// component, with that component of every start moved at once, gives
    /// each window's 3x3 normal equations.
    fn fit_starts(&mut self) {
        const H: f64 = 1e-4;
        let p = self.params(&self.theta);
        let (spacing, limits) = (self.setup.spacing_m, self.setup.limits_n);
        for (seg, starts) in self.data.iter().zip(self.starts.iter_mut()) {
            if starts.is_empty() {
                continue;
            }
            for _ in 0..START_STEPS {
                let base = predict_from(&p, spacing, limits, seg, starts);
                let moved: Vec<Vec<[f64; 3]>> = (0..3)
                    .map(|c| {
                        let mut st = starts.clone();
                        for x in &mut st {
                            x.nu[c] += H;
                        }
                        predict_from(&p, spacing, limits, seg, &st)
                    })
                    .collect();
                let mut jtj = vec![lm_na::Matrix3::<f64>::zeros(); starts.len()];
                let mut jtr = vec![lm_na::Vector3::<f64>::zeros(); starts.len()];
                let mut w = 0;
                // Sample k belongs to the window that simulated it:
                // start w < k <= start w + 1.
                for k in 1..seg.len() {
                    while w + 1 < starts.len() && k > starts[w + 1].index {
                        w += 1;
                    }
                    for ch in 0..3 {
                        let wt = self.weight[ch];
                        let r = wt * (base[k][ch] - seg.nu[k][ch]);
                        let j = lm_na::Vector3::from_fn(|c, _| {
                            wt * (moved[c][k][ch] - base[k][ch]) / H
                        });
                        jtj[w] += j * j.transpose();
                        jtr[w] += j * r;
                    }
                }
                for (w, start) in starts.iter_mut().enumerate() {
                    // The logged sample is a measurement of the start too,
                    // with the channel's scatter (1 / weight): one more
                    // residual row per component, so a window whose samples
                    // say little (or carry an unmodelled gust) stays near it.
                    let logged = seg.nu[start.index];
                    let x = &mut start.nu;
                    let mut a = jtj[w];
                    let mut g = jtr[w];
                    for c in 0..3 {
                        let wt2 = self.weight[c] * self.weight[c];
                        a[(c, c)] += wt2;
                        g[c] += wt2 * (x[c] - logged[c]);
                    }
                    if let Some(dx) = a.cholesky().map(|ch| ch.solve(&g)) {
                        for c in 0..3 {
                            if dx[c].is_finite() {
                                x[c] -= dx[c];
                            }
                        }
                    }
                }
            }
        }
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.theta.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        Some(self.residuals_at(&self.theta, true))
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        Some(self.jacobian_at(true))
    }
}

impl Problem<'_> {
    fn jacobian_at(&self, barrier: bool) -> DMatrix<f64> {
        // Forward differences: the simulation is smooth in theta (the
        // clamp aside, which only acts on blown-up trial points).
        let r0 = self.residuals_at(&self.theta, barrier);
        let mut j = DMatrix::zeros(r0.len(), self.theta.len());
        for c in 0..self.theta.len() {
            let h = 1e-6 * (1.0 + self.theta[c].abs());
            let mut t = self.theta.clone();
            t[c] += h;
            let r1 = self.residuals_at(&t, barrier);
            j.set_column(c, &((r1 - &r0) / h));
        }
        j
    }
}

fn percentile_abs(mut xs: Vec<f64>, q: f64) -> f64 {
    xs.retain(|x| x.is_finite());
    if xs.is_empty() {
        return 0.0;
    }
    for x in &mut xs {
        *x = x.abs();
    }
    xs.sort_by(f64::total_cmp);
    xs[((xs.len() - 1) as f64 * q).round() as usize]
}

/// Integrated autocorrelation of one residual channel (Bartlett window up to
/// the first lag below 0.05): how many samples count as one independent one.
fn correlation_time(r: &[f64]) -> f64 {
    let n = r.len();
    if n < 4 {
        return 1.0;
    }
    let mean = r.iter().sum::<f64>() / n as f64;
    let var = r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
    if var <= 0.0 {
        return 1.0;
    }
    let mut tau = 1.0;
    for lag in 1..(n / 4).min(2000) {
        let rho = (0..n - lag)
            .map(|i| (r[i] - mean) * (r[i + lag] - mean))
            .sum::<f64>()
            / (n as f64 * var);
        if rho < 0.05 {
            break;
        }
        tau += 2.0 * rho;
    }
    tau
}

/// Passes of the parameter fit: after each, every velocity channel is
/// reweighted by its residual RMS and the windows' starting states are
/// fitted again ([`Problem::fit_starts`]).
const FIT_PASSES: usize = 16;

/// Gauss-Newton steps of each window-start fit.
const START_STEPS: usize = 3;

/// Fits the free parameters of `setup` to the segments, in [`FIT_PASSES`]
/// passes: the first with the windows started from the logged estimate,
/// each later one reweighting every velocity channel by its residual RMS
/// and first fitting each window's starting state to that window (multiple
/// shooting). A restart from one logged sample carries that sample's noise
/// (the estimator's u and v scatter about 1 cm/s) through its window, an
/// error in the regressor that biases least squares: on light, weakly
/// damped yaw axes m33 and d33 came out 13-19 % high and the lag 17 % low,
/// and all were within 4 % when the truth's u and v were logged instead.
pub fn fit(data: &[Segment], setup: &FitSetup) -> Fit {
    let gauge = setup.scale_gauge();
    let free: Vec<usize> = (0..ix::N)
        .filter(|&i| !(setup.fixed[i] || gauge && i == ix::KR))
        .collect();
    let rows: usize = data.iter().map(|s| 3 * s.len().saturating_sub(1)).sum();
    let theta0 = DVector::from_iterator(
        free.len(),
        free.iter().map(|&i| match PARAMS[i].kind {
            Kind::Positive | Kind::Deadband => 0.0,
            Kind::Quadratic | Kind::Coupling => setup.start[i] / 10.0,
            Kind::Scale => setup.start[i] - 1.0,
            Kind::Current => setup.start[i],
        }),
    );
    let mut problem = Problem {
        data,
        setup,
        free,
        gauge,
        // First pass: typical estimate noise, 0.05 m/s and 0.05 rad/s.
        weight: [20.0, 20.0, 20.0],
        theta: theta0,
        rows,
        starts: data.iter().map(window_starts).collect(),
    };
    let mut evaluations = 0;
    for pass in 0..FIT_PASSES {
        if pass > 0 {
            // Multiple shooting: the windows' starting states are fitted to
            // their windows with the parameters of the pass before, rather
            // than read off one noisy logged sample each.
            problem.fit_starts();
            for i in RESTARTED_AT_FLOOR {
                if let Some(j) = problem.free.iter().position(|&f| f == i) {
                    problem.theta[j] = problem.theta[j].max(RESTART_FLOOR_THETA);
                }
            }
        }
        let (solved, report) = LevenbergMarquardt::new()
            .with_ftol(1e-7)
            .with_xtol(1e-6)
            .with_gtol(1e-7)
            .with_patience(30)
            .minimize(problem);
        problem = solved;
        evaluations += report.number_of_evaluations;
        let r = problem.residuals_at(&problem.theta, false);
        let mut rms = [0.0; 3];
        for c in 0..3 {
            let s: f64 = r.iter().skip(c).step_by(3).map(|x| x * x).sum();
            rms[c] = (s / (rows / 3).max(1) as f64).sqrt() / problem.weight[c];
        }
        for c in 0..3 {
            problem.weight[c] = 1.0 / rms[c].max(1e-6);
        }
    }
    let p = problem.params(&problem.theta);
    let r = problem.residuals_at(&problem.theta, false);
    let mut rms = [0.0; 3];
    let mut inflation: f64 = 1.0;
    for c in 0..3 {
        let ch: Vec<f64> = r.iter().skip(c).step_by(3).copied().collect();
        let s: f64 = ch.iter().map(|x| x * x).sum();
        rms[c] = (s / ch.len().max(1) as f64).sqrt() / problem.weight[c];
        inflation = inflation.max(correlation_time(&ch));
    }
    let jac = problem.jacobian_at(false);
    let dof = (rows as f64 - problem.free.len() as f64).max(1.0);
    let sigma2 = r.norm_squared() / dof;
    // Covariance of theta: sigma^2 (J^T J)^-1 by SVD; directions the log
    // does not see (singular values ~0) get infinite variance.
    let mut ci95 = [0.0; ix::N];
    if jac.ncols() > 0 {
        let svd = jac.clone().svd(false, true);
        let vt = svd.v_t.expect("v_t asked for");
        let smax = svd.singular_values.max();
        let nf = problem.free.len();
        for (j, &i) in problem.free.iter().enumerate() {
            let mut var = 0.0;
            for k in 0..nf {
                let s = svd.singular_values[k];
                let w = vt[(k, j)];
                if s <= 1e-10 * smax {
                    if w.abs() > 1e-6 {
                        var = f64::INFINITY;
                    }
                } else {
                    var += (w / s).powi(2);
                }
            }
            let sd_theta = (sigma2 * inflation * var).sqrt();
            ci95[i] = Z95 * sd_theta * problem.dp_dtheta(&p, i).abs();
        }
        if gauge {
            ci95[ix::KR] = ci95[ix::KL];
        }
    }
    // Speeds for judging the quadratic dampings: relative velocity over the data.
    let mut speeds: [Vec<f64>; 3] = Default::default();
    for seg in data {
        for (k, nu) in seg.nu.iter().enumerate() {
            let (s, c) = seg.psi_rad[k].sin_cos();
            speeds[0].push(nu[0] - (c * p[ix::CN] + s * p[ix::CE]));
            speeds[1].push(nu[1] - (-s * p[ix::CN] + c * p[ix::CE]));
            speeds[2].push(nu[2]);
        }
    }
    let speed95 = speeds.map(|v| percentile_abs(v, 0.95));
    Fit {
        value: p,
        ci95,
        fixed: setup.fixed,
        scale_gauge: gauge,
        spacing_m: setup.spacing_m,
        limits_n: setup.limits_n,
        rms,
        correlation_inflation: inflation,
        speed95,
        samples: rows / 3,
        evaluations,
    }
}
