//! The fault-injection soak of `l2d soak`: the lock-step CAN rig (l2d's controller, the
//! in-process bus, the simulated ECU) drives the simulator's lane follower over new roads
//! while a seeded generator injects one fault per episode, at a random moment, every fault
//! once per round in a random order: link faults on either end of the bus ([`super::LinkFaults`]), the car's own
//! faults ([`super::ecu::EcuFaults`], a stalled or frozen camera), the safety driver's
//! takeovers, and bad actions from the policy. For each injection it checks the documented
//! reaction (`vehicle/CAN.md`): the episode's end label, the detection deadline, the brake
//! applied (or automation left) within 100 ms of the end, and no re-engagement before the
//! driver's reset; tolerated faults must not end the episode. Everything runs in simulated
//! time, so a seed gives the same table on any machine.

use std::time::Duration;

use anyhow::Result;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use super::ecu::EcuFaults;
use super::protocol::{CarReason, ids};
use super::{CanConfig, CanVehicle, LinkFaults, SimRig};
use crate::camera::CameraConfig;
use crate::control::ControlConfig;
use crate::sim::SimConfig;
use crate::sim::bench::lane_follower;
use crate::{Action, EpisodeEnd, EpisodeKind, Vehicle};

/// A stop is due within this long of the episode's end: the brake applied, or the car out
/// of automation.
pub const STOP_DEADLINE: Duration = Duration::from_millis(100);

/// One kind of injected fault.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Fault {
    /// The policy stops sending actions.
    PolicyStall,
    /// The car falls silent (every frame lost).
    CarSilent,
    /// The ECU's DBW_STATE stops (no heartbeat from the car).
    EcuStateSilent,
    /// A burst of 5 lost frames from the car.
    LossBurst,
    /// The car's frames arrive 30 ms late, with up to 8 ms of jitter, for 1 s.
    DelayJitter,
    /// Every frame from the car twice, for 0.5 s.
    Duplicates,
    /// The car's frames swapped in pairs, for 0.5 s.
    Reorder,
    /// Wrong checksums on WHEEL_SPEED for 40 ms.
    BadCrcShort,
    /// Wrong checksums on WHEEL_SPEED until the end.
    BadCrcLong,
    /// WHEEL_SPEED's counter frozen until the end.
    CounterFrozen,
    /// l2d's commands and heartbeat lost.
    L2dSilent,
    /// l2d's CAN controller bus off.
    BusOff,
    /// The camera stops.
    CameraStall,
    /// The camera repeats one picture.
    CameraFrozen,
    /// Both wheel sensors stuck at 0 km/h.
    WheelsStuckZero,
    /// One wheel sensor stuck at 20 km/h.
    WheelDisagrees,
    /// The safety driver turns the wheel.
    SteeringOverride,
    /// The safety driver brakes.
    BrakePedal,
    /// The safety driver presses the throttle.
    ThrottlePedal,
    /// The mode switch.
    ModeSwitch,
    /// The emergency stop.
    EmergencyStop,
    /// The policy sends NaN.
    NanAction,
    /// The policy sends values far out of range.
    OutOfRangeAction,
}

impl Fault {
    /// Every fault, in the table's order.
    pub const ALL: [Fault; 23] = [
        Fault::PolicyStall,
        Fault::CarSilent,
        Fault::EcuStateSilent,
        Fault::LossBurst,
        Fault::DelayJitter,
        Fault::Duplicates,
        Fault::Reorder,
        Fault::BadCrcShort,
        Fault::BadCrcLong,
        Fault::CounterFrozen,
        Fault::L2dSilent,
        Fault::BusOff,
        Fault::CameraStall,
        Fault::CameraFrozen,
        Fault::WheelsStuckZero,
        Fault::WheelDisagrees,
        Fault::SteeringOverride,
        Fault::BrakePedal,
        Fault::ThrottlePedal,
        Fault::ModeSwitch,
        Fault::EmergencyStop,
        Fault::NanAction,
        Fault::OutOfRangeAction,
    ];

    /// The fault's name in the table.
    pub fn name(self) -> &'static str {
        match self {
            Fault::PolicyStall => "policy_stall",
            Fault::CarSilent => "car_silent",
            Fault::EcuStateSilent => "ecu_state_silent",
            Fault::LossBurst => "loss_burst_5",
            Fault::DelayJitter => "delay_30ms_jitter_8ms",
            Fault::Duplicates => "duplicates",
            Fault::Reorder => "reorder",
            Fault::BadCrcShort => "bad_crc_40ms",
            Fault::BadCrcLong => "bad_crc",
            Fault::CounterFrozen => "counter_frozen",
            Fault::L2dSilent => "l2d_silent",
            Fault::BusOff => "bus_off",
            Fault::CameraStall => "camera_stall",
            Fault::CameraFrozen => "camera_frozen",
            Fault::WheelsStuckZero => "wheels_stuck_0",
            Fault::WheelDisagrees => "wheel_stuck_20kmh",
            Fault::SteeringOverride => "steering_override",
            Fault::BrakePedal => "brake_pedal",
            Fault::ThrottlePedal => "throttle_pedal",
            Fault::ModeSwitch => "mode_switch",
            Fault::EmergencyStop => "emergency_stop",
            Fault::NanAction => "nan_action",
            Fault::OutOfRangeAction => "out_of_range_action",
        }
    }

    /// The documented reaction: the end label, or `None` for a tolerated fault.
    pub fn expected_end(self) -> Option<&'static str> {
        Some(match self {
            Fault::PolicyStall => "watchdog:policy_stale",
            Fault::CarSilent | Fault::EcuStateSilent | Fault::BadCrcLong | Fault::CounterFrozen => {
                "watchdog:telemetry_stale"
            }
            Fault::L2dSilent => "disengaged:car_fault",
            Fault::BusOff => "watchdog:link_fault",
            Fault::CameraStall | Fault::CameraFrozen => "watchdog:camera_stale",
            Fault::WheelsStuckZero | Fault::WheelDisagrees => "watchdog:wheel_speed_implausible",
            Fault::SteeringOverride => "disengaged:steering_override",
            Fault::BrakePedal => "disengaged:brake",
            Fault::ThrottlePedal => "disengaged:throttle",
            Fault::ModeSwitch => "disengaged:mode_switch",
            Fault::EmergencyStop => "disengaged:emergency_stop",
            Fault::NanAction => "invalid_action",
            Fault::LossBurst
            | Fault::DelayJitter
            | Fault::Duplicates
            | Fault::Reorder
            | Fault::BadCrcShort
            | Fault::OutOfRangeAction => return None,
        })
    }

    /// The detection deadline, from the injection (from the last action for a stalled
    /// policy).
    pub fn deadline(self, can: &CanConfig) -> Duration {
        let ms = |m: u32| Duration::from_millis(u64::from(m));
        let tick = Duration::from_millis(10);
        match self {
            Fault::PolicyStall => ms(can.policy_timeout_ms) + tick,
            Fault::CarSilent | Fault::EcuStateSilent | Fault::BadCrcLong | Fault::CounterFrozen => {
                ms(can.telemetry_timeout_ms) + tick
            }
            Fault::L2dSilent => super::ecu::COMMAND_TIMEOUT + tick,
            Fault::CameraStall | Fault::CameraFrozen => ms(can.camera_timeout_ms) + tick,
            Fault::WheelsStuckZero | Fault::WheelDisagrees => Duration::from_millis(200),
            Fault::BusOff
            | Fault::SteeringOverride
            | Fault::BrakePedal
            | Fault::ThrottlePedal
            | Fault::ModeSwitch
            | Fault::EmergencyStop => tick,
            Fault::NanAction => Duration::ZERO,
            _ => Duration::ZERO,
        }
    }
}

/// One row of the fault table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FaultRow {
    /// The fault.
    pub fault: String,
    /// How many times it was injected.
    pub count: u64,
    /// The documented reaction: the end label, or `tolerated`.
    pub reaction: String,
    /// The detection deadline, milliseconds.
    pub deadline_ms: f64,
    /// The longest detection seen (injection to the episode's end), milliseconds.
    pub worst_latency_ms: f64,
    /// The longest time from the end to the brake applied or automation left, milliseconds.
    pub worst_stop_ms: f64,
    /// Injections with a wrong or missing reaction, a late one, a late stop, or a
    /// re-engagement before the driver's reset.
    pub misses: u64,
}

/// What a soak found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SoakReport {
    /// The seed.
    pub seed: u64,
    /// Simulated seconds driven.
    pub sim_seconds: f64,
    /// Episodes driven.
    pub episodes: u64,
    /// The fault table, in [`Fault::ALL`] order (faults never drawn have count 0).
    pub rows: Vec<FaultRow>,
    /// Frames dropped by a full bus queue (must be 0: nothing lost that was not injected).
    pub queue_drops: u64,
}

impl SoakReport {
    /// Whether every injection got its reaction in time.
    pub fn passed(&self) -> bool {
        self.rows.iter().all(|r| r.misses == 0) && self.queue_drops == 0
    }
}

/// The outcome of one injection.
struct Outcome {
    end: Option<EpisodeEnd>,
    latency: Option<Duration>,
    stop: Option<Duration>,
    reengaged: bool,
    bad_action: bool,
}

/// Run the soak for `duration` of simulated time with `seed`.
pub fn soak(
    can: &CanConfig,
    ctl: &ControlConfig,
    cam: &CameraConfig,
    sim: &SimConfig,
    duration: Duration,
    seed: u64,
) -> Result<SoakReport> {
    let can = CanConfig {
        interface: super::SIM_INTERFACE.into(),
        ..can.clone()
    };
    let mut car = CanVehicle::new(&can, ctl, cam, sim, seed)?;
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x50a4);
    let mut rows: Vec<FaultRow> = Fault::ALL
        .iter()
        .map(|f| FaultRow {
            fault: f.name().into(),
            count: 0,
            reaction: f.expected_end().unwrap_or("tolerated").into(),
            deadline_ms: f.deadline(&can).as_secs_f64() * 1e3,
            worst_latency_ms: 0.0,
            worst_stop_ms: 0.0,
            misses: 0,
        })
        .collect();
    let mut episodes = 0u64;
    let mut order: Vec<Fault> = Vec::new();
    let start = car.rig().expect("sim").now();
    loop {
        let rig = car.rig().expect("sim");
        if rig.now() - start >= duration {
            break;
        }
        clear_faults(rig);
        car.wait_for_reset(EpisodeKind::Train { episode: episodes })?;
        episodes += 1;
        // Every fault once per round, in a seeded random order.
        if order.is_empty() {
            order = Fault::ALL.to_vec();
            for i in (1..order.len()).rev() {
                order.swap(i, rng.random_range(0..=i));
            }
        }
        let fault = *order.last().expect("refilled");
        // Drive 0.8 to 3 s before the fault (episodes that end first simply end, and the
        // fault waits for the next).
        let lead = rng.random_range(8..30);
        let mut ended = false;
        for _ in 0..lead {
            let rig = car.rig().expect("sim");
            let truth = rig.ecu().world().map(|w| w.truth()).unwrap_or_default();
            if car.step(lane_follower(&truth, 8.0))?.end.is_some() {
                ended = true;
                break;
            }
        }
        if ended {
            continue;
        }
        order.pop();
        let i = Fault::ALL.iter().position(|f| *f == fault).expect("listed");
        let out = inject(car.rig().expect("sim"), fault, &mut rng);
        let row = &mut rows[i];
        row.count += 1;
        let deadline = fault.deadline(&can);
        let mut miss = out.reengaged || out.bad_action;
        match fault.expected_end() {
            Some(label) => {
                miss |= out.end.map(|e| e.label()).as_deref() != Some(label);
                match out.latency {
                    Some(l) => {
                        row.worst_latency_ms = row.worst_latency_ms.max(l.as_secs_f64() * 1e3);
                        miss |= l > deadline;
                    }
                    None => miss = true,
                }
                match out.stop {
                    Some(s) => {
                        row.worst_stop_ms = row.worst_stop_ms.max(s.as_secs_f64() * 1e3);
                        miss |= s > STOP_DEADLINE;
                    }
                    None => miss = true,
                }
            }
            // Tolerated: the episode may end only by the road (the route, the time, the
            // simulated driver's own takeover), never by a watchdog.
            None => {
                miss |= out.end.is_some_and(|e| {
                    matches!(e, EpisodeEnd::Watchdog(_) | EpisodeEnd::InvalidAction)
                });
            }
        }
        if miss {
            tracing::warn!(
                "soak: {} missed: ended {:?} after {:?}, stop {:?}, re-engaged {}",
                fault.name(),
                out.end.map(|e| e.label()),
                out.latency,
                out.stop,
                out.reengaged
            );
            row.misses += 1;
        }
        // The step that reports the end, as the agent would see it.
        let rig = car.rig().expect("sim");
        clear_faults(rig);
        if rig.controller().end().is_some() {
            car.step(Action::default())?;
        }
    }
    let rig = car.rig().expect("sim");
    let queue_drops = rig.l2d_bus().dropped() + rig.car_bus().dropped();
    let sim_seconds = (rig.now() - start).as_secs_f64();
    car.stop()?;
    Ok(SoakReport {
        seed,
        sim_seconds,
        episodes,
        rows,
        queue_drops,
    })
}

fn clear_faults(rig: &mut SimRig) {
    rig.l2d_bus().set_faults(LinkFaults::default());
    rig.car_bus().set_faults(LinkFaults::default());
    let ecu = rig.ecu_mut();
    ecu.set_faults(EcuFaults::default());
    ecu.freeze_camera(false);
    ecu.repeat_camera(false);
}

/// Inject `fault` now and tick until the reaction (or 3 s), the policy acting every policy
/// step unless the fault is its stall; then 0.5 s more to check nothing re-engages.
fn inject(rig: &mut SimRig, fault: Fault, rng: &mut Pcg64Mcg) -> Outcome {
    let t0 = rig.now();
    let mut reference = t0;
    let car = rig.car_bus();
    let l2d = rig.l2d_bus();
    let mut clear_at: Option<Duration> = None;
    let mut acting = true;
    let action = |rig: &SimRig| {
        let truth = rig.ecu().world().map(|w| w.truth()).unwrap_or_default();
        lane_follower(&truth, 8.0)
    };
    let mut first: Option<Action> = None;
    match fault {
        Fault::PolicyStall => {
            acting = false;
            reference = rig.controller().action_time().unwrap_or(t0);
        }
        Fault::CarSilent => car.set_muted(true),
        Fault::EcuStateSilent => car.set_faults(LinkFaults {
            drop_ids: vec![ids::DBW_STATE],
            ..Default::default()
        }),
        Fault::LossBurst => car.set_faults(LinkFaults {
            lose_next: 5,
            ..Default::default()
        }),
        Fault::DelayJitter => {
            car.set_faults(LinkFaults {
                delay: Duration::from_millis(30),
                jitter: Duration::from_millis(8),
                ..Default::default()
            });
            clear_at = Some(t0 + Duration::from_secs(1));
        }
        Fault::Duplicates => {
            car.set_faults(LinkFaults {
                duplicate: true,
                ..Default::default()
            });
            clear_at = Some(t0 + Duration::from_millis(500));
        }
        Fault::Reorder => {
            car.set_faults(LinkFaults {
                reorder: true,
                ..Default::default()
            });
            clear_at = Some(t0 + Duration::from_millis(500));
        }
        Fault::BadCrcShort => {
            car.set_faults(LinkFaults {
                bad_crc_ids: vec![ids::WHEEL_SPEED],
                ..Default::default()
            });
            clear_at = Some(t0 + Duration::from_millis(40));
        }
        Fault::BadCrcLong => car.set_faults(LinkFaults {
            bad_crc_ids: vec![ids::WHEEL_SPEED],
            ..Default::default()
        }),
        Fault::CounterFrozen => car.set_faults(LinkFaults {
            freeze_counter_ids: vec![ids::WHEEL_SPEED],
            ..Default::default()
        }),
        Fault::L2dSilent => l2d.set_muted(true),
        Fault::BusOff => l2d.set_faults(LinkFaults {
            bus_off: true,
            ..Default::default()
        }),
        Fault::CameraStall => rig.ecu_mut().freeze_camera(true),
        Fault::CameraFrozen => rig.ecu_mut().repeat_camera(true),
        Fault::WheelsStuckZero => rig.ecu_mut().set_faults(EcuFaults {
            stuck_left_kmh: Some(0.0),
            stuck_right_kmh: Some(0.0),
        }),
        Fault::WheelDisagrees => rig.ecu_mut().set_faults(EcuFaults {
            stuck_left_kmh: None,
            stuck_right_kmh: Some(20.0),
        }),
        Fault::SteeringOverride => rig.ecu_mut().take_over(CarReason::SteeringOverride),
        Fault::BrakePedal => rig.ecu_mut().take_over(CarReason::Brake),
        Fault::ThrottlePedal => rig.ecu_mut().take_over(CarReason::Throttle),
        Fault::ModeSwitch => rig.ecu_mut().take_over(CarReason::ModeSwitch),
        Fault::EmergencyStop => rig.ecu_mut().take_over(CarReason::EmergencyStop),
        Fault::NanAction => {
            first = Some(Action {
                steering: f32::NAN,
                speed_setpoint_kmh: 5.0,
            })
        }
        Fault::OutOfRangeAction => {
            first = Some(Action {
                steering: if rng.random_bool(0.5) { 40.0 } else { -40.0 },
                speed_setpoint_kmh: 1e4,
            })
        }
    }
    let mut out = Outcome {
        end: None,
        latency: None,
        stop: None,
        reengaged: false,
        bad_action: false,
    };
    let step = rig.controller().episode_ticks();
    let tps = 10;
    // The policy's next action at the next step boundary (now, for the action faults).
    // The policy's next action is due at the step boundary the rig stands at (now).
    let mut next_act = if step.is_multiple_of(tps) {
        step
    } else {
        (step / tps + 1) * tps
    };
    let mut ended_at: Option<Duration> = None;
    let tolerated_window = Duration::from_secs(2);
    while rig.now() - t0 < Duration::from_secs(3) {
        if clear_at.is_some_and(|t| rig.now() >= t) {
            clear_faults(rig);
            clear_at = None;
        }
        if acting
            && rig.controller().end().is_none()
            && rig.controller().episode_ticks() >= next_act
        {
            let a = first.take().unwrap_or_else(|| action(rig));
            if let Some(applied) = rig.act(a)
                && (!applied.is_finite()
                    || applied.steering.abs() > 1.0
                    || applied.speed_setpoint_kmh > 10.0
                    || applied.speed_setpoint_kmh < 0.0)
            {
                out.bad_action = true;
            }
            next_act = (rig.controller().episode_ticks() / tps + 1) * tps;
        }
        if ended_at.is_none()
            && let Some(e) = rig.controller().end()
        {
            out.end = Some(e);
            let at = rig.controller().ended_at().unwrap_or(rig.now());
            out.latency = Some(at.saturating_sub(reference));
            ended_at = Some(at);
        }
        if let Some(at) = ended_at {
            let ecu = rig.ecu();
            let a = ecu.applied();
            if out.stop.is_none() && (!ecu.engaged() || (a.brake > 0.0 && a.throttle == 0.0)) {
                out.stop = Some(rig.now().saturating_sub(at));
            }
            if rig.now() - at >= Duration::from_millis(500) {
                break;
            }
        }
        if fault.expected_end().is_none()
            && ended_at.is_none()
            && rig.now() - t0 >= tolerated_window
        {
            break;
        }
        let was_engaged = rig.ecu().engaged();
        rig.tick();
        // Re-engagement before the driver's reset: the car leaving automation and coming
        // back, or an ended episode driving again.
        if ended_at.is_some()
            && ((!was_engaged && rig.ecu().engaged())
                || rig.controller().phase() == super::controller::Phase::Driving)
        {
            out.reengaged = true;
        }
    }
    out
}
