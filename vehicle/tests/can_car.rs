//! The CAN car end to end on the in-process bus: l2d's controller and watchdog, the frames,
//! and the simulated drive-by-wire ECU driving the simulator, in lock-step simulated time.

use std::sync::Arc;
use std::time::Duration;

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::can::candump::read_log;
use l2d_vehicle::can::controller::Phase;
use l2d_vehicle::can::protocol::{self, CarReason, Decoder, Message, Node, SysState};
use l2d_vehicle::can::{CanConfig, CanFrame, CanVehicle, Transport};
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use l2d_vehicle::{Action, DisengageReason, EpisodeEnd, EpisodeKind, Vehicle, WatchdogReason};

const SEED: u64 = 11;
const TICK: Duration = Duration::from_millis(10);

fn can_sim(log: Option<&std::path::Path>) -> CanVehicle {
    let can = CanConfig {
        interface: "sim".into(),
        log: log.map(|p| p.display().to_string()),
        ..Default::default()
    };
    CanVehicle::new(
        &can,
        &ControlConfig::default(),
        &CameraConfig::default(),
        &SimConfig::default(),
        SEED,
    )
    .unwrap()
}

fn go(speed: f32) -> Action {
    Action {
        steering: 0.0,
        speed_setpoint_kmh: speed,
    }
}

/// Drive `steps` policy steps (or until the end) with `action`; the distance and the end.
fn drive(v: &mut dyn Vehicle, action: Action, steps: usize) -> (f32, Option<EpisodeEnd>) {
    let mut d = 0.0;
    for _ in 0..steps {
        let s = v.step(action).unwrap();
        d += s.reward_m;
        if s.end.is_some() {
            return (d, s.end);
        }
    }
    (d, None)
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("l2d-can-car-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn a_zero_policy_drive_matches_the_direct_simulator_within_a_metre() {
    for kind in [
        EpisodeKind::Test { start_m: 0.0 },
        EpisodeKind::Train { episode: 3 },
        EpisodeKind::Test { start_m: 60.0 },
    ] {
        let mut direct = SimVehicle::new(
            &SimConfig::default(),
            &CameraConfig::default(),
            &ControlConfig::default(),
            SEED,
        );
        direct.wait_for_reset(kind).unwrap();
        let (d_direct, end_direct) = drive(&mut direct, go(8.0), 5000);
        let mut can = can_sim(None);
        can.wait_for_reset(kind).unwrap();
        let (d_can, end_can) = drive(&mut can, go(8.0), 5000);
        eprintln!(
            "{kind:?}: direct {d_direct:.2} m ({end_direct:?}), CAN {d_can:.2} m ({end_can:?})"
        );
        assert!(
            d_direct > 5.0,
            "the zero policy drives somewhere: {d_direct}"
        );
        assert!(
            (d_direct - d_can).abs() < 1.0,
            "{kind:?}: direct {d_direct} m, over CAN {d_can} m"
        );
        // The simulated driver's takeover arrives as a steering override; route and time
        // ends are the same.
        match end_direct.unwrap() {
            EpisodeEnd::Disengaged(_) => assert_eq!(
                end_can,
                Some(EpisodeEnd::Disengaged(DisengageReason::SteeringOverride))
            ),
            other => assert_eq!(end_can, Some(other)),
        }
        let link = can.status().link.unwrap();
        assert_eq!(link.interface, "sim");
        assert_eq!(link.decode_errors, 0);
        can.stop().unwrap();
        assert!(!can.status().link.unwrap().engaged);
    }
}

/// A lane keeper on the simulator's ground truth (steering +1 is right; an offset or heading
/// to the right asks for a left turn).
fn keep_lane(v: &mut dyn Vehicle, kind: EpisodeKind) -> (f32, Option<EpisodeEnd>, usize) {
    v.wait_for_reset(kind).unwrap();
    let (mut d, mut action, mut steps) = (0.0, go(9.0), 0);
    loop {
        let s = v.step(action).unwrap();
        steps += 1;
        d += s.reward_m;
        if s.end.is_some() || steps > 3000 {
            return (d, s.end, steps);
        }
        let t = s.truth.expect("the simulated car has ground truth");
        action.steering = (-0.6 * t.lateral_offset_m - 2.0 * t.heading_error_rad).clamp(-1.0, 1.0);
    }
}

#[test]
fn a_steering_drive_over_can_matches_the_direct_simulator() {
    let mut direct = SimVehicle::new(
        &SimConfig::default(),
        &CameraConfig::default(),
        &ControlConfig::default(),
        SEED,
    );
    let mut can = can_sim(None);
    for kind in [
        EpisodeKind::Test { start_m: 0.0 },
        EpisodeKind::Test { start_m: 150.0 },
    ] {
        let (d_direct, end_direct, n_direct) = keep_lane(&mut direct, kind);
        let (d_can, end_can, n_can) = keep_lane(&mut can, kind);
        eprintln!(
            "{kind:?}: direct {d_direct:.2} m in {n_direct} steps ({end_direct:?}), \
             CAN {d_can:.2} m in {n_can} steps ({end_can:?})"
        );
        assert_eq!(end_direct, Some(EpisodeEnd::RouteComplete));
        assert_eq!(end_can, Some(EpisodeEnd::RouteComplete));
        assert!(
            (d_direct - d_can).abs() < 1.0,
            "direct {d_direct} m, CAN {d_can} m"
        );
        assert!(n_direct.abs_diff(n_can) <= 2, "{n_direct} vs {n_can} steps");
    }
}

/// `sim.train_on_test_route` over CAN: a training episode is the 250 m test route, as on the
/// direct simulator.
#[test]
fn training_on_the_test_route_over_can_completes_the_route() {
    let sim = SimConfig {
        train_on_test_route: true,
        ..Default::default()
    };
    let (cam, ctl) = (CameraConfig::default(), ControlConfig::default());
    let can = CanConfig {
        interface: "sim".into(),
        ..Default::default()
    };
    let mut can = CanVehicle::new(&can, &ctl, &cam, &sim, SEED).unwrap();
    let mut direct = SimVehicle::new(&sim, &cam, &ctl, SEED);
    let train = EpisodeKind::Train { episode: 2 };
    let (d_direct, end_direct, _) = keep_lane(&mut direct, train);
    let (d_can, end_can, _) = keep_lane(&mut can, train);
    assert_eq!(end_direct, Some(EpisodeEnd::RouteComplete));
    assert_eq!(end_can, Some(EpisodeEnd::RouteComplete));
    assert!((d_direct - 250.0).abs() < 1.0, "direct {d_direct} m");
    assert!(
        (d_can - d_direct).abs() < 1.0,
        "direct {d_direct} m, CAN {d_can} m"
    );
}

#[test]
fn the_link_status_shows_rates_and_engagement() {
    let mut v = can_sim(None);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    drive(&mut v, go(5.0), 20);
    let link = v.status().link.unwrap();
    // Three frames each way per 10 ms tick.
    assert!((link.rx_frames_per_s - 300.0).abs() < 10.0, "{link:?}");
    assert!((link.tx_frames_per_s - 300.0).abs() < 10.0, "{link:?}");
    assert!(link.engaged);
    assert_eq!(v.status().description, "can sim (simulated ECU, lock-step)");
}

#[test]
fn a_stalled_policy_stops_the_car_within_200_ms_of_simulated_time() {
    let dir = tmp("stall");
    let log = dir.join("bus.log");
    let mut v = can_sim(Some(&log));
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let (d, end) = drive(&mut v, go(8.0), 30);
    assert!(end.is_none() && d > 2.0);
    let rig = v.rig().unwrap();
    let last_action = rig.controller().action_time().unwrap();
    let speed_before = rig.controller().speed_kmh();
    assert!(speed_before > 5.0);
    // The policy stalls: simulated time goes on without a new action.
    rig.run_for(Duration::from_secs(3));
    let c = rig.controller();
    assert_eq!(
        c.end(),
        Some(EpisodeEnd::Watchdog(WatchdogReason::PolicyStale))
    );
    let stopped_at = c.ended_at().unwrap();
    assert!(
        stopped_at - last_action <= Duration::from_millis(200),
        "the watchdog fired {:?} after the last action",
        stopped_at - last_action
    );
    assert!(stopped_at - last_action >= Duration::from_millis(190));
    assert_eq!(
        rig.ecu().world().unwrap().speed_kmh(),
        0.0,
        "the car stopped"
    );
    // The next step reports the end (and a step after that is refused).
    let s = v.step(go(8.0)).unwrap();
    assert_eq!(
        s.end,
        Some(EpisodeEnd::Watchdog(WatchdogReason::PolicyStale))
    );
    assert!(v.step(go(8.0)).is_err());
    v.stop().unwrap();
    drop(v);
    // On the wire: from the watchdog's tick on, no throttle, the brake, heartbeat STOPPING
    // with reason POLICY_STALE.
    let recs = read_log(&log).unwrap();
    let t0 = recs[0].time_us;
    let mut after = 0;
    for r in &recs {
        let t = Duration::from_micros(r.time_us - t0);
        let Ok(d) = protocol::parse(&r.frame) else {
            panic!("bad frame in the log: {}", r.frame)
        };
        match d.msg {
            Message::PedalCmd(p) if t > stopped_at && t < stopped_at + Duration::from_secs(1) => {
                assert_eq!(p.throttle_pct, 0.0);
                assert_eq!(p.brake_pct, 50.0);
                after += 1;
            }
            Message::Heartbeat(h)
                if t > stopped_at + TICK && t < stopped_at + Duration::from_millis(500) =>
            {
                assert_eq!(h.state, SysState::Stopping);
                assert_eq!(h.stop_reason, protocol::StopReason::PolicyStale);
            }
            _ => {}
        }
    }
    assert!(after > 50, "{after} pedal commands after the stop");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn silent_telemetry_stops_the_car_within_100_ms() {
    let mut v = can_sim(None);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    drive(&mut v, go(8.0), 20);
    let rig = v.rig().unwrap();
    let car = rig.car_bus();
    car.set_muted(true);
    let muted_at = rig.now();
    let s = v.step(go(8.0)).unwrap();
    assert_eq!(
        s.end,
        Some(EpisodeEnd::Watchdog(WatchdogReason::TelemetryStale))
    );
    let rig = v.rig().unwrap();
    let fired = rig.controller().ended_at().unwrap() - muted_at;
    assert!(fired <= Duration::from_millis(100), "{fired:?}");
    // The car itself keeps getting the stop command.
    rig.run_for(Duration::from_secs(3));
    assert_eq!(rig.ecu().world().unwrap().speed_kmh(), 0.0);
    car.set_muted(false);
    v.stop().unwrap();
}

#[test]
fn a_stale_camera_stops_the_car() {
    let mut v = can_sim(None);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    drive(&mut v, go(8.0), 20);
    let rig = v.rig().unwrap();
    let last_frame = rig.controller().frame().unwrap().time;
    rig.ecu_mut().freeze_camera(true);
    let (_, end) = drive(&mut v, go(8.0), 10);
    assert_eq!(end, Some(EpisodeEnd::Watchdog(WatchdogReason::CameraStale)));
    let rig = v.rig().unwrap();
    let fired = rig.controller().ended_at().unwrap() - last_frame;
    assert_eq!(fired, Duration::from_millis(200), "camera age at the stop");
}

#[test]
fn a_takeover_ends_the_episode_within_one_tick() {
    for (reason, want) in [
        (CarReason::Brake, DisengageReason::Brake),
        (CarReason::Throttle, DisengageReason::Throttle),
        (CarReason::ModeSwitch, DisengageReason::ModeSwitch),
        (CarReason::EmergencyStop, DisengageReason::EmergencyStop),
        (CarReason::Fault, DisengageReason::CarFault),
    ] {
        let mut v = can_sim(None);
        v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
            .unwrap();
        drive(&mut v, go(8.0), 15);
        let rig = v.rig().unwrap();
        let t = rig.now();
        rig.ecu_mut().take_over(reason);
        // One tick: the ECU disengages during it, the controller sees it at its end.
        rig.tick();
        assert!(!rig.ecu().engaged());
        assert_eq!(rig.controller().end(), Some(EpisodeEnd::Disengaged(want)));
        assert_eq!(rig.controller().ended_at(), Some(t + TICK));
        let s = v.step(go(8.0)).unwrap();
        assert_eq!(s.end, Some(EpisodeEnd::Disengaged(want)));
        v.stop().unwrap();
    }
}

#[test]
fn wait_for_reset_waits_for_the_car_to_re_engage() {
    let mut v = can_sim(None);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let (_, end) = drive(&mut v, go(8.0), 5000);
    assert!(matches!(end, Some(EpisodeEnd::Disengaged(_))), "{end:?}");
    v.stop().unwrap();
    let rig = v.rig().unwrap();
    assert_eq!(rig.controller().phase(), Phase::Off);
    // The safety driver takes 4 s to reset the car and re-engage.
    rig.ecu_mut().set_engage_delay(Duration::from_secs(4));
    let before = rig.now();
    let obs = v
        .wait_for_reset(EpisodeKind::Test { start_m: 12.0 })
        .unwrap();
    let rig = v.rig().unwrap();
    let waited = rig.now() - before;
    assert!(
        waited >= Duration::from_secs(4),
        "returned after {waited:?}"
    );
    assert!(waited < Duration::from_secs(5), "returned after {waited:?}");
    assert!(rig.ecu().engaged());
    assert_eq!(rig.controller().phase(), Phase::Engaged);
    assert_eq!(obs.speed_kmh, 0.0);
    let truth = rig.ecu().world().unwrap().truth();
    assert!((truth.progress_m - 12.0).abs() < 0.01);
    // Then it drives again.
    let (d, _) = drive(&mut v, go(8.0), 20);
    assert!(d > 1.0);
}

#[test]
fn after_route_complete_a_reset_brings_the_car_to_rest_before_leaving_automation() {
    let dir = tmp("route");
    let log = dir.join("bus.log");
    let mut v = can_sim(Some(&log));
    let (_, end, _) = keep_lane(&mut v, EpisodeKind::Test { start_m: 235.0 });
    assert_eq!(end, Some(EpisodeEnd::RouteComplete));
    let rig = v.rig().unwrap();
    assert!(
        rig.ecu().engaged(),
        "route complete: still engaged, braking"
    );
    assert!(rig.controller().speed_kmh() > 5.0);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    drop(v);
    // On the wire: l2d brakes to rest, then asks to leave automation; the car disengages
    // with reason REQUESTED at a standstill, and engages again after the reset.
    let (mut speed, mut left, mut reengaged) = (f32::NAN, None, false);
    let mut was_engaged = false;
    for r in read_log(&log).unwrap() {
        match protocol::parse(&r.frame).unwrap().msg {
            Message::WheelSpeed(w) => speed = w.mean_kmh(),
            Message::DbwState(s) => {
                if was_engaged && !s.engaged && left.is_none() {
                    assert_eq!(s.reason, CarReason::Requested);
                    left = Some(speed);
                }
                if left.is_some() && s.engaged {
                    reengaged = true;
                }
                was_engaged = s.engaged;
            }
            _ => {}
        }
    }
    let left = left.expect("the car left automation");
    assert!(left <= 0.05, "left automation at {left} km/h, not at rest");
    assert!(reengaged);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn wait_for_reset_times_out_naming_what_it_waits_for() {
    let can = CanConfig {
        interface: "sim".into(),
        reset_timeout_s: 30.0,
        ..Default::default()
    };
    let mut v = CanVehicle::new(
        &can,
        &ControlConfig::default(),
        &CameraConfig::default(),
        &SimConfig::default(),
        SEED,
    )
    .unwrap();
    v.rig()
        .unwrap()
        .ecu_mut()
        .set_engage_delay(Duration::from_secs(3600));
    let e = v
        .wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap_err()
        .to_string();
    assert!(e.contains("waited 30 s"), "{e}");
    assert!(e.contains("DBW_STATE 0x090 Engaged=1"), "{e}");
    assert!(e.contains("disengaged"), "{e}");
}

#[test]
fn bad_frames_on_the_bus_are_counted_and_change_nothing() {
    let mut v = can_sim(None);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    drive(&mut v, go(8.0), 10);
    let mut car = v.rig().unwrap().car_bus();
    // A forged "disengaged (brake)" with a bad checksum, a short frame, an unknown id, and a
    // wheel speed of 300 km/h with a valid checksum.
    let mut forged = protocol::encode(
        &Message::DbwState(protocol::DbwState {
            engaged: false,
            ready: false,
            reason: CarReason::Brake,
        }),
        0,
    )
    .unwrap();
    forged.data[7] ^= 0x55;
    car.send(&forged).unwrap();
    car.send(&CanFrame::new(0x0B0, &[1, 2, 3])).unwrap();
    car.send(&CanFrame::new(0x321, &[0; 8])).unwrap();
    let mut fast = CanFrame::new(0x0B0, &[0; 8]);
    fast.data[0..2].copy_from_slice(&30_000u16.to_le_bytes());
    fast.data[7] = protocol::checksum(0x0B0, &fast.data);
    car.send(&fast).unwrap();
    let (d, end) = drive(&mut v, go(8.0), 10);
    assert_eq!(end, None, "the episode goes on");
    assert!(d > 1.0);
    let rig = v.rig().unwrap();
    let stats = *rig.controller().decoder().stats();
    use protocol::DecodeErrorKind::*;
    assert_eq!(stats.get(BadChecksum), 1);
    assert_eq!(stats.get(WrongLength), 1);
    assert_eq!(stats.get(UnknownId), 1);
    // The 300 km/h frame is refused as out of range, or as a counter error when it
    // collides with the ECU's own sequence: either way it is not a speed.
    assert_eq!(stats.get(OutOfRange) + stats.get(BadCounter), 2, "{stats}");
    assert!(rig.controller().speed_kmh() < 10.0);
    assert_eq!(v.status().link.unwrap().decode_errors, stats.total());
}

#[test]
fn a_nan_action_stops_the_car() {
    let mut v = can_sim(None);
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    drive(&mut v, go(8.0), 20);
    let s = v
        .step(Action {
            steering: f32::NAN,
            speed_setpoint_kmh: 5.0,
        })
        .unwrap();
    assert_eq!(s.end, Some(EpisodeEnd::InvalidAction));
    assert!(s.applied.is_finite());
    v.rig().unwrap().run_for(Duration::from_secs(3));
    assert_eq!(v.rig().unwrap().ecu().world().unwrap().speed_kmh(), 0.0);
    v.stop().unwrap();
}

#[test]
fn the_candump_log_holds_every_frame_both_ways_and_is_deterministic() {
    let dir = tmp("log");
    let mut logs = Vec::new();
    for run in 0..2 {
        let log = dir.join(format!("run{run}.log"));
        let mut v = can_sim(Some(&log));
        v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
            .unwrap();
        drive(&mut v, go(8.0), 50);
        v.stop().unwrap();
        drop(v);
        logs.push(read_log(&log).unwrap());
    }
    let (a, b) = (&logs[0], &logs[1]);
    assert!(a.len() > 50 * 10 * 6, "{} lines", a.len());
    let frames = |l: &Vec<l2d_vehicle::can::candump::LogRecord>| {
        let t0 = l[0].time_us;
        l.iter()
            .map(|r| (r.time_us - t0, r.frame))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        frames(a),
        frames(b),
        "same seed, same frames at the same times"
    );
    // Every frame follows the protocol, counters in sequence, from both nodes.
    let mut l2d = Decoder::new(Node::L2d);
    let mut dbw = Decoder::new(Node::Dbw);
    let mut senders = [0usize; 2];
    for r in a {
        assert_eq!(r.interface, "sim");
        let sender = protocol::parse(&r.frame).unwrap().msg.spec().sender;
        let d = if sender == Node::Dbw {
            senders[1] += 1;
            &mut l2d
        } else {
            senders[0] += 1;
            &mut dbw
        };
        d.decode(&r.frame).unwrap();
    }
    assert!(senders[0] > 1000 && senders[1] > 1000, "{senders:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn steering_right_is_a_negative_angle_on_the_wire() {
    let dir = tmp("steer");
    let log = dir.join("bus.log");
    let mut v = can_sim(Some(&log));
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let right = Action {
        steering: 0.5,
        speed_setpoint_kmh: 5.0,
    };
    let s = drive_steps(&mut v, right, 15);
    assert!(s.obs.steering > 0.45, "measured {}", s.obs.steering);
    v.stop().unwrap();
    drop(v);
    let max_deg = SimConfig::default().dynamics.max_steer_rad().to_degrees();
    let cmds: Vec<f32> = read_log(&log)
        .unwrap()
        .iter()
        .filter_map(|r| match protocol::parse(&r.frame).unwrap().msg {
            Message::SteerCmd(c) => Some(c.angle_deg),
            _ => None,
        })
        .collect();
    let want = -0.5 * max_deg;
    assert!(
        cmds.iter().any(|a| (a - want).abs() < 0.006),
        "no STEER_CMD of {want} deg among {:?}",
        &cmds[cmds.len() - 5..]
    );
    assert!(cmds.iter().all(|a| *a <= 0.0));
    std::fs::remove_dir_all(&dir).ok();
}

fn drive_steps(v: &mut dyn Vehicle, action: Action, steps: usize) -> l2d_vehicle::Step {
    let mut last = None;
    for _ in 0..steps {
        let s = v.step(action).unwrap();
        assert_eq!(s.end, None);
        last = Some(s);
    }
    last.unwrap()
}

/// The real-time path: the controller on its own 100 Hz thread over a transport (here the
/// in-process bus, with the simulated ECU on a second real-time thread). Runs a few seconds
/// of wall-clock time; the timeouts are relaxed so a loaded machine does not trip them.
#[test]
fn the_real_time_controller_thread_drives_and_its_watchdog_fires() {
    use l2d_vehicle::can::SimBus;
    use l2d_vehicle::can::ecu::SimEcu;
    use l2d_vehicle::clock::{Clock, RealClock};
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicBool, Ordering};

    let clock = Arc::new(RealClock::new());
    let (l2d_end, mut car_end) =
        SimBus::pair_with_clock("vcan-test", Some(clock.clone() as Arc<dyn Clock>));
    let ecu = Arc::new(Mutex::new(SimEcu::new(
        &SimConfig::default(),
        &CameraConfig::default(),
        SEED,
        clock.clone(),
        Duration::from_millis(100),
    )));
    let camera = ecu.lock().unwrap().camera();
    let stop = Arc::new(AtomicBool::new(false));
    let ecu_thread = {
        let (ecu, stop, clock) = (ecu.clone(), stop.clone(), clock.clone());
        std::thread::spawn(move || {
            let mut next = clock.now();
            while !stop.load(Ordering::SeqCst) {
                ecu.lock().unwrap().tick(TICK, &mut car_end);
                next += TICK;
                if let Some(w) = next.checked_sub(clock.now()) {
                    std::thread::sleep(w);
                }
            }
        })
    };
    let can = CanConfig {
        interface: "vcan-test".into(),
        telemetry_timeout_ms: 1000,
        camera_timeout_ms: 1000,
        policy_timeout_ms: 300,
        ..Default::default()
    };
    let mut v = CanVehicle::with_transport(
        &can,
        &ControlConfig::default(),
        &CameraConfig::default(),
        Box::new(l2d_end),
        camera,
        clock.clone(),
    )
    .unwrap();
    assert_eq!(v.status().description, "can vcan-test");
    assert!(v.rig().is_none());
    // The safety driver has placed the car; l2d waits for the engagement.
    ecu.lock()
        .unwrap()
        .reset(EpisodeKind::Test { start_m: 0.0 });
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    assert!(ecu.lock().unwrap().engaged());
    let started = clock.now();
    let (d, end) = drive(&mut v, go(8.0), 20);
    let took = clock.now() - started;
    assert_eq!(end, None);
    assert!(d > 0.5, "drove {d} m");
    assert!(
        took >= Duration::from_millis(1900),
        "20 policy steps took {took:?}"
    );
    let link = v.status().link.unwrap();
    assert!(link.engaged && link.rx_frames_per_s > 100.0, "{link:?}");
    // The agent stalls for a second: the controller stops the car on its own.
    std::thread::sleep(Duration::from_secs(1));
    let s = v.step(go(8.0)).unwrap();
    assert_eq!(
        s.end,
        Some(EpisodeEnd::Watchdog(WatchdogReason::PolicyStale))
    );
    v.stop().unwrap();
    assert!(!ecu.lock().unwrap().engaged());
    assert_eq!(ecu.lock().unwrap().reason(), CarReason::Requested);
    drop(v);
    stop.store(true, Ordering::SeqCst);
    ecu_thread.join().unwrap();
}

/// Dropping a real-time car brings it to rest and out of automation (REQUESTED), however
/// long the brakes take, instead of leaving it to the ECU's command timeout.
#[test]
fn dropping_a_real_time_car_stops_it_before_the_thread_ends() {
    use l2d_vehicle::can::SimBus;
    use l2d_vehicle::can::ecu::SimEcu;
    use l2d_vehicle::clock::{Clock, RealClock};
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicBool, Ordering};

    let clock = Arc::new(RealClock::new());
    let (l2d_end, mut car_end) =
        SimBus::pair_with_clock("vcan-drop", Some(clock.clone() as Arc<dyn Clock>));
    let ecu = Arc::new(Mutex::new(SimEcu::new(
        &SimConfig::default(),
        &CameraConfig::default(),
        SEED,
        clock.clone(),
        Duration::from_millis(100),
    )));
    let camera = ecu.lock().unwrap().camera();
    let stop = Arc::new(AtomicBool::new(false));
    let ecu_thread = {
        let (ecu, stop, clock) = (ecu.clone(), stop.clone(), clock.clone());
        std::thread::spawn(move || {
            let mut next = clock.now();
            while !stop.load(Ordering::SeqCst) {
                ecu.lock().unwrap().tick(TICK, &mut car_end);
                next += TICK;
                if let Some(w) = next.checked_sub(clock.now()) {
                    std::thread::sleep(w);
                }
            }
        })
    };
    // Gentle brakes: from 9 km/h the stop takes well over the 500 ms the old drop waited.
    let can = CanConfig {
        interface: "vcan-drop".into(),
        telemetry_timeout_ms: 1000,
        camera_timeout_ms: 1000,
        policy_timeout_ms: 300,
        stop_brake: 0.1,
        ..Default::default()
    };
    let mut v = CanVehicle::with_transport(
        &can,
        &ControlConfig::default(),
        &CameraConfig::default(),
        Box::new(l2d_end),
        camera,
        clock.clone(),
    )
    .unwrap();
    ecu.lock()
        .unwrap()
        .reset(EpisodeKind::Test { start_m: 0.0 });
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let (_, end) = drive(&mut v, go(9.0), 40);
    assert_eq!(end, None);
    let speed = ecu.lock().unwrap().world().unwrap().speed_kmh();
    assert!(speed > 6.0, "{speed} km/h");
    drop(v);
    let e = ecu.lock().unwrap();
    assert!(!e.engaged());
    assert_eq!(
        e.reason(),
        CarReason::Requested,
        "left automation at l2d's request"
    );
    drop(e);
    stop.store(true, Ordering::SeqCst);
    ecu_thread.join().unwrap();
}
