//! The mission store as the vehicle keeps it: the MISSION, FENCE and RALLY
//! lists (upload, clear, opaque ids) and what is stored across restarts.

use serde::{Deserialize, Serialize};

use super::executor::MissionRun;
use super::{
    GeoPoint, MAX_RANGE_M, MissionError, MissionItem, MissionType, Mode, Severity, Vehicle, deps,
    mission,
};

/// Mission, fence, rally and home as stored across restarts.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StoredPlans {
    /// Home (RTL target).
    pub home: Option<GeoPoint>,
    /// MISSION items (home not included).
    #[serde(default)]
    pub mission: Vec<MissionItem>,
    /// FENCE items.
    #[serde(default)]
    pub fence: Vec<MissionItem>,
    /// RALLY items.
    #[serde(default)]
    pub rally: Vec<MissionItem>,
}

impl Vehicle {
    /// The items of one list.
    pub fn mission(&self, mission_type: MissionType) -> &[MissionItem] {
        match mission_type {
            MissionType::Mission => &self.mission,
            MissionType::Fence => &self.fence_items,
            MissionType::Rally => &self.rally_items,
        }
    }

    /// Checks one incoming item (used by the upload protocol per item).
    pub fn check_mission_item(
        &self,
        seq: u16,
        item: &MissionItem,
        mission_type: MissionType,
    ) -> Result<(), MissionError> {
        mission::check_item(seq, item, mission_type)
    }

    /// Replaces a whole list after checking it; on refusal nothing changes.
    pub fn replace_mission(
        &mut self,
        t_s: f64,
        mission_type: MissionType,
        items: Vec<MissionItem>,
    ) -> Result<(), MissionError> {
        if mission_type == MissionType::Rally && !items.is_empty() {
            return Err(MissionError::UnsupportedCommand {
                seq: 0,
                command: items[0].command,
                mission_type,
            });
        }
        mission::check_list(&items, mission_type)?;
        self.check_range(&items)?;
        let n = items.len();
        match mission_type {
            MissionType::Mission => {
                self.active_trajectory = None;
                self.mission = items;
                self.run = MissionRun::default();
                self.mission_version = self.mission_version.wrapping_add(1);
                if self.mode == Mode::Auto {
                    self.replan = true;
                }
            }
            MissionType::Fence => {
                let origin = self.origin;
                self.fence = mission::build_fence(&items, |lat, lon| {
                    deps::to_ne(&origin, &GeoPoint::new(lat, lon, 0.0)).unwrap_or_default()
                });
                self.fence_items = items;
            }
            MissionType::Rally => self.rally_items = items,
        }
        self.say(
            t_s,
            Severity::Info,
            format!("{mission_type:?} received: {n} items"),
        );
        Ok(())
    }

    /// Every positioned item must map into the local frame within [`MAX_RANGE_M`].
    fn check_range(&self, items: &[MissionItem]) -> Result<(), MissionError> {
        for (i, it) in items.iter().enumerate() {
            if it.x == 0 && it.y == 0 {
                continue; // items without a position (checked per item)
            }
            let p = GeoPoint::new(it.lat_deg(), it.lon_deg(), 0.0);
            if deps::to_ne(&self.origin, &p).is_none_or(|ne| ne.norm() > MAX_RANGE_M) {
                return Err(MissionError::InvalidParam {
                    seq: i as u16,
                    param: 5,
                    value: it.lat_deg(),
                    reason: "position farther than 100 km from the origin",
                });
            }
        }
        Ok(())
    }

    /// MISSION_CLEAR_ALL for one list.
    pub fn clear_mission(&mut self, t_s: f64, mission_type: MissionType) {
        // An empty list always passes the checks.
        let _ = self.replace_mission(t_s, mission_type, Vec::new());
        if mission_type == MissionType::Mission && self.mode == Mode::Auto {
            // ArduPilot holds position when the mission disappears under it.
            self.enter_mode(t_s, Mode::Loiter);
        }
    }

    /// Number of accepted mission uploads (changes whenever the mission does).
    pub fn mission_version(&self) -> u32 {
        self.mission_version
    }

    /// The opaque id of one list (MISSION_ACK / MISSION_COUNT opaque_id,
    /// MISSION_CURRENT mission_id, fence_id, rally_points_id): a hash of its
    /// items, so it changes whenever the list does and stays the same across
    /// restarts; 0 = no list of this type, as the protocol defines.
    pub fn plan_id(&self, mission_type: MissionType) -> u32 {
        let items = self.mission(mission_type);
        if items.is_empty() {
            return 0;
        }
        // FNV-1a over the stored fields.
        let mut h: u32 = 0x811c_9dc5;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= u32::from(*b);
                h = h.wrapping_mul(0x0100_0193);
            }
        };
        for it in items {
            eat(&it.command.to_le_bytes());
            eat(&[it.frame, u8::from(it.autocontinue)]);
            for p in it.params {
                eat(&p.to_bits().to_le_bytes());
            }
            eat(&it.x.to_le_bytes());
            eat(&it.y.to_le_bytes());
            eat(&it.z.to_bits().to_le_bytes());
        }
        h.max(1)
    }

    /// Mission, fence, rally and home, for storing across restarts.
    pub fn stored_plans(&self) -> StoredPlans {
        StoredPlans {
            // Only a home set apart from the origin (DO_SET_HOME) is kept.
            home: (self.home != self.origin).then_some(self.home),
            mission: self.mission.clone(),
            fence: self.fence_items.clone(),
            rally: self.rally_items.clone(),
        }
    }

    /// Restores what [`Vehicle::stored_plans`] gave, through the same checks
    /// as an upload; a list that fails them is skipped and named in the error.
    pub fn restore_plans(&mut self, t_s: f64, p: StoredPlans) -> Result<(), String> {
        let mut errors = Vec::new();
        if let Some(h) = p.home {
            match h.validate() {
                Ok(())
                    if deps::to_ne(&self.origin, &h).is_some_and(|ne| ne.norm() <= MAX_RANGE_M) =>
                {
                    self.home = h
                }
                Ok(()) => errors.push(format!(
                    "home {:.7}, {:.7} farther than {MAX_RANGE_M} m from the origin",
                    h.lat_deg, h.lon_deg
                )),
                Err(e) => errors.push(format!("home: {e}")),
            }
        }
        for (t, items) in [
            (MissionType::Mission, p.mission),
            (MissionType::Fence, p.fence),
            (MissionType::Rally, p.rally),
        ] {
            if !items.is_empty()
                && let Err(e) = self.replace_mission(t_s, t, items)
            {
                errors.push(format!("{t:?}: {e}"));
            }
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors.join("; "))
        }
    }
}
