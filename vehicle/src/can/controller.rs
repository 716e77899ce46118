//! l2d's side of the drive-by-wire link: the 100 Hz controller and its watchdog, as a state
//! machine ticked with the time from an injectable clock. Each tick it takes the frames the
//! car sent ([`Controller::receive`]: strict decoding, odometry, end and watchdog checks) and
//! sends the commands ([`Controller::command`]: the shared speed PID's throttle and brake,
//! the rate-limited steering, the heartbeat). The same code runs on its own real-time thread
//! on a car and in lock-step simulated time on the in-process bus.
//!
//! Phases between episodes: a reset first brings the car to rest ([`Phase::Stopping`]),
//! asks it to leave automation ([`Phase::Leaving`]), waits for the car to be placed (the
//! simulator only, [`Phase::AwaitPlacement`]) and for the safety driver to engage
//! ([`Phase::AwaitEngage`]); the first action starts the episode ([`Phase::Driving`]); its
//! end ([`Phase::Ended`]) keeps braking until the next reset or stop.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use super::CanConfig;
use super::protocol::{
    DbwState, Decoder, Heartbeat, Message, Node, PedalCmd, Sequencer, SteerCmd, SteerReport,
    StopReason, SysState, WheelSpeed,
};
use super::transport::Transport;

mod checks;
use crate::camera::{Frame, FrameSource};
use crate::control::{ActionLimiter, ControlConfig, SpeedController};
use crate::{Action, EpisodeEnd, Image, LinkStatus, Observation, WatchdogReason};
use checks::MOVING_KMH;

/// Below this measured speed the car counts as at rest, km/h.
const AT_REST_KMH: f32 = 0.05;
/// The window over which frame rates are averaged.
const RATE_WINDOW: Duration = Duration::from_secs(1);

/// What a reset or stop does once the car has left automation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AfterStop {
    /// Stay out of automation ([`Phase::Off`]).
    Off,
    /// Prepare the next episode ([`Phase::AwaitPlacement`] or [`Phase::AwaitEngage`]).
    Reset,
}

/// Where the controller is between and during episodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Phase {
    /// Out of automation: heartbeat OFF, brake held.
    Off,
    /// Braking to rest (heartbeat STOPPING) before leaving automation.
    Stopping {
        /// When it started.
        since: Duration,
        /// What follows.
        then: AfterStop,
    },
    /// Heartbeat OFF until the car reports automation disengaged.
    Leaving {
        /// When it started.
        since: Duration,
        /// What follows.
        then: AfterStop,
    },
    /// Out of automation, waiting for the simulated car to be placed for the next episode.
    AwaitPlacement,
    /// Heartbeat READY, waiting for the safety driver to engage the automation.
    AwaitEngage {
        /// When it started.
        since: Duration,
    },
    /// Engaged and holding the brake, waiting for the first action.
    Engaged,
    /// An episode is running.
    Driving,
    /// The episode ended; braking, heartbeat STOPPING.
    Ended(EpisodeEnd),
}

/// How a policy step starts ([`Controller::begin_step`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Begin {
    /// The action was applied (after the limiter); the step ends at episode tick `target`,
    /// or earlier if the episode ends.
    Acted {
        /// The action applied.
        applied: Action,
        /// The episode tick the step ends at.
        target: u64,
    },
    /// The episode has ended (between steps): report it.
    Ended(EpisodeEnd),
    /// No episode can run in this phase (before `wait_for_reset`).
    NotReady(Phase),
}

/// The latest valid telemetry from the car, each with the time it arrived.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CarTelemetry {
    /// `DBW_STATE`.
    pub state: Option<(DbwState, Duration)>,
    /// `WHEEL_SPEED`.
    pub wheels: Option<(WheelSpeed, Duration)>,
    /// `STEER_REPORT`.
    pub steer: Option<(SteerReport, Duration)>,
}

/// The current episode's bookkeeping.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Episode {
    start: Duration,
    /// Metres of odometry that complete the route.
    route_m: f32,
    time_limit: Duration,
    /// Controller ticks since the episode started.
    ticks: u64,
}

/// The controller's settings, from [`CanConfig`] and [`ControlConfig`].
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerSettings {
    /// Steering 1.0 is this road-wheel angle, degrees.
    pub max_steer_angle_deg: f32,
    /// Watchdog: policy timeout.
    pub policy_timeout: Duration,
    /// Watchdog: telemetry timeout.
    pub telemetry_timeout: Duration,
    /// Watchdog: camera frame age limit.
    pub camera_timeout: Duration,
    /// Brake demand when stopping, 0..1.
    pub stop_brake: f32,
    /// How long a stop brakes before leaving automation anyway.
    pub stop_timeout: Duration,
    /// After an episode's end, how long the car stays engaged and braking waiting for the
    /// agent's next reset or stop before l2d brings it to rest and out of automation.
    pub ended_timeout: Duration,
}

impl ControllerSettings {
    /// The settings of `can`.
    pub fn new(can: &CanConfig) -> ControllerSettings {
        ControllerSettings {
            max_steer_angle_deg: can.max_steer_angle_deg,
            policy_timeout: Duration::from_millis(u64::from(can.policy_timeout_ms)),
            telemetry_timeout: Duration::from_millis(u64::from(can.telemetry_timeout_ms)),
            camera_timeout: Duration::from_millis(u64::from(can.camera_timeout_ms)),
            stop_brake: can.stop_brake.clamp(0.0, 1.0),
            stop_timeout: Duration::from_secs_f32(can.stop_timeout_s.max(0.0)),
            ended_timeout: Duration::from_millis(u64::from(can.ended_timeout_ms)),
        }
    }
}

/// The 100 Hz controller: see the module documentation.
pub struct Controller {
    set: ControllerSettings,
    ctl: ControlConfig,
    limiter: ActionLimiter,
    speed: SpeedController,
    decoder: Decoder,
    seq: Sequencer,
    camera: Arc<dyn FrameSource>,
    needs_placement: bool,
    phase: Phase,
    /// The latest action after the limiter, and when it came.
    action: Option<(Action, Duration)>,
    telemetry: CarTelemetry,
    /// Whether the latest DBW_STATE arrived after the phase began (a fresh report).
    state_fresh: bool,
    odometer_m: f64,
    odo_last: Option<(Duration, f32)>,
    episode: Option<Episode>,
    pending: (f32, Duration),
    hold_steer_deg: f32,
    last_command: Option<Duration>,
    ticks: u64,
    now: Duration,
    /// How and when the current episode ended; kept until the next reset or stop, also
    /// after the hold that follows the end has passed.
    episode_end: Option<(EpisodeEnd, Duration)>,
    rx_frames: u64,
    tx_frames: u64,
    tx_errors: u64,
    rates: VecDeque<(Duration, u64, u64)>,
    link_error: Option<String>,
    link_fault: Option<super::transport::LinkFault>,
    last_warning: Option<Duration>,
    interface: String,
    /// Plausibility: a wheel-speed jump seen (the change, km/h), until the next reset.
    speed_jump: Option<f32>,
    /// Plausibility: since when the two wheels disagree.
    wheels_disagree_since: Option<Duration>,
    /// Plausibility: throttle × seconds spent while the wheels did not turn.
    throttle_without_motion: f32,
    /// The newest camera frame's time, its picture's hash, and since when that picture has
    /// not changed.
    camera_seen: Option<(Duration, u64, Duration)>,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("interface", &self.interface)
            .field("phase", &self.phase)
            .field("ticks", &self.ticks)
            .finish_non_exhaustive()
    }
}

impl Controller {
    /// A controller in [`Phase::Off`] reading frames from `camera`; `needs_placement` makes
    /// a reset wait in [`Phase::AwaitPlacement`] (the simulated car is placed by code, a real
    /// one by the safety driver).
    pub fn new(
        interface: &str,
        set: ControllerSettings,
        ctl: &ControlConfig,
        camera: Arc<dyn FrameSource>,
        needs_placement: bool,
    ) -> Controller {
        Controller {
            set,
            ctl: ctl.clone(),
            limiter: ActionLimiter::new(ctl),
            speed: SpeedController::new(ctl),
            decoder: Decoder::new(Node::L2d),
            seq: Sequencer::new(),
            camera,
            needs_placement,
            phase: Phase::Off,
            action: None,
            telemetry: CarTelemetry::default(),
            state_fresh: false,
            odometer_m: 0.0,
            odo_last: None,
            episode: None,
            pending: (f32::INFINITY, Duration::MAX),
            hold_steer_deg: 0.0,
            last_command: None,
            ticks: 0,
            now: Duration::ZERO,
            episode_end: None,
            rx_frames: 0,
            tx_frames: 0,
            tx_errors: 0,
            rates: VecDeque::new(),
            link_error: None,
            link_fault: None,
            last_warning: None,
            interface: interface.to_string(),
            speed_jump: None,
            wheels_disagree_since: None,
            throttle_without_motion: 0.0,
            camera_seen: None,
        }
    }

    /// One controller tick: [`Controller::receive`] then [`Controller::command`].
    pub fn tick(&mut self, now: Duration, bus: &mut dyn Transport) {
        self.receive(now, bus);
        self.command(now, bus);
    }

    /// Take every frame the car sent, decode it strictly, integrate the odometry, and check
    /// the episode's end conditions and the watchdog; advance the phase.
    pub fn receive(&mut self, now: Duration, bus: &mut dyn Transport) {
        self.ticks += 1;
        self.now = now;
        loop {
            match bus.try_recv_stamped() {
                Ok(Some((frame, at))) => {
                    self.rx_frames += 1;
                    // The frame's age counts from its arrival, not from this tick: frames
                    // queued during a stall are not fresh.
                    let at = at.map_or(now, |t| t.min(now));
                    match self.decoder.decode(&frame) {
                        Ok(d) => self.accept(d.msg, at),
                        Err(e) => self.warn(now, &format!("{}: {e}", self.interface)),
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    if self.link_error.is_none() {
                        tracing::error!("{e:#}");
                    }
                    self.link_error = Some(format!("{e:#}"));
                    break;
                }
            }
        }
        let fault = bus.link_fault();
        if let Some(f) = fault
            && fault != self.link_fault
        {
            tracing::error!("{}: CAN link fault: {f}", self.interface);
        }
        self.link_fault = fault;
        self.watch_camera();
        self.integrate(now);
        self.rates.push_back((now, self.rx_frames, self.tx_frames));
        while self
            .rates
            .front()
            .is_some_and(|(t, _, _)| now.saturating_sub(*t) > RATE_WINDOW)
        {
            self.rates.pop_front();
        }
        self.advance(now);
    }

    fn warn(&mut self, now: Duration, msg: &str) {
        // At most one warning a second; the counts are in the link status.
        if self
            .last_warning
            .is_none_or(|t| now.saturating_sub(t) >= Duration::from_secs(1))
        {
            self.last_warning = Some(now);
            tracing::warn!(
                "{msg} ({} refused so far: {})",
                self.decoder.stats().total(),
                self.decoder.stats()
            );
        }
    }

    fn accept(&mut self, msg: Message, now: Duration) {
        match msg {
            Message::DbwState(s) => {
                self.telemetry.state = Some((s, now));
                self.state_fresh = true;
            }
            Message::WheelSpeed(w) => {
                self.check_wheels(&w, now);
                self.telemetry.wheels = Some((w, now));
            }
            Message::SteerReport(s) => self.telemetry.steer = Some((s, now)),
            // The decoder of node L2D refuses what L2D itself sends.
            Message::SteerCmd(_) | Message::PedalCmd(_) | Message::Heartbeat(_) => {}
        }
    }

    /// Odometry: the trapezoid of the measured speed over the time since the last receive,
    /// while driving.
    fn integrate(&mut self, now: Duration) {
        let v = self.speed_kmh();
        if self.phase == Phase::Driving
            && let Some((t, v0)) = self.odo_last
        {
            let dt = now.saturating_sub(t).as_secs_f64();
            self.odometer_m += 0.5 * f64::from(v0 + v) / 3.6 * dt;
        }
        self.odo_last = Some((now, v));
    }

    fn engaged(&self) -> Option<DbwState> {
        self.telemetry.state.map(|(s, _)| s).filter(|s| s.engaged)
    }

    fn set_phase(&mut self, phase: Phase) {
        if phase != self.phase {
            tracing::debug!("{}: {:?} -> {phase:?}", self.interface, self.phase);
            if let Phase::Ended(e) = phase {
                self.episode_end = Some((e, self.now));
            }
        }
        self.phase = phase;
        self.state_fresh = false;
    }

    fn advance(&mut self, now: Duration) {
        let state = self.telemetry.state.map(|(s, _)| s);
        match self.phase {
            Phase::Off | Phase::AwaitPlacement => {}
            Phase::Stopping { since, then } => {
                // Only a fresh wheel speed says the car is at rest.
                let at_rest = self.known_at_rest(now);
                let disengaged = self.state_fresh && self.engaged().is_none();
                if at_rest || disengaged || now.saturating_sub(since) >= self.set.stop_timeout {
                    if !at_rest && !disengaged {
                        tracing::warn!(
                            "{}: the car is still moving ({:.1} km/h) after braking for {:.1} s; leaving automation anyway",
                            self.interface,
                            self.speed_kmh(),
                            self.set.stop_timeout.as_secs_f32()
                        );
                    }
                    self.set_phase(Phase::Leaving { since: now, then });
                }
            }
            Phase::Leaving { then, .. } => {
                if self.state_fresh && self.engaged().is_none() {
                    self.set_phase(match then {
                        AfterStop::Off => Phase::Off,
                        AfterStop::Reset if self.needs_placement => Phase::AwaitPlacement,
                        AfterStop::Reset => Phase::AwaitEngage { since: now },
                    });
                }
            }
            Phase::AwaitEngage { .. } => {
                if self.state_fresh && self.engaged().is_some() {
                    self.limiter.reset(self.steering());
                    self.speed.reset();
                    self.reset_plausibility();
                    self.hold_steer_deg = -self.steering() * self.set.max_steer_angle_deg;
                    self.action = None;
                    self.set_phase(Phase::Engaged);
                }
            }
            Phase::Engaged => {
                // Engaged and waiting for the first action: the car and the link are
                // watched as while driving (the policy is not, it has not started).
                if let Some(s) = state
                    && !s.engaged
                {
                    self.set_phase(Phase::Ended(EpisodeEnd::Disengaged(
                        s.reason.disengage_reason(),
                    )));
                } else if let Some(end) = self.check_link(now) {
                    tracing::warn!("{}: engaged, waiting: {}", self.interface, end.label());
                    self.set_phase(Phase::Ended(end));
                }
            }
            Phase::Driving => {
                if let Some(ep) = &mut self.episode {
                    ep.ticks += 1;
                }
                if let Some(end) = self.check_end(now) {
                    tracing::info!("{}: episode ends: {}", self.interface, end.label());
                    self.set_phase(Phase::Ended(end));
                }
            }
            Phase::Ended(end) => {
                // The agent has not reset or stopped the car in time (it optimises, or it
                // hangs): bring the car to rest and out of automation.
                if self
                    .ended_at()
                    .is_some_and(|t| now.saturating_sub(t) >= self.set.ended_timeout)
                {
                    tracing::warn!(
                        "{}: no reset or stop {:.1} s after the episode ended ({}); bringing \
                         the car to rest and out of automation",
                        self.interface,
                        self.set.ended_timeout.as_secs_f32(),
                        end.label()
                    );
                    self.set_phase(Phase::Stopping {
                        since: now,
                        then: AfterStop::Off,
                    });
                }
            }
        }
    }

    /// Send this tick's commands: steering, pedals and heartbeat.
    pub fn command(&mut self, now: Duration, bus: &mut dyn Transport) {
        let dt = self
            .last_command
            .map(|t| now.saturating_sub(t).as_secs_f32())
            .filter(|dt| *dt > 0.0)
            .unwrap_or(self.ctl.tick_s())
            .min(4.0 * self.ctl.tick_s());
        self.last_command = Some(now);
        let (steer_deg, throttle, brake, hb) = match (self.phase, self.action) {
            (Phase::Driving, Some((a, _))) => {
                let (thr, brk) = self.speed.tick(a.speed_setpoint_kmh, self.speed_kmh(), dt);
                if self.speed_kmh() >= MOVING_KMH {
                    self.throttle_without_motion = 0.0;
                } else {
                    self.throttle_without_motion += thr * dt;
                }
                self.hold_steer_deg = -a.steering * self.set.max_steer_angle_deg;
                (
                    self.hold_steer_deg,
                    thr,
                    brk,
                    Heartbeat {
                        state: SysState::Driving,
                        stop_reason: StopReason::None,
                    },
                )
            }
            (phase, _) => {
                let (state, stop_reason) = match phase {
                    Phase::Off | Phase::Leaving { .. } | Phase::AwaitPlacement => {
                        (SysState::Off, StopReason::None)
                    }
                    Phase::AwaitEngage { .. } | Phase::Engaged | Phase::Driving => {
                        (SysState::Ready, StopReason::None)
                    }
                    Phase::Stopping { .. } => (SysState::Stopping, StopReason::EpisodeEnd),
                    Phase::Ended(end) => (SysState::Stopping, stop_reason(end)),
                };
                (
                    self.hold_steer_deg,
                    0.0,
                    self.set.stop_brake,
                    Heartbeat { state, stop_reason },
                )
            }
        };
        let msgs = [
            Message::SteerCmd(SteerCmd {
                angle_deg: steer_deg,
            }),
            Message::PedalCmd(PedalCmd {
                throttle_pct: throttle * 100.0,
                brake_pct: brake * 100.0,
            }),
            Message::Heartbeat(hb),
        ];
        for m in &msgs {
            let frame = match self.seq.encode(m) {
                Ok(f) => f,
                Err(e) => {
                    // Never happens with the clamped values above; a stop is the safe answer.
                    tracing::error!("{}: {e}; stopping", self.interface);
                    self.set_phase(Phase::Ended(EpisodeEnd::InvalidAction));
                    continue;
                }
            };
            match bus.send(&frame) {
                Ok(()) => self.tx_frames += 1,
                Err(e) => {
                    self.tx_errors += 1;
                    if self.tx_errors == 1 || self.tx_errors.is_power_of_two() {
                        tracing::warn!("{e:#} ({} send errors so far)", self.tx_errors);
                    }
                }
            }
        }
    }

    /// Begin the reset for the next episode: stop, leave automation, then wait for placement
    /// or engagement. The episode will end as route complete after `route_m` metres of
    /// odometry, or at `time_limit`.
    pub fn request_reset(&mut self, now: Duration, route_m: f32, time_limit: Duration) {
        self.pending = (route_m, time_limit);
        self.episode = None;
        self.episode_end = None;
        self.set_phase(Phase::Stopping {
            since: now,
            then: AfterStop::Reset,
        });
    }

    /// Bring the car to rest and out of automation.
    pub fn request_stop(&mut self, now: Duration) {
        self.episode = None;
        self.episode_end = None;
        if !matches!(self.phase, Phase::Off) {
            self.set_phase(Phase::Stopping {
                since: now,
                then: AfterStop::Off,
            });
        }
    }

    /// The simulated car has been placed for the next episode: wait for engagement.
    pub fn placed(&mut self, now: Duration) {
        if self.phase == Phase::AwaitPlacement {
            self.set_phase(Phase::AwaitEngage { since: now });
        }
    }

    /// A fresh action from the policy: clamped and rate-limited by the shared
    /// [`ActionLimiter`]; the first one after engagement starts the episode. A NaN or
    /// infinite action ends it ([`EpisodeEnd::InvalidAction`]) and stops the car. Returns
    /// the action applied, or `None` when no episode can run (not engaged, or ended).
    pub fn act(&mut self, now: Duration, action: Action) -> Option<Action> {
        match self.phase {
            Phase::Engaged => {
                let (route_m, time_limit) = self.pending;
                self.episode = Some(Episode {
                    start: now,
                    route_m,
                    time_limit,
                    ticks: 0,
                });
                self.odometer_m = 0.0;
                self.odo_last = Some((now, self.speed_kmh()));
                self.set_phase(Phase::Driving);
            }
            Phase::Driving => {}
            _ => return None,
        }
        match self.limiter.limit(action) {
            Ok(a) => {
                self.action = Some((a, now));
                Some(a)
            }
            Err(e) => {
                tracing::warn!("{}: {e}; stopping the car", self.interface);
                self.set_phase(Phase::Ended(EpisodeEnd::InvalidAction));
                Some(Action {
                    steering: self.limiter.last_steering(),
                    speed_setpoint_kmh: 0.0,
                })
            }
        }
    }

    /// Start one policy step with `action`, deciding on the phase and acting in one call
    /// (so that an episode ending between a phase check and the action cannot turn into a
    /// refusal): the action applied and the episode tick the step ends at (the next multiple
    /// of `ticks_per_step`), or the end to report, or the phase that refuses a step.
    pub fn begin_step(&mut self, now: Duration, action: Action, ticks_per_step: u64) -> Begin {
        match self.phase {
            Phase::Engaged | Phase::Driving => match self.act(now, action) {
                Some(applied) => Begin::Acted {
                    applied,
                    target: (self.episode_ticks() / ticks_per_step.max(1) + 1)
                        * ticks_per_step.max(1),
                },
                None => Begin::NotReady(self.phase),
            },
            // Ended, or past the hold after the end: the end is still to report.
            phase => match self.end() {
                Some(end) => Begin::Ended(end),
                None => Begin::NotReady(phase),
            },
        }
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// How the episode ended, once it has (until the next reset or stop request).
    pub fn end(&self) -> Option<EpisodeEnd> {
        self.episode_end.map(|e| e.0)
    }

    /// When the episode ended (the time of the tick that ended it).
    pub fn ended_at(&self) -> Option<Duration> {
        self.episode_end.map(|e| e.1)
    }

    /// When the latest action arrived.
    pub fn action_time(&self) -> Option<Duration> {
        self.action.map(|a| a.1)
    }

    /// The steering being commanded, normalised -1 (left) .. 1 (right).
    pub fn steering_command(&self) -> f32 {
        -self.hold_steer_deg / self.set.max_steer_angle_deg
    }

    /// Ticks since the current episode started (0 outside an episode).
    pub fn episode_ticks(&self) -> u64 {
        self.episode.map_or(0, |e| e.ticks)
    }

    /// The time of the latest [`Controller::receive`].
    pub fn now(&self) -> Duration {
        self.now
    }

    /// Controller ticks since start.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Odometry of the current episode, metres.
    pub fn odometer_m(&self) -> f64 {
        self.odometer_m
    }

    /// The latest valid telemetry.
    pub fn telemetry(&self) -> &CarTelemetry {
        &self.telemetry
    }

    /// Measured speed (mean rear wheel speed), km/h; 0 before any WHEEL_SPEED frame.
    pub fn speed_kmh(&self) -> f32 {
        self.telemetry.wheels.map_or(0.0, |(w, _)| w.mean_kmh())
    }

    /// Measured steering, normalised -1 (full left) .. 1 (full right).
    pub fn steering(&self) -> f32 {
        self.telemetry.steer.map_or(0.0, |(s, _)| {
            (-s.angle_deg / self.set.max_steer_angle_deg).clamp(-1.0, 1.0)
        })
    }

    /// The newest camera frame.
    pub fn frame(&self) -> Option<Arc<Frame>> {
        self.camera.latest()
    }

    /// The camera.
    pub fn camera(&self) -> &Arc<dyn FrameSource> {
        &self.camera
    }

    /// The observation now: the newest camera frame (black before the first) and the
    /// measured speed and steering.
    pub fn observation(&self, width: usize, height: usize) -> Observation {
        Observation {
            image: self
                .frame()
                .map_or_else(|| Image::new(width, height), |f| f.image.clone()),
            speed_kmh: self.speed_kmh(),
            steering: self.steering(),
        }
    }

    /// The strict decoder (its counts by kind).
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    /// A receive error of the transport, if one happened.
    pub fn link_error(&self) -> Option<&str> {
        self.link_error.as_deref()
    }

    /// Frames received and sent per second, over the last second.
    pub fn rates(&self) -> (f32, f32) {
        match (self.rates.front(), self.rates.back()) {
            (Some(a), Some(b)) if b.0 > a.0 => {
                let dt = (b.0 - a.0).as_secs_f32();
                ((b.1 - a.1) as f32 / dt, (b.2 - a.2) as f32 / dt)
            }
            _ => (0.0, 0.0),
        }
    }

    /// The link fault the transport reports, if any.
    pub fn link_fault(&self) -> Option<super::transport::LinkFault> {
        self.link_fault
    }

    /// The link for the console.
    pub fn link_status(&self) -> LinkStatus {
        let (rx, tx) = self.rates();
        LinkStatus {
            interface: self.interface.clone(),
            rx_frames_per_s: rx,
            tx_frames_per_s: tx,
            decode_errors: self.decoder.stats().total(),
            engaged: self.engaged().is_some(),
        }
    }

    /// Frames received, sent, and send errors since start.
    pub fn frame_counts(&self) -> (u64, u64, u64) {
        (self.rx_frames, self.tx_frames, self.tx_errors)
    }
}

fn stop_reason(end: EpisodeEnd) -> StopReason {
    match end {
        EpisodeEnd::Watchdog(WatchdogReason::PolicyStale) => StopReason::PolicyStale,
        EpisodeEnd::Watchdog(WatchdogReason::TelemetryStale) => StopReason::TelemetryStale,
        EpisodeEnd::Watchdog(WatchdogReason::CameraStale) => StopReason::CameraStale,
        EpisodeEnd::Watchdog(WatchdogReason::WheelSpeedImplausible) => {
            StopReason::SensorImplausible
        }
        EpisodeEnd::Watchdog(WatchdogReason::LinkFault) => StopReason::LinkFault,
        EpisodeEnd::InvalidAction => StopReason::InvalidAction,
        _ => StopReason::EpisodeEnd,
    }
}
