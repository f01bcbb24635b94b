//! Several ground stations at once: the harness's UDP link plus a
//! MAVProxy-style TCP client on a `tcpin` endpoint.

use std::time::Duration;

use mavlink::AsyncMavConnection;
use mavlink::dialects::common::*;
use sitl_tests::{Sitl, SitlOptions};

fn free_tcp_port() -> u16 {
    // The vehicle is the listening side, so the port is picked here and
    // released just before the vehicle binds it.
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind port 0");
    l.local_addr().expect("local addr").port()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_client_and_udp_ground_station_are_served_at_once() {
    let port = free_tcp_port();
    let mut sitl = Sitl::start(SitlOptions {
        extra_args: vec!["--gcs".into(), format!("tcpin:127.0.0.1:{port}")],
        ..SitlOptions::default()
    })
    .await
    .expect("usv sitl starts with a udpout and a tcpin endpoint");

    let mut tcp = None;
    for _ in 0..50 {
        match mavlink::connect_async::<MavMessage>(&format!("tcpout:127.0.0.1:{port}")).await {
            Ok(c) => {
                tcp = Some(c);
                break;
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
    let mut tcp = tcp.expect("the tcpin endpoint accepts a TCP client");
    tcp.set_protocol_version(mavlink::MavlinkVersion::V2);
    let header = mavlink::MavHeader {
        system_id: 254,
        component_id: 190,
        sequence: 0,
    };

    // Heartbeat from the vehicle on TCP.
    let hb = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            match tcp.recv().await {
                Ok((h, MavMessage::HEARTBEAT(hb))) if h.system_id == 1 && h.component_id == 1 => {
                    return hb;
                }
                _ => continue,
            }
        }
    })
    .await
    .expect("a HEARTBEAT arrives on the TCP link within 30 s wall");
    assert_eq!(
        hb.mavtype,
        MavType::MAV_TYPE_SURFACE_BOAT,
        "the TCP client sees a surface boat"
    );

    // A parameter read on TCP is answered on TCP.
    let mut id = [0u8; 16];
    id[..8].copy_from_slice(b"WP_SPEED");
    tcp.send(
        &header,
        &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
        }),
    )
    .await
    .expect("send on TCP");
    let v = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            if let Ok((_, MavMessage::PARAM_VALUE(p))) = tcp.recv().await
                && sitl_tests::sitl::param_name(&p.param_id) == "WP_SPEED"
            {
                return p.param_value;
            }
        }
    })
    .await
    .expect("PARAM_VALUE WP_SPEED answered on the TCP link");

    // And the UDP ground station is still served, with the same value.
    let udp_v = sitl
        .get_param("WP_SPEED")
        .await
        .expect("UDP ground station still answered");
    assert_eq!(
        v, udp_v,
        "both ground stations see the same parameter table"
    );
    let before = sitl.seen().heartbeats;
    sitl.wait_sim(3.0).await.expect("time passes");
    assert!(
        sitl.seen().heartbeats > before,
        "the UDP link keeps receiving heartbeats with a TCP client connected"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_in_a_tcp_stream_is_resynced_and_the_next_request_answered() {
    use sitl_tests::frames::{Lcg, truncated, with_bad_crc};
    use sitl_tests::sitl::encode_v2;
    use std::io::Write;

    let port = free_tcp_port();
    let _sitl = Sitl::start(SitlOptions {
        extra_args: vec!["--gcs".into(), format!("tcpin:127.0.0.1:{port}")],
        ..SitlOptions::default()
    })
    .await
    .expect("usv sitl starts with a tcpin endpoint");
    let found = tokio::task::spawn_blocking(move || {
        let mut stream = None;
        for _ in 0..50 {
            if let Ok(s) = std::net::TcpStream::connect(("127.0.0.1", port)) {
                stream = Some(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let mut s = stream.expect("TCP connect");
        s.set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        let mut id = [0u8; 16];
        id[..9].copy_from_slice(b"WP_RADIUS");
        let req = encode_v2(
            1,
            &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: id.into(),
            }),
        );
        // In one stream: random bytes, a frame cut short (its length byte
        // then swallows what follows), a CRC-broken copy, then the request.
        let mut bytes = Lcg::new(11).bytes(500);
        bytes.extend(truncated(&req, 7));
        bytes.extend(with_bad_crc(&req));
        bytes.extend(&req);
        s.write_all(&bytes).expect("write");
        // A fake header in the garbage may claim up to 255 payload bytes: the
        // decoder can only reject it once that many bytes arrived, so keep
        // talking as a ground station does (heartbeat + request twice a second).
        let mut writer = s.try_clone().expect("clone stream");
        let hb = encode_v2(2, &sitl_tests::sitl::gcs_heartbeat());
        std::thread::spawn(move || {
            for _ in 0..60 {
                if writer
                    .write_all(&hb)
                    .and_then(|_| writer.write_all(&req))
                    .is_err()
                {
                    return;
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        let mut reader = mavlink::MavlinkReader::new(s);
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        while std::time::Instant::now() < deadline {
            match reader.read_any_message::<MavMessage>() {
                Ok((_, MavMessage::PARAM_VALUE(p)))
                    if sitl_tests::sitl::param_name(&p.param_id) == "WP_RADIUS" =>
                {
                    return Some(p.param_value);
                }
                Ok(_) => {}
                Err(mavlink::error::MessageReadError::Io(e))
                    if e.kind() == std::io::ErrorKind::WouldBlock
                        || e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(mavlink::error::MessageReadError::Io(_)) => return None,
                Err(_) => {}
            }
        }
        None
    })
    .await
    .expect("reader thread");
    let v = found.expect(
        "after garbage on the TCP stream the decoder resyncs and PARAM_REQUEST_READ is answered",
    );
    assert!(v > 0.0, "WP_RADIUS is positive: {v}");
}
