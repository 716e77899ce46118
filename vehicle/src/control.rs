//! The controller shared by every vehicle: the action limiter (clamps, steering rate limit,
//! NaN guard) and the 100 Hz speed controller that turns a set-point into throttle and brake.
//! The simulator runs it in simulated time (10 ticks per 100 ms policy step); the CAN car runs
//! it on its own 100 Hz thread with the watchdog.

use serde::{Deserialize, Serialize};

/// Limits and gains of the controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// Controller rate, Hz (ticks per second).
    pub rate_hz: f32,
    /// Policy step length, seconds (10 ticks at 100 Hz).
    pub policy_step_s: f32,
    /// Highest speed set-point the vehicle layer accepts, km/h.
    pub max_setpoint_kmh: f32,
    /// The speed limit: above it the episode ends, km/h.
    pub speed_limit_kmh: f32,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self { rate_hz: 100.0, policy_step_s: 0.1, max_setpoint_kmh: 10.0, speed_limit_kmh: 10.0 }
    }
}
