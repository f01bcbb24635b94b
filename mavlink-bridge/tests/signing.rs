//! MAVLink 2 signing over real sockets: a server with a key drops unsigned,
//! forged and replayed frames (counted), obeys signed ones, signs what it
//! sends, takes a new key by SETUP_SIGNING only over a signed link; a server
//! without a key refuses to open a non-loopback endpoint.

mod common;

use std::sync::{Arc, Mutex};

use autopilot::vehicle::VehicleHandle;
use common::*;
use mavlink::Message;
use mavlink::dialects::common::*;
use mavlink_bridge::BridgeError;
use mavlink_bridge::codec::encode_v2;
use mavlink_bridge::gcs::{GcsConfig, GcsServer, KeySink};
use mavlink_bridge::signing::{SecretKey, Signer, key_from_passphrase, timestamp_now};

const ARM: u16 = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
const REQUEST_MESSAGE: u16 = MavCmd::MAV_CMD_REQUEST_MESSAGE as u16;

fn command(cmd: MavCmd, p1: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command: cmd,
        target_system: 1,
        target_component: 1,
        confirmation: 0,
    })
}

fn arm() -> MavMessage {
    command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
}

/// A harmless command whose ACK marks "everything sent before was handled".
fn ping() -> MavMessage {
    command(MavCmd::MAV_CMD_REQUEST_MESSAGE, 148.0)
}

/// `m` as GCS 255/190, signed by `s` (None: unsigned).
fn frame(s: Option<&mut Signer>, seq: u8, m: &MavMessage) -> Vec<u8> {
    let mut b = encode_v2(seq, 255, 190, m);
    if let Some(s) = s {
        s.sign(
            &mut b,
            MavMessage::extra_crc(m.message_id()),
            timestamp_now(),
        );
    }
    b
}

/// Waits for the ACK of `cmd`; fails if an ACK of `forbidden` comes first.
async fn ack_without(c: &mut Client, cmd: u16, forbidden: u16) -> u8 {
    c.wait_for(&format!("COMMAND_ACK {cmd}"), |f| {
        if f.message_id != 77 {
            return None;
        }
        let p = f.payload_padded(10);
        let id = u16::from_le_bytes([p[0], p[1]]);
        assert_ne!(
            id, forbidden,
            "command {forbidden} was answered: it was obeyed"
        );
        (id == cmd).then_some(p[2])
    })
    .await
}

async fn signed_server(
    key: SecretKey,
    sink: Option<KeySink>,
) -> (GcsServer, Client, VehicleHandle) {
    let v = vehicle();
    let config = GcsConfig {
        signing_key: Some(key),
        on_new_key: sink,
        ..GcsConfig::default()
    };
    let s = GcsServer::spawn(&["tcpin:127.0.0.1:0".to_string()], v.clone(), config)
        .await
        .unwrap();
    let c = Client::tcp(s.local_addrs()[0]).await;
    (s, c, v)
}

#[tokio::test]
async fn unsigned_arm_refused_signed_obeyed_replay_refused() {
    let key = key_from_passphrase("harbor-test");
    let (s, mut c, v) = signed_server(key, None).await;
    let mut gcs = Signer::new(key, 1);

    // Unsigned ARM: dropped (no ACK, not armed), counted.
    c.send_bytes(&frame(None, 1, &arm())).await;
    c.send_bytes(&frame(Some(&mut gcs), 2, &ping())).await;
    let r = ack_without(&mut c, REQUEST_MESSAGE, ARM).await;
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED as u8);
    assert!(!v.lock().armed(), "an unsigned ARM must not arm");
    assert_eq!(
        s.service_stats().unsigned_dropped,
        1,
        "{:?}",
        s.service_stats()
    );

    // Signed ARM: obeyed.
    let signed_arm = frame(Some(&mut gcs), 3, &arm());
    c.send_bytes(&signed_arm).await;
    assert_eq!(c.wait_ack(ARM).await, MavResult::MAV_RESULT_ACCEPTED as u8);
    assert!(v.lock().armed());

    // The same signed frame replayed after a disarm: dropped.
    v.lock().disarm(0.0, false).unwrap();
    c.send_bytes(&signed_arm).await;
    c.send_bytes(&frame(Some(&mut gcs), 4, &ping())).await;
    ack_without(&mut c, REQUEST_MESSAGE, ARM).await;
    assert!(!v.lock().armed(), "a replayed ARM must not arm");
    let st = s.service_stats();
    assert_eq!(st.replays_refused, 1, "{st:?}");

    // Forged with another key: dropped.
    let mut wrong = Signer::new(key_from_passphrase("guess"), 1);
    c.send_bytes(&frame(Some(&mut wrong), 5, &arm())).await;
    c.send_bytes(&frame(Some(&mut gcs), 6, &ping())).await;
    ack_without(&mut c, REQUEST_MESSAGE, ARM).await;
    assert!(!v.lock().armed());
    let st = s.service_stats();
    assert_eq!(st.bad_signatures, 1, "{st:?}");
    assert_eq!(st.signed_frames, 4, "three pings and one ARM: {st:?}");
}

#[tokio::test]
async fn everything_we_send_is_signed_with_the_key() {
    let key = key_from_passphrase("harbor-test");
    let (_s, mut c, _v) = signed_server(key, None).await;
    let mut check = Signer::new(key, 9);
    let mut seen = 0;
    while seen < 5 {
        let f = c.next_frame().await.expect("frames from the server");
        assert!(f.signature.is_some(), "message {} unsigned", f.message_id);
        assert_eq!(
            check.verify(&f, timestamp_now()),
            Ok(()),
            "message {} not verifiable with the key (or timestamp not increasing)",
            f.message_id
        );
        seen += 1;
    }
}

fn setup_signing(key: SecretKey) -> MavMessage {
    MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
        initial_timestamp: timestamp_now(),
        target_system: 1,
        target_component: 1,
        secret_key: key,
    })
}

#[tokio::test]
async fn setup_signing_over_a_signed_link_changes_and_stores_the_key() {
    let (k1, k2) = (key_from_passphrase("old"), key_from_passphrase("new"));
    let stored: Arc<Mutex<Vec<SecretKey>>> = Arc::default();
    let st2 = stored.clone();
    let sink: KeySink = Arc::new(move |k| {
        st2.lock().unwrap().push(*k);
        Ok(())
    });
    let (_s, mut c, v) = signed_server(k1, Some(sink)).await;
    let mut old = Signer::new(k1, 1);
    let mut new = Signer::new(k2, 2); // its own stream: timestamps independent of `old`
    // Unsigned SETUP_SIGNING: dropped like any unsigned frame.
    c.send_bytes(&frame(None, 1, &setup_signing(k2))).await;
    c.send_bytes(&frame(Some(&mut old), 2, &ping())).await;
    ack_without(&mut c, REQUEST_MESSAGE, ARM).await;
    assert!(stored.lock().unwrap().is_empty());
    // Signed with the current key: the new key is in use and stored.
    c.send_bytes(&frame(Some(&mut old), 3, &setup_signing(k2)))
        .await;
    c.send_bytes(&frame(Some(&mut new), 4, &ping())).await;
    ack_without(&mut c, REQUEST_MESSAGE, ARM).await;
    assert_eq!(*stored.lock().unwrap(), vec![k2]);
    // The old key no longer commands the vehicle.
    c.send_bytes(&frame(Some(&mut old), 5, &arm())).await;
    c.send_bytes(&frame(Some(&mut new), 6, &ping())).await;
    ack_without(&mut c, REQUEST_MESSAGE, ARM).await;
    assert!(!v.lock().armed());
    // An all-zero key (MAVProxy's `signing remove`) is refused.
    c.send_bytes(&frame(Some(&mut new), 7, &setup_signing([0; 32])))
        .await;
    c.send_bytes(&frame(Some(&mut new), 8, &arm())).await;
    assert_eq!(c.wait_ack(ARM).await, MavResult::MAV_RESULT_ACCEPTED as u8);
    assert_eq!(stored.lock().unwrap().len(), 1);
}

#[tokio::test]
async fn setup_signing_over_an_unsigned_link_is_ignored() {
    let (_s, mut c, _v) = udp_pair().await;
    c.send(&setup_signing(key_from_passphrase("x"))).await;
    c.send(&ping()).await;
    ack_without(&mut c, REQUEST_MESSAGE, ARM).await;
    // Still unsigned: the next frames carry no signature.
    for _ in 0..3 {
        let f = c.next_frame().await.expect("frames");
        assert!(f.signature.is_none());
    }
}

#[tokio::test]
async fn non_loopback_endpoint_needs_a_key() {
    let eps = vec!["tcpin:0.0.0.0:0".to_string()];
    let e = GcsServer::spawn(&eps, vehicle(), GcsConfig::default())
        .await
        .unwrap_err();
    assert!(matches!(e, BridgeError::Unsigned { .. }), "{e}");
    assert!(e.to_string().contains("0.0.0.0"), "{e}");
    let config = GcsConfig {
        signing_key: Some(key_from_passphrase("k")),
        ..GcsConfig::default()
    };
    let s = GcsServer::spawn(&eps, vehicle(), config).await;
    assert!(s.is_ok(), "with a key the same endpoint opens: {s:?}");
}
