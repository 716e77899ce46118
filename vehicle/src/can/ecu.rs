//! The simulated drive-by-wire ECU of `--can-interface sim`: a node on the in-process bus
//! that decodes l2d's command frames strictly, drives the simulator's [`World`] one 100 Hz
//! tick at a time with the actuators they ask for, and sends the telemetry back, quantised
//! as `dbw.dbc` says. The simulated safety driver's takeover becomes "automation
//! disengaged, steering override"; l2d's heartbeat OFF or silence disengages it too. After
//! the car is placed for the next episode ([`SimEcu::reset`]) the driver re-engages. Its
//! camera ([`SimEcu::camera`]) publishes the World's rendered frames, timestamped.

use std::sync::Arc;
use std::time::Duration;

use super::protocol::{
    CarReason, DbwState, Decoder, Heartbeat, Message, Node, PedalCmd, Sequencer, SteerCmd,
    SteerReport, SysState, WheelSpeed,
};
use super::transport::Transport;
use crate::camera::{CameraConfig, FrameSlot};
use crate::clock::SharedClock;
use crate::sim::{Actuators, Routes, SimConfig, World};
use crate::{EpisodeKind, Image};

/// The ECU disengages when a command message is missing this long.
pub const COMMAND_TIMEOUT: Duration = Duration::from_millis(100);

/// The ECU's own limits (`dbw.dbc`'s comments on `STEER_CMD`, `PEDAL_CMD` and `DBW_STATE`),
/// enforced whatever l2d commands: the last line of defence against a host that misbehaves.
pub mod limits {
    /// The steering set-point applied is at most this far from the measured road-wheel
    /// angle, per 10 ms frame, at or below [`STEER_SLOW_KMH`], degrees (a 100 °/s rate
    /// limit)...
    pub const STEER_STEP_SLOW_DEG: f32 = 1.0;
    /// ... and at most this far above it, degrees.
    pub const STEER_STEP_FAST_DEG: f32 = 0.5;
    /// The speed that separates the two steering limits, km/h.
    pub const STEER_SLOW_KMH: f32 = 10.0;
    /// The throttle cap: 100 % up to this speed, km/h...
    pub const THROTTLE_FULL_KMH: f32 = 10.0;
    /// ... falling linearly to 0 % at this speed, km/h.
    pub const THROTTLE_ZERO_KMH: f32 = 15.0;
    /// Above this measured speed the ECU disengages (FAULT), km/h.
    pub const SPEED_CAP_KMH: f32 = 16.0;
    /// The car counts as at rest (to engage) at or below this speed, km/h.
    pub const AT_REST_KMH: f32 = 0.05;

    /// The largest steering change per frame at `speed_kmh`, degrees.
    pub fn steer_step_deg(speed_kmh: f32) -> f32 {
        if speed_kmh <= STEER_SLOW_KMH {
            STEER_STEP_SLOW_DEG
        } else {
            STEER_STEP_FAST_DEG
        }
    }

    /// The throttle cap at `speed_kmh`, 0..1.
    pub fn throttle_cap(speed_kmh: f32) -> f32 {
        ((THROTTLE_ZERO_KMH - speed_kmh) / (THROTTLE_ZERO_KMH - THROTTLE_FULL_KMH)).clamp(0.0, 1.0)
    }
}

/// What the ECU applies this tick, after its own limits.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Applied {
    /// The steering set-point, degrees, positive left.
    pub steer_deg: f32,
    /// Throttle, 0..1.
    pub throttle: f32,
    /// Brake, 0..1.
    pub brake: f32,
}

/// Faults of the car's side, for fault injection (the soak, tests).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EcuFaults {
    /// The rear-left wheel sensor reports this speed whatever the car does, km/h.
    pub stuck_left_kmh: Option<f32>,
    /// The rear-right wheel sensor reports this speed, km/h.
    pub stuck_right_kmh: Option<f32>,
}

/// The simulated drive-by-wire ECU.
pub struct SimEcu {
    routes: Routes,
    cam: CameraConfig,
    world: Option<World>,
    max_steer_deg: f32,
    decoder: Decoder,
    seq: Sequencer,
    clock: SharedClock,
    camera: Arc<FrameSlot>,
    frame: Image,
    engaged: bool,
    reason: CarReason,
    /// Set by a reset: the driver engages once l2d is ready and this much time has passed.
    engage_at: Option<Duration>,
    engage_delay: Duration,
    steer: Option<(SteerCmd, Duration)>,
    pedal: Option<(PedalCmd, Duration)>,
    heartbeat: Option<(Heartbeat, Duration)>,
    engaged_ticks: u64,
    camera_period: Duration,
    camera_frozen: bool,
    /// The camera keeps publishing, but always this same picture.
    camera_repeats: bool,
    takeover: Option<CarReason>,
    /// The mode switch is armed (the driver has not just switched the automation off).
    armed: bool,
    applied: Applied,
    faults: EcuFaults,
}

impl std::fmt::Debug for SimEcu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimEcu")
            .field("engaged", &self.engaged)
            .field("reason", &self.reason)
            .finish_non_exhaustive()
    }
}

impl SimEcu {
    /// An ECU with no car placed yet, for a run with seed `run_seed`; its camera renders a
    /// frame every `camera_period` of engaged time (and one at each engagement).
    pub fn new(
        sim: &SimConfig,
        cam: &CameraConfig,
        run_seed: u64,
        clock: SharedClock,
        camera_period: Duration,
    ) -> SimEcu {
        SimEcu {
            routes: Routes::new(sim, run_seed),
            cam: cam.clone(),
            world: None,
            max_steer_deg: sim.dynamics.max_steer_rad().to_degrees(),
            decoder: Decoder::new(Node::Dbw),
            seq: Sequencer::new(),
            clock,
            camera: Arc::new(FrameSlot::new("simulated camera")),
            frame: Image::new(cam.width, cam.height),
            engaged: false,
            reason: CarReason::None,
            engage_at: None,
            engage_delay: Duration::ZERO,
            steer: None,
            pedal: None,
            heartbeat: None,
            engaged_ticks: 0,
            camera_period,
            camera_frozen: false,
            camera_repeats: false,
            takeover: None,
            armed: true,
            applied: Applied::default(),
            faults: EcuFaults::default(),
        }
    }

    /// The road-wheel angle of the simulated car at full lock, degrees.
    pub fn max_steer_angle_deg(&self) -> f32 {
        self.max_steer_deg
    }

    /// The simulated camera.
    pub fn camera(&self) -> Arc<FrameSlot> {
        self.camera.clone()
    }

    /// The safety driver places the car for an episode (a new world) and will engage once
    /// l2d's heartbeat is ready.
    pub fn reset(&mut self, kind: EpisodeKind) {
        self.world = Some(self.routes.world(kind, &self.cam));
        self.engage_at = Some(self.clock.now() + self.engage_delay);
        self.takeover = None;
        self.armed = true;
    }

    /// Fault injection: the safety driver takes this long to re-engage after a reset.
    pub fn set_engage_delay(&mut self, delay: Duration) {
        self.engage_delay = delay;
    }

    /// Fault injection: the camera stops (or resumes) delivering frames.
    pub fn freeze_camera(&mut self, frozen: bool) {
        self.camera_frozen = frozen;
    }

    /// Fault injection: the camera keeps publishing frames on time, all of them the same
    /// picture (a frozen image pipeline).
    pub fn repeat_camera(&mut self, repeat: bool) {
        self.camera_repeats = repeat;
    }

    /// Fault injection: the car's own faults (stuck wheel sensors).
    pub fn set_faults(&mut self, faults: EcuFaults) {
        self.faults = faults;
    }

    /// What the ECU applied in the latest tick, after its own limits.
    pub fn applied(&self) -> Applied {
        self.applied
    }

    /// Fault injection: the safety driver takes over at the next tick for `reason` (a pedal,
    /// the mode switch, the emergency stop).
    pub fn take_over(&mut self, reason: CarReason) {
        self.takeover = Some(reason);
    }

    /// The world, once a car is placed.
    pub fn world(&self) -> Option<&World> {
        self.world.as_ref()
    }

    /// The world, mutably (tests, tools).
    pub fn world_mut(&mut self) -> Option<&mut World> {
        self.world.as_mut()
    }

    /// Whether the automation is engaged.
    pub fn engaged(&self) -> bool {
        self.engaged
    }

    /// Why the automation last disengaged.
    pub fn reason(&self) -> CarReason {
        self.reason
    }

    /// The ECU's strict decoder of l2d's frames (its counts by kind).
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    fn fresh<T>(&self, m: &Option<(T, Duration)>, now: Duration) -> bool {
        m.as_ref()
            .is_some_and(|(_, t)| now.saturating_sub(*t) < COMMAND_TIMEOUT)
    }

    fn disengage(&mut self, reason: CarReason) {
        if self.engaged {
            tracing::debug!("sim ECU: disengaged ({})", reason.dbc_name());
        }
        self.engaged = false;
        self.reason = reason;
        // A takeover disarms the mode switch until the driver resets the car.
        if reason != CarReason::Requested {
            self.armed = false;
        }
        // The safety driver brings the car to rest at once (as in the direct simulator).
        if let Some(w) = &mut self.world {
            w.halt();
        }
    }

    /// One 100 Hz tick of `dt` (the clock already shows its end): read l2d's frames, drive
    /// the world, send the telemetry, publish a camera frame when one is due.
    pub fn tick(&mut self, dt: Duration, bus: &mut dyn Transport) {
        let now = self.clock.now();
        while let Ok(Some((frame, at))) = bus.try_recv_stamped() {
            // A command's age counts from its arrival on the bus.
            let at = at.map_or(now, |t| t.min(now));
            match self.decoder.decode(&frame) {
                Ok(d) => match d.msg {
                    Message::SteerCmd(m) => self.steer = Some((m, at)),
                    Message::PedalCmd(m) => self.pedal = Some((m, at)),
                    Message::Heartbeat(m) => self.heartbeat = Some((m, at)),
                    _ => {}
                },
                Err(e) => tracing::debug!("sim ECU: {e}"),
            }
        }
        let hb_state = self
            .heartbeat
            .filter(|_| self.fresh(&self.heartbeat, now))
            .map(|(h, _)| h.state);
        let speed = self.world.as_ref().map_or(0.0, |w| w.speed_kmh());
        if self.engaged {
            if let Some(r) = self.takeover.take() {
                self.disengage(r);
            } else if hb_state == Some(SysState::Off) {
                self.disengage(CarReason::Requested);
            } else if !(self.fresh(&self.steer, now)
                && self.fresh(&self.pedal, now)
                && hb_state.is_some())
            {
                self.disengage(CarReason::CommandTimeout);
            } else if speed > limits::SPEED_CAP_KMH {
                self.disengage(CarReason::Fault);
            }
        } else if let Some(r) = self.takeover.take() {
            // The driver's hand on the switch while not engaged: it disarms it.
            self.reason = r;
            self.armed = false;
        }
        // Ready to engage: placed, the mode switch armed, l2d's heartbeat fresh and READY,
        // and the car at rest.
        let ready = self.world.is_some()
            && self.armed
            && hb_state == Some(SysState::Ready)
            && speed <= limits::AT_REST_KMH;
        if self.engaged {
            let (steer, pedal) = (self.steer.unwrap().0, self.pedal.unwrap().0);
            let (throttle, brake) = if pedal.brake_pct > 0.0 {
                (0.0, pedal.brake_pct / 100.0)
            } else {
                (
                    (pedal.throttle_pct / 100.0).min(limits::throttle_cap(speed)),
                    0.0,
                )
            };
            // The wheels move at most one step per frame from where they are.
            let step = limits::steer_step_deg(speed);
            let measured = self
                .world
                .as_ref()
                .map_or(0.0, |w| -w.steering() * self.max_steer_deg);
            let steer_deg = measured + (steer.angle_deg - measured).clamp(-step, step);
            self.applied = Applied {
                steer_deg,
                throttle,
                brake,
            };
            let world = self.world.as_mut().expect("engaged with a world");
            world.tick(
                Actuators {
                    steering_target: -steer_deg / self.max_steer_deg,
                    throttle,
                    brake,
                },
                dt.as_secs_f32(),
            );
            if world.safety_driver().is_some() {
                self.disengage(CarReason::SteeringOverride);
            } else {
                self.engaged_ticks += 1;
            }
        } else if ready && self.engage_at.is_some_and(|t| now >= t) {
            // The safety driver engages at the end of this tick; the steering set-point
            // starts from where the wheels are.
            self.engaged = true;
            self.reason = CarReason::None;
            self.engage_at = None;
            self.engaged_ticks = 0;
            let measured = self
                .world
                .as_ref()
                .map_or(0.0, |w| -w.steering() * self.max_steer_deg);
            self.applied = Applied {
                steer_deg: measured,
                throttle: 0.0,
                brake: 0.0,
            };
        }
        self.send_telemetry(ready, bus);
        let period_ticks = (self.camera_period.as_secs_f64() / dt.as_secs_f64().max(1e-9))
            .round()
            .max(1.0) as u64;
        if self.engaged && !self.camera_frozen && self.engaged_ticks.is_multiple_of(period_ticks) {
            if !self.camera_repeats {
                let world = self.world.as_ref().expect("engaged with a world");
                world.render(&mut self.frame);
            }
            self.camera.publish(self.frame.clone(), now);
        }
    }

    fn send_telemetry(&mut self, ready: bool, bus: &mut dyn Transport) {
        let (speed, steer_deg) = self.world.as_ref().map_or((0.0, 0.0), |w| {
            (w.speed_kmh(), -w.steering() * self.max_steer_deg)
        });
        let msgs = [
            Message::DbwState(DbwState {
                engaged: self.engaged,
                ready,
                reason: self.reason,
            }),
            Message::WheelSpeed(WheelSpeed {
                rear_left_kmh: self.faults.stuck_left_kmh.unwrap_or(speed),
                rear_right_kmh: self.faults.stuck_right_kmh.unwrap_or(speed),
            }),
            Message::SteerReport(SteerReport {
                angle_deg: steer_deg,
            }),
        ];
        for m in &msgs {
            if let Ok(f) = self.seq.encode(m) {
                bus.send(&f).ok();
            }
        }
    }
}
