//! The loop's clock, injectable: wall time on the boat, the plant's simulated
//! time in SITL (the board emulator advances it), so the control loop, the
//! ground-station services and every failsafe timer run on one time base.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;
use tokio::time::Instant;

/// A future returned by [`Clock::sleep_until`].
pub type Sleep<'a> = Pin<Box<dyn Future<Output = ()> + Send + 'a>>;

/// Seconds since the session started, and a way to wait for a time.
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Current time, s since the session started (>= 0, non-decreasing).
    fn now_s(&self) -> f64;
    /// Resolves once `now_s() >= t_s`.
    fn sleep_until(&self, t_s: f64) -> Sleep<'_>;
    /// True when time is simulated (driven by the plant).
    fn is_simulated(&self) -> bool;
}

/// Monotonic wall-clock time since creation.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    start: Instant,
}

impl WallClock {
    /// A clock reading 0 now.
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
    fn sleep_until(&self, t_s: f64) -> Sleep<'_> {
        let t = if t_s.is_finite() { t_s.max(0.0) } else { 0.0 };
        let at = self.start + Duration::from_secs_f64(t);
        Box::pin(tokio::time::sleep_until(at))
    }
    fn is_simulated(&self) -> bool {
        false
    }
}

/// Simulated time in whole microseconds, advanced by the plant's owner
/// ([`SimClock::set_us`]) and read by everyone else.
#[derive(Debug, Clone)]
pub struct SimClock {
    tx: Arc<watch::Sender<u64>>,
}

impl SimClock {
    /// A clock at t = 0.
    pub fn new() -> Self {
        Self {
            tx: Arc::new(watch::Sender::new(0)),
        }
    }

    /// Current time, microseconds.
    pub fn now_us(&self) -> u64 {
        *self.tx.borrow()
    }

    /// Advances time to `t_us` (ignored if it would go backwards).
    pub fn set_us(&self, t_us: u64) {
        self.tx.send_if_modified(|v| {
            if t_us > *v {
                *v = t_us;
                true
            } else {
                false
            }
        });
    }
}

impl Default for SimClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SimClock {
    fn now_s(&self) -> f64 {
        self.now_us() as f64 * 1e-6
    }
    fn sleep_until(&self, t_s: f64) -> Sleep<'_> {
        let target_us = if t_s.is_finite() {
            (t_s.max(0.0) * 1e6).round() as u64
        } else {
            u64::MAX
        };
        let mut rx = self.tx.subscribe();
        Box::pin(async move {
            // wait_for returns at once if the condition already holds; it
            // errors only when the sender is gone, and then time stops for good.
            if rx.wait_for(|&v| v >= target_us).await.is_err() {
                std::future::pending::<()>().await;
            }
        })
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn sim_clock_sleep_wakes_only_when_time_is_reached() {
        let c = SimClock::new();
        let waiter = {
            let c = c.clone();
            tokio::spawn(async move { c.sleep_until(0.5).await })
        };
        c.set_us(400_000);
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(!waiter.is_finished(), "woke at 0.4 s for a 0.5 s deadline");
        c.set_us(500_000);
        tokio::time::timeout(Duration::from_secs(5), waiter)
            .await
            .expect("woke")
            .expect("joined");
        assert_eq!(c.now_s(), 0.5);
    }

    #[test]
    fn sim_clock_never_goes_backwards() {
        let c = SimClock::new();
        c.set_us(10);
        c.set_us(5);
        assert_eq!(c.now_us(), 10);
    }
}
