//! Injectable time: the CAN car's controller, watchdog, camera and candump log read the time
//! from a [`Clock`], so the same code runs in real time on a car ([`RealClock`]) and in
//! simulated lock-step time on the in-process bus ([`SimClock`]), deterministic and as fast
//! as the CPU allows.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A monotonic clock: the time since its epoch, plus the wall-clock time of that epoch for
/// logs.
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Monotonic time since the clock's epoch.
    fn now(&self) -> Duration;
    /// Seconds since the UNIX epoch at this clock's epoch (for candump log timestamps).
    fn epoch_unix_s(&self) -> f64;
    /// Wall-clock microseconds since the UNIX epoch of the clock time `t`: the epoch rounded
    /// once, plus `t`, so equal clock times give equal timestamps whatever the epoch.
    fn unix_us(&self, t: Duration) -> u64 {
        (self.epoch_unix_s().max(0.0) * 1e6).round() as u64 + t.as_micros() as u64
    }
}

/// A shared clock.
pub type SharedClock = Arc<dyn Clock>;

/// Real time: [`Instant`] since creation.
#[derive(Debug, Clone)]
pub struct RealClock {
    start: Instant,
    epoch_unix_s: f64,
}

impl RealClock {
    /// A clock starting now.
    pub fn new() -> RealClock {
        RealClock {
            start: Instant::now(),
            epoch_unix_s: unix_now_s(),
        }
    }

    /// The [`Instant`] of clock time `t` (for sleeping until a deadline).
    pub fn instant(&self, t: Duration) -> Instant {
        self.start + t
    }
}

impl Default for RealClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for RealClock {
    fn now(&self) -> Duration {
        self.start.elapsed()
    }
    fn epoch_unix_s(&self) -> f64 {
        self.epoch_unix_s
    }
}

/// Simulated time: stands still until [`SimClock::advance`]d. Nanosecond resolution, so
/// 100 Hz ticks add up exactly.
#[derive(Debug)]
pub struct SimClock {
    ns: AtomicU64,
    epoch_unix_s: f64,
}

impl SimClock {
    /// A simulated clock at 0 whose epoch is `epoch_unix_s` seconds after the UNIX epoch
    /// (only the candump log shows it).
    pub fn new(epoch_unix_s: f64) -> SimClock {
        SimClock {
            ns: AtomicU64::new(0),
            epoch_unix_s,
        }
    }

    /// A simulated clock at 0 whose epoch is the wall-clock time now.
    pub fn starting_now() -> SimClock {
        SimClock::new(unix_now_s())
    }

    /// Move the time forward by `dt`.
    pub fn advance(&self, dt: Duration) {
        self.ns.fetch_add(dt.as_nanos() as u64, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.ns.load(Ordering::SeqCst))
    }
    fn epoch_unix_s(&self) -> f64 {
        self.epoch_unix_s
    }
}

fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_moves_only_when_advanced_and_exactly() {
        let c = SimClock::new(1_700_000_000.0);
        assert_eq!(c.now(), Duration::ZERO);
        for _ in 0..18_000 {
            c.advance(Duration::from_millis(10));
        }
        assert_eq!(c.now(), Duration::from_secs(180));
        assert_eq!(
            c.unix_us(Duration::from_millis(1500)),
            1_700_000_001_500_000
        );
    }
}
