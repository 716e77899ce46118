//! The drive-by-wire protocol of `vehicle/dbw.dbc` in code: message and signal layouts
//! ([`MESSAGES`]), typed messages ([`Message`]), the encoder ([`encode`], [`Sequencer`]) and
//! the strict decoder ([`Decoder`]) that refuses — and counts by kind — every frame of the
//! wrong length, with a bad checksum or counter, an out-of-range or undefined value, a
//! reserved bit set, or an id the receiving node does not expect.
//!
//! The DBC file is the specification; `tests/dbc.rs` parses it and checks this module
//! against it signal by signal.

use super::frame::CanFrame;
use crate::DisengageReason;

/// The DBC file, as shipped in the repository.
pub const DBC: &str = include_str!("../../dbw.dbc");

/// Every frame's length, bytes.
pub const FRAME_LEN: u8 = 8;

/// A node on the bus (the DBC's `BU_`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Node {
    /// The computer running l2d.
    L2d,
    /// The drive-by-wire ECU.
    Dbw,
}

impl Node {
    /// The node's name in the DBC.
    pub fn dbc_name(self) -> &'static str {
        match self {
            Node::L2d => "L2D",
            Node::Dbw => "DBW",
        }
    }
}

/// One signal's layout: little-endian (Intel), `physical = raw * factor + offset`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignalSpec {
    /// Name in the DBC.
    pub name: &'static str,
    /// Start bit (Intel numbering: bit `i` is bit `i % 8` of byte `i / 8`).
    pub start: u8,
    /// Length, bits.
    pub len: u8,
    /// Two's-complement signed raw value.
    pub signed: bool,
    /// Scale of one raw step.
    pub factor: f64,
    /// Physical value of raw 0.
    pub offset: f64,
    /// Smallest valid physical value.
    pub min: f64,
    /// Largest valid physical value.
    pub max: f64,
    /// Unit.
    pub unit: &'static str,
}

impl SignalSpec {
    #[allow(clippy::too_many_arguments)] // one row of the signal table
    const fn new(
        name: &'static str,
        start: u8,
        len: u8,
        signed: bool,
        factor: f64,
        min: f64,
        max: f64,
        unit: &'static str,
    ) -> SignalSpec {
        SignalSpec {
            name,
            start,
            len,
            signed,
            factor,
            offset: 0.0,
            min,
            max,
            unit,
        }
    }

    /// The bits of this signal within the 64-bit little-endian payload.
    pub fn mask(&self) -> u64 {
        (if self.len >= 64 {
            u64::MAX
        } else {
            (1u64 << self.len) - 1
        }) << self.start
    }

    /// The raw value in `payload` (sign-extended when signed).
    pub fn raw(&self, payload: u64) -> i64 {
        let v = (payload & self.mask()) >> self.start;
        if self.signed && self.len < 64 && v & (1 << (self.len - 1)) != 0 {
            v as i64 - (1i64 << self.len)
        } else {
            v as i64
        }
    }

    /// The physical value of a raw value.
    pub fn physical(&self, raw: i64) -> f64 {
        raw as f64 * self.factor + self.offset
    }

    /// Whether a raw value's physical value lies within `[min, max]` (with a tolerance of a
    /// hundredth of a step for the decimal factors).
    pub fn in_range(&self, raw: i64) -> bool {
        let v = self.physical(raw);
        let eps = self.factor.abs() * 0.01;
        v >= self.min - eps && v <= self.max + eps
    }

    /// The raw value of a physical value, saturated into `[min, max]`.
    fn raw_of(&self, value: f64) -> i64 {
        let v = value.clamp(self.min, self.max);
        ((v - self.offset) / self.factor).round() as i64
    }

    /// `payload` with this signal's bits set to `raw`.
    fn put(&self, payload: u64, raw: i64) -> u64 {
        let bits = (raw as u64) << self.start & self.mask();
        (payload & !self.mask()) | bits
    }
}

const COUNTER: SignalSpec = SignalSpec::new("Counter", 48, 4, false, 1.0, 0.0, 15.0, "");
const CHECKSUM: SignalSpec = SignalSpec::new("Checksum", 56, 8, false, 1.0, 0.0, 255.0, "");

/// One message's layout (the DBC's `BO_`), its signals ending with `Counter` and `Checksum`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MessageSpec {
    /// The 11-bit id.
    pub id: u16,
    /// Name in the DBC.
    pub name: &'static str,
    /// The node that sends it.
    pub sender: Node,
    /// Cycle time, milliseconds.
    pub cycle_ms: u32,
    /// The signals, in DBC order (payload signals, then `Counter`, `Checksum`).
    pub signals: &'static [SignalSpec],
}

impl MessageSpec {
    /// The payload bits no signal covers: they must be 0.
    pub fn reserved_mask(&self) -> u64 {
        !self.signals.iter().fold(0u64, |m, s| m | s.mask())
    }

    /// The payload signals (without counter and checksum).
    pub fn payload_signals(&self) -> &'static [SignalSpec] {
        &self.signals[..self.signals.len() - 2]
    }
}

/// Message ids.
pub mod ids {
    /// `DBW_STATE`, car → l2d: automation engaged, ready, disengagement reason.
    pub const DBW_STATE: u16 = 0x090;
    /// `STEER_CMD`, l2d → car: road-wheel angle set-point.
    pub const STEER_CMD: u16 = 0x0A0;
    /// `PEDAL_CMD`, l2d → car: throttle and brake.
    pub const PEDAL_CMD: u16 = 0x0A1;
    /// `L2D_HEARTBEAT`, l2d → car: l2d's state and stop reason.
    pub const L2D_HEARTBEAT: u16 = 0x0A2;
    /// `WHEEL_SPEED`, car → l2d: rear wheel speeds.
    pub const WHEEL_SPEED: u16 = 0x0B0;
    /// `STEER_REPORT`, car → l2d: measured road-wheel angle.
    pub const STEER_REPORT: u16 = 0x0B1;
}

/// Every message of the protocol, in id order. Indexes are [`Message::index`].
pub const MESSAGES: [MessageSpec; 6] = [
    MessageSpec {
        id: ids::DBW_STATE,
        name: "DBW_STATE",
        sender: Node::Dbw,
        cycle_ms: 10,
        signals: &[
            SignalSpec::new("Engaged", 0, 1, false, 1.0, 0.0, 1.0, ""),
            SignalSpec::new("Ready", 1, 1, false, 1.0, 0.0, 1.0, ""),
            SignalSpec::new("DisengageReason", 8, 4, false, 1.0, 0.0, 8.0, ""),
            COUNTER,
            CHECKSUM,
        ],
    },
    MessageSpec {
        id: ids::STEER_CMD,
        name: "STEER_CMD",
        sender: Node::L2d,
        cycle_ms: 10,
        signals: &[
            SignalSpec::new("SteerAngleCmd", 0, 16, true, 0.01, -40.0, 40.0, "deg"),
            COUNTER,
            CHECKSUM,
        ],
    },
    MessageSpec {
        id: ids::PEDAL_CMD,
        name: "PEDAL_CMD",
        sender: Node::L2d,
        cycle_ms: 10,
        signals: &[
            SignalSpec::new("ThrottleCmd", 0, 10, false, 0.1, 0.0, 100.0, "%"),
            SignalSpec::new("BrakeCmd", 16, 10, false, 0.1, 0.0, 100.0, "%"),
            COUNTER,
            CHECKSUM,
        ],
    },
    MessageSpec {
        id: ids::L2D_HEARTBEAT,
        name: "L2D_HEARTBEAT",
        sender: Node::L2d,
        cycle_ms: 10,
        signals: &[
            SignalSpec::new("SysState", 0, 3, false, 1.0, 0.0, 3.0, ""),
            SignalSpec::new("StopReason", 8, 4, false, 1.0, 0.0, 7.0, ""),
            COUNTER,
            CHECKSUM,
        ],
    },
    MessageSpec {
        id: ids::WHEEL_SPEED,
        name: "WHEEL_SPEED",
        sender: Node::Dbw,
        cycle_ms: 10,
        signals: &[
            SignalSpec::new("WheelSpeedRL", 0, 16, false, 0.01, 0.0, 200.0, "km/h"),
            SignalSpec::new("WheelSpeedRR", 16, 16, false, 0.01, 0.0, 200.0, "km/h"),
            COUNTER,
            CHECKSUM,
        ],
    },
    MessageSpec {
        id: ids::STEER_REPORT,
        name: "STEER_REPORT",
        sender: Node::Dbw,
        cycle_ms: 10,
        signals: &[
            SignalSpec::new("SteerAngle", 0, 16, true, 0.01, -40.0, 40.0, "deg"),
            COUNTER,
            CHECKSUM,
        ],
    },
];

/// The layout of message `id`, if it is one of the protocol's.
pub fn spec(id: u16) -> Option<(usize, &'static MessageSpec)> {
    MESSAGES.iter().enumerate().find(|(_, m)| m.id == id)
}

/// CRC-8/SAE-J1850: polynomial 0x1D, initial value 0xFF, no reflection, final XOR 0xFF
/// (check value of `b"123456789"`: 0x4B).
pub fn crc8_j1850(bytes: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for &b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x1D
            } else {
                crc << 1
            };
        }
    }
    crc ^ 0xFF
}

/// The checksum of a frame: CRC-8/SAE-J1850 over the id (low byte, high byte) and data
/// bytes 0..7.
pub fn checksum(id: u16, data: &[u8; 8]) -> u8 {
    let mut buf = [0u8; 9];
    buf[0] = id as u8;
    buf[1] = (id >> 8) as u8;
    buf[2..].copy_from_slice(&data[..7]);
    crc8_j1850(&buf)
}

/// Why the car left automation (`DBW_STATE.DisengageReason`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum CarReason {
    /// Engaged, or never engaged since power-on.
    #[default]
    None = 0,
    /// The safety driver touched the brake pedal.
    Brake = 1,
    /// The safety driver touched the throttle pedal.
    Throttle = 2,
    /// The safety driver turned the steering wheel.
    SteeringOverride = 3,
    /// The mode switch was toggled.
    ModeSwitch = 4,
    /// The emergency stop was pressed.
    EmergencyStop = 5,
    /// l2d's command frames or heartbeat stopped arriving.
    CommandTimeout = 6,
    /// l2d asked to leave automation (heartbeat `SysState` OFF).
    Requested = 7,
    /// An actuator or sensor fault.
    Fault = 8,
}

impl CarReason {
    const ALL: [CarReason; 9] = [
        CarReason::None,
        CarReason::Brake,
        CarReason::Throttle,
        CarReason::SteeringOverride,
        CarReason::ModeSwitch,
        CarReason::EmergencyStop,
        CarReason::CommandTimeout,
        CarReason::Requested,
        CarReason::Fault,
    ];

    fn from_raw(v: i64) -> Option<CarReason> {
        CarReason::ALL.get(usize::try_from(v).ok()?).copied()
    }

    /// How an episode records this reason.
    pub fn disengage_reason(self) -> DisengageReason {
        match self {
            CarReason::Brake => DisengageReason::Brake,
            CarReason::Throttle => DisengageReason::Throttle,
            CarReason::SteeringOverride => DisengageReason::SteeringOverride,
            CarReason::ModeSwitch => DisengageReason::ModeSwitch,
            CarReason::EmergencyStop => DisengageReason::EmergencyStop,
            CarReason::None
            | CarReason::CommandTimeout
            | CarReason::Requested
            | CarReason::Fault => DisengageReason::CarFault,
        }
    }

    /// The DBC's name of this value.
    pub fn dbc_name(self) -> &'static str {
        match self {
            CarReason::None => "NONE",
            CarReason::Brake => "BRAKE",
            CarReason::Throttle => "THROTTLE",
            CarReason::SteeringOverride => "STEERING_OVERRIDE",
            CarReason::ModeSwitch => "MODE_SWITCH",
            CarReason::EmergencyStop => "EMERGENCY_STOP",
            CarReason::CommandTimeout => "COMMAND_TIMEOUT",
            CarReason::Requested => "REQUESTED",
            CarReason::Fault => "FAULT",
        }
    }
}

/// What l2d is doing (`L2D_HEARTBEAT.SysState`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum SysState {
    /// No automation wanted: the car must leave it and not engage.
    #[default]
    Off = 0,
    /// Ready: the car may be engaged; l2d holds the brake.
    Ready = 1,
    /// An episode is running.
    Driving = 2,
    /// Braking to a stop after an episode ended or the watchdog fired.
    Stopping = 3,
}

impl SysState {
    const ALL: [SysState; 4] = [
        SysState::Off,
        SysState::Ready,
        SysState::Driving,
        SysState::Stopping,
    ];

    /// The DBC's name of this value.
    pub fn dbc_name(self) -> &'static str {
        ["OFF", "READY", "DRIVING", "STOPPING"][self as usize]
    }
}

/// Why l2d is stopping the car (`L2D_HEARTBEAT.StopReason`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
#[repr(u8)]
pub enum StopReason {
    /// Not stopping.
    #[default]
    None = 0,
    /// The episode ended (route complete, time or speed limit, a disengagement).
    EpisodeEnd = 1,
    /// Watchdog: no fresh action from the policy.
    PolicyStale = 2,
    /// Watchdog: no telemetry from the car.
    TelemetryStale = 3,
    /// Watchdog: the camera frame is too old.
    CameraStale = 4,
    /// The policy sent a NaN or infinite action.
    InvalidAction = 5,
    /// The wheel speeds are implausible (the two wheels disagree, a jump no car makes, or
    /// throttle without motion).
    SensorImplausible = 6,
    /// The CAN link itself failed (bus off, error passive).
    LinkFault = 7,
}

impl StopReason {
    const ALL: [StopReason; 8] = [
        StopReason::None,
        StopReason::EpisodeEnd,
        StopReason::PolicyStale,
        StopReason::TelemetryStale,
        StopReason::CameraStale,
        StopReason::InvalidAction,
        StopReason::SensorImplausible,
        StopReason::LinkFault,
    ];

    /// The DBC's name of this value.
    pub fn dbc_name(self) -> &'static str {
        [
            "NONE",
            "EPISODE_END",
            "POLICY_STALE",
            "TELEMETRY_STALE",
            "CAMERA_STALE",
            "INVALID_ACTION",
            "SENSOR_IMPLAUSIBLE",
            "LINK_FAULT",
        ][self as usize]
    }
}

/// `DBW_STATE`: the car's automation state.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DbwState {
    /// The ECU applies l2d's commands.
    pub engaged: bool,
    /// The automation can be engaged.
    pub ready: bool,
    /// Why it last disengaged (`None` while engaged).
    pub reason: CarReason,
}

/// `STEER_CMD`: the steering set-point.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SteerCmd {
    /// Road-wheel angle, degrees, positive to the left; 0.01° steps, -40..40.
    pub angle_deg: f32,
}

/// `PEDAL_CMD`: throttle and brake demands.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PedalCmd {
    /// Throttle, percent; 0.1 % steps, 0..100.
    pub throttle_pct: f32,
    /// Brake, percent; 0.1 % steps, 0..100.
    pub brake_pct: f32,
}

/// `L2D_HEARTBEAT`: l2d's state.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Heartbeat {
    /// What l2d is doing.
    pub state: SysState,
    /// Why it is stopping the car.
    pub stop_reason: StopReason,
}

/// `WHEEL_SPEED`: rear wheel speeds.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct WheelSpeed {
    /// Rear left, km/h; 0.01 km/h steps, 0..200.
    pub rear_left_kmh: f32,
    /// Rear right, km/h; 0.01 km/h steps, 0..200.
    pub rear_right_kmh: f32,
}

impl WheelSpeed {
    /// The mean of the two wheels, km/h.
    pub fn mean_kmh(&self) -> f32 {
        0.5 * (self.rear_left_kmh + self.rear_right_kmh)
    }
}

/// `STEER_REPORT`: the measured steering.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SteerReport {
    /// Road-wheel angle, degrees, positive to the left; 0.01° steps, -40..40.
    pub angle_deg: f32,
}

/// Any message of the protocol.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message {
    /// `DBW_STATE` (0x090).
    DbwState(DbwState),
    /// `STEER_CMD` (0x0A0).
    SteerCmd(SteerCmd),
    /// `PEDAL_CMD` (0x0A1).
    PedalCmd(PedalCmd),
    /// `L2D_HEARTBEAT` (0x0A2).
    Heartbeat(Heartbeat),
    /// `WHEEL_SPEED` (0x0B0).
    WheelSpeed(WheelSpeed),
    /// `STEER_REPORT` (0x0B1).
    SteerReport(SteerReport),
}

impl Message {
    /// The index of this message in [`MESSAGES`].
    pub fn index(&self) -> usize {
        match self {
            Message::DbwState(_) => 0,
            Message::SteerCmd(_) => 1,
            Message::PedalCmd(_) => 2,
            Message::Heartbeat(_) => 3,
            Message::WheelSpeed(_) => 4,
            Message::SteerReport(_) => 5,
        }
    }

    /// This message's layout.
    pub fn spec(&self) -> &'static MessageSpec {
        &MESSAGES[self.index()]
    }

    /// The payload signals' physical values, in the order of [`MessageSpec::payload_signals`].
    pub fn values(&self) -> Vec<f64> {
        let (v, n) = self.values_fixed();
        v[..n].to_vec()
    }

    /// [`Message::values`] without allocating (the encoder runs in the controller's tick):
    /// up to three values and how many there are.
    fn values_fixed(&self) -> ([f64; 3], usize) {
        match *self {
            Message::DbwState(m) => (
                [
                    f64::from(u8::from(m.engaged)),
                    f64::from(u8::from(m.ready)),
                    f64::from(m.reason as u8),
                ],
                3,
            ),
            Message::SteerCmd(m) => ([f64::from(m.angle_deg), 0.0, 0.0], 1),
            Message::PedalCmd(m) => ([f64::from(m.throttle_pct), f64::from(m.brake_pct), 0.0], 2),
            Message::Heartbeat(m) => (
                [
                    f64::from(m.state as u8),
                    f64::from(m.stop_reason as u8),
                    0.0,
                ],
                2,
            ),
            Message::WheelSpeed(m) => (
                [f64::from(m.rear_left_kmh), f64::from(m.rear_right_kmh), 0.0],
                2,
            ),
            Message::SteerReport(m) => ([f64::from(m.angle_deg), 0.0, 0.0], 1),
        }
    }

    /// The message of layout `index` from raw payload values (already range-checked), or
    /// `None` when an enumeration value is undefined or the values are inconsistent.
    fn from_raw(index: usize, raw: &[i64]) -> Option<Message> {
        let s = MESSAGES[index].payload_signals();
        let f = |i: usize| s[i].physical(raw[i]) as f32;
        Some(match index {
            0 => {
                let m = DbwState {
                    engaged: raw[0] == 1,
                    ready: raw[1] == 1,
                    reason: CarReason::from_raw(raw[2])?,
                };
                if m.engaged && m.reason != CarReason::None {
                    return None;
                }
                Message::DbwState(m)
            }
            1 => Message::SteerCmd(SteerCmd { angle_deg: f(0) }),
            2 => Message::PedalCmd(PedalCmd {
                throttle_pct: f(0),
                brake_pct: f(1),
            }),
            3 => Message::Heartbeat(Heartbeat {
                state: *SysState::ALL.get(usize::try_from(raw[0]).ok()?)?,
                stop_reason: *StopReason::ALL.get(usize::try_from(raw[1]).ok()?)?,
            }),
            4 => Message::WheelSpeed(WheelSpeed {
                rear_left_kmh: f(0),
                rear_right_kmh: f(1),
            }),
            5 => Message::SteerReport(SteerReport { angle_deg: f(0) }),
            _ => return None,
        })
    }
}

/// A message could not be encoded.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("cannot encode {message}.{signal}: {value} is not a finite number")]
pub struct EncodeError {
    /// The message's name.
    pub message: &'static str,
    /// The signal's name.
    pub signal: &'static str,
    /// The value given.
    pub value: f64,
}

/// The frame of `msg` with rolling counter `counter` (its low 4 bits). Values outside a
/// signal's range are saturated to it (a sender never puts an out-of-range value on the
/// bus); a NaN or infinite value is an error.
pub fn encode(msg: &Message, counter: u8) -> Result<CanFrame, EncodeError> {
    let spec = msg.spec();
    let mut payload = 0u64;
    let (values, n) = msg.values_fixed();
    for (s, &v) in spec.payload_signals().iter().zip(&values[..n]) {
        if !v.is_finite() {
            return Err(EncodeError {
                message: spec.name,
                signal: s.name,
                value: v,
            });
        }
        payload = s.put(payload, s.raw_of(v));
    }
    payload = COUNTER.put(payload, i64::from(counter & 0x0F));
    let mut data = payload.to_le_bytes();
    data[7] = checksum(spec.id, &data);
    Ok(CanFrame::new(spec.id, &data))
}

/// Rolling counters for the messages a node sends: each [`Sequencer::encode`] uses the
/// message's next counter value.
#[derive(Clone, Debug, Default)]
pub struct Sequencer {
    next: [u8; MESSAGES.len()],
}

impl Sequencer {
    /// Counters starting at 0.
    pub fn new() -> Sequencer {
        Sequencer::default()
    }

    /// Encode `msg` with its message's next counter value.
    pub fn encode(&mut self, msg: &Message) -> Result<CanFrame, EncodeError> {
        let i = msg.index();
        let f = encode(msg, self.next[i])?;
        self.next[i] = (self.next[i] + 1) & 0x0F;
        Ok(f)
    }
}

mod decode;
pub use decode::{DecodeError, DecodeErrorKind, DecodeStats, Decoded, Decoder, parse};

#[cfg(test)]
mod tests;
