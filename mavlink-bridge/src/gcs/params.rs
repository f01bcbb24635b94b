//! Parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET,
//! all answered with PARAM_VALUE (REAL32). A refused PARAM_SET is answered
//! with the old value, after a STATUSTEXT saying why (the vehicle announces it).

use mavlink::dialects::common::{
    MavMessage, MavParamError, MavParamType, PARAM_ERROR_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA, PARAM_VALUE_DATA,
};

use super::{Out, Service};
use crate::link::PeerId;

/// A parameter name from a 16-byte, NUL-padded field.
pub fn param_name(id: &[u8]) -> String {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

fn value_msg(name: &str, value: f32, index: usize, count: usize) -> MavMessage {
    let mut id = [0u8; 16];
    let b = name.as_bytes();
    let n = b.len().min(16);
    id[..n].copy_from_slice(&b[..n]);
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value,
        param_count: count as u16,
        param_index: index as u16,
        param_id: id.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

impl Service {
    pub(super) fn param_list(&mut self, peer: PeerId) -> Vec<Out> {
        let list = self.vehicle.lock().param_list();
        let n = list.len();
        list.iter()
            .enumerate()
            .map(|(i, (name, v))| Out::to(peer, value_msg(name, *v, i, n)))
            .collect()
    }

    pub(super) fn param_read(
        &mut self,
        now_s: f64,
        peer: PeerId,
        m: &PARAM_REQUEST_READ_DATA,
    ) -> Vec<Out> {
        let list = self.vehicle.lock().param_list();
        let n = list.len();
        let found = if m.param_index >= 0 {
            let i = m.param_index as usize;
            list.get(i).map(|(name, v)| (i, name.to_string(), *v))
        } else {
            let want = param_name(&m.param_id[..]);
            list.iter()
                .position(|(name, _)| *name == want)
                .map(|i| (i, list[i].0.to_string(), list[i].1))
        };
        match found {
            Some((i, name, v)) => vec![Out::to(peer, value_msg(&name, v, i, n))],
            None => {
                let what = if m.param_index >= 0 {
                    format!("index {}", m.param_index)
                } else {
                    param_name(&m.param_id[..])
                };
                self.vehicle.lock().announce(
                    now_s,
                    autopilot::vehicle::Severity::Warning,
                    format!("Param {what} does not exist"),
                );
                Vec::new()
            }
        }
    }

    pub(super) fn param_set(&mut self, now_s: f64, peer: PeerId, m: &PARAM_SET_DATA) -> Vec<Out> {
        let name = param_name(&m.param_id[..]);
        let mut v = self.vehicle.lock();
        let result = v.param_set(now_s, &name, m.param_value);
        let list = v.param_list();
        drop(v);
        let n = list.len();
        let index_of = |k: &str| list.iter().position(|(p, _)| *p == k);
        match result {
            // Accepted: every ground station learns each changed value
            // (IDA_KD1 and IDA_KD2 move together). A set to the current
            // value changes nothing but is still answered.
            Ok(changed) => {
                let mut out: Vec<Out> = changed
                    .iter()
                    .filter_map(|(k, val)| index_of(k).map(|i| Out::all(value_msg(k, *val, i, n))))
                    .collect();
                if out.is_empty()
                    && let Some(i) = index_of(&name)
                {
                    out.push(Out::to(peer, value_msg(&name, list[i].1, i, n)));
                }
                out
            }
            // Refused: the requester gets the old value back (the vehicle
            // has announced why by STATUSTEXT). An unknown name has no value
            // to send: PARAM_ERROR says so.
            Err(_) => match index_of(&name) {
                Some(i) => vec![Out::to(peer, value_msg(&name, list[i].1, i, n))],
                None => vec![Out::to(
                    peer,
                    MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
                        param_index: -1,
                        target_system: 0,
                        target_component: 0,
                        param_id: m.param_id,
                        error: MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
                    }),
                )],
            },
        }
    }
}
