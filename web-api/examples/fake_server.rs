//! The web API over the real autopilot `Vehicle` with a kinematic boat for
//! a plant (`web_api::lockstep::LockstepVehicle`), for trying the dashboard
//! and for the Python tests in `tests/web/` before (or without) a `usv sitl`:
//!
//! ```text
//! USV_API_TOKEN=secret cargo run -p web-api --example fake_server -- \
//!     [--addr 127.0.0.1:8080] [--runs DIR] [--demo]
//! ```
//!
//! Prints `listening on http://ADDR` once bound (port 0 picks a free one).
//! `--demo` starts a bow, arms and enters AUTO, so the boat moves at once.
//! `--vehicle` is accepted for older scripts (the vehicle is always the
//! real one). Advances 0.1 s of vehicle time every 100 ms.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use web_api::lockstep::LockstepVehicle;
use web_api::{ApiConfig, VehicleApi};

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
            "--vehicle" => {}
            other => usage(&format!("unknown argument {other}")),
        }
    }
    let data_dir = std::env::temp_dir().join("usv-fake-server");
    let config = match ApiConfig::for_address(addr, &data_dir) {
        Ok(c) => c,
        Err(e) => usage(&e.to_string()),
    };
    let vehicle = LockstepVehicle::new(runs);
    let api = vehicle.clone();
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
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            tick.tick().await;
            vehicle.step(0.1);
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
