//! [`CanVehicle`]: the drive-by-wire car as a [`Vehicle`]. The [`Controller`] runs either on
//! its own 100 Hz real-time thread over a real transport (a car on `can0`), or in lock-step
//! simulated time with the simulated ECU on the in-process bus ([`SimRig`], `sim`): the same
//! controller, watchdog and frames, deterministic and as fast as the CPU allows.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use super::controller::{Controller, ControllerSettings, Phase};
use super::ecu::SimEcu;
use super::transport::{BusEnd, Logged, SimBus, SocketCan, Transport};
use super::{CanConfig, SIM_INTERFACE};
use crate::camera::{self, CameraConfig, FrameSource};
use crate::clock::{Clock, RealClock, SimClock};
use crate::control::ControlConfig;
use crate::sim::SimConfig;
use crate::{
    Action, EpisodeKind, GroundTruth, LinkStatus, Observation, Step, Vehicle, VehicleStatus,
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
        let (l2d_end, car_end) = SimBus::pair(SIM_INTERFACE);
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
        let bus = Logged::new(l2d_end, can.log.as_deref().map(Path::new), clock.clone())?;
        Ok(SimRig {
            clock,
            ctl: controller,
            bus,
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

/// The controller shared with its real-time thread.
struct Shared {
    ctl: Mutex<Controller>,
    ticked: Condvar,
}

/// The controller on its own thread, ticked at the controller rate in real time.
struct RealTime {
    shared: Arc<Shared>,
    clock: Arc<RealClock>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl RealTime {
    fn spawn(
        ctl: Controller,
        mut bus: Logged<Box<dyn Transport>>,
        clock: Arc<RealClock>,
        tick: Duration,
    ) -> Result<RealTime> {
        let shared = Arc::new(Shared {
            ctl: Mutex::new(ctl),
            ticked: Condvar::new(),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop, clock) = (shared.clone(), stop.clone(), clock.clone());
            std::thread::Builder::new()
                .name("can-controller".into())
                .spawn(move || {
                    let mut next = clock.now();
                    let mut last_flush = next;
                    let mut overruns = 0u64;
                    while !stop.load(Ordering::SeqCst) {
                        {
                            let mut c = shared.ctl.lock().expect("controller lock");
                            c.tick(clock.now(), &mut bus);
                        }
                        shared.ticked.notify_all();
                        let now = clock.now();
                        if now.saturating_sub(last_flush) >= Duration::from_secs(1) {
                            bus.flush();
                            last_flush = now;
                        }
                        next += tick;
                        if next > now {
                            std::thread::sleep(next - now);
                        } else if now - next > 5 * tick {
                            overruns += 1;
                            if overruns.is_power_of_two() {
                                tracing::warn!(
                                    "CAN controller thread fell {:.0} ms behind ({overruns} times)",
                                    (now - next).as_secs_f32() * 1e3
                                );
                            }
                            next = now;
                        }
                    }
                    bus.flush();
                })
                .context("cannot start the CAN controller thread")?
        };
        Ok(RealTime {
            shared,
            clock,
            stop,
            thread: Some(thread),
        })
    }

    fn lock(&self) -> Result<MutexGuard<'_, Controller>> {
        self.shared
            .ctl
            .lock()
            .map_err(|_| anyhow::anyhow!("the CAN controller thread panicked"))
    }
}

impl Drop for RealTime {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
    }
}

/// Where the controller runs.
enum Link {
    Sim(Box<SimRig>),
    Real(RealTime),
}

impl Link {
    fn with<R>(&mut self, f: impl FnOnce(&mut Controller, Duration) -> R) -> Result<R> {
        match self {
            Link::Sim(r) => {
                let now = r.now();
                Ok(f(&mut r.ctl, now))
            }
            Link::Real(rt) => {
                let now = rt.clock.now();
                let mut g = rt.lock()?;
                Ok(f(&mut g, now))
            }
        }
    }

    fn peek<R>(&self, f: impl FnOnce(&Controller) -> R) -> Option<R> {
        match self {
            Link::Sim(r) => Some(f(&r.ctl)),
            Link::Real(rt) => rt.lock().ok().map(|g| f(&g)),
        }
    }

    /// Run the controller until `done` holds (true) or `timeout` of its time passes (false).
    fn run_until(
        &mut self,
        timeout: Duration,
        mut done: impl FnMut(&Controller) -> bool,
    ) -> Result<bool> {
        match self {
            Link::Sim(r) => {
                let start = r.now();
                loop {
                    if done(&r.ctl) {
                        return Ok(true);
                    }
                    if r.now().saturating_sub(start) >= timeout {
                        return Ok(false);
                    }
                    r.tick();
                }
            }
            Link::Real(rt) => {
                let deadline = Instant::now() + timeout;
                let mut g = rt.lock()?;
                loop {
                    if done(&g) {
                        return Ok(true);
                    }
                    if rt.thread.as_ref().is_none_or(|t| t.is_finished()) {
                        bail!("the CAN controller thread stopped");
                    }
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        return Ok(false);
                    }
                    g = rt
                        .shared
                        .ticked
                        .wait_timeout(g, left.min(Duration::from_millis(100)))
                        .map_err(|_| anyhow::anyhow!("the CAN controller thread panicked"))?
                        .0;
                }
            }
        }
    }
}

/// What the car last reported, for error messages.
fn car_report(c: &Controller) -> String {
    let (rx, _, _) = c.frame_counts();
    let refused = c.decoder().stats();
    let state = match c.telemetry().state {
        None => "no valid DBW_STATE frame received".to_string(),
        Some((s, t)) => format!(
            "the car reports automation {}{}, {} ({:.1} s ago)",
            if s.engaged { "engaged" } else { "disengaged" },
            if s.engaged {
                String::new()
            } else {
                format!(" (reason {})", s.reason.dbc_name())
            },
            if s.ready { "ready" } else { "not ready" },
            c.now().saturating_sub(t).as_secs_f32()
        ),
    };
    format!("{state}; {rx} frames received, refused: {refused}")
}

/// The drive-by-wire car: see the module documentation.
pub struct CanVehicle {
    link: Link,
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
        Ok(CanVehicle {
            link: Link::Sim(Box::new(rig)),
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
        let transport = SocketCan::open(&can.interface)?;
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
        let bus = Logged::new(transport, can.log.as_deref().map(Path::new), clock.clone())?;
        let controller = Controller::new(&iface, ControllerSettings::new(can), ctl, camera, false);
        let rt = RealTime::spawn(controller, bus, clock, tick_of(ctl))?;
        let mut v = CanVehicle {
            link: Link::Real(rt),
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
        if !v.link.run_until(wait, |c| c.telemetry().state.is_some())? {
            let report = v.link.peek(car_report).unwrap_or_default();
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

    fn truth(&self) -> Option<GroundTruth> {
        match &self.link {
            Link::Sim(r) => r.ecu().world().map(|w| w.truth()),
            Link::Real(_) => None,
        }
    }

    fn check_link(&mut self) -> Result<()> {
        if let Some(e) = self
            .link
            .peek(|c| c.link_error().map(str::to_owned))
            .flatten()
        {
            bail!("{e}");
        }
        Ok(())
    }
}

impl Vehicle for CanVehicle {
    fn wait_for_reset(&mut self, kind: EpisodeKind) -> Result<Observation> {
        self.check_link()?;
        let (route_m, limit) = self.episode_limits(kind);
        self.link
            .with(|c, now| c.request_reset(now, route_m, limit))?;
        let stop_wait = Duration::from_secs_f32(self.can.stop_timeout_s.max(0.0)) + LEAVE_WAIT;
        if !self.link.run_until(stop_wait, |c| {
            matches!(c.phase(), Phase::AwaitPlacement | Phase::AwaitEngage { .. })
        })? {
            let report = self.link.peek(car_report).unwrap_or_default();
            bail!(
                "{}: the car did not come to rest and leave automation for the reset within \
                 {:.0} s ({report})",
                self.interface(),
                stop_wait.as_secs_f32()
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
            .run_until(wait, |c| !matches!(c.phase(), Phase::AwaitEngage { .. }))?;
        if !engaged || self.link.with(|c, _| c.phase())? != Phase::Engaged {
            let report = self.link.peek(car_report).unwrap_or_default();
            bail!(
                "{}: waited {:.0} s for the car to report automation engaged (DBW_STATE 0x090 \
                 Engaged=1 while l2d's heartbeat says READY): {report}. The safety driver resets \
                 the car and engages the automation.",
                self.interface(),
                wait.as_secs_f32()
            );
        }
        let camera_timeout = Duration::from_millis(u64::from(self.can.camera_timeout_ms));
        let fresh = |c: &Controller| {
            c.frame()
                .is_some_and(|f| c.now().saturating_sub(f.time) < camera_timeout)
        };
        if !self.link.run_until(Duration::from_secs(2), fresh)? {
            let cam = self
                .link
                .peek(|c| c.camera().describe())
                .unwrap_or_default();
            bail!(
                "{}: no fresh frame from {cam} (none younger than {} ms)",
                self.interface(),
                camera_timeout.as_millis()
            );
        }
        self.check_link()?;
        self.last_odo = 0.0;
        self.end_reported = false;
        let (w, h) = (self.width, self.height);
        self.link.with(|c, _| c.observation(w, h))
    }

    fn step(&mut self, action: Action) -> Result<Step> {
        self.check_link()?;
        let phase = self.link.with(|c, _| c.phase())?;
        match phase {
            Phase::Engaged | Phase::Driving => {}
            Phase::Ended(end) if !self.end_reported => {
                // The episode ended between steps (a stalled policy, a takeover): report it.
                self.end_reported = true;
                let truth = self.truth();
                let (w, h, odo0) = (self.width, self.height, self.last_odo);
                return self.link.with(|c, _| Step {
                    obs: c.observation(w, h),
                    reward_m: (c.odometer_m() - odo0) as f32,
                    end: Some(end),
                    applied: Action {
                        steering: c.steering_command(),
                        speed_setpoint_kmh: 0.0,
                    },
                    truth,
                });
            }
            Phase::Ended(end) => bail!(
                "{}: the episode has ended ({}); call wait_for_reset first",
                self.interface(),
                end.label()
            ),
            _ => bail!("{}: step before wait_for_reset", self.interface()),
        }
        let tps = self.ticks_per_step;
        let odo0 = self.last_odo;
        let (applied, target) = self.link.with(|c, now| {
            let applied = c.act(now, action);
            (applied, (c.episode_ticks() / tps + 1) * tps)
        })?;
        let Some(applied) = applied else {
            bail!("{}: the car is not engaged", self.interface());
        };
        let wait = 4 * self.policy_step;
        if !self
            .link
            .run_until(wait, |c| c.end().is_some() || c.episode_ticks() >= target)?
        {
            bail!(
                "{}: the controller did not complete a policy step within {} ms",
                self.interface(),
                wait.as_millis()
            );
        }
        self.check_link()?;
        let truth = self.truth();
        let (w, h) = (self.width, self.height);
        let (step, odo) = self.link.with(|c, _| {
            let step = Step {
                obs: c.observation(w, h),
                reward_m: (c.odometer_m() - odo0) as f32,
                end: c.end(),
                applied,
                truth,
            };
            (step, c.odometer_m())
        })?;
        self.last_odo = odo;
        self.end_reported = step.end.is_some();
        Ok(step)
    }

    fn stop(&mut self) -> Result<()> {
        self.link.with(|c, now| c.request_stop(now))?;
        let wait = Duration::from_secs_f32(self.can.stop_timeout_s.max(0.0)) + LEAVE_WAIT;
        let done = self.link.run_until(wait, |c| c.phase() == Phase::Off)?;
        if let Link::Sim(r) = &mut self.link {
            r.flush();
        }
        if !done {
            let report = self.link.peek(car_report).unwrap_or_default();
            bail!(
                "{}: the car did not leave automation within {:.0} s of l2d's stop ({report})",
                self.interface(),
                wait.as_secs_f32()
            );
        }
        Ok(())
    }

    fn status(&self) -> VehicleStatus {
        VehicleStatus {
            description: self.description.clone(),
            link: Some(
                self.link
                    .peek(|c| c.link_status())
                    .unwrap_or_else(|| LinkStatus {
                        interface: self.can.interface.clone(),
                        ..Default::default()
                    }),
            ),
        }
    }
}

impl Drop for CanVehicle {
    fn drop(&mut self) {
        if let Link::Real(_) = &self.link {
            // Leave automation before the controller thread ends; the ECU's own command
            // timeout is the fallback.
            if self.link.with(|c, now| c.request_stop(now)).is_ok() {
                self.link
                    .run_until(Duration::from_millis(500), |c| c.phase() == Phase::Off)
                    .ok();
            }
        }
    }
}
