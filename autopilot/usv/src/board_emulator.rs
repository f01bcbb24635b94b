//! The SITL stand-in for the STM32 motor/sensor board: owns the physics
//! plant and speaks the board side of `docs/board-protocol.md` over a pty
//! pair (the autopilot opens the slave through a symlink, exactly like a
//! USB serial adapter under /dev/serial/by-id) or over UDP.
//!
//! Time is the plant's: one emulator step is one autopilot tick
//! (1 / LOOP_RATE_HZ). In lockstep the emulator publishes the sensor frames
//! up to t, then ACTUATOR_OUTPUT_STATUS stamped t (the "end of tick" marker
//! the autopilot waits for), then waits for the SET_ACTUATOR_CONTROL_TARGET
//! stamped >= t before it advances the plant, so a run is the same at any
//! speed-up. The board's own safety rules apply on simulated time: neutral
//! after 300 ms without a command, neutral unless the autopilot's last
//! heartbeat (within 3 s) said armed.

use std::io;
use std::net::SocketAddr;
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use autopilot::geo::{GeoPoint, to_global};
use mavlink::dialects::common::{
    ACTUATOR_OUTPUT_STATUS_DATA, BATTERY_STATUS_DATA, GPS_INPUT_DATA, GpsFixType,
    GpsInputIgnoreFlags, HEARTBEAT_DATA, HIGHRES_IMU_DATA, HighresImuUpdatedFlags, MavAutopilot,
    MavBatteryChargeState, MavBatteryFault, MavBatteryFunction, MavBatteryMode, MavBatteryType,
    MavMessage, MavModeFlag, MavSeverity, MavState, MavType, STATUSTEXT_DATA,
};
use mavlink_bridge::board::{
    self, ACTUATOR_GROUP, BOARD_COMPONENT_ID, BOARD_NEUTRAL_TIMEOUT_MS, BoardVersion, LEFT_INDEX,
    PROTOCOL_VERSION, RIGHT_INDEX, command_to_thrust,
};
use mavlink_bridge::codec::{FrameDecoder, encode_v1, encode_v2};
use mavlink_bridge::gcs::SYSTEM_ID;
use physics::{BodyState, Plant, WorldConfig};
use serde::Deserialize;
use thiserror::Error;
use tokio::io::unix::AsyncFd;
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use crate::clock::SimClock;

/// Errors of the emulator's set-up.
#[derive(Debug, Error)]
pub enum EmulatorError {
    /// The world could not be built.
    #[error("simulated world: {0}")]
    World(#[from] physics::PhysicsError),
    /// The pty or socket could not be opened.
    #[error("board emulator link {what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// A parameter is out of range.
    #[error("board emulator: {field} = {value} is invalid: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must satisfy.
        reason: &'static str,
    },
}

/// How the emulator talks to the autopilot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EmulatorTransport {
    /// A pty pair; the slave is published as a symlink at this path (what
    /// the autopilot opens as `serial:PATH:BAUD`).
    Pty {
        /// Symlink to the slave device.
        link_path: PathBuf,
    },
    /// A UDP socket bound here; the autopilot uses `udpout:ADDR`.
    Udp {
        /// Local address to bind (port 0 picks one; see [`EmulatorHandle::udp_addr`]).
        bind: SocketAddr,
    },
}

/// The board's battery: a Li-ion pack whose open-circuit voltage follows
/// its state of charge, sagging by its internal resistance under the
/// thrusters' current (electrical power per thruster ~ |T|^1.5, momentum
/// theory; Fossen 2021, sec. 9.1) plus the electronics' hotel load.
/// `[sitl.battery]` in the configuration file.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryModel {
    /// Cells in series (Li-ion, 4.18 V full, 3.0 V empty).
    pub cells: u32,
    /// Capacity, Ah.
    pub capacity_ah: f64,
    /// Internal resistance of the pack, ohm.
    pub internal_resistance_ohm: f64,
    /// Current of the electronics, A.
    pub hotel_current_a: f64,
    /// Electrical power of one thruster at full forward thrust, W.
    pub thruster_power_full_w: f64,
    /// State of charge at start, 0..1.
    pub initial_soc: f64,
}

impl Default for BatteryModel {
    /// 7S 40 Ah: 29.3 V full, 25.8 V at half charge; 1.2 kW at full thrust on both sides.
    fn default() -> Self {
        Self {
            cells: 7,
            capacity_ah: 40.0,
            internal_resistance_ohm: 0.04,
            hotel_current_a: 1.5,
            thruster_power_full_w: 600.0,
            initial_soc: 1.0,
        }
    }
}

impl BatteryModel {
    /// Checks the ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |f: &str, r: &str| Err(format!("battery.{f}: {r}"));
        if !(1..=30).contains(&self.cells) {
            return bad("cells", "must be 1..=30");
        }
        for (f, v, lo, hi) in [
            ("capacity_ah", self.capacity_ah, 1e-4, 1e4),
            (
                "internal_resistance_ohm",
                self.internal_resistance_ohm,
                0.0,
                10.0,
            ),
            ("hotel_current_a", self.hotel_current_a, 0.0, 1e3),
            (
                "thruster_power_full_w",
                self.thruster_power_full_w,
                0.0,
                1e5,
            ),
            ("initial_soc", self.initial_soc, 0.0, 1.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return bad(f, &format!("{v} is outside [{lo}, {hi}]"));
            }
        }
        Ok(())
    }

    /// Open-circuit voltage of one Li-ion cell at state of charge `soc` (0..1), V.
    pub fn cell_ocv(soc: f64) -> f64 {
        const T: [(f64, f64); 8] = [
            (0.0, 3.0),
            (0.05, 3.3),
            (0.1, 3.45),
            (0.2, 3.55),
            (0.4, 3.68),
            (0.6, 3.82),
            (0.8, 3.98),
            (1.0, 4.18),
        ];
        let s = soc.clamp(0.0, 1.0);
        for w in T.windows(2) {
            let ((s0, v0), (s1, v1)) = (w[0], w[1]);
            if s <= s1 {
                return v0 + (v1 - v0) * (s - s0) / (s1 - s0);
            }
        }
        T[T.len() - 1].1
    }
}

/// The battery's state.
#[derive(Debug, Clone, Copy)]
pub struct BatteryState {
    /// State of charge, 0..1.
    pub soc: f64,
    /// Charge drawn since start, mAh.
    pub consumed_mah: f64,
    /// Terminal voltage, V.
    pub voltage_v: f64,
    /// Current drawn, A.
    pub current_a: f64,
}

impl BatteryState {
    /// A pack at the model's initial charge, with the hotel load on.
    pub fn new(m: &BatteryModel) -> Self {
        let ocv = f64::from(m.cells) * BatteryModel::cell_ocv(m.initial_soc);
        Self {
            soc: m.initial_soc,
            consumed_mah: 0.0,
            voltage_v: ocv - m.hotel_current_a * m.internal_resistance_ohm,
            current_a: m.hotel_current_a,
        }
    }

    /// One step of `dt_s` with thrusts `applied_n` of forward maximum `fwd_max_n`.
    pub fn step(&mut self, m: &BatteryModel, applied_n: [f64; 2], fwd_max_n: f64, dt_s: f64) {
        let power_w: f64 = applied_n
            .iter()
            .map(|t| m.thruster_power_full_w * (t.abs() / fwd_max_n.max(1e-9)).powf(1.5))
            .sum();
        let ocv = f64::from(m.cells) * BatteryModel::cell_ocv(self.soc);
        // I = hotel + P / V_terminal, V_terminal = OCV - I R: two fixed-point passes.
        let mut i = m.hotel_current_a + power_w / ocv.max(1.0);
        for _ in 0..2 {
            let v = (ocv - i * m.internal_resistance_ohm).max(0.5 * ocv);
            i = m.hotel_current_a + power_w / v;
        }
        self.current_a = i;
        self.voltage_v = (ocv - i * m.internal_resistance_ohm).max(0.0);
        let ah = i * dt_s / 3600.0;
        self.consumed_mah += ah * 1e3;
        self.soc = (self.soc - ah / m.capacity_ah).max(0.0);
    }
}

/// Everything the emulator is built from.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// The simulated world (truth hull, thrusters, environment, sensors, shore).
    pub world: WorldConfig,
    /// Initial state of the hull.
    pub initial: BodyState,
    /// Geodetic origin of the world's North-East frame.
    pub home: GeoPoint,
    /// One step per autopilot tick, Hz. Range [1, 1000].
    pub loop_rate_hz: f64,
    /// Simulated seconds per wall second; `None` runs as fast as possible.
    pub speedup: Option<f64>,
    /// Wait for the autopilot's command each tick (lockstep); false runs free like real hardware.
    pub lockstep: bool,
    /// In lockstep, how long to wait for a command before running on alone, wall s.
    pub lockstep_timeout_s: f64,
    /// The link.
    pub transport: EmulatorTransport,
    /// Largest forward thrust per side the command map uses, N (command 1.0).
    pub thrust_fwd_max_n: f64,
    /// Largest reverse thrust per side the command map uses, N (command -1.0).
    pub thrust_rev_max_n: f64,
    /// GNSS horizontal accuracy reported in GPS_INPUT, m.
    pub gnss_h_acc_m: f64,
    /// Receives every truth row, one per step (for the CSV log).
    pub truth: Option<mpsc::UnboundedSender<TruthRow>>,
    /// The battery the board monitors.
    pub battery: BatteryModel,
    /// What the board reports in its handshake (protocol: the board
    /// protocol, [`PROTOCOL_VERSION`] unless a test wants a mismatch).
    pub version: BoardVersion,
}

/// The emulated board's handshake: this protocol, firmware 1.1.0.
pub fn emulated_board_version() -> BoardVersion {
    BoardVersion {
        protocol: PROTOCOL_VERSION,
        firmware: (1, 1, 0),
        hardware: 1,
        uid: 0x5553_5642_0000_0001,
    }
}

/// One row of the plant's truth, once per step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    /// Simulated time, s.
    pub t_s: f64,
    /// Truth state.
    pub state: BodyState,
    /// Normalised commands in use [left, right] after the board's safety rules.
    pub command: [f64; 2],
    /// Thrust the plant's thrusters produced [left, right], N.
    pub applied_n: [f64; 2],
    /// Shore contact events so far.
    pub contact_events: u64,
    /// In contact with the shore now.
    pub in_contact: bool,
}

/// Counters of the emulator.
#[derive(Debug, Default)]
pub struct EmulatorStats {
    /// Plant steps taken.
    pub steps: AtomicU64,
    /// Motor commands received.
    pub commands_rx: AtomicU64,
    /// Steps taken at neutral because no command arrived for 300 ms.
    pub neutral_steps: AtomicU64,
    /// Lockstep waits that timed out.
    pub lockstep_timeouts: AtomicU64,
    /// Frames from the autopilot that were rejected (bad CRC, garbage...).
    pub bad_frames: AtomicU64,
    /// Times the link was unplugged.
    pub unplugs: AtomicU64,
    /// Board resets (clock restarted at 0, command state cleared).
    pub resets: AtomicU64,
    /// Battery voltage now, mV (what BATTERY_STATUS says).
    pub battery_mv: AtomicU64,
    /// The link is plugged in.
    pub plugged: AtomicBool,
}

#[allow(dead_code)] // Unplug, Replug, Garbage, Reset: sent by tests and the SITL harness.
#[derive(Debug)]
enum Control {
    Unplug,
    Replug,
    Garbage(Vec<u8>),
    Reset,
    KillSwitch(bool),
    Stop,
}

/// How long a reset board stays silent before its first frames (boot), simulated s.
pub const BOOT_TIME_S: f64 = 0.1;

/// Control of a running emulator (tests and the SITL composition root).
#[derive(Debug, Clone)]
pub struct EmulatorHandle {
    tx: mpsc::UnboundedSender<Control>,
    clock: SimClock,
    stats: Arc<EmulatorStats>,
    truth: watch::Receiver<TruthRow>,
    udp_addr: Option<SocketAddr>,
    serial_path: Option<PathBuf>,
    contacts: Arc<AtomicU64>,
}

// Part of the emulator's control surface for tests and the SITL harness;
// not every method is used by the `usv` binary itself.
#[allow(dead_code)]
impl EmulatorHandle {
    /// The plant's shore-contact event counter (the loop's collision sensor).
    pub fn contact_counter(&self) -> Arc<AtomicU64> {
        self.contacts.clone()
    }
    /// The simulated clock the emulator drives.
    pub fn clock(&self) -> SimClock {
        self.clock.clone()
    }
    /// Counters.
    pub fn stats(&self) -> Arc<EmulatorStats> {
        self.stats.clone()
    }
    /// The latest truth row.
    pub fn truth(&self) -> TruthRow {
        *self.truth.borrow()
    }
    /// A receiver of every truth row as it changes (for logging).
    pub fn truth_watch(&self) -> watch::Receiver<TruthRow> {
        self.truth.clone()
    }
    /// The bound UDP address (UDP transport only).
    pub fn udp_addr(&self) -> Option<SocketAddr> {
        self.udp_addr
    }
    /// The symlink the autopilot opens (pty transport only).
    pub fn serial_path(&self) -> Option<&Path> {
        self.serial_path.as_deref()
    }
    /// Simulates pulling the USB cable: the pty closes and its symlink vanishes.
    pub fn unplug(&self) {
        let _ = self.tx.send(Control::Unplug);
    }
    /// Plugs back in: a new pty appears at the same symlink.
    pub fn replug(&self) {
        let _ = self.tx.send(Control::Replug);
    }
    /// Resets the board without re-enumeration, as a watchdog or brown-out
    /// does: the link stays open, the board is silent for [`BOOT_TIME_S`],
    /// then its clock restarts at 0 and it is neutral until the autopilot's
    /// armed heartbeat and a fresh command arrive.
    pub fn reset_board(&self) {
        let _ = self.tx.send(Control::Reset);
    }
    /// Closes (`true`) or opens (`false`) the board's hardware kill switch;
    /// open, the thrusters stay stopped whatever the autopilot commands.
    pub fn set_kill_switch(&self, closed: bool) {
        let _ = self.tx.send(Control::KillSwitch(closed));
    }
    /// Writes raw bytes to the autopilot between frames (bad-input tests).
    pub fn inject_garbage(&self, bytes: Vec<u8>) {
        let _ = self.tx.send(Control::Garbage(bytes));
    }
    /// Stops the emulator task.
    pub fn stop(&self) {
        let _ = self.tx.send(Control::Stop);
    }
}

// ---------------------------------------------------------------------------
// Links

/// The master side of a pty, non-blocking under tokio; its slave is
/// published as a symlink (the emulated board's USB adapter, and in tests
/// the ground station's telemetry radio).
pub(crate) struct PtyLink {
    master: AsyncFd<OwnedFd>,
    _slave: OwnedFd,
    link_path: PathBuf,
}

impl PtyLink {
    /// A new pty whose slave appears at `link_path` (replacing what is there).
    pub(crate) fn open(link_path: &Path) -> io::Result<Self> {
        use nix::fcntl::{FcntlArg, OFlag, fcntl};
        use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
        let pty = nix::pty::openpty(None, None).map_err(io::Error::from)?;
        // Raw slave: no echo, no line editing, no CR/LF mangling, before the
        // autopilot opens it (it sets raw mode itself too).
        let mut t = tcgetattr(pty.slave.as_fd()).map_err(io::Error::from)?;
        cfmakeraw(&mut t);
        tcsetattr(pty.slave.as_fd(), SetArg::TCSANOW, &t).map_err(io::Error::from)?;
        let flags = OFlag::from_bits_truncate(
            fcntl(pty.master.as_fd(), FcntlArg::F_GETFL).map_err(io::Error::from)?,
        );
        fcntl(
            pty.master.as_fd(),
            FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK),
        )
        .map_err(io::Error::from)?;
        let slave_name = nix::unistd::ttyname(pty.slave.as_fd()).map_err(io::Error::from)?;
        // Publish atomically: symlink at a temp name, rename over the path.
        let tmp = link_path.with_extension("tmp-link");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&slave_name, &tmp)?;
        std::fs::rename(&tmp, link_path)?;
        tracing::info!(slave = %slave_name.display(), link = %link_path.display(), "pty plugged in");
        // SAFETY: the AsyncFd takes ownership of the OwnedFd, so the
        // descriptor stays open and the same for the AsyncFd's lifetime.
        let master = unsafe { AsyncFd::register(pty.master) }
            .map_err(|e| io::Error::other(e.to_string()))?;
        Ok(Self {
            master,
            _slave: pty.slave,
            link_path: link_path.to_path_buf(),
        })
    }

    /// Reads what the slave's user wrote.
    pub(crate) async fn read(&self, buf: &mut [u8]) -> io::Result<usize> {
        loop {
            let mut g = self.master.readable().await?;
            match g
                .try_io(|fd| nix::unistd::read(fd.get_ref().as_fd(), buf).map_err(io::Error::from))
            {
                Ok(r) => return r,
                Err(_would_block) => continue,
            }
        }
    }

    /// Writes everything or fails; a full buffer (nobody reading) waits at
    /// most 5 ms and then drops the rest, like a UART with no listener.
    pub(crate) async fn write_all(&self, mut data: &[u8]) -> io::Result<()> {
        let deadline = Instant::now() + Duration::from_millis(5);
        while !data.is_empty() {
            let ready = tokio::time::timeout_at(deadline, self.master.writable()).await;
            let Ok(g) = ready else { return Ok(()) };
            let mut g = g?;
            match g.try_io(|fd| {
                nix::unistd::write(fd.get_ref().as_fd(), data).map_err(io::Error::from)
            }) {
                Ok(Ok(n)) => data = &data[n..],
                Ok(Err(e)) => return Err(e),
                Err(_would_block) => continue,
            }
        }
        Ok(())
    }
}

impl Drop for PtyLink {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.link_path);
    }
}

enum Link {
    Pty(PtyLink),
    Udp {
        sock: tokio::net::UdpSocket,
        peer: Option<SocketAddr>,
    },
    Unplugged,
}

impl Link {
    async fn send(&mut self, bytes: &[u8]) {
        match self {
            Link::Pty(p) => {
                if let Err(e) = p.write_all(bytes).await {
                    tracing::debug!(error = %e, "board emulator: pty write failed");
                }
            }
            Link::Udp {
                sock,
                peer: Some(p),
            } => {
                let _ = sock.send_to(bytes, *p).await;
            }
            Link::Udp { peer: None, .. } | Link::Unplugged => {}
        }
    }

    /// Reads one chunk; pending forever when unplugged.
    async fn recv(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Link::Pty(p) => p.read(buf).await,
            Link::Udp { sock, peer } => loop {
                match sock.recv_from(buf).await {
                    Ok((n, from)) => {
                        *peer = Some(from);
                        return Ok(n);
                    }
                    Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => continue,
                    Err(e) => return Err(e),
                }
            },
            Link::Unplugged => std::future::pending().await,
        }
    }

    fn is_up(&self) -> bool {
        !matches!(self, Link::Unplugged)
    }
}

// ---------------------------------------------------------------------------
// The emulator

/// How often the end-of-tick marker is repeated while waiting for the autopilot (wall time).
const REPUBLISH_PERIOD: Duration = Duration::from_millis(250);

/// How long the board keeps obeying an "armed" heartbeat, s.
const ARMED_HEARTBEAT_TIMEOUT_S: f64 = 3.0;

struct Emulator {
    config: EmulatorConfig,
    plant: Plant,
    clock: SimClock,
    stats: Arc<EmulatorStats>,
    truth_tx: watch::Sender<TruthRow>,
    contacts: Arc<AtomicU64>,
    link: Link,
    decoder: FrameDecoder,
    seq: u8,
    /// Latest command (normalised) and its stamp / receive time.
    command: [f64; 2],
    command_stamp_us: Option<u64>,
    command_rx_t_us: Option<u64>,
    armed_until_us: u64,
    engaged: bool,
    neutral_reported: bool,
    /// Simulated time the board's clock reads 0 at (its last boot), µs.
    epoch_us: u64,
    /// Booting after a reset until this simulated time, µs: silent, neutral.
    booting_until_us: Option<u64>,
    /// A reset was asked for; taken at the top of the next step.
    reset_pending: bool,
    /// The hardware kill switch is closed (thrusters may run).
    kill_switch_closed: bool,
    battery: BatteryState,
    /// The boot announcement (version, STATUSTEXT) is due.
    boot_announce: Option<&'static str>,
}

/// Starts the emulator task on the current runtime.
pub fn spawn(config: EmulatorConfig) -> Result<EmulatorHandle, EmulatorError> {
    if !(config.loop_rate_hz.is_finite() && (1.0..=1000.0).contains(&config.loop_rate_hz)) {
        return Err(EmulatorError::Config {
            field: "loop_rate_hz",
            value: config.loop_rate_hz,
            reason: "must be in [1, 1000] Hz",
        });
    }
    if let Some(s) = config.speedup
        && !(s.is_finite() && s > 0.0)
    {
        return Err(EmulatorError::Config {
            field: "speedup",
            value: s,
            reason: "must be > 0 (None = as fast as possible)",
        });
    }
    config
        .battery
        .validate()
        .map_err(|_| EmulatorError::Config {
            field: "battery",
            value: f64::NAN,
            reason: "out of range (see BatteryModel::validate)",
        })?;
    let battery = config.battery;
    let plant = Plant::new(config.world.clone(), config.initial)?;
    let (link, udp_addr, serial_path) = match &config.transport {
        EmulatorTransport::Pty { link_path } => {
            let p = PtyLink::open(link_path).map_err(|source| EmulatorError::Io {
                what: format!("pty at {}", link_path.display()),
                source,
            })?;
            (Link::Pty(p), None, Some(link_path.clone()))
        }
        EmulatorTransport::Udp { bind } => {
            let std_sock = std::net::UdpSocket::bind(bind).map_err(|source| EmulatorError::Io {
                what: format!("udp bind {bind}"),
                source,
            })?;
            std_sock
                .set_nonblocking(true)
                .map_err(|source| EmulatorError::Io {
                    what: "udp nonblocking".into(),
                    source,
                })?;
            let addr = std_sock.local_addr().map_err(|source| EmulatorError::Io {
                what: "udp local_addr".into(),
                source,
            })?;
            let sock =
                tokio::net::UdpSocket::from_std(std_sock).map_err(|source| EmulatorError::Io {
                    what: "udp register".into(),
                    source,
                })?;
            (Link::Udp { sock, peer: None }, Some(addr), None)
        }
    };
    let clock = SimClock::new();
    let stats = Arc::new(EmulatorStats::default());
    stats.plugged.store(true, Ordering::Relaxed);
    let initial = TruthRow {
        t_s: 0.0,
        state: plant.truth(),
        command: [0.0; 2],
        applied_n: plant.applied_thrust_n(),
        contact_events: 0,
        in_contact: false,
    };
    let (truth_tx, truth_rx) = watch::channel(initial);
    let (tx, rx) = mpsc::unbounded_channel();
    let contacts = Arc::new(AtomicU64::new(0));
    let emu = Emulator {
        contacts: contacts.clone(),
        config,
        plant,
        clock: clock.clone(),
        stats: stats.clone(),
        truth_tx,
        link,
        decoder: board::board_decoder(),
        seq: 0,
        command: [0.0; 2],
        command_stamp_us: None,
        command_rx_t_us: None,
        armed_until_us: 0,
        engaged: false,
        neutral_reported: true,
        epoch_us: 0,
        booting_until_us: None,
        reset_pending: false,
        kill_switch_closed: true,
        battery: BatteryState::new(&battery),
        boot_announce: Some("power-on"),
    };
    tokio::spawn(emu.run(rx));
    Ok(EmulatorHandle {
        tx,
        clock,
        stats,
        truth: truth_rx,
        udp_addr,
        serial_path,
        contacts,
    })
}

impl Emulator {
    fn tick_us(&self) -> u64 {
        (1e6 / self.config.loop_rate_hz).round() as u64
    }

    async fn run(mut self, mut ctl: mpsc::UnboundedReceiver<Control>) {
        let tick_us = self.tick_us();
        let mut t_us: u64 = 0;
        let mut next_heartbeat_us: u64 = 0;
        let wall0 = Instant::now();
        let mut buf = vec![0u8; 4096];
        let mut paced_from: (Instant, u64) = (wall0, 0);
        loop {
            // 0. A reset: silent while booting, then the clock restarts at 0.
            if self.reset_pending {
                self.reset_pending = false;
                self.begin_reset(t_us);
            }
            if self.booting_until_us.is_some_and(|u| t_us >= u) {
                self.booting_until_us = None;
                self.epoch_us = t_us;
                next_heartbeat_us = t_us;
                self.boot_announce = Some("watchdog");
                tracing::info!(
                    t_s = t_us as f64 * 1e-6,
                    "board emulator: booted, board clock restarted at 0"
                );
            }
            let booting = self.booting_until_us.is_some();
            // The board's own clock: µs since its last boot.
            let board_us = t_us - self.epoch_us;

            // 1. Everything the sensors produced up to t, then the end-of-tick marker.
            if booting {
                // The sensors run on; a booting MCU reads none of them.
                let _ = self.plant.drain_sensor_readings();
            } else {
                if let Some(cause) = self.boot_announce.take() {
                    let v = self.config.version;
                    let (a, b, c) = v.firmware;
                    let (x, y, z) = v.protocol;
                    self.send(board::board_version_message(&v)).await;
                    self.say(
                        MavSeverity::MAV_SEVERITY_NOTICE,
                        &format!("boot ({cause}), fw {a}.{b}.{c}, protocol {x}.{y}.{z}"),
                    )
                    .await;
                }
                self.publish_sensors().await;
                self.publish_status(board_us).await;
                if t_us >= next_heartbeat_us {
                    self.publish_heartbeat().await;
                    // The handshake again, for an autopilot that opened the
                    // port after the boot; and the battery.
                    self.send(board::board_version_message(&self.config.version))
                        .await;
                    self.publish_battery().await;
                    next_heartbeat_us += 1_000_000;
                }
            }

            // 2. The command for this tick (lockstep) or whatever has arrived.
            let must_wait = self.config.lockstep
                && self.link.is_up()
                && !booting
                && (self.engaged || t_us == 0);
            let wait_deadline = if must_wait && t_us > 0 {
                let per_tick_wall = self
                    .config
                    .speedup
                    .map_or(0.0, |s| tick_us as f64 * 1e-6 / s);
                Some(
                    Instant::now()
                        + Duration::from_secs_f64(
                            self.config.lockstep_timeout_s.max(3.0 * per_tick_wall),
                        ),
                )
            } else {
                None
            };
            let mut republish =
                tokio::time::interval_at(Instant::now() + REPUBLISH_PERIOD, REPUBLISH_PERIOD);
            loop {
                let have = self.command_stamp_us.is_some_and(|s| s >= board_us);
                if !must_wait || have {
                    // Drain what is already there without waiting.
                    if !self.poll_now(&mut buf, t_us).await {
                        break;
                    }
                    continue;
                }
                let timeout = async {
                    match wait_deadline {
                        Some(d) => tokio::time::sleep_until(d).await,
                        None => std::future::pending().await,
                    }
                };
                tokio::select! {
                    r = self.link.recv(&mut buf) => {
                        if !self.on_recv(r, &buf, t_us) {
                            tokio::time::sleep(Duration::from_millis(10)).await;
                        }
                    }
                    c = ctl.recv() => if !self.on_control(c).await { return },
                    // A marker lost (e.g. flushed when the autopilot opened
                    // the port) must not stall lockstep: say it again.
                    _ = republish.tick() => self.publish_status(board_us).await,
                    _ = timeout => {
                        self.stats.lockstep_timeouts.fetch_add(1, Ordering::Relaxed);
                        if self.engaged {
                            tracing::warn!(t_s = t_us as f64 * 1e-6, "board emulator: no command from the autopilot; running on alone (lockstep paused)");
                        }
                        self.engaged = false;
                        break;
                    }
                }
            }
            while let Ok(c) = ctl.try_recv() {
                if !self.on_control(Some(c)).await {
                    return;
                }
            }
            if self.reset_pending {
                // Reset now: no command of the old boot drives this step.
                self.reset_pending = false;
                self.begin_reset(t_us);
            }

            // 3. The board's safety rules, on simulated time.
            let fresh = self
                .command_rx_t_us
                .is_some_and(|r| t_us.saturating_sub(r) <= BOARD_NEUTRAL_TIMEOUT_MS * 1000);
            let armed = t_us < self.armed_until_us && self.kill_switch_closed;
            let cmd = if fresh && armed {
                self.command
            } else {
                [0.0; 2]
            };
            if !fresh && self.command_rx_t_us.is_some() {
                self.stats.neutral_steps.fetch_add(1, Ordering::Relaxed);
                if !self.neutral_reported {
                    tracing::warn!(
                        t_s = t_us as f64 * 1e-6,
                        "board emulator: no motor command for 300 ms, thrusters neutral"
                    );
                    self.neutral_reported = true;
                }
            } else if fresh {
                self.neutral_reported = false;
            }

            // 4. Advance the plant one tick.
            let (fwd, rev) = (self.config.thrust_fwd_max_n, self.config.thrust_rev_max_n);
            let left_n = command_to_thrust(cmd[0], fwd, rev);
            let right_n = command_to_thrust(cmd[1], fwd, rev);
            if let Err(e) = self.plant.step(left_n, right_n, tick_us as f64 * 1e-6) {
                tracing::error!(error = %e, "board emulator: plant step failed; stopping");
                return;
            }
            self.battery.step(
                &self.config.battery,
                self.plant.applied_thrust_n(),
                fwd,
                tick_us as f64 * 1e-6,
            );
            t_us += tick_us;
            self.stats.steps.fetch_add(1, Ordering::Relaxed);
            let contacts = self.plant.contact_stats();
            self.contacts.store(contacts.events, Ordering::Relaxed);
            let row = TruthRow {
                t_s: t_us as f64 * 1e-6,
                state: self.plant.truth(),
                command: cmd,
                applied_n: self.plant.applied_thrust_n(),
                contact_events: contacts.events,
                in_contact: contacts.in_contact,
            };
            let _ = self.truth_tx.send(row);
            if let Some(t) = &self.config.truth {
                let _ = t.send(row);
            }

            // 5. Pace simulated time against the wall clock. Without lockstep
            // (or while paused) and without a speed-up, run at 1x so an
            // absent autopilot does not make time race.
            let pace = match self.config.speedup {
                Some(s) => Some(s),
                None if !(self.config.lockstep && self.engaged) => Some(1.0),
                None => None,
            };
            match pace {
                Some(s) => {
                    let due = paced_from.0
                        + Duration::from_secs_f64((t_us - paced_from.1) as f64 * 1e-6 / s);
                    if Instant::now() > due + Duration::from_millis(500) {
                        // Fell far behind (the machine was busy): re-anchor instead of racing.
                        paced_from = (Instant::now(), t_us);
                    } else {
                        tokio::time::sleep_until(due).await;
                    }
                }
                None => {
                    paced_from = (Instant::now(), t_us);
                    // Give other tasks a turn even when running flat out.
                    tokio::task::yield_now().await;
                }
            }
            self.clock.set_us(t_us);
        }
    }

    /// Starts a reset: everything the board knew is gone, it boots for
    /// [`BOOT_TIME_S`] (silent, neutral, deaf), then its clock starts at 0.
    fn begin_reset(&mut self, t_us: u64) {
        tracing::warn!(
            t_s = t_us as f64 * 1e-6,
            "board emulator: board reset (clock restarts, thrusters neutral)"
        );
        self.stats.resets.fetch_add(1, Ordering::Relaxed);
        self.booting_until_us = Some(t_us + (BOOT_TIME_S * 1e6).round() as u64);
        self.decoder = board::board_decoder();
        self.seq = 0;
        self.engaged = false;
        self.command = [0.0; 2];
        self.command_stamp_us = None;
        self.command_rx_t_us = None;
        self.armed_until_us = 0;
        self.neutral_reported = true;
    }

    /// Reads whatever is already available without blocking. Returns true if something was read.
    async fn poll_now(&mut self, buf: &mut [u8], t_us: u64) -> bool {
        let r = tokio::select! {
            biased;
            r = self.link.recv(buf) => Some(r),
            _ = std::future::ready(()) => None,
        };
        match r {
            Some(r) => {
                let got = matches!(r, Ok(n) if n > 0);
                self.on_recv(r, buf, t_us) && got
            }
            None => false,
        }
    }

    /// Feeds received bytes to the decoder; false on a read error.
    fn on_recv(&mut self, r: io::Result<usize>, buf: &[u8], t_us: u64) -> bool {
        match r {
            Ok(n) => {
                let before = self.decoder.stats.bad_frames();
                self.decoder.push(&buf[..n]);
                while let Some(f) = board::next_board_frame(&mut self.decoder) {
                    self.on_frame(f, t_us);
                }
                let bad = self.decoder.stats.bad_frames() - before;
                self.stats.bad_frames.fetch_add(bad, Ordering::Relaxed);
                true
            }
            Err(e) => {
                // EIO on a pty master means no slave is open: nobody is
                // listening. The caller waits a little instead of spinning.
                tracing::trace!(error = %e, "board emulator: read error");
                false
            }
        }
    }

    fn on_frame(&mut self, f: board::Frame, t_us: u64) {
        if self.booting_until_us.is_some() || self.reset_pending {
            return; // a booting MCU hears nothing
        }
        match f.msg {
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(m) if m.group_mlx == ACTUATOR_GROUP => {
                let c = |x: f32| {
                    if x.is_finite() {
                        f64::from(x).clamp(-1.0, 1.0)
                    } else {
                        0.0
                    }
                };
                self.command = [c(m.controls[LEFT_INDEX]), c(m.controls[RIGHT_INDEX])];
                self.command_stamp_us = Some(m.time_usec);
                self.command_rx_t_us = Some(t_us);
                self.stats.commands_rx.fetch_add(1, Ordering::Relaxed);
                if self.config.lockstep && !self.engaged {
                    tracing::info!(
                        t_s = t_us as f64 * 1e-6,
                        "board emulator: lockstep with the autopilot"
                    );
                    self.engaged = true;
                }
            }
            MavMessage::HEARTBEAT(h) => {
                if h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
                {
                    self.armed_until_us = t_us + (ARMED_HEARTBEAT_TIMEOUT_S * 1e6) as u64;
                } else {
                    self.armed_until_us = 0;
                }
            }
            _ => {}
        }
    }

    /// Handles a control message; false means stop.
    async fn on_control(&mut self, c: Option<Control>) -> bool {
        match c {
            None | Some(Control::Stop) => false,
            Some(Control::Unplug) => {
                if self.link.is_up() {
                    tracing::warn!(
                        t_s = self.clock.now_us() as f64 * 1e-6,
                        "board emulator: unplugged"
                    );
                    self.link = Link::Unplugged;
                    self.decoder = board::board_decoder();
                    self.engaged = false;
                    self.stats.unplugs.fetch_add(1, Ordering::Relaxed);
                    self.stats.plugged.store(false, Ordering::Relaxed);
                }
                true
            }
            Some(Control::Replug) => {
                if !self.link.is_up() {
                    match &self.config.transport {
                        EmulatorTransport::Pty { link_path } => match PtyLink::open(link_path) {
                            Ok(p) => {
                                self.link = Link::Pty(p);
                                self.stats.plugged.store(true, Ordering::Relaxed);
                            }
                            Err(e) => tracing::error!(error = %e, "board emulator: replug failed"),
                        },
                        EmulatorTransport::Udp { .. } => {
                            tracing::warn!(
                                "board emulator: replug is only simulated on the pty transport"
                            );
                        }
                    }
                }
                true
            }
            Some(Control::Garbage(bytes)) => {
                self.link.send(&bytes).await;
                true
            }
            Some(Control::Reset) => {
                self.reset_pending = true;
                true
            }
            Some(Control::KillSwitch(closed)) => {
                if closed != self.kill_switch_closed {
                    self.kill_switch_closed = closed;
                    if self.booting_until_us.is_none() {
                        // Said at once, as a real board does on the switch's edge.
                        self.publish_heartbeat().await;
                        self.say(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            if closed {
                                "kill switch closed"
                            } else {
                                "kill switch open: thrusters stopped"
                            },
                        )
                        .await;
                    }
                }
                true
            }
        }
    }

    fn next_seq(&mut self) -> u8 {
        let s = self.seq;
        self.seq = self.seq.wrapping_add(1);
        s
    }

    async fn send(&mut self, msg: MavMessage) {
        let seq = self.next_seq();
        let bytes = encode_v2(seq, SYSTEM_ID, BOARD_COMPONENT_ID, &msg);
        self.link.send(&bytes).await;
    }

    async fn publish_sensors(&mut self) {
        let readings = self.plant.drain_sensor_readings();
        let mut out = Vec::with_capacity(readings.imu.len() + readings.gnss.len());
        // Stamps on the board's clock (simulated time since its last boot).
        let epoch_s = self.epoch_us as f64 * 1e-6;
        for imu in &readings.imu {
            let mut imu = *imu;
            imu.time_of_validity_s = (imu.time_of_validity_s - epoch_s).max(0.0);
            out.push((imu.time_of_validity_s, imu_message(&imu)));
        }
        for g in &readings.gnss {
            if g.time_of_validity_s < epoch_s {
                continue; // measured before the board booted: lost with the reset
            }
            let mut g = *g;
            g.time_of_validity_s -= epoch_s;
            if let Some(m) = gnss_message(&g, &self.config.home, self.config.gnss_h_acc_m) {
                out.push((g.available_at_s - epoch_s, m));
            }
        }
        // In time order, as a real board would send them.
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (_, m) in out {
            self.send(m).await;
        }
    }

    async fn publish_status(&mut self, t_us: u64) {
        let applied = self.plant.applied_thrust_n();
        let mut actuator = [0.0f32; 32];
        actuator[LEFT_INDEX] = applied[0] as f32;
        actuator[RIGHT_INDEX] = applied[1] as f32;
        self.send(MavMessage::ACTUATOR_OUTPUT_STATUS(
            ACTUATOR_OUTPUT_STATUS_DATA {
                time_usec: t_us,
                active: 0b11,
                actuator,
            },
        ))
        .await;
    }

    async fn say(&mut self, severity: MavSeverity, text: &str) {
        let mut t = [0u8; 50];
        let n = text.len().min(50);
        t[..n].copy_from_slice(&text.as_bytes()[..n]);
        self.send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: t.into(),
            id: 0,
            chunk_seq: 0,
        }))
        .await;
    }

    async fn publish_battery(&mut self) {
        let b = self.battery;
        let mut voltages = [u16::MAX; 10];
        voltages[0] = (b.voltage_v * 1e3).round().clamp(0.0, 65534.0) as u16;
        self.stats
            .battery_mv
            .store(u64::from(voltages[0]), Ordering::Relaxed);
        self.send(MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            current_consumed: b.consumed_mah.round() as i32,
            energy_consumed: -1,
            temperature: i16::MAX,
            voltages,
            current_battery: (b.current_a * 100.0).round().clamp(0.0, 32767.0) as i16,
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LION,
            battery_remaining: (b.soc * 100.0).round() as i8,
            time_remaining: 0,
            charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
            voltages_ext: [0; 4],
            mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            fault_bitmask: MavBatteryFault::empty(),
        }))
        .await;
    }

    async fn publish_heartbeat(&mut self) {
        // SAFETY_ARMED: the hardware kill switch is closed.
        let mut base_mode = MavModeFlag::empty();
        if self.kill_switch_closed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
        .await;
    }
}

/// A burst of bad input for the board link: random bytes, a CRC-broken
/// frame, a truncated frame, a MAVLink 1 frame and an unknown message id,
/// deterministic for a seed.
pub fn garbage_burst(seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x & 0xFF) as u8
    };
    let mut out: Vec<u8> = (0..512).map(|_| next()).collect();
    let hb = board::autopilot_heartbeat(false);
    let good = encode_v2(0, SYSTEM_ID, BOARD_COMPONENT_ID, &hb);
    let mut broken = good.clone();
    let n = broken.len();
    broken[n - 1] ^= 0xA5;
    out.extend(&broken);
    out.extend(&good[..good.len() / 2]);
    out.extend(
        encode_v1(0, SYSTEM_ID, BOARD_COMPONENT_ID, &hb).expect("HEARTBEAT has a MAVLink 1 id"),
    );
    let mut unknown = good;
    unknown[7] = 0xEE;
    unknown[8] = 0xEE;
    unknown[9] = 0x00;
    out.extend(unknown);
    out
}

/// HIGHRES_IMU for a plant IMU sample (z: gravity only, the hull stays level).
pub fn imu_message(imu: &physics::ImuReading) -> MavMessage {
    MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
        time_usec: (imu.time_of_validity_s * 1e6).round() as u64,
        xacc: imu.accel_forward_m_s2 as f32,
        yacc: imu.accel_starboard_m_s2 as f32,
        zacc: -9.806_65,
        xgyro: 0.0,
        ygyro: 0.0,
        zgyro: imu.yaw_rate_rad_s as f32,
        fields_updated: HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XACC
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YACC
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZACC
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_XGYRO
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_YGYRO
            | HighresImuUpdatedFlags::HIGHRES_IMU_UPDATED_ZGYRO,
        ..Default::default()
    })
}

/// GPS_INPUT for a plant GNSS fix (RTK fixed), position converted to WGS84 about `home`.
pub fn gnss_message(g: &physics::GnssReading, home: &GeoPoint, h_acc_m: f64) -> Option<MavMessage> {
    let p = to_global(home, g.north_m, g.east_m).ok()?;
    let yaw = match g.heading_rad {
        // cdeg, 1..=36000 (36000 = north; 0 means "no yaw").
        Some(h) => {
            let c = (h.to_degrees().rem_euclid(360.0) * 100.0).round() as u16;
            if c == 0 { 36000 } else { c.min(36000) }
        }
        None => 0,
    };
    Some(MavMessage::GPS_INPUT(GPS_INPUT_DATA {
        time_usec: (g.time_of_validity_s * 1e6).round() as u64,
        gps_id: 0,
        ignore_flags: GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_ALT
            | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VDOP
            | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_VERT
            | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY,
        time_week_ms: 0,
        time_week: 0,
        fix_type: GpsFixType::GPS_FIX_TYPE_RTK_FIXED,
        lat: p.lat_e7()?,
        lon: p.lon_e7()?,
        alt: 0.0,
        hdop: 0.5,
        vdop: 0.0,
        vn: g.velocity_north_m_s as f32,
        ve: g.velocity_east_m_s as f32,
        vd: 0.0,
        speed_accuracy: 0.05,
        horiz_accuracy: h_acc_m as f32,
        vert_accuracy: 0.0,
        satellites_visible: 20,
        yaw,
    }))
}
