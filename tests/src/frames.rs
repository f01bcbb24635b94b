//! Hand-built MAVLink frames, good and bad, for the garbage-on-the-link tests.

use crate::sitl::{GCS_COMPONENT_ID, GCS_SYSTEM_ID};

/// MAVLink 2 start-of-frame marker.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 1 start-of-frame marker.
pub const STX_V1: u8 = 0xFE;

/// A MAVLink 2 frame from the ground station with any message id and
/// payload; the CRC is computed with `extra_crc` (so an unknown id can carry
/// a CRC that is valid for whatever extra the receiver would guess).
pub fn v2_raw(seq: u8, msg_id: u32, payload: &[u8], extra_crc: u8) -> Vec<u8> {
    let len = payload.len().min(255);
    let mut f = vec![
        STX_V2,
        len as u8,
        0, // incompat flags
        0, // compat flags
        seq,
        GCS_SYSTEM_ID,
        GCS_COMPONENT_ID,
        (msg_id & 0xFF) as u8,
        ((msg_id >> 8) & 0xFF) as u8,
        ((msg_id >> 16) & 0xFF) as u8,
    ];
    f.extend_from_slice(&payload[..len]);
    let crc = mavlink::calculate_crc(&f[1..], extra_crc);
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

/// `frame` with its CRC's low byte flipped.
pub fn with_bad_crc(frame: &[u8]) -> Vec<u8> {
    let mut f = frame.to_vec();
    if let Some(last) = f.len().checked_sub(2) {
        f[last] ^= 0x5A;
    }
    f
}

/// The first `keep` bytes of `frame`.
pub fn truncated(frame: &[u8], keep: usize) -> Vec<u8> {
    frame[..keep.min(frame.len())].to_vec()
}

/// A deterministic byte source (64-bit LCG, Knuth's MMIX constants): the
/// garbage is the same on every run, so a failure reproduces.
#[derive(Clone, Debug)]
pub struct Lcg(u64);

impl Lcg {
    /// A generator from `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x9E37_79B9_7F4A_7C15)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0 ^ (self.0 >> 29)
    }

    /// `n` random bytes, with start-of-frame markers sprinkled in (1 in 16)
    /// so the decoder's resync path is exercised, not only its skip path.
    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n)
            .map(|_| {
                let r = self.next_u64();
                match r % 16 {
                    0 => STX_V2,
                    1 => STX_V1,
                    _ => (r >> 8) as u8,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
    use mavlink::{MavlinkReader, MessageData};

    #[test]
    fn v2_raw_of_a_known_message_parses_with_the_mavlink_crate() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let mut payload = [0u8; 9];
        let n = mavlink::Message::ser(&hb, mavlink::MavlinkVersion::V2, &mut payload);
        let f = v2_raw(
            7,
            HEARTBEAT_DATA::ID,
            &payload[..n],
            HEARTBEAT_DATA::EXTRA_CRC,
        );
        let mut r = MavlinkReader::new(&f[..]);
        let (h, m) = r
            .read_any_message::<MavMessage>()
            .expect("a hand-built frame with the right CRC parses");
        assert_eq!(h.sequence, 7);
        assert!(matches!(m, MavMessage::HEARTBEAT(_)));
    }

    #[test]
    fn bad_crc_frame_is_rejected_by_the_mavlink_crate() {
        let f = v2_raw(1, HEARTBEAT_DATA::ID, &[0u8; 9], HEARTBEAT_DATA::EXTRA_CRC);
        let bad = with_bad_crc(&f);
        let mut r = MavlinkReader::new(&bad[..]);
        assert!(
            r.read_any_message::<MavMessage>().is_err(),
            "a CRC-broken frame must not parse"
        );
    }

    #[test]
    fn lcg_is_deterministic() {
        assert_eq!(Lcg::new(3).bytes(64), Lcg::new(3).bytes(64));
        assert_ne!(Lcg::new(3).bytes(64), Lcg::new(4).bytes(64));
    }
}
