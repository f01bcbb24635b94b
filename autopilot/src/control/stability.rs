//! Sampled-data stability of the IDA-PBC loop, the check behind
//! [`crate::params::Params::validate`] (docs/paper-notes.md,
//! "Sampled-data stability").
//!
//! The continuous-time argument of eq. 41 says nothing about the loop the
//! boat runs: the law is sampled every Ts and held, the thrusters lag, the
//! observer differences momentum over Ts. A single velocity-loop pole
//! 1 + S22 Ts / m misses all of that (Kd 2.0 at 5 Hz passes it and
//! diverges). This module linearises the whole sampled loop instead and
//! returns its spectral radius.
//!
//! The loop, one control period (the order of [`crate::pipeline::Pipeline::tick`]):
//! 1. the nominal plant (eq. 6, [`VesselParams`]) moves over Ts under the
//!    command held from the last tick, through the first-order thrusters
//!    (`thruster_tau_s`, exact exponential inside RK4 sub-steps);
//! 2. the yaw rate passes the estimator's low-pass (time constant
//!    `rate_filter_s`, 0 when the estimator feeds the raw, bias-corrected rate);
//! 3. the observer (the real [`DisturbanceObserver`], alpha per axis) steps
//!    with the thrust its thruster model says was applied;
//! 4. the law (the real [`IdaPbcController::compute`]) gives tau_u, tau_r,
//!    allocated without limits (eq. 9 inverted).
//!
//! The state after a tick is x = [e_n, e_e, psi, u, v, r, F1, F2, c1, c2,
//! tauhat (3), r_f]: the plant in coordinates that move with a straight
//! reference (north at speed U, so the loop is time-invariant), the thrust
//! produced, the command held, the estimate and the filtered rate. Its
//! equilibrium is exact (the CG on the path at speed U: `cg_comp` puts it
//! there; without it the CG trails by delta). The Jacobian of the one-period
//! map is taken by central differences and its eigenvalues by nalgebra's
//! Schur decomposition.
//!
//! With [`LoopSpec::truth`] the plant of step 1 is another boat
//! ([`TruthPlant`]: its masses, dampings, sway-yaw couplings, thruster lag
//! and thrust scale)
//! while the law, the observer and its thruster model keep the nominal
//! model; the state then also carries the thrust the observer's model
//! believes (it no longer equals the thrust produced). This is how
//! `usv envelope` judges the linear loop at each point of its box.
//!
//! What is reported: the largest eigenvalue magnitude over straight runs at
//! 25, 50, 75 and 90 % of the top speed, normalised to the paper's 0.2 s
//! sample period, rho^(0.2 s / Ts), so that 0.9 means the same decay per
//! second at every loop rate (at 5 Hz it is the plain spectral radius).
//! Two kinds of mode are left out, both stable by construction and not
//! part of the feedback: the observer's own error modes (eigenvalue
//! e^{-alpha Ts} exactly when the nominal loop decouples them, removed only
//! where they appear unchanged; a mode the coupling moves is kept), and the
//! slow current estimate of the current variant (held, i.e. the observer is
//! linearised as the paper's).

use nalgebra::{DMatrix, DVector, Vector2, Vector3};

use super::{ControlInput, IdaPbcController, IdaPbcGains};
use crate::VesselState;
use crate::allocation::{LagInterval, ThrusterLag, lag_lead};
use crate::guidance::RefSample;
use crate::model::VesselParams;
use crate::observer::{AppliedThrust, DisturbanceObserver, ObserverSnapshot};

/// Largest accepted normalised spectral radius.
pub const RADIUS_MAX: f64 = 0.9;

/// Period the radius is normalised to, s (the paper's 5 Hz sensor rate).
pub const REFERENCE_PERIOD_S: f64 = 0.2;

/// Fractions of the top speed the loop is linearised at.
pub const SPEED_FRACTIONS: [f64; 4] = [0.25, 0.5, 0.75, 0.9];

/// What the linearised loop is made of.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopSpec {
    /// IDA-PBC gains.
    pub gains: IdaPbcGains,
    /// Observer gains alpha [u, v, r], 1/s (None: observer off).
    pub alpha_per_s: Option<Vector3<f64>>,
    /// The nominal model (with its thruster time constant).
    pub model: VesselParams,
    /// Control loop rate, Hz.
    pub loop_rate_hz: f64,
    /// Time constant of a low-pass on the yaw rate the loop is fed, s (0: none).
    pub rate_filter_s: f64,
    /// The boat the loop really flies, when it is not the nominal model
    /// (robustness analysis over the envelope's box); None: the nominal model.
    pub truth: Option<TruthPlant>,
    /// ALLOC_LAG_COMP: the command's lead over the thruster model
    /// ([`crate::allocation::lag_lead`]), [0, 1].
    pub lag_comp: f64,
    /// NAV_PREDICT: share of a period the law's state is predicted ahead
    /// ([`crate::pipeline::predict_state`]), [0, 1].
    pub predict_share: f64,
}

/// A plant that differs from the controller's model: the law, the observer
/// and its thruster model keep `LoopSpec::model`; the hull moves by `hull`
/// (its masses and dampings) and `coupling` (the sway-yaw terms the
/// nominal model has not), its thrusters lag by `hull.thruster_tau_s` and
/// give `thrust_scale` times what is asked.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthPlant {
    /// The real hull and thruster time constant.
    pub hull: VesselParams,
    /// Real thrust over commanded thrust (both sides).
    pub thrust_scale: f64,
    /// The real hull's sway-yaw couplings (zero: a diagonal hull).
    pub coupling: SwayYawCoupling,
}

/// Sway-yaw couplings of a hull whose hydrodynamic centre is off its CG
/// (Fossen 2021, ch. 6, port-starboard symmetry): M gets m23 = m32 off its
/// diagonal, C_A the m23 r terms, D the cross dampings d23 and d32. The
/// simulator's hull carries them; the paper's model (eq. 6) does not.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SwayYawCoupling {
    /// Sway-yaw added mass m23 = -Y_rdot = -N_vdot, kg m.
    pub m23_kg_m: f64,
    /// Sway force per yaw rate d23 = -Y_r, N s.
    pub d23_n_s: f64,
    /// Yaw moment per sway velocity d32 = -N_v, N s.
    pub d32_n_s: f64,
}

impl SwayYawCoupling {
    /// nu_dot = M^-1 (tau + f(nu)) of `hull` with these couplings added: f
    /// gains -(m23 r) r in surge and -m23 u r in yaw (C_A), -d23 r and
    /// -d32 v (D); the sway-yaw block [[m22, m23], [m23, m33]] is inverted.
    pub fn acceleration(
        &self,
        hull: &VesselParams,
        nu: &Vector3<f64>,
        tau: &Vector3<f64>,
    ) -> Vector3<f64> {
        let (u, v, r) = (nu.x, nu.y, nu.z);
        let c = self;
        let f = hull.drift_force(nu)
            + tau
            + Vector3::new(
                c.m23_kg_m * r * r,
                -c.d23_n_s * r,
                -c.m23_kg_m * u * r - c.d32_n_s * v,
            );
        let (m22, m23, m33) = (hull.m22_kg, c.m23_kg_m, hull.m33_kg_m2);
        let det = m22 * m33 - m23 * m23;
        Vector3::new(
            f.x / hull.m11_kg,
            (m33 * f.y - m23 * f.z) / det,
            (m22 * f.z - m23 * f.y) / det,
        )
    }
}

/// The result of [`radius`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Radius {
    /// Largest |eigenvalue| normalised to [`REFERENCE_PERIOD_S`] (module docs);
    /// infinite when the loop has no finite linearisation.
    pub normalised: f64,
    /// The plain per-sample spectral radius at the loop rate.
    pub per_sample: f64,
    /// Reference speed of the worst case, m/s.
    pub speed_m_s: f64,
}

impl Radius {
    /// True when the loop meets the margin ([`RADIUS_MAX`]).
    pub fn is_stable(&self) -> bool {
        self.normalised < RADIUS_MAX
    }
}

const N: usize = 16;

struct Loop<'a> {
    spec: &'a LoopSpec,
    ts: f64,
    speed: f64,
    controller: IdaPbcController,
}

impl Loop<'_> {
    fn reference(&self) -> RefSample {
        RefSample {
            pos_m: Vector2::zeros(),
            vel_m_s: Vector2::new(self.speed, 0.0),
            ..Default::default()
        }
    }

    /// The exact equilibrium: straight at `speed`, thrust balancing damping.
    fn equilibrium(&self) -> DVector<f64> {
        let m = &self.spec.model;
        let u = self.speed;
        let drag = |h: &VesselParams| h.d11_n_s_m * u + h.d11q_n_s2_m2 * u * u;
        // The command the truth needs; the observer's estimate makes up the
        // difference to the nominal drag (sway and yaw balance at zero).
        let (f, f_true, tauhat_u) = match &self.spec.truth {
            None => (0.5 * drag(m), 0.5 * drag(m), 0.0),
            Some(t) => {
                let need = drag(&t.hull) / t.thrust_scale;
                (0.5 * need, 0.5 * drag(&t.hull), drag(m) - need)
            }
        };
        let e_n = if self.spec.gains.cg_comp {
            0.0
        } else {
            -self.spec.gains.delta_m
        };
        let mut x = DVector::zeros(N);
        x[0] = e_n;
        x[3] = u;
        x[6] = f_true;
        x[7] = f_true;
        x[8] = f;
        x[9] = f;
        x[10] = if self.spec.alpha_per_s.is_some() {
            tauhat_u
        } else {
            0.0
        };
        x[14] = f;
        x[15] = f;
        x
    }

    /// Plant derivative in the reference-following frame, thrust `tau`.
    fn plant_rate(&self, s: &[f64; 6], tau: &Vector3<f64>) -> [f64; 6] {
        let (psi, u, v, r) = (s[2], s[3], s[4], s[5]);
        let nu = Vector3::new(u, v, r);
        let acc = match &self.spec.truth {
            Some(t) => t.coupling.acceleration(&t.hull, &nu, tau),
            None => self.spec.model.acceleration(&nu, tau),
        };
        let (sn, cs) = psi.sin_cos();
        [
            u * cs - v * sn - self.speed,
            u * sn + v * cs,
            r,
            acc.x,
            acc.y,
            acc.z,
        ]
    }

    /// One control period: plant over Ts with the held command, then the tick.
    fn map(&self, x: &DVector<f64>) -> DVector<f64> {
        let m = &self.spec.model;
        let ts = self.ts;
        let (t_lag, scale) = self
            .spec
            .truth
            .as_ref()
            .map_or((m.thruster_tau_s, 1.0), |t| {
                (t.hull.thruster_tau_s, t.thrust_scale)
            });
        let (f0, c) = ((x[6], x[7]), (x[8], x[9]));
        // What the controller's thruster model believes is produced.
        let f0_model = if self.spec.truth.is_some() {
            (x[14], x[15])
        } else {
            f0
        };
        // Thrust at time t into the interval (exact first-order response).
        let thrust_at = |t: f64| -> (f64, f64) {
            if t_lag <= 0.0 {
                return (scale * c.0, scale * c.1);
            }
            let e = (-t / t_lag).exp();
            let sc = (scale * c.0, scale * c.1);
            (sc.0 + (f0.0 - sc.0) * e, sc.1 + (f0.1 - sc.1) * e)
        };
        let tau_at = |t: f64| {
            let (l, r) = thrust_at(t);
            m.thrust_to_tau(l, r)
        };
        // 1. Plant, RK4 with sub-steps of at most 5 ms.
        let steps = (ts / 0.005).ceil().max(1.0) as usize;
        let h = ts / steps as f64;
        let mut s = [x[0], x[1], x[2], x[3], x[4], x[5]];
        for k in 0..steps {
            let t = k as f64 * h;
            let add = |a: &[f64; 6], b: &[f64; 6], w: f64| {
                let mut o = *a;
                for i in 0..6 {
                    o[i] += w * b[i];
                }
                o
            };
            let k1 = self.plant_rate(&s, &tau_at(t));
            let k2 = self.plant_rate(&add(&s, &k1, 0.5 * h), &tau_at(t + 0.5 * h));
            let k3 = self.plant_rate(&add(&s, &k2, 0.5 * h), &tau_at(t + 0.5 * h));
            let k4 = self.plant_rate(&add(&s, &k3, h), &tau_at(t + h));
            for i in 0..6 {
                s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        // 2. The estimator's rate low-pass (exact for a rate held over Ts).
        let r_prev_meas = x[13];
        let r_meas = if self.spec.rate_filter_s > 0.0 {
            let a = (-ts / self.spec.rate_filter_s).exp();
            a * r_prev_meas + (1.0 - a) * s[5]
        } else {
            s[5]
        };
        // 3. The observer: thrust model over the interval, then the real update.
        let mut lag = ThrusterLag::new(m);
        lag.set_applied(f0_model);
        let interval: LagInterval = lag.advance_interval(c, ts);
        let nu_meas = Vector3::new(s[3], s[4], r_meas);
        let tauhat = match self.spec.alpha_per_s {
            Some(alpha) => {
                let mut o = DisturbanceObserver::new(alpha, m.clone())
                    .expect("alpha validated by the caller");
                o.restore(&ObserverSnapshot {
                    estimate_n: Vector3::new(x[10], x[11], x[12]),
                    body_n: Vector3::zeros(),
                    current_ne_m_s: Vector2::zeros(),
                    prev: Some((Vector3::new(x[3], x[4], r_prev_meas), x[2])),
                });
                o.step_interval_at(s[2], &nu_meas, &AppliedThrust::from_lag(m, &interval), ts)
            }
            None => Vector3::zeros(),
        };
        // 4. The law, allocated without limits (eq. 9 inverted), on the
        // state predicted NAV_PREDICT of a period ahead (in these moving
        // coordinates the straight reference stays at the origin, so the
        // prediction's north moves back by U h).
        let mut state = VesselState {
            north_m: s[0],
            east_m: s[1],
            psi_rad: s[2],
            u_m_s: s[3],
            v_m_s: s[4],
            r_rad_s: r_meas,
        };
        let h = self.spec.predict_share * ts;
        if h > 0.0 {
            state = crate::pipeline::predict_state(m, &state, interval.mean_n, &tauhat, h);
            state.north_m -= self.speed * h;
        }
        let input = ControlInput {
            state,
            reference: self.reference(),
            disturbance_n: tauhat,
        };
        let (tau_u, tau_r) = self
            .controller
            .compute(&input)
            .map_or((f64::NAN, f64::NAN), |t| (t.tau_u_n, t.tau_r_n_m));
        let b = m.thruster_spacing_m;
        let f_model = interval.end_n;
        let cmd = lag_lead(
            (0.5 * tau_u + tau_r / b, 0.5 * tau_u - tau_r / b),
            f_model,
            m.thruster_tau_s,
            ts,
            self.spec.lag_comp,
            (f64::INFINITY, f64::INFINITY),
        );
        let f_end = if self.spec.truth.is_some() {
            thrust_at(ts)
        } else {
            f_model
        };
        DVector::from_vec(vec![
            s[0], s[1], s[2], s[3], s[4], s[5], f_end.0, f_end.1, cmd.0, cmd.1, tauhat.x, tauhat.y,
            tauhat.z, r_meas, f_model.0, f_model.1,
        ])
    }

    /// Eigenvalue magnitudes of the one-period map's Jacobian at the equilibrium.
    fn spectrum(&self) -> Option<Vec<f64>> {
        let x0 = self.equilibrium();
        let mut jac = DMatrix::zeros(N, N);
        for j in 0..N {
            let h = 1e-6 * x0[j].abs().max(1.0);
            let (mut xp, mut xm) = (x0.clone(), x0.clone());
            xp[j] += h;
            xm[j] -= h;
            let col = (self.map(&xp) - self.map(&xm)) / (2.0 * h);
            if !col.iter().all(|v| v.is_finite()) {
                return None;
            }
            jac.set_column(j, &col);
        }
        // A bounded number of QR sweeps: a loop that far from stable may not
        // converge, and then it has no margin either.
        let schur = nalgebra::linalg::Schur::try_new(jac, 1e-12, 10_000)?;
        let mut mags: Vec<f64> = schur
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .collect();
        // The observer's own error modes, where the loop leaves them unchanged.
        if let Some(alpha) = self.spec.alpha_per_s {
            for a in alpha.iter() {
                let phi = (-a * self.ts).exp();
                if let Some(i) = mags.iter().position(|m| (m - phi).abs() < 1e-5) {
                    mags.swap_remove(i);
                }
            }
        }
        // Without a filter, r_f is a copy of r: its row adds an exact zero eigenvalue.
        Some(mags)
    }
}

/// Spectral radius of the sampled IDA-PBC loop `spec` (module docs).
pub fn radius(spec: &LoopSpec) -> Radius {
    let top = spec.model.max_speed_m_s();
    let top = if top.is_finite() { top } else { 3.0 };
    let speeds: Vec<f64> = SPEED_FRACTIONS.iter().map(|f| f * top).collect();
    radius_at(spec, &speeds)
}

/// As [`radius`], the worst over straight runs at `speeds_m_s`.
pub fn radius_at(spec: &LoopSpec, speeds_m_s: &[f64]) -> Radius {
    let ts = 1.0 / spec.loop_rate_hz;
    let mut worst = Radius {
        normalised: 0.0,
        per_sample: 0.0,
        speed_m_s: 0.0,
    };
    let Ok(mut controller) = IdaPbcController::new(spec.gains, spec.model.clone()) else {
        return Radius {
            normalised: f64::INFINITY,
            per_sample: f64::INFINITY,
            speed_m_s: 0.0,
        };
    };
    for &speed in speeds_m_s {
        // Prime the CG-compensation states on the straight reference: they
        // depend on the reference only, so they are inputs of the loop.
        controller.reset_for(speed);
        let l = Loop {
            spec,
            ts,
            speed,
            controller: controller.clone(),
        };
        let per_sample = l
            .spectrum()
            .and_then(|m| m.into_iter().reduce(f64::max))
            .unwrap_or(f64::INFINITY);
        let normalised = if per_sample.is_finite() {
            per_sample.powf(REFERENCE_PERIOD_S / ts)
        } else {
            f64::INFINITY
        };
        if normalised.is_nan() || normalised > worst.normalised {
            worst = Radius {
                normalised,
                per_sample,
                speed_m_s: speed,
            };
        }
    }
    worst
}

#[cfg(test)]
mod tests {
    use nalgebra::{Vector2, Vector3};

    use super::*;
    use crate::allocation::Allocator;
    use crate::control::test_plant::{Feed, Loop as SimLoop};

    fn spec(gains: IdaPbcGains, loop_rate_hz: f64) -> LoopSpec {
        LoopSpec {
            gains,
            alpha_per_s: Some(Vector3::repeat(1.5)),
            model: VesselParams::default(),
            loop_rate_hz,
            rate_filter_s: 0.0,
            truth: None,
            lag_comp: 0.0,
            predict_share: 0.0,
        }
    }

    fn gains(kd: f64, s22_u: f64, s22_r: f64) -> IdaPbcGains {
        IdaPbcGains {
            kd1: kd,
            kd2: kd,
            s22_u,
            s22_r,
            ..IdaPbcGains::default()
        }
    }

    /// Largest CG distance to a straight reference north at `speed` over
    /// [from, to) s, the nominal RK4 plant with its 0.1 s thruster lag, the
    /// observer and no thrust limits, started 0.1 m to the side at 3 degrees.
    fn simulated_error(spec: &LoopSpec, speed: f64, from: f64, to: f64) -> f64 {
        let mut ctrl = IdaPbcController::new(spec.gains, spec.model.clone()).unwrap();
        let reference = move |t: f64| RefSample {
            pos_m: Vector2::new(speed * t, 0.0),
            vel_m_s: Vector2::new(speed, 0.0),
            ..Default::default()
        };
        let none = |_t: f64| Vector3::zeros();
        let dt = 1.0 / spec.loop_rate_hz;
        let mut lp = SimLoop {
            feed: Feed::Interval,
            model: spec.model.clone(),
            ctrl: &mut ctrl,
            observer: spec
                .alpha_per_s
                .map(|a| DisturbanceObserver::new(a, spec.model.clone()).unwrap()),
            allocator: Allocator::ideal(&spec.model),
            lag: ThrusterLag::new(&spec.model),
            ctrl_dt_s: dt,
            plant_dt_s: dt / (dt / 0.005).ceil(),
            reference: &reference,
            disturbance: &none,
        };
        let s0 = VesselState {
            east_m: 0.1,
            psi_rad: 3f64.to_radians(),
            u_m_s: speed,
            ..Default::default()
        };
        lp.run(s0, to)
            .iter()
            .filter(|r| r.t_s >= from)
            .map(|r| {
                let e = r.cg_error_m();
                if e.is_finite() { e } else { f64::INFINITY }
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn shipped_gains_pass_at_every_loop_rate_of_the_envelope() {
        for hz in [5.0, 10.0, 20.0, 50.0] {
            let r = radius(&spec(IdaPbcGains::default(), hz));
            assert!(r.is_stable(), "{hz} Hz: {r:?}");
        }
    }

    #[test]
    fn kd_2_at_5_hz_is_refused() {
        // Passes the single velocity-loop pole check, diverges in simulation.
        let r = radius(&spec(gains(2.0, -500.0, -60.0), 5.0));
        assert!(!r.is_stable(), "{r:?}");
    }

    #[test]
    fn paper_experimental_gains_at_5_hz_are_refused() {
        // Kd 0.5, S22 diag(-500, 0, -300) (sec. 5.3), at the boat's 5 Hz.
        let g = IdaPbcGains {
            cg_comp: false,
            ..gains(0.5, -500.0, -300.0)
        };
        let r = radius(&spec(g, 5.0));
        assert!(!r.is_stable(), "{r:?}");
    }

    #[test]
    fn a_slow_rate_filter_in_the_loop_raises_the_radius() {
        let plain = radius(&spec(IdaPbcGains::default(), 5.0));
        let mut filtered = spec(IdaPbcGains::default(), 5.0);
        filtered.rate_filter_s = 0.2;
        let f = radius(&filtered);
        assert!(f.normalised > plain.normalised, "{plain:?} vs {f:?}");
    }

    /// The check against simulation on a grid of gains and rates: where the
    /// radius says unstable (> 1) the simulated error grows; where it says
    /// stable with margin (< 0.9) the error falls below a tenth of the start
    /// within 30 s of 0.2 s periods.
    #[test]
    fn radius_agrees_with_simulation_on_a_grid() {
        let mut checked = (0, 0);
        for hz in [5.0, 10.0, 50.0] {
            for kd in [0.5, 1.2, 2.0, 3.0] {
                for s22_r in [-30.0, -60.0, -150.0, -300.0] {
                    let sp = spec(gains(kd, -500.0, s22_r), hz);
                    let r = radius(&sp);
                    let speed = r.speed_m_s.max(0.5);
                    let late = simulated_error(&sp, speed, 25.0, 30.0);
                    if r.per_sample > 1.0 + 1e-6 {
                        assert!(
                            late > 0.1,
                            "{hz} Hz kd {kd} s22_r {s22_r}: {r:?}, late error {late}"
                        );
                        checked.1 += 1;
                    } else if r.is_stable() {
                        assert!(
                            late < 0.01,
                            "{hz} Hz kd {kd} s22_r {s22_r}: {r:?}, late error {late}"
                        );
                        checked.0 += 1;
                    }
                }
            }
        }
        assert!(
            checked.0 >= 5 && checked.1 >= 5,
            "grid too one-sided: {checked:?}"
        );
    }

    fn truth_spec(hull: VesselParams, thrust_scale: f64, hz: f64) -> LoopSpec {
        LoopSpec {
            truth: Some(TruthPlant {
                hull,
                thrust_scale,
                coupling: SwayYawCoupling::default(),
            }),
            ..spec(IdaPbcGains::default(), hz)
        }
    }

    #[test]
    fn a_truth_equal_to_the_model_gives_the_nominal_radius() {
        for hz in [5.0, 50.0] {
            let nominal = radius_at(&spec(IdaPbcGains::default(), hz), &[0.8, 1.6]);
            let same = radius_at(&truth_spec(VesselParams::default(), 1.0, hz), &[0.8, 1.6]);
            assert!(
                (nominal.normalised - same.normalised).abs() < 1e-6,
                "{hz} Hz: {nominal:?} vs {same:?}"
            );
        }
    }

    #[test]
    fn a_heavier_hull_on_slower_weaker_thrusters_raises_the_radius() {
        // The envelope's heavy hull (inertia x1.5, damping x0.7) with its
        // 0.35 s thrusters at x0.75 under the law and observer built on the
        // 0.1 s nominal model: the plant, not the model, must move the loop.
        let nominal = radius_at(&spec(IdaPbcGains::default(), 50.0), &[1.8]);
        let hull = VesselParams {
            m11_kg: 72.6 * 1.5,
            m22_kg: 165.0 * 1.5,
            m33_kg_m2: 53.5 * 1.5,
            d11_n_s_m: 70.0 * 0.7,
            d22_n_s_m: 120.0 * 0.7,
            d33_n_m_s: 42.7 * 0.7,
            thruster_tau_s: 0.35,
            ..VesselParams::default()
        };
        let slow = radius_at(&truth_spec(hull, 0.75, 50.0), &[1.8]);
        assert!(nominal.is_stable(), "{nominal:?}");
        assert!(
            slow.normalised > nominal.normalised + 0.05,
            "{nominal:?} vs {slow:?}"
        );
    }
}
