//! The controller on its own 100 Hz thread (a real car): the thread owns the [`Controller`];
//! the agent never locks it. The agent posts requests (reset, stop, a policy step) to an
//! inbox the thread takes at the start of each tick, and reads a [`View`] the thread
//! publishes after each tick. Neither lock is held for more than a copy, and the thread
//! only ever `try_lock`s them, so an agent preempted while holding one delays a request or
//! a view by a tick, never the tick itself. The thread asks for a real-time priority
//! (`SCHED_FIFO`) and falls back to the default scheduler with a warning; it counts its
//! periods and deadline misses ([`TickStats`]).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use super::controller::{Begin, CarTelemetry, Controller, Phase};
use super::protocol::DecodeStats;
use super::transport::{Logged, Transport};
use crate::camera::Frame;
use crate::clock::{Clock, RealClock};
use crate::{Action, EpisodeEnd, Image, Observation};

/// What the agent asks of the controller thread.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Request {
    /// [`Controller::request_reset`].
    Reset { route_m: f32, time_limit: Duration },
    /// [`Controller::request_stop`].
    Stop,
    /// [`Controller::begin_step`].
    Step { action: Action, ticks_per_step: u64 },
}

/// What the agent sees of the controller: a copy taken after a tick (no allocation: the
/// frame is shared).
#[derive(Clone, Debug)]
pub(crate) struct View {
    pub now: Duration,
    pub phase: Phase,
    pub end: Option<EpisodeEnd>,
    pub episode_ticks: u64,
    pub odometer_m: f64,
    pub speed_kmh: f32,
    pub steering: f32,
    pub steering_command: f32,
    pub frame: Option<Arc<Frame>>,
    pub telemetry: CarTelemetry,
    pub counts: (u64, u64, u64),
    pub stats: DecodeStats,
    pub rates: (f32, f32),
    pub link_error: Option<String>,
    /// The number of requests handled so far, and the reply to the latest step request.
    pub handled: u64,
    pub reply: Option<Begin>,
}

impl View {
    pub(crate) fn of(c: &Controller) -> View {
        View {
            now: c.now(),
            phase: c.phase(),
            end: c.end(),
            episode_ticks: c.episode_ticks(),
            odometer_m: c.odometer_m(),
            speed_kmh: c.speed_kmh(),
            steering: c.steering(),
            steering_command: c.steering_command(),
            frame: c.frame(),
            telemetry: *c.telemetry(),
            counts: c.frame_counts(),
            stats: *c.decoder().stats(),
            rates: c.rates(),
            link_error: c.link_error().map(str::to_owned),
            handled: 0,
            reply: None,
        }
    }

    /// How the episode ended, once it has.
    pub(crate) fn end(&self) -> Option<EpisodeEnd> {
        self.end
    }

    /// The observation: the newest frame (black before the first), speed and steering.
    pub(crate) fn observation(&self, width: usize, height: usize) -> Observation {
        Observation {
            image: self
                .frame
                .as_ref()
                .map_or_else(|| Image::new(width, height), |f| f.image.clone()),
            speed_kmh: self.speed_kmh,
            steering: self.steering,
        }
    }

    /// What the car last reported, for error messages.
    pub(crate) fn car_report(&self) -> String {
        let state = match self.telemetry.state {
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
                self.now.saturating_sub(t).as_secs_f32()
            ),
        };
        format!(
            "{state}; {} frames received, refused: {}",
            self.counts.0, self.stats
        )
    }
}

/// The width of one bucket of the period histogram.
pub const BUCKET: Duration = Duration::from_micros(10);
/// The histogram's buckets (periods up to 100 ms; longer ones fall in the last).
const BUCKETS: usize = 10_000;

/// The controller thread's timing, lock-free: a histogram of tick periods (start to start),
/// the latest start after schedule, and the deadline misses (a tick that finished after the
/// next one was due).
#[derive(Debug)]
pub struct TickStats {
    hist: Vec<AtomicU64>,
    ticks: AtomicU64,
    misses: AtomicU64,
    max_late_ns: AtomicU64,
}

impl TickStats {
    fn new() -> TickStats {
        TickStats {
            hist: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            ticks: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            max_late_ns: AtomicU64::new(0),
        }
    }

    fn record(&self, period: Option<Duration>, late: Duration, missed: bool) {
        self.ticks.fetch_add(1, Ordering::Relaxed);
        if let Some(p) = period {
            let b = ((p.as_nanos() / BUCKET.as_nanos()) as usize).min(BUCKETS - 1);
            self.hist[b].fetch_add(1, Ordering::Relaxed);
        }
        if missed {
            self.misses.fetch_add(1, Ordering::Relaxed);
        }
        self.max_late_ns
            .fetch_max(late.as_nanos() as u64, Ordering::Relaxed);
    }

    /// Forget what was counted (the start of a measurement).
    pub fn clear(&self) {
        for b in &self.hist {
            b.store(0, Ordering::Relaxed);
        }
        self.ticks.store(0, Ordering::Relaxed);
        self.misses.store(0, Ordering::Relaxed);
        self.max_late_ns.store(0, Ordering::Relaxed);
    }

    /// Ticks counted.
    pub fn ticks(&self) -> u64 {
        self.ticks.load(Ordering::Relaxed)
    }

    /// Deadline misses counted.
    pub fn misses(&self) -> u64 {
        self.misses.load(Ordering::Relaxed)
    }

    /// The latest a tick started after its schedule.
    pub fn max_late(&self) -> Duration {
        Duration::from_nanos(self.max_late_ns.load(Ordering::Relaxed))
    }

    /// The `q` quantile (0..1) of the period, to the bucket's upper edge.
    pub fn period_quantile(&self, q: f64) -> Option<Duration> {
        let counts: Vec<u64> = self
            .hist
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        if total == 0 {
            return None;
        }
        let want = ((q.clamp(0.0, 1.0) * total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, c) in counts.iter().enumerate() {
            seen += c;
            if seen >= want {
                return Some(BUCKET * (i as u32 + 1));
            }
        }
        None
    }
}

/// The scheduling the controller thread got.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Priority {
    /// `SCHED_FIFO` at this priority.
    RealTime(i32),
    /// The default scheduler: why the real-time priority was refused.
    Normal(String),
}

/// Ask for `SCHED_FIFO` priority `prio` for the calling thread.
pub fn set_realtime_priority(prio: i32) -> Priority {
    // SAFETY: pthread_self is always valid for the calling thread; the param struct is
    // fully initialised.
    let r = unsafe {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param)
    };
    if r == 0 {
        Priority::RealTime(prio)
    } else {
        Priority::Normal(std::io::Error::from_raw_os_error(r).to_string())
    }
}

struct Shared {
    inbox: Mutex<(u64, Vec<Request>)>,
    view: Mutex<View>,
    ticked: Condvar,
    stats: TickStats,
    priority: Mutex<Option<Priority>>,
}

/// The controller on its own thread, ticked at the controller rate in real time.
pub(crate) struct RealTime {
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl RealTime {
    pub(crate) fn spawn(
        mut ctl: Controller,
        mut bus: Logged<Box<dyn Transport>>,
        clock: Arc<RealClock>,
        tick: Duration,
        priority: u32,
    ) -> Result<RealTime> {
        let shared = Arc::new(Shared {
            inbox: Mutex::new((0, Vec::with_capacity(16))),
            view: Mutex::new(View::of(&ctl)),
            ticked: Condvar::new(),
            stats: TickStats::new(),
            priority: Mutex::new(None),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (shared, stop, clock) = (shared.clone(), stop.clone(), clock.clone());
            std::thread::Builder::new()
                .name("can-controller".into())
                .spawn(move || {
                    let prio = if priority == 0 {
                        Priority::Normal("can.realtime_priority is 0".into())
                    } else {
                        set_realtime_priority(priority.min(99) as i32)
                    };
                    match &prio {
                        Priority::RealTime(p) => {
                            tracing::info!("CAN controller thread: SCHED_FIFO priority {p}")
                        }
                        Priority::Normal(why) => tracing::warn!(
                            "CAN controller thread: no real-time priority ({why}); it runs at \
                             the default priority (see vehicle/CAN.md: grant CAP_SYS_NICE or an \
                             rtprio limit)"
                        ),
                    }
                    *shared.priority.lock().expect("priority lock") = Some(prio);
                    let mut pending: Vec<Request> = Vec::with_capacity(16);
                    let (mut handled, mut reply) = (0u64, None);
                    let mut next = clock.now();
                    let mut last_start: Option<Duration> = None;
                    let mut overruns = 0u64;
                    while !stop.load(Ordering::SeqCst) {
                        let start = clock.now();
                        if let Ok(mut inbox) = shared.inbox.try_lock() {
                            pending.append(&mut inbox.1);
                            handled = inbox.0;
                        }
                        let handled_now = handled;
                        for r in pending.drain(..) {
                            match r {
                                Request::Reset {
                                    route_m,
                                    time_limit,
                                } => ctl.request_reset(start, route_m, time_limit),
                                Request::Stop => ctl.request_stop(start),
                                Request::Step {
                                    action,
                                    ticks_per_step,
                                } => reply = Some(ctl.begin_step(start, action, ticks_per_step)),
                            }
                        }
                        ctl.tick(start, &mut bus);
                        if let Ok(mut v) = shared.view.try_lock() {
                            *v = View::of(&ctl);
                            v.handled = handled_now;
                            v.reply = reply;
                        }
                        shared.ticked.notify_all();
                        let end = clock.now();
                        shared.stats.record(
                            last_start.map(|t| start.saturating_sub(t)),
                            start.saturating_sub(next),
                            end.saturating_sub(next) > tick,
                        );
                        last_start = Some(start);
                        next += tick;
                        if next > end {
                            std::thread::sleep(next - end);
                        } else if end - next > 5 * tick {
                            overruns += 1;
                            if overruns.is_power_of_two() {
                                tracing::warn!(
                                    "CAN controller thread fell {:.0} ms behind ({overruns} times)",
                                    (end - next).as_secs_f32() * 1e3
                                );
                            }
                            next = end;
                        }
                    }
                    bus.flush();
                })
                .context("cannot start the CAN controller thread")?
        };
        Ok(RealTime {
            shared,
            stop,
            thread: Some(thread),
        })
    }

    fn view_lock(&self) -> Result<MutexGuard<'_, View>> {
        self.shared
            .view
            .lock()
            .map_err(|_| anyhow::anyhow!("the CAN controller thread panicked"))
    }

    /// The latest view.
    pub(crate) fn view(&self) -> Result<View> {
        Ok(self.view_lock()?.clone())
    }

    /// Post a request and wait (up to a second) until the controller thread has handled it;
    /// the view after that tick.
    pub(crate) fn submit(&self, r: Request) -> Result<View> {
        let id = {
            let mut inbox = self
                .shared
                .inbox
                .lock()
                .map_err(|_| anyhow::anyhow!("the CAN controller thread panicked"))?;
            inbox.0 += 1;
            inbox.1.push(r);
            inbox.0
        };
        let mut v = None;
        if !self.run_until(Duration::from_secs(1), |view| {
            let done = view.handled >= id;
            if done {
                v = Some(view.clone());
            }
            done
        })? {
            bail!("the CAN controller thread did not take a request within 1 s");
        }
        Ok(v.expect("set when done"))
    }

    /// Wait until `done` holds for a view (true) or `timeout` passes (false).
    pub(crate) fn run_until(
        &self,
        timeout: Duration,
        mut done: impl FnMut(&View) -> bool,
    ) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        let mut g = self.view_lock()?;
        loop {
            if done(&g) {
                return Ok(true);
            }
            if self.thread.as_ref().is_none_or(|t| t.is_finished()) {
                bail!("the CAN controller thread stopped");
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            g = self
                .shared
                .ticked
                .wait_timeout(g, left.min(Duration::from_millis(100)))
                .map_err(|_| anyhow::anyhow!("the CAN controller thread panicked"))?
                .0;
        }
    }

    /// The thread's timing.
    pub(crate) fn stats(&self) -> &TickStats {
        &self.shared.stats
    }

    /// The scheduling the thread got, once it has started.
    pub(crate) fn priority(&self) -> Option<Priority> {
        self.shared.priority.lock().ok().and_then(|p| p.clone())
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

/// Whether this process may give a thread real-time priority `prio` (0: not asked): tried
/// on a short-lived thread.
pub fn probe_realtime(prio: u32) -> Priority {
    if prio == 0 {
        return Priority::Normal("can.realtime_priority is 0".into());
    }
    std::thread::spawn(move || set_realtime_priority(prio.min(99) as i32))
        .join()
        .unwrap_or_else(|_| Priority::Normal("the probe thread panicked".into()))
}
