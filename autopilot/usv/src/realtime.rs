//! Real-time scheduling of the autopilot's threads, as ArduPilot's Linux HAL
//! does (AP_HAL_Linux Scheduler: SCHED_FIFO threads, `mlockall`): on a busy
//! computer a SCHED_OTHER loop waits behind every other runnable process,
//! a SCHED_FIFO one runs as soon as its sensor frame arrives.
//!
//! Every thread of the tokio runtime that runs the loop, the board link and
//! the ground-station server asks for SCHED_FIFO at [`RT_PRIORITY`] when it
//! starts. Without the permission (not root, no CAP_SYS_NICE, no RLIMIT_RTPRIO)
//! the threads stay SCHED_OTHER and one warning says so. Memory is locked
//! (`mlockall(MCL_CURRENT | MCL_FUTURE)`, no page faults in the loop) only
//! when the memlock limit is unlimited, so a later allocation can never fail
//! on the limit. Linux's RT throttling (sched_rt_runtime_us, 95 % by
//! default) still leaves the rest of the machine a share of every CPU.

use std::sync::{Arc, Mutex, Once};

use serde::Serialize;

/// SCHED_FIFO priority of the autopilot threads: ArduPilot Linux's main
/// loop priority (APM_LINUX_MAIN_PRIORITY).
pub const RT_PRIORITY: i32 = 12;

/// What real-time scheduling the process got (written to timing.json).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RtStatus {
    /// Real-time scheduling was asked for (not `--no-rt`, and the run is
    /// paced to the wall clock).
    pub requested: bool,
    /// Every runtime thread runs SCHED_FIFO.
    pub granted: bool,
    /// "SCHED_FIFO" or "SCHED_OTHER".
    pub policy: String,
    /// SCHED_FIFO priority (0 for SCHED_OTHER).
    pub priority: i32,
    /// Threads promoted to SCHED_FIFO.
    pub threads_promoted: u32,
    /// Threads that stayed SCHED_OTHER because promotion failed.
    pub threads_refused: u32,
    /// Memory locked with mlockall.
    pub memory_locked: bool,
    /// Why not granted (or why memory is not locked), if so.
    pub note: Option<String>,
}

/// Shared by the runtime's thread-start hook.
#[derive(Debug)]
pub struct Realtime {
    status: Mutex<RtStatus>,
    warn_once: Once,
}

impl Realtime {
    /// Plans real-time scheduling: `requested` false (opted out, or not
    /// paced to the wall clock) leaves everything SCHED_OTHER.
    pub fn new(requested: bool, why_not: Option<&str>) -> Arc<Self> {
        let mut st = RtStatus {
            requested,
            policy: "SCHED_OTHER".into(),
            note: why_not.map(str::to_string),
            ..RtStatus::default()
        };
        if requested {
            lock_memory(&mut st);
        }
        Arc::new(Self {
            status: Mutex::new(st),
            warn_once: Once::new(),
        })
    }

    /// Called on every runtime thread as it starts.
    pub fn on_thread_start(&self) {
        let mut st = self.status.lock().unwrap_or_else(|p| p.into_inner());
        if !st.requested {
            return;
        }
        match set_fifo(RT_PRIORITY) {
            Ok(()) => st.threads_promoted += 1,
            Err(e) => {
                st.threads_refused += 1;
                let msg = format!(
                    "real-time priority (SCHED_FIFO {RT_PRIORITY}) refused: {e}; the loop runs SCHED_OTHER and may be late on a busy computer (run as root or grant CAP_SYS_NICE / RLIMIT_RTPRIO; --no-rt silences this)"
                );
                if st.note.is_none() {
                    st.note = Some(msg.clone());
                }
                self.warn_once.call_once(|| tracing::warn!("{msg}"));
            }
        }
        st.granted = st.threads_promoted > 0 && st.threads_refused == 0;
        if st.granted {
            st.policy = "SCHED_FIFO".into();
            st.priority = RT_PRIORITY;
        } else {
            st.policy = "SCHED_OTHER".into();
            st.priority = 0;
        }
    }

    /// The outcome so far.
    pub fn status(&self) -> RtStatus {
        self.status
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

#[cfg(target_os = "linux")]
fn set_fifo(priority: i32) -> Result<(), std::io::Error> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // pid 0: the calling thread only (Linux schedules threads).
    // SAFETY: plain syscall with a valid pointer to an initialised struct.
    let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn set_fifo(_priority: i32) -> Result<(), std::io::Error> {
    Err(std::io::Error::other(
        "real-time scheduling is only supported on Linux",
    ))
}

#[cfg(target_os = "linux")]
fn lock_memory(st: &mut RtStatus) {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: valid pointer to an rlimit.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) } == 0;
    // SAFETY: no arguments.
    let root = unsafe { libc::geteuid() } == 0;
    if !(root || ok && lim.rlim_cur == libc::RLIM_INFINITY) {
        st.note
            .get_or_insert_with(|| "memory not locked: RLIMIT_MEMLOCK is limited".into());
        return;
    }
    // SAFETY: flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        st.memory_locked = true;
    } else {
        let e = std::io::Error::last_os_error();
        tracing::warn!("mlockall failed: {e}; memory not locked");
        st.note
            .get_or_insert_with(|| format!("mlockall failed: {e}"));
    }
}

#[cfg(not(target_os = "linux"))]
fn lock_memory(_st: &mut RtStatus) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opted_out_stays_sched_other_and_says_why() {
        let rt = Realtime::new(false, Some("--no-rt"));
        rt.on_thread_start();
        let st = rt.status();
        assert!(!st.requested && !st.granted);
        assert_eq!(st.policy, "SCHED_OTHER");
        assert_eq!(st.threads_promoted, 0);
        assert_eq!(st.note.as_deref(), Some("--no-rt"));
    }

    #[test]
    fn requested_is_granted_or_refused_with_a_reason() {
        let rt = Realtime::new(true, None);
        // A thread of its own: the test thread keeps its policy.
        let r = rt.clone();
        std::thread::spawn(move || r.on_thread_start())
            .join()
            .unwrap();
        let st = rt.status();
        assert!(st.requested);
        assert_eq!(st.threads_promoted + st.threads_refused, 1);
        if st.granted {
            assert_eq!(
                (st.policy.as_str(), st.priority),
                ("SCHED_FIFO", RT_PRIORITY)
            );
        } else {
            assert_eq!(st.policy, "SCHED_OTHER");
            assert!(
                st.note.as_deref().is_some_and(|n| n.contains("refused")),
                "{st:?}"
            );
        }
    }
}
