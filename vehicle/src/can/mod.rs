//! The drive-by-wire car over CAN. This module owns the protocol of `vehicle/dbw.dbc` and its
//! strict codec ([`protocol`]), the frame type ([`frame`]), the transports — SocketCAN, the
//! in-process bus, the candump-logging wrapper ([`transport`], [`candump`]) — l2d's 100 Hz
//! controller and watchdog ([`controller`]), the simulated drive-by-wire ECU ([`ecu`]), the
//! [`crate::Vehicle`] built on them ([`CanVehicle`], [`SimRig`]) and the CAN settings
//! ([`CanConfig`]).
//!
//! Protocol summary (all frames 8 bytes at 100 Hz, 500 kbit/s, counter + CRC-8 checksum):
//! `0x090 DBW_STATE` (car: engaged, ready, disengagement reason), `0x0A0 STEER_CMD`,
//! `0x0A1 PEDAL_CMD`, `0x0A2 L2D_HEARTBEAT` (l2d: steering angle, throttle/brake, state),
//! `0x0B0 WHEEL_SPEED`, `0x0B1 STEER_REPORT` (car: rear wheel speeds, steering angle).

pub mod bench;
pub mod candump;
pub mod controller;
pub mod ecu;
pub mod faults;
pub mod frame;
pub mod protocol;
pub mod realtime;
pub mod soak;
pub mod transport;
mod vehicle;

pub use faults::LinkFaults;
pub use frame::CanFrame;
pub use protocol::{DecodeErrorKind, DecodeStats, Decoder, Message};
pub use transport::{BusEnd, LinkFault, Logged, SimBus, SocketCan, Transport};
pub use vehicle::{CanVehicle, SimRig};

use serde::{Deserialize, Serialize};

/// The interface name that selects the in-process bus with the simulated ECU.
pub const SIM_INTERFACE: &str = "sim";

/// Settings of the CAN car.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanConfig {
    /// The CAN interface (`can0`), or `sim` for the in-process bus with a simulated ECU
    /// driving the built-in simulator in lock-step simulated time.
    pub interface: String,
    /// Write every frame sent and received to this candump log file.
    pub log: Option<String>,
    /// The road-wheel angle at full lock, degrees: steering 1.0 (full right) is this angle to
    /// the right on the wire. The Renault Twizy: atan(1.686 m / 3.4 m) = 26.4°. With the
    /// `sim` interface the simulated car's own value is used.
    pub max_steer_angle_deg: f32,
    /// Route length of a real car's episodes, metres: the episode ends as route complete
    /// when the odometry (integrated wheel speed) reaches it, less the test episode's start.
    /// With the `sim` interface the simulator's route lengths are used.
    pub route_length_m: f32,
    /// Episode time limit of a real car, seconds. With the `sim` interface the simulator's is
    /// used.
    pub time_limit_s: f32,
    /// Watchdog: the longest the policy may go without a fresh action while driving,
    /// milliseconds.
    pub policy_timeout_ms: u32,
    /// Watchdog: the longest any telemetry message (DBW_STATE, WHEEL_SPEED, STEER_REPORT)
    /// may be missing while driving, milliseconds.
    pub telemetry_timeout_ms: u32,
    /// Watchdog: the oldest a camera frame may be while driving, milliseconds.
    pub camera_timeout_ms: u32,
    /// Brake demand (0..1) when l2d stops the car: episode end, watchdog, `stop()`.
    pub stop_brake: f32,
    /// How long opening a real car waits for its first valid DBW_STATE frame, seconds.
    pub connect_timeout_s: f32,
    /// How long `wait_for_reset` waits for the safety driver to re-engage, seconds.
    pub reset_timeout_s: f32,
    /// How long `stop()` brakes before it leaves automation anyway, seconds.
    pub stop_timeout_s: f32,
    /// After an episode ends, how long the car stays engaged and braking while the agent
    /// has not asked for the next reset or a stop (it optimises, or it hangs), milliseconds;
    /// then l2d brings it to rest and out of automation itself.
    pub ended_timeout_ms: u32,
    /// The real-time priority (`SCHED_FIFO`, 1..=99) the controller thread of a real car asks
    /// for; 0: the default scheduler (then the optimisation's threads are niced instead).
    pub realtime_priority: u32,
}

impl Default for CanConfig {
    fn default() -> Self {
        Self {
            interface: "can0".into(),
            log: None,
            max_steer_angle_deg: 26.4,
            route_length_m: 250.0,
            time_limit_s: 180.0,
            policy_timeout_ms: 200,
            telemetry_timeout_ms: 100,
            camera_timeout_ms: 200,
            stop_brake: 0.5,
            connect_timeout_s: 2.0,
            reset_timeout_s: 900.0,
            stop_timeout_s: 10.0,
            ended_timeout_ms: 1000,
            realtime_priority: 40,
        }
    }
}
