//! The web API over the fake vehicle, for trying the dashboard and for the
//! Python tests in `tests/web/` before (or without) a `usv sitl`:
//!
//! ```text
//! USV_API_TOKEN=secret cargo run -p web-api --example fake_server -- \
//!     [--addr 127.0.0.1:8080] [--runs DIR] [--demo] [--vehicle]
//! ```
//!
//! Prints `listening on http://ADDR` once bound (port 0 picks a free one).
//! `--demo` starts a bow, arms and enters AUTO, so the boat moves at once.
//! `--vehicle` serves the real `autopilot::vehicle::Vehicle` through
//! `web_api::handle::HandleApi` (the adapter `usv` can use) instead of the
//! fake, with a perfect tracker for a plant: each tick the boat is put where
//! the reference was. Either advances 0.1 s of vehicle time every 100 ms.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use std::sync::Arc;

use autopilot::VesselState;
use autopilot::geo::GeoPoint;
use autopilot::model::VesselParams;
use autopilot::params::Params;
use autopilot::vehicle::{NavStatus, Observation, Vehicle, VehicleHandle};
use web_api::fake::FakeVehicle;
use web_api::handle::HandleApi;
use web_api::{ApiConfig, VehicleApi};

/// A healthy estimate at (north, east, heading), board alive.
fn healthy_at(north_m: f64, east_m: f64, psi_rad: f64, u_m_s: f64) -> Observation {
    Observation {
        estimate: Some(VesselState {
            north_m,
            east_m,
            psi_rad,
            u_m_s,
            ..Default::default()
        }),
        nav: NavStatus::ok(0.05),
        board_alive: true,
        ..Default::default()
    }
}

fn usage(msg: &str) -> ! {
    eprintln!("fake_server: {msg}\nusage: fake_server [--addr HOST:PORT] [--runs DIR] [--demo]");
    std::process::exit(2)
}

#[tokio::main]
async fn main() {
    let mut addr: SocketAddr = "127.0.0.1:8080"
        .parse()
        .unwrap_or_else(|_| usage("bad default"));
    let mut runs: Option<PathBuf> = None;
    let mut demo = false;
    let mut real = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--addr" => {
                let v = args.next().unwrap_or_else(|| usage("--addr needs a value"));
                addr = v
                    .parse()
                    .unwrap_or_else(|_| usage("--addr must be HOST:PORT"));
            }
            "--runs" => {
                runs = Some(
                    args.next()
                        .unwrap_or_else(|| usage("--runs needs a value"))
                        .into(),
                )
            }
            "--demo" => demo = true,
            "--vehicle" => real = true,
            other => usage(&format!("unknown argument {other}")),
        }
    }
    let data_dir = std::env::temp_dir().join("usv-fake-server");
    let config = match ApiConfig::for_address(addr, &data_dir) {
        Ok(c) => c,
        Err(e) => usage(&e.to_string()),
    };
    let (api, ticker): (Arc<dyn VehicleApi>, Box<dyn FnMut() + Send>) = if real {
        let mut v = Vehicle::new(
            GeoPoint::new(59.9, 10.7, 0.0),
            Params::default(),
            VesselParams::default(),
        );
        let mut pos = (2.0, -4.0, 0.0, 0.0);
        v.observe(0.0, &healthy_at(pos.0, pos.1, 0.0, 0.0));
        let handle = VehicleHandle::new(v);
        let api = HandleApi::new(handle.clone(), runs, Vec::new());
        api.spawn_publisher();
        let mut t = 0.0;
        let tick = move || {
            t += 0.1;
            let mut v = handle.lock();
            if let Some(r) = v.reference_at(t) {
                let speed = r.vel_m_s.norm();
                let psi = if speed > 0.05 {
                    r.vel_m_s.y.atan2(r.vel_m_s.x)
                } else {
                    pos.2
                };
                pos = (r.pos_m.x, r.pos_m.y, psi, speed);
            } else {
                pos.3 = 0.0;
            }
            v.observe(t, &healthy_at(pos.0, pos.1, pos.2, pos.3));
        };
        (api, Box::new(tick))
    } else {
        let fake = FakeVehicle::new(runs);
        let f = fake.clone();
        (fake, Box::new(move || f.step(0.1)))
    };
    if demo {
        let spec = serde_json::from_str(
            r#"{"kind":"bow","amplitude_m":5,"period_s":40,"center":{"north":0,"east":5}}"#,
        )
        .unwrap_or_else(|e| usage(&format!("demo spec: {e}")));
        let _ = api.arm(false);
        if let Err(e) = api.upload_trajectory(spec, true) {
            usage(&format!("demo trajectory refused: {e}"));
        }
        let _ = api.set_mode(autopilot::vehicle::Mode::Auto);
    }
    let listener = match web_api::bind(addr, &config).await {
        Ok(l) => l,
        Err(e) => usage(&e.to_string()),
    };
    let local = listener.local_addr().unwrap_or(addr);
    println!("listening on http://{local}");
    let mut ticker = ticker;
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            tick.tick().await;
            ticker();
        }
    });
    let shutdown = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    if let Err(e) = web_api::serve_on(listener, api, config, shutdown).await {
        eprintln!("fake_server: {e}");
        std::process::exit(1);
    }
}
