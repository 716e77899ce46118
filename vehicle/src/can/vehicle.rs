//! [`CanVehicle`]: the drive-by-wire car as a [`Vehicle`]. The [`Controller`] runs either on
//! its own 100 Hz real-time thread over a real transport (a car on `can0`), or in lock-step
//! simulated time with the simulated ECU on the in-process bus ([`SimRig`], `sim`): the same
//! controller, watchdog and frames, deterministic and as fast as the CPU allows.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Result, bail};

use super::controller::{Begin, Controller, ControllerSettings, Phase};
use super::ecu::SimEcu;
use super::realtime::{Priority, RealTime, Request, TickStats, View};
use super::transport::{BusEnd, Logged, SimBus, SocketCan, Transport};
use super::{CanConfig, SIM_INTERFACE};
use crate::camera::{self, CameraConfig, FrameSource};
use crate::clock::{Clock, RealClock, SimClock};
use crate::control::ControlConfig;
use crate::sim::SimConfig;
use crate::{
    Action, EpisodeEnd, EpisodeKind, GroundTruth, LinkStatus, Observation, Step, Vehicle,
    VehicleStatus,
};

/// How long leaving automation may take, beyond the stop's braking.
const LEAVE_WAIT: Duration = Duration::from_secs(2);

/// The controller tick of a config's rate.
fn tick_of(ctl: &ControlConfig) -> Duration {
    Duration::from_nanos((1e9 / f64::from(ctl.rate_hz.max(1.0))).round() as u64)
}

/// The lock-step rig of `--can-interface sim`: l2d's controller and the simulated ECU on an
/// in-process bus, sharing a simulated clock. Each [`SimRig::tick`] is one 100 Hz tick:
/// the controller commands, the clock advances, the ECU drives the world and reports, the
/// controller receives.
pub struct SimRig {
    clock: Arc<SimClock>,
    ctl: Controller,
    bus: Logged<BusEnd>,
    l2d_bus: BusEnd,
    car_end: BusEnd,
    ecu: SimEcu,
    dt: Duration,
}

impl std::fmt::Debug for SimRig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimRig")
            .field("now", &self.clock.now())
            .field("ctl", &self.ctl)
            .field("ecu", &self.ecu)
            .finish()
    }
}

impl SimRig {
    /// A rig for a run with seed `run_seed`; `can.log` names the candump log, if any.
    pub fn new(
        can: &CanConfig,
        ctl: &ControlConfig,
        cam: &CameraConfig,
        sim: &SimConfig,
        run_seed: u64,
    ) -> Result<SimRig> {
        let clock = Arc::new(SimClock::starting_now());
        let (l2d_end, car_end) = SimBus::pair_with_clock(
            SIM_INTERFACE,
            Some(clock.clone() as crate::clock::SharedClock),
        );
        let ecu = SimEcu::new(
            sim,
            cam,
            run_seed,
            clock.clone(),
            Duration::from_secs_f32(ctl.policy_step_s),
        );
        let mut set = ControllerSettings::new(can);
        set.max_steer_angle_deg = ecu.max_steer_angle_deg();
        let camera: Arc<dyn FrameSource> = ecu.camera();
        let controller = Controller::new(SIM_INTERFACE, set, ctl, camera, true);
        let l2d_bus = l2d_end.clone();
        let bus = Logged::new(l2d_end, can.log.as_deref().map(Path::new), clock.clone())?;
        Ok(SimRig {
            clock,
            ctl: controller,
            bus,
            l2d_bus,
            car_end,
            ecu,
            dt: tick_of(ctl),
        })
    }

    /// One controller tick of simulated time.
    pub fn tick(&mut self) {
        self.ctl.command(self.clock.now(), &mut self.bus);
        self.clock.advance(self.dt);
        self.ecu.tick(self.dt, &mut self.car_end);
        self.ctl.receive(self.clock.now(), &mut self.bus);
    }

    /// The simulated time.
    pub fn now(&self) -> Duration {
        self.clock.now()
    }

    /// The controller tick.
    pub fn dt(&self) -> Duration {
        self.dt
    }

    /// l2d's controller.
    pub fn controller(&self) -> &Controller {
        &self.ctl
    }

    /// l2d's controller, mutably (to post actions tick by tick in tests).
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.ctl
    }

    /// The simulated ECU.
    pub fn ecu(&self) -> &SimEcu {
        &self.ecu
    }

    /// The simulated ECU, mutably (fault injection).
    pub fn ecu_mut(&mut self) -> &mut SimEcu {
        &mut self.ecu
    }

    /// The car's end of the bus: frames sent through it reach l2d; muting it silences the
    /// car's telemetry.
    pub fn car_bus(&self) -> BusEnd {
        self.car_end.clone()
    }

    /// l2d's end of the bus: muting it (or setting its [`super::LinkFaults`]) cuts or
    /// damages l2d's commands and heartbeat on their way to the car.
    pub fn l2d_bus(&self) -> BusEnd {
        self.l2d_bus.clone()
    }

    /// A stalled controller: `d` of simulated time in which the ECU ticks and the car
    /// sends, and l2d's controller neither receives nor commands; its queue fills.
    pub fn stall(&mut self, d: Duration) {
        let end = self.now() + d;
        while self.now() < end {
            self.clock.advance(self.dt);
            self.ecu.tick(self.dt, &mut self.car_end);
        }
    }

    /// Run `d` of simulated time without a new action (a stalled policy, a pause).
    pub fn run_for(&mut self, d: Duration) {
        let end = self.now() + d;
        while self.now() < end {
            self.tick();
        }
    }

    /// Post `action` to the controller now (as the policy does each step).
    pub fn act(&mut self, action: Action) -> Option<Action> {
        let now = self.clock.now();
        self.ctl.act(now, action)
    }

    fn flush(&mut self) {
        self.bus.flush();
    }
}

/// Where the controller runs.
enum Link {
    Sim(Box<SimRig>),
    Real(RealTime),
}

impl Link {
    /// What the controller shows now.
    fn view(&self) -> Result<View> {
        match self {
            Link::Sim(r) => Ok(View::of(&r.ctl)),
            Link::Real(rt) => rt.view(),
        }
    }

    /// Hand the controller a request; the view after it was handled (with the reply of a
    /// step).
    fn request(&mut self, req: Request) -> Result<View> {
        match self {
            Link::Sim(r) => {
                let now = r.now();
                let mut reply = None;
                match req {
                    Request::Reset {
                        route_m,
                        time_limit,
                    } => r.ctl.request_reset(now, route_m, time_limit),
                    Request::Stop => r.ctl.request_stop(now),
                    Request::Step {
                        action,
                        ticks_per_step,
                    } => reply = Some(r.ctl.begin_step(now, action, ticks_per_step)),
                }
                let mut v = View::of(&r.ctl);
                v.reply = reply;
                Ok(v)
            }
            Link::Real(rt) => rt.submit(req),
        }
    }

    /// Run the controller until `done` holds (true) or `timeout` of its time passes (false).
    fn run_until(
        &mut self,
        timeout: Duration,
        mut done: impl FnMut(&View) -> bool,
    ) -> Result<bool> {
        match self {
            Link::Sim(r) => {
                let start = r.now();
                loop {
                    if done(&View::of(&r.ctl)) {
                        return Ok(true);
                    }
                    if r.now().saturating_sub(start) >= timeout {
                        return Ok(false);
                    }
                    r.tick();
                }
            }
            Link::Real(rt) => rt.run_until(timeout, done),
        }
    }

    fn report(&self) -> String {
        self.view().map(|v| v.car_report()).unwrap_or_default()
    }
}

/// The drive-by-wire car: see the module documentation.
pub struct CanVehicle {
    link: Link,
    camera: Arc<dyn FrameSource>,
    can: CanConfig,
    sim: Option<SimConfig>,
    width: usize,
    height: usize,
    ticks_per_step: u64,
    policy_step: Duration,
    description: String,
    /// Odometry when the last step returned.
    last_odo: f64,
    /// Whether the current episode's end was returned by a step.
    end_reported: bool,
}

impl std::fmt::Debug for CanVehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CanVehicle")
            .field("description", &self.description)
            .finish_non_exhaustive()
    }
}

impl CanVehicle {
    /// The car of `can.interface`: `sim` builds the lock-step rig on the simulator (`sim`,
    /// `run_seed`); any other name opens that SocketCAN interface and V4L2 camera
    /// `cam.device`, and waits for the car's first DBW_STATE frame. Fails fast, naming the
    /// interface or camera, when either is missing.
    pub fn new(
        can: &CanConfig,
        ctl: &ControlConfig,
        cam: &CameraConfig,
        sim: &SimConfig,
        run_seed: u64,
    ) -> Result<CanVehicle> {
        if can.interface == SIM_INTERFACE {
            Self::simulated(can, ctl, cam, sim, run_seed)
        } else {
            Self::open(can, ctl, cam)
        }
    }

    /// The lock-step simulated car (`--can-interface sim`).
    pub fn simulated(
        can: &CanConfig,
        ctl: &ControlConfig,
        cam: &CameraConfig,
        sim: &SimConfig,
        run_seed: u64,
    ) -> Result<CanVehicle> {
        if let Some(n) = cam.device {
            bail!(
                "camera {n}: `--camera` is for a real car; `--can-interface sim` renders the \
                 simulated camera (drop `--camera {n}`, or give a real CAN interface)"
            );
        }
        let rig = SimRig::new(can, ctl, cam, sim, run_seed)?;
        let camera: Arc<dyn FrameSource> = rig.ecu.camera();
        Ok(CanVehicle {
            link: Link::Sim(Box::new(rig)),
            camera,
            can: can.clone(),
            sim: Some(sim.clone()),
            width: cam.width,
            height: cam.height,
            ticks_per_step: ctl.ticks_per_step() as u64,
            policy_step: Duration::from_secs_f32(ctl.policy_step_s),
            description: "can sim (simulated ECU, lock-step)".into(),
            last_odo: 0.0,
            end_reported: false,
        })
    }

    /// A real car on SocketCAN interface `can.interface` with V4L2 camera `cam.device`. The
    /// camera given is opened first, then the interface; without a camera the interface is
    /// still checked first, so each error names what is missing.
    pub fn open(can: &CanConfig, ctl: &ControlConfig, cam: &CameraConfig) -> Result<CanVehicle> {
        let clock = Arc::new(RealClock::new());
        let camera = cam
            .device
            .map(|_| camera::open(cam, clock.clone()))
            .transpose()?;
        let transport = SocketCan::open(&can.interface)?.with_clock(clock.clone());
        let camera = match camera {
            Some(c) => c,
            None => camera::open(cam, clock.clone())?,
        };
        Self::with_transport(can, ctl, cam, Box::new(transport), camera, clock)
    }

    /// A car on any transport and camera, its controller on a real-time thread: waits up to
    /// `can.connect_timeout_s` for the first valid DBW_STATE frame.
    pub fn with_transport(
        can: &CanConfig,
        ctl: &ControlConfig,
        cam: &CameraConfig,
        transport: Box<dyn Transport>,
        camera: Arc<dyn FrameSource>,
        clock: Arc<RealClock>,
    ) -> Result<CanVehicle> {
        let iface = transport.interface().to_string();
        let bus =
            Logged::new_realtime(transport, can.log.as_deref().map(Path::new), clock.clone())?;
        let controller = Controller::new(
            &iface,
            ControllerSettings::new(can),
            ctl,
            camera.clone(),
            false,
        );
        let rt = RealTime::spawn(controller, bus, clock, tick_of(ctl), can.realtime_priority)?;
        let mut v = CanVehicle {
            link: Link::Real(rt),
            camera,
            can: can.clone(),
            sim: None,
            width: cam.width,
            height: cam.height,
            ticks_per_step: ctl.ticks_per_step() as u64,
            policy_step: Duration::from_secs_f32(ctl.policy_step_s),
            description: format!("can {iface}"),
            last_odo: 0.0,
            end_reported: false,
        };
        let wait = Duration::from_secs_f32(can.connect_timeout_s.max(0.0));
        if !v.link.run_until(wait, |c| c.telemetry.state.is_some())? {
            let report = v.link.report();
            bail!(
                "CAN interface {iface}: no valid DBW_STATE (0x090) frame from the drive-by-wire \
                 ECU within {:.1} s ({report}); check that the ECU is powered and on this bus, \
                 the bitrate (`ip -details link show {iface}`: 500000) and what arrives \
                 (`candump {iface}`)",
                wait.as_secs_f32()
            );
        }
        tracing::info!("{}: the drive-by-wire ECU answers", v.description);
        Ok(v)
    }

    /// The lock-step rig of a `sim` car (fault injection, inspection); `None` on a real car.
    pub fn rig(&mut self) -> Option<&mut SimRig> {
        match &mut self.link {
            Link::Sim(r) => Some(r),
            Link::Real(_) => None,
        }
    }

    /// The real-time controller thread's timing (periods, lateness, deadline misses) and the
    /// scheduling it got; `None` for the lock-step `sim` car.
    pub fn tick_stats(&self) -> Option<(&TickStats, Option<Priority>)> {
        match &self.link {
            Link::Sim(_) => None,
            Link::Real(rt) => Some((rt.stats(), rt.priority())),
        }
    }

    /// The odometry that completes the route, and the time limit, of an episode.
    fn episode_limits(&self, kind: EpisodeKind) -> (f32, Duration) {
        let (length, limit) = match &self.sim {
            Some(s) => (s.road_length_m(kind), s.time_limit_s),
            None => (self.can.route_length_m, self.can.time_limit_s),
        };
        let start = match kind {
            EpisodeKind::Test { start_m } => start_m.max(0.0),
            EpisodeKind::Train { .. } => 0.0,
        };
        (
            (length - start).max(0.0),
            Duration::from_secs_f32(limit.max(0.0)),
        )
    }

    fn interface(&self) -> &str {
        &self.can.interface
    }

    /// How long a stop may take: the brakes' timeout and leaving automation.
    fn stop_wait(&self) -> Duration {
        Duration::from_secs_f32(self.can.stop_timeout_s.max(0.0)) + LEAVE_WAIT
    }

    fn truth(&self) -> Option<GroundTruth> {
        match &self.link {
            Link::Sim(r) => r.ecu().world().map(|w| w.truth()),
            Link::Real(_) => None,
        }
    }

    fn check_link(&mut self) -> Result<()> {
        if let Some(e) = self.link.view()?.link_error {
            bail!("{e}");
        }
        Ok(())
    }

    /// The step that reports an end which came between steps.
    fn ended_step(&mut self, end: EpisodeEnd, v: &View) -> Step {
        self.end_reported = true;
        Step {
            obs: v.observation(self.width, self.height),
            reward_m: (v.odometer_m - self.last_odo) as f32,
            end: Some(end),
            applied: Action {
                steering: v.steering_command,
                speed_setpoint_kmh: 0.0,
            },
            truth: self.truth(),
        }
    }
}

impl Vehicle for CanVehicle {
    fn wait_for_reset(&mut self, kind: EpisodeKind) -> Result<Observation> {
        self.check_link()?;
        let (route_m, time_limit) = self.episode_limits(kind);
        self.link.request(Request::Reset {
            route_m,
            time_limit,
        })?;
        let stop_wait = Duration::from_secs_f32(self.can.stop_timeout_s.max(0.0)) + LEAVE_WAIT;
        if !self.link.run_until(stop_wait, |c| {
            matches!(c.phase, Phase::AwaitPlacement | Phase::AwaitEngage { .. })
        })? {
            bail!(
                "{}: the car did not come to rest and leave automation for the reset within \
                 {:.0} s ({})",
                self.interface(),
                stop_wait.as_secs_f32(),
                self.link.report()
            );
        }
        if let Link::Sim(r) = &mut self.link {
            r.ecu.reset(kind);
            let now = r.now();
            r.ctl.placed(now);
        }
        tracing::info!(
            "{}: waiting for the safety driver to engage the automation",
            self.description
        );
        let wait = Duration::from_secs_f32(self.can.reset_timeout_s.max(0.0));
        let engaged = self
            .link
            .run_until(wait, |c| !matches!(c.phase, Phase::AwaitEngage { .. }))?;
        if !engaged || self.link.view()?.phase != Phase::Engaged {
            bail!(
                "{}: waited {:.0} s for the car to report automation engaged (DBW_STATE 0x090 \
                 Engaged=1 while l2d's heartbeat says READY): {}. The safety driver resets \
                 the car and engages the automation.",
                self.interface(),
                wait.as_secs_f32(),
                self.link.report()
            );
        }
        let camera_timeout = Duration::from_millis(u64::from(self.can.camera_timeout_ms));
        let fresh = |c: &View| {
            c.frame
                .as_ref()
                .is_some_and(|f| c.now.saturating_sub(f.time) < camera_timeout)
        };
        if !self.link.run_until(Duration::from_secs(2), fresh)? {
            bail!(
                "{}: no fresh frame from {} (none younger than {} ms)",
                self.interface(),
                self.camera.describe(),
                camera_timeout.as_millis()
            );
        }
        self.check_link()?;
        self.last_odo = 0.0;
        self.end_reported = false;
        Ok(self.link.view()?.observation(self.width, self.height))
    }

    fn step(&mut self, action: Action) -> Result<Step> {
        self.check_link()?;
        // The phase check and the action are one request, so an episode that ends just
        // before it is reported, not refused.
        let v = self.link.request(Request::Step {
            action,
            ticks_per_step: self.ticks_per_step,
        })?;
        let (applied, target) = match v.reply {
            Some(Begin::Acted { applied, target }) => (applied, target),
            Some(Begin::Ended(end)) if !self.end_reported => return Ok(self.ended_step(end, &v)),
            Some(Begin::Ended(end)) => bail!(
                "{}: the episode has ended ({}); call wait_for_reset first",
                self.interface(),
                end.label()
            ),
            _ => bail!("{}: step before wait_for_reset", self.interface()),
        };
        let wait = 4 * self.policy_step;
        if !self
            .link
            .run_until(wait, |c| c.end().is_some() || c.episode_ticks >= target)?
        {
            bail!(
                "{}: the controller did not complete a policy step within {} ms",
                self.interface(),
                wait.as_millis()
            );
        }
        self.check_link()?;
        let v = self.link.view()?;
        let step = Step {
            obs: v.observation(self.width, self.height),
            reward_m: (v.odometer_m - self.last_odo) as f32,
            end: v.end(),
            applied,
            truth: self.truth(),
        };
        self.last_odo = v.odometer_m;
        self.end_reported = step.end.is_some();
        Ok(step)
    }

    fn stop(&mut self) -> Result<()> {
        self.link.request(Request::Stop)?;
        let done = self
            .link
            .run_until(self.stop_wait(), |c| c.phase == Phase::Off)?;
        if let Link::Sim(r) = &mut self.link {
            r.flush();
        }
        if !done {
            bail!(
                "{}: the car did not leave automation within {:.0} s of l2d's stop ({})",
                self.interface(),
                self.stop_wait().as_secs_f32(),
                self.link.report()
            );
        }
        Ok(())
    }

    fn status(&self) -> VehicleStatus {
        let link = match self.link.view() {
            Ok(v) => LinkStatus {
                interface: self.can.interface.clone(),
                rx_frames_per_s: v.rates.0,
                tx_frames_per_s: v.rates.1,
                decode_errors: v.stats.total(),
                engaged: v.telemetry.state.is_some_and(|(s, _)| s.engaged),
            },
            Err(_) => LinkStatus {
                interface: self.can.interface.clone(),
                ..Default::default()
            },
        };
        VehicleStatus {
            description: self.description.clone(),
            link: Some(link),
        }
    }
}

impl Drop for CanVehicle {
    fn drop(&mut self) {
        if let Link::Real(_) = &self.link {
            // Bring the car to rest and out of automation before the controller thread
            // ends, however long the brakes take (as `stop`); the ECU's own command timeout
            // is the fallback if this fails.
            let wait = self.stop_wait();
            if self.link.request(Request::Stop).is_ok() {
                self.link.run_until(wait, |c| c.phase == Phase::Off).ok();
            }
        }
    }
}
