//! The one row schema of every run folder: `usv sim`'s `run.csv` and the
//! flight log `usv sitl` and `usv run` write (`flight_log.csv`), so one tool
//! reads all three (`pandas.read_csv(path)`). Columns a run does not have
//! (the truth on a real boat, a sample on a tick without one) are empty/NaN.

use autopilot::nav::{GnssSample, ImuSample};
use serde::Serialize;

/// One logged control tick (a line of `run.csv` / `flight_log.csv`).
///
/// The field order is the column order; the names are a contract
/// (docs/architecture.md, "Run folder"). New columns go at the end.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// Time of the control tick, s (simulated time in sim and SITL, the
    /// loop's clock on the boat).
    pub t_s: f64,
    /// True CG north, m (NaN on a real boat).
    pub north_m: f64,
    /// True CG east, m (NaN on a real boat).
    pub east_m: f64,
    /// True heading, rad (NaN on a real boat).
    pub psi_rad: f64,
    /// True surge velocity, m/s (NaN on a real boat).
    pub u_m_s: f64,
    /// True sway velocity, m/s (NaN on a real boat).
    pub v_m_s: f64,
    /// True yaw rate, rad/s (NaN on a real boat).
    pub r_rad_s: f64,
    /// Estimated CG north, the estimator's own (the controller steers by it
    /// with the fix corrections spread over `fix_smoothing_s`), m (NaN when none).
    pub est_north_m: f64,
    /// Estimated CG east, m (NaN when none).
    pub est_east_m: f64,
    /// Estimated heading, rad (NaN when none).
    pub est_psi_rad: f64,
    /// Reference p_d north, m (NaN with no reference).
    pub ref_north_m: f64,
    /// Reference p_d east, m (NaN with no reference).
    pub ref_east_m: f64,
    /// Distance of the true CG to p_d(t), m (NaN without truth or reference).
    pub cg_error_m: f64,
    /// Norm of the error of the point the controller steers (zeta for IDA-PBC), m.
    pub lookahead_error_m: f64,
    /// Left thrust asked, N.
    pub cmd_left_n: f64,
    /// Right thrust asked, N.
    pub cmd_right_n: f64,
    /// Left thrust applied, N: the plant's in sim, the thruster model's
    /// (mean over the last interval) in SITL and on the boat.
    pub applied_left_n: f64,
    /// Right thrust applied, N (as `applied_left_n`).
    pub applied_right_n: f64,
    /// True disturbance, surge, N (NaN when not simulated).
    pub tau_d_u_n: f64,
    /// True disturbance, sway, N (NaN when not simulated).
    pub tau_d_v_n: f64,
    /// True disturbance, yaw, N m (NaN when not simulated).
    pub tau_d_r_n_m: f64,
    /// Estimated disturbance, surge, N.
    pub tau_hat_u_n: f64,
    /// Estimated disturbance, sway, N.
    pub tau_hat_v_n: f64,
    /// Estimated disturbance, yaw, N m.
    pub tau_hat_r_n_m: f64,
    /// Desired Hamiltonian H_d (eq. 40), J.
    pub hd_j: f64,
    /// The allocator limited the request.
    pub saturated: bool,
    /// Motors neutral this tick.
    pub neutral: bool,
    /// Contact events so far (0 on a real boat).
    pub contacts: u64,
    /// Estimated surge velocity, m/s (NaN when none).
    pub est_u_m_s: f64,
    /// Estimated sway velocity over ground, m/s (NaN when none).
    pub est_v_m_s: f64,
    /// Estimated yaw rate (bias-corrected gyro), rad/s (NaN when none).
    pub est_r_rad_s: f64,
    /// Position std along the worst axis, 1 sigma, m (0 with the exact
    /// state, NaN with no estimate).
    pub est_pos_std_m: f64,
    /// Heading std, 1 sigma, rad (0 with the exact state, NaN with no estimate).
    pub est_psi_std_rad: f64,
    /// Vehicle mode, ArduRover's upper-case name as MAVProxy prints it
    /// (`MANUAL`, `HOLD`, `LOITER`, `AUTO`, `RTL`, `GUIDED`). `usv sim` has
    /// no vehicle: reference scenarios log `AUTO`, `ident` logs `GUIDED`.
    pub mode: &'static str,
    /// Armed (motors may run). Always true in `usv sim`.
    pub armed: bool,
    /// Identification manoeuvre phase this tick (`surge_step`, `zigzag`,
    /// `turn_stbd`, `turn_port`, `settle`), empty when none runs.
    pub ident_phase: &'static str,
    /// GNSS samples received since the last tick (the columns below hold the last).
    pub gnss_samples: u32,
    /// Time of validity of the last GNSS sample, s (NaN on ticks without one).
    pub gnss_t_s: f64,
    /// GNSS antenna north, m, local frame.
    pub gnss_north_m: f64,
    /// GNSS antenna east, m, local frame.
    pub gnss_east_m: f64,
    /// GNSS velocity over ground, north, m/s (NaN when the receiver gives none).
    pub gnss_vn_m_s: f64,
    /// GNSS velocity over ground, east, m/s (NaN when the receiver gives none).
    pub gnss_ve_m_s: f64,
    /// Dual-antenna heading, rad (NaN for a single antenna).
    pub gnss_heading_rad: f64,
    /// Horizontal accuracy the receiver reported, 1 sigma, m.
    pub gnss_hacc_m: f64,
    /// IMU samples received since the last tick (the columns below hold the last).
    pub imu_samples: u32,
    /// Time of validity of the last IMU sample, s (NaN on ticks without one).
    pub imu_t_s: f64,
    /// Gyro z as received (bias included), rad/s.
    pub imu_gyro_z_rad_s: f64,
    /// Specific force forward as received, m/s^2.
    pub imu_accel_fwd_m_s2: f64,
    /// Specific force starboard as received, m/s^2.
    pub imu_accel_stbd_m_s2: f64,
    /// Thruster time constant the thruster model used this tick: the
    /// nominal `thruster_tau_s`, or its estimate from the board's measured
    /// thrust (ALLOC_LAG_EST), s.
    pub thruster_tau_est_s: f64,
}

/// The raw sensor samples one tick received, for the `gnss_*` / `imu_*` columns.
#[derive(Clone, Copy, Debug, Default)]
pub struct RawSamples {
    /// GNSS samples this tick.
    pub gnss_count: u32,
    /// The last of them.
    pub gnss: Option<GnssSample>,
    /// IMU samples this tick.
    pub imu_count: u32,
    /// The last of them.
    pub imu: Option<ImuSample>,
}

impl RawSamples {
    /// Counts a GNSS sample and keeps it as the last.
    pub fn gnss(&mut self, g: &GnssSample) {
        self.gnss_count += 1;
        self.gnss = Some(*g);
    }

    /// Counts an IMU sample and keeps it as the last.
    pub fn imu(&mut self, m: &ImuSample) {
        self.imu_count += 1;
        self.imu = Some(*m);
    }

    /// Writes the sample columns of `row`.
    pub fn fill(&self, row: &mut Row) {
        row.gnss_samples = self.gnss_count;
        row.imu_samples = self.imu_count;
        if let Some(g) = &self.gnss {
            row.gnss_t_s = g.time_s;
            row.gnss_north_m = g.north_m;
            row.gnss_east_m = g.east_m;
            let [vn, ve] = g.velocity_ne_m_s.unwrap_or([f64::NAN; 2]);
            row.gnss_vn_m_s = vn;
            row.gnss_ve_m_s = ve;
            row.gnss_heading_rad = g.heading_rad.unwrap_or(f64::NAN);
            row.gnss_hacc_m = g.horizontal_accuracy_m;
        }
        if let Some(m) = &self.imu {
            row.imu_t_s = m.time_s;
            row.imu_gyro_z_rad_s = m.gyro_z_rad_s;
            row.imu_accel_fwd_m_s2 = m.accel_fwd_m_s2;
            row.imu_accel_stbd_m_s2 = m.accel_stbd_m_s2;
        }
    }
}

impl Default for Row {
    /// Every number NaN (not measured), flags false, counts zero, mode MANUAL.
    fn default() -> Self {
        let nan = f64::NAN;
        Row {
            t_s: nan,
            north_m: nan,
            east_m: nan,
            psi_rad: nan,
            u_m_s: nan,
            v_m_s: nan,
            r_rad_s: nan,
            est_north_m: nan,
            est_east_m: nan,
            est_psi_rad: nan,
            ref_north_m: nan,
            ref_east_m: nan,
            cg_error_m: nan,
            lookahead_error_m: nan,
            cmd_left_n: nan,
            cmd_right_n: nan,
            applied_left_n: nan,
            applied_right_n: nan,
            tau_d_u_n: nan,
            tau_d_v_n: nan,
            tau_d_r_n_m: nan,
            tau_hat_u_n: nan,
            tau_hat_v_n: nan,
            tau_hat_r_n_m: nan,
            hd_j: nan,
            saturated: false,
            neutral: false,
            contacts: 0,
            est_u_m_s: nan,
            est_v_m_s: nan,
            est_r_rad_s: nan,
            est_pos_std_m: nan,
            est_psi_std_rad: nan,
            mode: "MANUAL",
            armed: false,
            ident_phase: "",
            gnss_samples: 0,
            gnss_t_s: nan,
            gnss_north_m: nan,
            gnss_east_m: nan,
            gnss_vn_m_s: nan,
            gnss_ve_m_s: nan,
            gnss_heading_rad: nan,
            gnss_hacc_m: nan,
            imu_samples: 0,
            imu_t_s: nan,
            imu_gyro_z_rad_s: nan,
            imu_accel_fwd_m_s2: nan,
            imu_accel_stbd_m_s2: nan,
            thruster_tau_est_s: nan,
        }
    }
}

/// File name of the flight log in a run folder.
pub const FLIGHT_LOG_NAME: &str = "flight_log.csv";

/// Rows the channel to the writer holds: 10 s at 50 Hz. A disk that stalls
/// longer loses rows (counted), never control ticks.
pub const CHANNEL_ROWS: usize = 500;

/// The writer flushes at least this often, s (a crash loses at most this).
pub const FLUSH_PERIOD_S: f64 = 1.0;

/// The control loop's end of the flight log: [`FlightLogger::log`] never
/// blocks; a writer thread owns the file.
pub struct FlightLogger {
    tx: Option<std::sync::mpsc::SyncSender<Row>>,
    writer: Option<std::thread::JoinHandle<u64>>,
    dropped: u64,
}

impl FlightLogger {
    /// Creates `path` (header written at the first row) and starts the writer thread.
    pub fn create(path: &std::path::Path) -> std::io::Result<Self> {
        let file = std::fs::File::create(path)?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Row>(CHANNEL_ROWS);
        let shown = path.display().to_string();
        let writer = std::thread::Builder::new()
            .name("flight-log".into())
            .spawn(move || write_rows(file, rx, &shown))?;
        Ok(Self {
            tx: Some(tx),
            writer: Some(writer),
            dropped: 0,
        })
    }

    /// Queues one row; when the writer is behind by [`CHANNEL_ROWS`] the
    /// row is dropped, counted and logged (first, then every 1000th).
    pub fn log(&mut self, row: Row) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(row) {
            Ok(()) => {}
            Err(std::sync::mpsc::TrySendError::Full(_)) => {
                self.dropped += 1;
                if self.dropped == 1 || self.dropped.is_multiple_of(1000) {
                    tracing::warn!(
                        dropped = self.dropped,
                        "flight log: disk too slow, rows dropped"
                    );
                }
            }
            Err(std::sync::mpsc::TrySendError::Disconnected(_)) => {
                // The writer failed (logged there); stop queueing.
                self.tx = None;
            }
        }
    }

    /// Rows dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Closes the channel, waits for the writer to flush; returns the rows written.
    pub fn finish(mut self) -> u64 {
        self.tx = None;
        self.writer.take().and_then(|w| w.join().ok()).unwrap_or(0)
    }
}

impl Drop for FlightLogger {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}

/// The writer thread: rows to CSV, flushed every [`FLUSH_PERIOD_S`] (also
/// when no row comes), and at the end. Returns the rows written.
fn write_rows(file: std::fs::File, rx: std::sync::mpsc::Receiver<Row>, path: &str) -> u64 {
    use std::sync::mpsc::RecvTimeoutError;
    use std::time::{Duration, Instant};
    let period = Duration::from_secs_f64(FLUSH_PERIOD_S);
    let mut w = csv::Writer::from_writer(std::io::BufWriter::new(file));
    let mut written = 0u64;
    let mut last_flush = Instant::now();
    let mut failed = false;
    loop {
        let next = rx.recv_timeout(period.saturating_sub(last_flush.elapsed()));
        match next {
            Ok(row) if !failed => {
                if let Err(e) = w.serialize(&row) {
                    tracing::error!(error = %e, path, "flight log: write failed, logging stops");
                    failed = true;
                } else {
                    written += 1;
                }
            }
            Ok(_) | Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if !failed && last_flush.elapsed() >= period {
            if let Err(e) = w.flush() {
                tracing::error!(error = %e, path, "flight log: flush failed, logging stops");
                failed = true;
            }
            last_flush = Instant::now();
        }
    }
    if !failed && let Err(e) = w.flush() {
        tracing::error!(error = %e, path, "flight log: final flush failed");
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_reach_the_file_in_order_with_the_run_csv_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FLIGHT_LOG_NAME);
        let mut log = FlightLogger::create(&path).unwrap();
        for k in 0..100 {
            log.log(Row {
                t_s: f64::from(k) * 0.02,
                ..Row::default()
            });
        }
        assert_eq!(log.finish(), 100);
        let mut rd = csv::Reader::from_path(&path).unwrap();
        let h = rd.headers().unwrap().clone();
        assert_eq!(&h[0], "t_s");
        assert!(h.iter().any(|c| c == "est_u_m_s") && h.iter().any(|c| c == "imu_t_s"));
        let t: Vec<f64> = rd
            .records()
            .map(|r| r.unwrap()[0].parse().unwrap())
            .collect();
        assert_eq!(t.len(), 100);
        assert!(t.windows(2).all(|w| w[1] > w[0]));
    }
}
