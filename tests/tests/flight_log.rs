//! The flight log `usv sitl` writes into its run folder: one row per control
//! tick (lockstep, 50 Hz), the run.csv column names, the estimate, mode and
//! arming as the vehicle had them, and each raw sensor sample once.

use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavResult};
use sitl_tests::{Mode, Sitl, SitlOptions};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sitl_writes_one_flight_log_row_per_tick_with_the_run_csv_columns() {
    let mut sitl = Sitl::start(SitlOptions::default())
        .await
        .expect("usv sitl starts");
    sitl.arm_when_ready(60.0).await.expect("arms");
    sitl.set_mode(Mode::Guided).await.expect("GUIDED");
    sitl.wait_sim(5.0).await.expect("5 s pass");
    let status = sitl.terminate(Duration::from_secs(10)).await;
    assert!(status.is_some(), "usv sitl stops on SIGTERM");
    let path = sitl.run_dir().join("flight_log.csv");
    let mut rd = csv::Reader::from_path(&path).expect("flight_log.csv in the run folder");
    let h = rd.headers().unwrap().clone();
    let col = |name: &str| {
        h.iter()
            .position(|c| c == name)
            .unwrap_or_else(|| panic!("flight_log.csv lacks {name}"))
    };
    // The columns `usv identify` and run.csv share.
    for c in [
        "t_s",
        "est_north_m",
        "est_psi_rad",
        "est_u_m_s",
        "est_v_m_s",
        "est_r_rad_s",
        "est_pos_std_m",
        "est_psi_std_rad",
        "cmd_left_n",
        "applied_left_n",
        "tau_hat_u_n",
        "ref_north_m",
        "gnss_t_s",
        "imu_gyro_z_rad_s",
    ] {
        col(c);
    }
    let (t, mode, armed, u, gn, imu) = (
        col("t_s"),
        col("mode"),
        col("armed"),
        col("est_u_m_s"),
        col("gnss_samples"),
        col("imu_samples"),
    );
    let recs: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    let num = |r: &csv::StringRecord, i: usize| -> f64 { r[i].parse().unwrap() };
    assert!(
        recs.len() > 250,
        "{} rows for more than 5 s at 50 Hz",
        recs.len()
    );
    // One row per tick: consecutive ticks 20 ms apart, none missing or doubled.
    for w in recs.windows(2) {
        let dt = num(&w[1], t) - num(&w[0], t);
        assert!(
            (dt - 0.02).abs() < 1e-6,
            "tick step {dt} s at t {}",
            &w[0][t]
        );
    }
    let last = recs.last().unwrap();
    assert_eq!(&last[mode], "GUIDED");
    assert_eq!(&last[armed], "true");
    assert!(num(last, u).is_finite(), "the estimate is logged");
    assert!(
        recs.iter().any(|r| &r[armed] == "false"),
        "disarmed at start"
    );
    // Every sample once: the emulator's 5 Hz GNSS and 50 Hz IMU, within the
    // first and last tick's sample.
    let span = num(last, t) - num(&recs[0], t);
    let sum = |i: usize| recs.iter().map(|r| num(r, i)).sum::<f64>();
    assert!(
        (sum(gn) - 5.0 * span).abs() <= 2.0,
        "{} GNSS samples in {span} s",
        sum(gn)
    );
    assert!(
        (sum(imu) - 50.0 * span).abs() <= 2.0,
        "{} IMU samples in {span} s",
        sum(imu)
    );
}

/// MAV_CMD_USER_1 starts the identification manoeuvres (refused with the
/// reason when disarmed); they run open loop in GUIDED, and a mode change
/// makes the thrust neutral on the very tick the new mode is seen.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn user_1_starts_ident_and_a_mode_change_stops_it_within_one_tick() {
    let mut sitl = Sitl::start(SitlOptions::default())
        .await
        .expect("usv sitl starts");
    sitl.wait_prearm_ok(60.0).await.expect("ready to arm");
    let refused = sitl
        .command_long(MavCmd::MAV_CMD_USER_1, [0.0; 7])
        .await
        .expect("an answer");
    assert_eq!(refused.result, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    assert!(
        refused
            .texts
            .iter()
            .any(|t| t.contains("Identification refused: disarmed")),
        "{:?}",
        refused.texts
    );
    sitl.arm().await.expect("arms");
    let ok = sitl
        .command_long(MavCmd::MAV_CMD_USER_1, [0.0; 7])
        .await
        .expect("an answer");
    assert!(ok.accepted(), "{:?}", ok.texts);
    sitl.wait_mode(Mode::Guided, 5.0).await.expect("GUIDED");
    sitl.wait_sim(3.0).await.expect("3 s of manoeuvres");
    sitl.set_mode(Mode::Hold).await.expect("HOLD");
    sitl.wait_sim(1.0).await.expect("1 s more");
    sitl.terminate(Duration::from_secs(10)).await;

    let mut rd = csv::Reader::from_path(sitl.run_dir().join("flight_log.csv")).unwrap();
    let h = rd.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (t, mode, phase, cl, cr) = (
        col("t_s"),
        col("mode"),
        col("ident_phase"),
        col("cmd_left_n"),
        col("cmd_right_n"),
    );
    let recs: Vec<csv::StringRecord> = rd.records().map(|r| r.unwrap()).collect();
    let num = |r: &csv::StringRecord, i: usize| -> f64 { r[i].parse().unwrap() };
    let ident: Vec<&csv::StringRecord> =
        recs.iter().filter(|r| &r[phase] == "surge_step").collect();
    // About 3 s of the first surge step (0.8/3 of 119.7 N a side, with
    // the heading hold's differential around it).
    assert!(ident.len() >= 100, "{} ident rows", ident.len());
    for r in &ident {
        assert_eq!(&r[mode], "GUIDED");
        let mean = 0.5 * (num(r, cl) + num(r, cr));
        assert!(
            (mean - 0.8 / 3.0 * 119.7).abs() < 0.5,
            "mean thrust {mean} N"
        );
    }
    let first_hold = recs
        .iter()
        .position(|r| &r[mode] == "HOLD")
        .expect("HOLD logged");
    let (before, at) = (&recs[first_hold - 1], &recs[first_hold]);
    assert_eq!(
        &before[phase], "surge_step",
        "ident ran up to the mode change"
    );
    assert!((num(at, t) - num(before, t) - 0.02).abs() < 1e-6);
    assert_eq!(
        (num(at, cl), num(at, cr)),
        (0.0, 0.0),
        "neutral on the first HOLD tick"
    );
    assert!(recs[first_hold..].iter().all(|r| r[phase].is_empty()));
    // The board's measured thrust (ACTUATOR_OUTPUT_STATUS) reaches the
    // thruster model: its time-constant estimate has moved off the exact
    // nominal prior and agrees with the emulated thrusters (0.1 s) within 10 %.
    let tau = col("thruster_tau_est_s");
    let est = num(recs.last().unwrap(), tau);
    assert!(
        est != 0.1 && (est / 0.1 - 1.0).abs() < 0.1,
        "thruster lag estimate {est} s"
    );
}
