//! l2d-vehicle: everything that drives. It owns the [`Vehicle`] contract that the agent
//! programs against, the built-in procedural simulator ([`sim`]), the 100 Hz controller and
//! safety limits shared by every vehicle ([`control`]), the CAN drive-by-wire car ([`can`])
//! and the camera ([`camera`]).
//!
//! This crate knows nothing of learning: it takes [`Action`]s and returns [`Step`]s.
//! Ground truth ([`GroundTruth`]) exists for metrics and the simulated safety driver only and
//! never reaches an [`Observation`].

pub mod camera;
pub mod can;
pub mod clock;
pub mod control;
pub mod sim;

use serde::{Deserialize, Serialize};

/// An RGB8 image, row-major, 3 bytes per pixel (`data.len() == width * height * 3`).
#[derive(Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Image {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Pixels, `[r, g, b]` per pixel, rows top to bottom.
    pub data: Vec<u8>,
}

impl Image {
    /// A black image of the given size.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    /// The `[r, g, b]` of pixel `(x, y)`.
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// The image enlarged `factor` times by repeating pixels (nearest neighbour), for
    /// looking at small frames.
    pub fn upscaled(&self, factor: usize) -> Image {
        let f = factor.max(1);
        let mut out = Image::new(self.width * f, self.height * f);
        for y in 0..out.height {
            for x in 0..out.width {
                let src = ((y / f) * self.width + x / f) * 3;
                let dst = (y * out.width + x) * 3;
                out.data[dst..dst + 3].copy_from_slice(&self.data[src..src + 3]);
            }
        }
        out
    }

    /// Write the image as an 8-bit RGB PNG file.
    pub fn save_png(&self, path: impl AsRef<std::path::Path>) -> anyhow::Result<()> {
        use anyhow::Context;
        let path = path.as_ref();
        anyhow::ensure!(
            self.width > 0 && self.height > 0 && self.data.len() == self.width * self.height * 3,
            "cannot write {}: the image is {}x{} with {} bytes",
            path.display(),
            self.width,
            self.height,
            self.data.len()
        );
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut enc = png::Encoder::new(
            std::io::BufWriter::new(file),
            self.width as u32,
            self.height as u32,
        );
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .with_context(|| format!("cannot write {}", path.display()))?;
        w.write_image_data(&self.data)
            .with_context(|| format!("cannot write {}", path.display()))?;
        w.finish()
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    }
}

/// What the agent sees each policy step: the camera frame and the car's own measurements.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// The forward camera frame at the model's input size.
    pub image: Image,
    /// Measured speed in km/h.
    pub speed_kmh: f32,
    /// Measured steering angle, normalised to -1 (full left) .. 1 (full right).
    pub steering: f32,
}

/// What the policy asks for: a steering angle and a speed set-point.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Action {
    /// Steering command, -1 (full left) .. 1 (full right).
    pub steering: f32,
    /// Speed set-point in km/h; the controller turns it into throttle and brake.
    pub speed_setpoint_kmh: f32,
}

impl Action {
    /// Whether both components are finite numbers.
    pub fn is_finite(&self) -> bool {
        self.steering.is_finite() && self.speed_setpoint_kmh.is_finite()
    }
}

/// Why the safety driver (or the car's drive-by-wire system) took over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisengageReason {
    /// Simulated driver: the car left its lane.
    LeftLane,
    /// Simulated driver: the car pointed too far off the road direction.
    HeadingOff,
    /// The operator pressed the takeover key in the console.
    Operator,
    /// Car: the driver touched the brake pedal.
    Brake,
    /// Car: the driver touched the throttle pedal.
    Throttle,
    /// Car: the driver turned the steering wheel.
    SteeringOverride,
    /// Car: the automation mode switch was toggled.
    ModeSwitch,
    /// Car: the emergency stop was pressed.
    EmergencyStop,
    /// Car: the drive-by-wire ECU left automation by itself (l2d's commands timed out, an
    /// actuator or sensor fault, or no reason given).
    CarFault,
}

/// What the 100 Hz watchdog found stale.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WatchdogReason {
    /// No fresh action from the policy for too long (200 ms by default).
    PolicyStale,
    /// No telemetry from the car for too long (100 ms by default).
    TelemetryStale,
    /// The camera frame is too old, or the same picture repeats while the car moves.
    CameraStale,
    /// The wheel speeds are implausible: the two wheels disagree, the speed jumps as no car
    /// can, or the throttle pushes without the wheels turning (a stuck sensor).
    WheelSpeedImplausible,
    /// The CAN link failed (bus off, error passive, no acknowledgement).
    LinkFault,
}

/// Why an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeEnd {
    /// A disengagement: the safety driver took over.
    Disengaged(DisengageReason),
    /// The car went faster than the speed limit.
    SpeedLimit,
    /// The end of the route was reached.
    RouteComplete,
    /// The episode's time limit was reached.
    TimeLimit,
    /// The policy sent a NaN or infinite action; the car was stopped.
    InvalidAction,
    /// The watchdog stopped the car.
    Watchdog(WatchdogReason),
    /// The episode was stopped by the program (done, quit, a signal).
    Stopped,
}

impl EpisodeEnd {
    /// A short stable label, as written to summaries: `disengaged:left_lane`, `speed_limit`, ...
    pub fn label(&self) -> String {
        fn snake<T: Serialize>(t: &T) -> String {
            serde_json::to_value(t)
                .ok()
                .and_then(|v| v.as_str().map(str::to_owned))
                .unwrap_or_default()
        }
        match self {
            EpisodeEnd::Disengaged(r) => format!("disengaged:{}", snake(r)),
            EpisodeEnd::Watchdog(r) => format!("watchdog:{}", snake(r)),
            EpisodeEnd::SpeedLimit => "speed_limit".into(),
            EpisodeEnd::RouteComplete => "route_complete".into(),
            EpisodeEnd::TimeLimit => "time_limit".into(),
            EpisodeEnd::InvalidAction => "invalid_action".into(),
            EpisodeEnd::Stopped => "stopped".into(),
        }
    }

    /// Whether the episode's last transition is terminal for learning: the policy's driving
    /// caused the end (a takeover, the speed limit, a NaN action). A watchdog stop or a car
    /// fault (the link, a sensor, the ECU's own timeout) is not the policy's doing, so it is
    /// stored as a truncation, as are the route's end, the time limit and a stop.
    pub fn is_terminal(&self) -> bool {
        match self {
            EpisodeEnd::Disengaged(r) => *r != DisengageReason::CarFault,
            EpisodeEnd::SpeedLimit | EpisodeEnd::InvalidAction => true,
            EpisodeEnd::Watchdog(_)
            | EpisodeEnd::RouteComplete
            | EpisodeEnd::TimeLimit
            | EpisodeEnd::Stopped => false,
        }
    }

    /// Whether this end counts as a disengagement in the paper's Table I: the driver had to
    /// take over (a takeover, a speed-limit infraction, a watchdog or invalid-action stop).
    pub fn is_disengagement(&self) -> bool {
        !matches!(
            self,
            EpisodeEnd::RouteComplete | EpisodeEnd::TimeLimit | EpisodeEnd::Stopped
        )
    }
}

/// Simulator-only truth about the car's pose relative to the lane, for metrics.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Signed distance of the car's centre from the lane centre, metres (positive: right).
    pub lateral_offset_m: f32,
    /// Heading relative to the road direction, radians (positive: pointing right).
    pub heading_error_rad: f32,
    /// Progress along the lane centre from the route start, metres.
    pub progress_m: f32,
}

/// The result of one 100 ms policy step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub obs: Observation,
    /// Metres progressed along the lane centre during the step (the reward).
    pub reward_m: f32,
    /// Set when the episode ended during this step.
    pub end: Option<EpisodeEnd>,
    /// The action after the vehicle layer's clamps and rate limits.
    pub applied: Action,
    /// Simulator only: the pose relative to the lane.
    pub truth: Option<GroundTruth>,
}

/// Which episode the vehicle is reset for.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum EpisodeKind {
    /// A training episode; the simulator drives a new road chosen by this index.
    Train {
        /// The training episode's number (0-based), which selects the road.
        episode: u64,
    },
    /// A test episode on the fixed test route, starting `start_m` metres along it
    /// (0 at the start; after a disengagement the next test episode continues from there).
    Test {
        /// Where along the route the car is placed, metres.
        start_m: f32,
    },
}

/// The state of a CAN link, for the console.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct LinkStatus {
    /// The CAN interface name (`can0`, `sim`).
    pub interface: String,
    /// Frames received per second, recent average.
    pub rx_frames_per_s: f32,
    /// Frames sent per second, recent average.
    pub tx_frames_per_s: f32,
    /// Frames refused by the decoder (length, checksum, counter, range) since start.
    pub decode_errors: u64,
    /// Whether the car reports its drive-by-wire automation engaged.
    pub engaged: bool,
}

/// What the console shows about the vehicle.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct VehicleStatus {
    /// A one-line description: `sim` or `can can0`.
    pub description: String,
    /// The CAN link, for a CAN car.
    pub link: Option<LinkStatus>,
}

/// A car the agent can drive: the simulator or a drive-by-wire car.
///
/// Every implementation clamps and rate-limits actions whatever the caller sends, and stops
/// the car on a NaN or infinite action ([`EpisodeEnd::InvalidAction`]).
pub trait Vehicle: Send {
    /// Wait until the car is ready for a new episode (the simulator: at once; a car: until
    /// the safety driver has reset it and re-engaged the automation) and return the first
    /// observation.
    fn wait_for_reset(&mut self, kind: EpisodeKind) -> anyhow::Result<Observation>;
    /// Apply one action for one 100 ms policy step.
    fn step(&mut self, action: Action) -> anyhow::Result<Step>;
    /// Bring the car to rest (and out of automation on a real car).
    fn stop(&mut self) -> anyhow::Result<()>;
    /// What the console shows about this vehicle.
    fn status(&self) -> VehicleStatus;
}
