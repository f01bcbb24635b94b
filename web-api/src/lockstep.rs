//! The real [`Vehicle`] behind the web API in lockstep time, for the router
//! tests and the demo server (`cargo run -p web-api --example fake_server`).
//!
//! Every rule (arming checks, modes, trajectory upload and start, the
//! texts the vehicle announces) is `autopilot::vehicle::Vehicle`'s, reached
//! through [`HandleApi`], the adapter `usv` serves. Only the plant is
//! stood in for: a kinematic boat that, while armed with a reference,
//! closes on it (first order, 1 s) and reports a healthy estimate. Time
//! advances only in [`LockstepVehicle::step`], so tests see no wall clock.
//! It is not a simulator: the rigid-body plant and the controller live in
//! the `usv` binary.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

use autopilot::VesselState;
use autopilot::geo::{GeoPoint, to_global};
use autopilot::model::VesselParams;
use autopilot::params::Params;
use autopilot::vehicle::{
    Event, MissionItem, MissionType, Mode, NavStatus, Observation, Vehicle, VehicleError,
    VehicleHandle,
};
use tokio::sync::watch;

use crate::api::{GainsRejection, TrajectoryRejection, TrajectoryState, VehicleApi};
use crate::dto::{MapInfo, ShoreDto, StatusSnapshot};
use crate::gains::Gains;
use crate::handle::HandleApi;
use autopilot::guidance::TrajectorySpec;

/// MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION.
const FENCE_POLYGON_INCLUSION: u16 = 5001;

/// Home of the demo boat.
pub const HOME: GeoPoint = GeoPoint {
    lat_deg: 59.9,
    lon_deg: 10.7,
    alt_m: 0.0,
};

/// Where the boat starts, [north, east] of home, m.
pub const START_NE_M: [f64; 2] = [2.0, -4.0];

/// The inclusion fence of the demo, [north, east] vertices, m.
pub const FENCE_NE_M: [[f64; 2]; 4] = [[-30.0, -30.0], [30.0, -30.0], [30.0, 40.0], [-30.0, 40.0]];

/// The stand-in plant: where the boat is and what the estimator reports.
#[derive(Debug)]
struct Plant {
    t_s: f64,
    /// [north, east] of the CG, m.
    pos_m: [f64; 2],
    heading_rad: f64,
    vel_m_s: [f64; 2],
    nav: NavStatus,
}

impl Plant {
    fn observation(&self) -> Observation {
        let (s, c) = self.heading_rad.sin_cos();
        // Body-frame velocity from the NE one (surge along the heading).
        let u = c * self.vel_m_s[0] + s * self.vel_m_s[1];
        let v = -s * self.vel_m_s[0] + c * self.vel_m_s[1];
        Observation {
            estimate: Some(VesselState {
                north_m: self.pos_m[0],
                east_m: self.pos_m[1],
                psi_rad: self.heading_rad,
                u_m_s: u,
                v_m_s: v,
                ..Default::default()
            }),
            nav: self.nav,
            board_alive: true,
            ..Default::default()
        }
    }
}

/// A real vehicle over a kinematic boat, advanced by [`Self::step`].
pub struct LockstepVehicle {
    handle: VehicleHandle,
    api: Arc<HandleApi>,
    plant: Mutex<Plant>,
}

impl std::fmt::Debug for LockstepVehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LockstepVehicle")
            .field("plant", &*self.plant())
            .finish_non_exhaustive()
    }
}

/// The demo fence as the FENCE list a ground station would upload.
fn fence_items() -> Vec<MissionItem> {
    FENCE_NE_M
        .iter()
        .filter_map(|&[n, e]| to_global(&HOME, n, e).ok())
        .map(|g| MissionItem {
            command: FENCE_POLYGON_INCLUSION,
            params: [FENCE_NE_M.len() as f32, 0.0, 0.0, 0.0],
            ..MissionItem::waypoint(g.lat_deg, g.lon_deg)
        })
        .collect()
}

impl LockstepVehicle {
    /// A disarmed vehicle in MANUAL at [`START_NE_M`] of [`HOME`] with a
    /// healthy estimate at t = 0, default parameters and hull, the demo
    /// fence and a pier on the map; `runs_dir` is served by `/api/runs`.
    pub fn new(runs_dir: Option<PathBuf>) -> Arc<Self> {
        let mut v = Vehicle::new(HOME, Params::default(), VesselParams::default());
        let plant = Plant {
            t_s: 0.0,
            pos_m: START_NE_M,
            heading_rad: 0.0,
            vel_m_s: [0.0, 0.0],
            nav: NavStatus::ok(0.05),
        };
        v.observe(0.0, &plant.observation());
        // The fence is a valid list by construction; a refusal would only
        // leave the map without it.
        if let Err(e) = v.replace_mission(0.0, MissionType::Fence, fence_items()) {
            tracing::warn!("demo fence refused: {e}");
        }
        let handle = VehicleHandle::new(v);
        let shore = vec![ShoreDto {
            name: Some("pier".into()),
            points_m: vec![[25.0, -25.0], [35.0, -25.0], [35.0, 10.0], [25.0, 10.0]],
            closed: true,
        }];
        let api = HandleApi::new(handle.clone(), runs_dir, shore);
        Arc::new(Self {
            handle,
            api,
            plant: Mutex::new(plant),
        })
    }

    fn plant(&self) -> MutexGuard<'_, Plant> {
        // The plant is plain numbers, consistent after any panic: keep going.
        self.plant.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The vehicle itself (what MAVLink would reach).
    pub fn handle(&self) -> &VehicleHandle {
        &self.handle
    }

    /// What the estimator reports from the next [`Self::step`] on (for
    /// instance an unhealthy one, to see the arming check refuse).
    pub fn set_nav(&self, nav: NavStatus) {
        let mut p = self.plant();
        let t = p.t_s;
        p.nav = nav;
        self.handle.lock().observe(t, &p.observation());
        drop(p);
        self.api.publish();
    }

    /// Advances vehicle time by `dt_s`: while armed with a reference, the
    /// boat closes on it (first order, 1 s); the vehicle observes the new
    /// state and one snapshot is published.
    pub fn step(&self, dt_s: f64) {
        {
            let mut p = self.plant();
            p.t_s += dt_s;
            let t = p.t_s;
            let mut v = self.handle.lock();
            let target = if v.armed() { v.reference_at(t) } else { None };
            match target {
                Some(r) => {
                    let vel = [
                        r.vel_m_s.x + (r.pos_m.x - p.pos_m[0]),
                        r.vel_m_s.y + (r.pos_m.y - p.pos_m[1]),
                    ];
                    p.vel_m_s = vel;
                    p.pos_m[0] += vel[0] * dt_s;
                    p.pos_m[1] += vel[1] * dt_s;
                    if vel[0].hypot(vel[1]) > 0.05 {
                        p.heading_rad = vel[1].atan2(vel[0]);
                    }
                }
                None => p.vel_m_s = [0.0, 0.0],
            }
            v.observe(t, &p.observation());
        }
        self.api.publish();
    }
}

impl VehicleApi for LockstepVehicle {
    fn status(&self) -> StatusSnapshot {
        self.api.status()
    }
    fn subscribe_telemetry(&self) -> watch::Receiver<StatusSnapshot> {
        self.api.subscribe_telemetry()
    }
    fn events_since(&self, cursor: u64) -> (Vec<Event>, u64) {
        self.api.events_since(cursor)
    }
    fn latest_event_seq(&self) -> u64 {
        self.api.latest_event_seq()
    }
    fn map_info(&self) -> MapInfo {
        self.api.map_info()
    }
    fn gains(&self) -> Gains {
        self.api.gains()
    }
    fn set_gains(&self, gains: Gains) -> Result<Gains, GainsRejection> {
        self.api.set_gains(gains)
    }
    fn trajectory(&self) -> TrajectoryState {
        self.api.trajectory()
    }
    fn upload_trajectory(
        &self,
        spec: TrajectorySpec,
        start: bool,
    ) -> Result<(), TrajectoryRejection> {
        self.api.upload_trajectory(spec, start)
    }
    fn start_trajectory(&self) -> Result<(), VehicleError> {
        self.api.start_trajectory()
    }
    fn arm(&self, force: bool) -> Result<(), VehicleError> {
        self.api.arm(force)
    }
    fn disarm(&self) -> Result<(), VehicleError> {
        self.api.disarm()
    }
    fn start_ident(&self) -> Result<(), VehicleError> {
        self.api.start_ident()
    }
    fn set_mode(&self, mode: Mode) -> Result<(), VehicleError> {
        self.api.set_mode(mode)
    }
    fn runs_dir(&self) -> Option<PathBuf> {
        self.api.runs_dir()
    }
}
