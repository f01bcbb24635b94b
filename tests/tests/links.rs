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
