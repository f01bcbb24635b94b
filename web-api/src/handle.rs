//! [`VehicleApi`] on `autopilot::vehicle::VehicleHandle`: the adapter the
//! composition root can use as it is, so HTTP and MAVLink share one vehicle
//! and one validation (`Vehicle::replace_params` and `Vehicle::param_set`
//! both run `Params::validate`; `Vehicle::upload_trajectory` runs
//! `TrajectorySpec::build`).
//!
//! Commands are stamped with the vehicle time of the last observation
//! (`Vehicle::telemetry().t_s`), the clock the control loop gives the
//! vehicle: at most one control tick old.
//!
//! Telemetry: [`HandleApi::spawn_publisher`] starts a tokio task that builds
//! a [`StatusSnapshot`] from the vehicle every 100 ms of wall clock.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use autopilot::guidance::{RefSample, Reference, TrajectorySpec};
use autopilot::params::Params;
use autopilot::vehicle::{Event, Mode, PlanKind, Vehicle, VehicleError, VehicleHandle};
use nalgebra::Vector2;
use tokio::sync::watch;

use crate::api::{
    GainsRejection, TrajectoryEntry, TrajectoryRejection, TrajectorySource, TrajectoryState,
    VehicleApi,
};
use crate::dto::{
    Disturbance, Estimate, FenceZoneDto, LinkHealth, MapInfo, NePoint, ReferencePoint, ShoreDto,
    StatusSnapshot, Thrust, TrackingError,
};

/// Period of the telemetry publisher (10 Hz).
pub const PUBLISH_PERIOD: Duration = Duration::from_millis(100);

/// Ground-station link facts the vehicle does not keep; the MAVLink side
/// updates them with [`HandleApi::set_gcs_links`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GcsLinks {
    /// Ground stations heard from recently.
    pub count: u32,
    /// Seconds since the last ground-station heartbeat.
    pub last_heartbeat_s: Option<f64>,
}

/// The adapter.
pub struct HandleApi {
    handle: VehicleHandle,
    tx: watch::Sender<StatusSnapshot>,
    runs_dir: Option<PathBuf>,
    shore: Vec<ShoreDto>,
    gcs: Mutex<GcsLinks>,
    /// Built references by trajectory revision (building a long samples
    /// spec takes milliseconds: not on every GET).
    cache: Mutex<Option<(u64, TrajectoryState)>>,
}

impl std::fmt::Debug for HandleApi {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HandleApi")
            .field("runs_dir", &self.runs_dir)
            .finish_non_exhaustive()
    }
}

/// A reference known only by samples (a mission path, RTL, station keeping:
/// the vehicle builds those itself), linearly interpolated; for previews.
#[derive(Debug)]
struct Sampled {
    t_s: Vec<f64>,
    pos_m: Vec<Vector2<f64>>,
}

impl Sampled {
    fn of(r: &dyn Reference, n: usize) -> Self {
        let span = r.preview_span_s();
        let n = n.max(2);
        let t_s: Vec<f64> = (0..n).map(|i| span * i as f64 / (n - 1) as f64).collect();
        let pos_m = t_s.iter().map(|&t| r.sample(t).pos_m).collect();
        Self { t_s, pos_m }
    }
}

impl Reference for Sampled {
    fn sample(&self, t_s: f64) -> RefSample {
        let last = self.t_s.len() - 1;
        let k = self.t_s.partition_point(|&x| x <= t_s).clamp(1, last);
        let (t0, t1) = (self.t_s[k - 1], self.t_s[k]);
        let w = if t1 > t0 {
            ((t_s - t0) / (t1 - t0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        RefSample {
            pos_m: self.pos_m[k - 1] * (1.0 - w) + self.pos_m[k] * w,
            ..RefSample::default()
        }
    }

    fn duration_s(&self) -> Option<f64> {
        self.t_s.last().copied()
    }
}

/// Names of the active failsafes.
fn failsafe_names(v: &Vehicle) -> Vec<String> {
    let f = v.failsafes();
    [
        (f.gcs, "gcs_lost"),
        (f.board, "board_lost"),
        (f.sensors, "sensors_lost"),
        (f.ekf, "estimate_uncertain"),
        (f.fence, "geofence"),
        (f.collision, "collision"),
        (f.battery, "battery_low"),
    ]
    .into_iter()
    .filter(|(on, _)| *on)
    .map(|(_, n)| n.to_owned())
    .collect()
}

/// The snapshot of `v` now.
pub fn snapshot_of(v: &Vehicle, gcs: GcsLinks) -> StatusSnapshot {
    let tel = v.telemetry();
    let obs = &tel.observation;
    let params = v.params();
    let model = v.model();
    let delta = params.ida_pbc.delta_m;
    let estimate = obs.estimate.map(|e| Estimate {
        north_m: e.north_m,
        east_m: e.east_m,
        lat_deg: tel.position_geo.map(|g| g.lat_deg),
        lon_deg: tel.position_geo.map(|g| g.lon_deg),
        heading_deg: e.psi_rad.to_degrees().rem_euclid(360.0),
        u_m_s: e.u_m_s,
        v_m_s: e.v_m_s,
        r_rad_s: e.r_rad_s,
        speed_m_s: tel.ground_speed_m_s,
        healthy: obs.nav.arm_ok(),
    });
    // The look-ahead point of the IDA-PBC law sits delta ahead of the CG.
    let lookahead = obs.estimate.map(|e| NePoint {
        north_m: e.north_m + delta * e.psi_rad.cos(),
        east_m: e.east_m + delta * e.psi_rad.sin(),
    });
    let plan_t0 = v.plan().map(|p| p.t0_s);
    let reference = tel.reference.map(|r| ReferencePoint {
        north_m: r.pos_m.x,
        east_m: r.pos_m.y,
        vel_north_m_s: r.vel_m_s.x,
        vel_east_m_s: r.vel_m_s.y,
        t_s: plan_t0.map_or(0.0, |t0| tel.t_s - t0),
    });
    let tracking_error = match (&reference, &estimate, &lookahead) {
        (Some(r), Some(e), Some(la)) => Some(TrackingError {
            cg_m: (e.north_m - r.north_m).hypot(e.east_m - r.east_m),
            lookahead_m: (la.north_m - r.north_m).hypot(la.east_m - r.east_m),
            north_m: e.north_m - r.north_m,
            east_m: e.east_m - r.east_m,
        }),
        _ => None,
    };
    StatusSnapshot {
        time_s: tel.t_s,
        mode: v.mode().into(),
        armed: v.armed(),
        controller: params.controller.name().to_owned(),
        estimate,
        reference,
        lookahead,
        tracking_error,
        disturbance: obs.disturbance_n.map(|d| Disturbance {
            surge_n: d.x,
            sway_n: d.y,
            yaw_n_m: d.z,
        }),
        thrust: Thrust {
            left_n: obs.thrust_n[0],
            right_n: obs.thrust_n[1],
            left_applied_n: None,
            right_applied_n: None,
            max_forward_n: model.thrust_fwd_max_n,
            max_reverse_n: model.thrust_rev_max_n,
        },
        energy_j: obs.hd_j,
        failsafes: failsafe_names(v),
        link: LinkHealth {
            board_alive: obs.board_alive,
            board_last_s: None,
            gnss_ok: obs.nav.gnss_ok(),
            gcs_count: gcs.count,
            gcs_last_heartbeat_s: gcs.last_heartbeat_s,
        },
    }
    .sanitized()
}

impl HandleApi {
    /// The adapter on `handle`; `runs_dir` holds one folder per run, `shore`
    /// is drawn on the dashboard map (from the map file).
    pub fn new(
        handle: VehicleHandle,
        runs_dir: Option<PathBuf>,
        shore: Vec<ShoreDto>,
    ) -> Arc<Self> {
        let first = snapshot_of(&handle.lock(), GcsLinks::default());
        let (tx, _) = watch::channel(first);
        Arc::new(Self {
            handle,
            tx,
            runs_dir,
            shore,
            gcs: Mutex::new(GcsLinks::default()),
            cache: Mutex::new(None),
        })
    }

    /// Updates what the dashboard shows about ground-station links.
    pub fn set_gcs_links(&self, links: GcsLinks) {
        *self.gcs.lock().unwrap_or_else(|e| e.into_inner()) = links;
    }

    fn gcs(&self) -> GcsLinks {
        *self.gcs.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Builds and publishes one snapshot now.
    pub fn publish(&self) {
        let snap = snapshot_of(&self.handle.lock(), self.gcs());
        self.tx.send_replace(snap);
    }

    /// Starts the 10 Hz publisher on the current tokio runtime; it stops
    /// when the adapter is dropped.
    pub fn spawn_publisher(self: &Arc<Self>) -> tokio::task::JoinHandle<()> {
        let weak = Arc::downgrade(self);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(PUBLISH_PERIOD);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tick.tick().await;
                match weak.upgrade() {
                    Some(me) => me.publish(),
                    None => return,
                }
            }
        })
    }

    fn entry(
        v: &Vehicle,
        spec: &TrajectorySpec,
        revision: u64,
        elapsed_s: Option<f64>,
    ) -> Option<TrajectoryEntry> {
        // Validated when uploaded, so this builds; `None` only if the
        // limits changed meanwhile.
        let built = spec
            .build_report(&v.trajectory_limits(), Some(v.origin()))
            .or_else(|_| {
                let mut s = spec.clone();
                set_allow_infeasible(&mut s);
                s.build_report(&v.trajectory_limits(), Some(v.origin()))
            })
            .ok()?;
        Some(TrajectoryEntry {
            spec: Some(spec.clone()),
            source: TrajectorySource::Api,
            reference: Arc::from(built.reference),
            elapsed_s,
            revision,
        })
    }
}

/// The same spec with `allow_infeasible` set (to preview a spec the limits,
/// changed since its upload, would now refuse).
fn set_allow_infeasible(spec: &mut TrajectorySpec) {
    match spec {
        TrajectorySpec::Bow(s) => s.allow_infeasible = true,
        TrajectorySpec::Circle(s) => s.allow_infeasible = true,
        TrajectorySpec::Lissajous(s) => s.allow_infeasible = true,
        TrajectorySpec::Line(s) => s.allow_infeasible = true,
        TrajectorySpec::Waypoints(s) => s.allow_infeasible = true,
        TrajectorySpec::Samples(s) => s.allow_infeasible = true,
    }
}

impl VehicleApi for HandleApi {
    fn status(&self) -> StatusSnapshot {
        snapshot_of(&self.handle.lock(), self.gcs())
    }

    fn subscribe_telemetry(&self) -> watch::Receiver<StatusSnapshot> {
        self.tx.subscribe()
    }

    fn events_since(&self, cursor: u64) -> (Vec<Event>, u64) {
        self.handle.lock().events_since(cursor)
    }

    fn latest_event_seq(&self) -> u64 {
        self.handle.lock().latest_event_seq()
    }

    fn map_info(&self) -> MapInfo {
        let v = self.handle.lock();
        let home = v.home();
        MapInfo {
            home_lat_deg: Some(home.lat_deg),
            home_lon_deg: Some(home.lon_deg),
            hull_length_m: v.model().length_m,
            hull_beam_m: v.model().beam_m,
            lookahead_delta_m: Some(v.params().ida_pbc.delta_m),
            shore: self.shore.clone(),
            fence: v.fence().zones.iter().map(FenceZoneDto::from).collect(),
        }
    }

    fn gains(&self) -> Params {
        self.handle.lock().params().clone()
    }

    fn set_gains(&self, gains: Params) -> Result<Params, GainsRejection> {
        let mut v = self.handle.lock();
        let t = v.telemetry().t_s;
        v.replace_params(t, gains)?;
        Ok(v.params().clone())
    }

    fn trajectory(&self) -> TrajectoryState {
        let v = self.handle.lock();
        let rev = v.trajectory_revision();
        let plan = v.plan();
        let tracking_api = matches!(plan.map(|p| &p.kind), Some(PlanKind::Trajectory { .. }));
        let elapsed = plan.map(|p| v.telemetry().t_s - p.t0_s);
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        let mut state = match cache.as_ref() {
            Some((r, s)) if *r == rev => s.clone(),
            _ => {
                let s = TrajectoryState {
                    active: v
                        .active_trajectory()
                        .and_then(|spec| Self::entry(&v, spec, rev, None)),
                    pending: v
                        .pending_trajectory()
                        .and_then(|spec| Self::entry(&v, spec, rev, None)),
                };
                *cache = Some((rev, s.clone()));
                s
            }
        };
        drop(cache);
        if tracking_api {
            if let Some(a) = state.active.as_mut() {
                a.elapsed_s = elapsed;
            }
        } else if let Some(p) = plan {
            // A mission leg, RTL, GUIDED or station keeping is what is
            // tracked now: show it as the active one.
            let source = match (&p.kind, v.mode()) {
                (PlanKind::Hold { .. }, _) => TrajectorySource::Hold,
                (_, Mode::Rtl) => TrajectorySource::Rtl,
                (_, Mode::Guided) => TrajectorySource::Guided,
                _ => TrajectorySource::Mission,
            };
            let reference = p
                .reference()
                .map(|r| Arc::new(Sampled::of(r, 2000)) as Arc<dyn Reference>);
            if let Some(reference) = reference {
                state.active = Some(TrajectoryEntry {
                    spec: None,
                    source,
                    reference,
                    elapsed_s: elapsed,
                    revision: rev,
                });
            }
        }
        state
    }

    fn upload_trajectory(
        &self,
        spec: TrajectorySpec,
        start: bool,
    ) -> Result<(), TrajectoryRejection> {
        let mut v = self.handle.lock();
        let t = v.telemetry().t_s;
        v.upload_trajectory(t, spec)?;
        if start {
            v.start_trajectory(t)?;
        }
        Ok(())
    }

    fn start_ident(&self) -> Result<(), VehicleError> {
        let mut v = self.handle.lock();
        let t = v.telemetry().t_s;
        v.start_ident(t)
    }

    fn start_trajectory(&self) -> Result<(), VehicleError> {
        let mut v = self.handle.lock();
        let t = v.telemetry().t_s;
        v.start_trajectory(t)
    }

    fn arm(&self, force: bool) -> Result<(), VehicleError> {
        let mut v = self.handle.lock();
        let t = v.telemetry().t_s;
        v.arm(t, force)
    }

    fn disarm(&self) -> Result<(), VehicleError> {
        let mut v = self.handle.lock();
        let t = v.telemetry().t_s;
        v.disarm(t, false)
    }

    fn set_mode(&self, mode: Mode) -> Result<(), VehicleError> {
        let mut v = self.handle.lock();
        let t = v.telemetry().t_s;
        v.set_mode(t, mode)
    }

    fn runs_dir(&self) -> Option<PathBuf> {
        self.runs_dir.clone()
    }
}
