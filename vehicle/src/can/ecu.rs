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
    takeover: Option<CarReason>,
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
            takeover: None,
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
    }

    /// Fault injection: the safety driver takes this long to re-engage after a reset.
    pub fn set_engage_delay(&mut self, delay: Duration) {
        self.engage_delay = delay;
    }

    /// Fault injection: the camera stops (or resumes) delivering frames.
    pub fn freeze_camera(&mut self, frozen: bool) {
        self.camera_frozen = frozen;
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
        // The safety driver brings the car to rest at once (as in the direct simulator).
        if let Some(w) = &mut self.world {
            w.halt();
        }
    }

    /// One 100 Hz tick of `dt` (the clock already shows its end): read l2d's frames, drive
    /// the world, send the telemetry, publish a camera frame when one is due.
    pub fn tick(&mut self, dt: Duration, bus: &mut dyn Transport) {
        let now = self.clock.now();
        while let Ok(Some(frame)) = bus.try_recv() {
            match self.decoder.decode(&frame) {
                Ok(d) => match d.msg {
                    Message::SteerCmd(m) => self.steer = Some((m, now)),
                    Message::PedalCmd(m) => self.pedal = Some((m, now)),
                    Message::Heartbeat(m) => self.heartbeat = Some((m, now)),
                    _ => {}
                },
                Err(e) => tracing::debug!("sim ECU: {e}"),
            }
        }
        let hb_state = self
            .heartbeat
            .filter(|_| self.fresh(&self.heartbeat, now))
            .map(|(h, _)| h.state);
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
            }
        }
        let ready = self.world.is_some() && hb_state.is_some_and(|s| s != SysState::Off);
        if self.engaged {
            let (steer, pedal) = (self.steer.unwrap().0, self.pedal.unwrap().0);
            let (throttle, brake) = if pedal.brake_pct > 0.0 {
                (0.0, pedal.brake_pct / 100.0)
            } else {
                (pedal.throttle_pct / 100.0, 0.0)
            };
            let world = self.world.as_mut().expect("engaged with a world");
            world.tick(
                Actuators {
                    steering_target: -steer.angle_deg / self.max_steer_deg,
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
            // The safety driver engages at the end of this tick.
            self.engaged = true;
            self.reason = CarReason::None;
            self.engage_at = None;
            self.engaged_ticks = 0;
        }
        self.send_telemetry(ready, bus);
        let period_ticks = (self.camera_period.as_secs_f64() / dt.as_secs_f64().max(1e-9))
            .round()
            .max(1.0) as u64;
        if self.engaged && !self.camera_frozen && self.engaged_ticks.is_multiple_of(period_ticks) {
            let world = self.world.as_ref().expect("engaged with a world");
            world.render(&mut self.frame);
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
                rear_left_kmh: speed,
                rear_right_kmh: speed,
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
