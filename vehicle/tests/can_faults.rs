//! The CAN car's reactions to faults, in lock-step simulated time on the in-process bus:
//! the ECU's command timeout, wheel-speed plausibility, link faults, stale frames after a
//! stall, the watchdog outside the driving phase, the hold after an episode's end, and a
//! frozen camera.

use std::time::Duration;

use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::can::controller::{Begin, Phase};
use l2d_vehicle::can::ecu::{COMMAND_TIMEOUT, EcuFaults};
use l2d_vehicle::can::protocol::{CarReason, ids};
use l2d_vehicle::can::{CanConfig, CanVehicle, LinkFaults, SimRig};
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::SimConfig;
use l2d_vehicle::{Action, EpisodeEnd, EpisodeKind, Vehicle, WatchdogReason};

const SEED: u64 = 11;
const TICK: Duration = Duration::from_millis(10);

fn can_sim() -> CanVehicle {
    let can = CanConfig {
        interface: "sim".into(),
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

/// A car driving at about 8 km/h, 3 s into a test episode.
fn driving() -> CanVehicle {
    let mut v = can_sim();
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    for _ in 0..30 {
        assert_eq!(v.step(go(8.0)).unwrap().end, None);
    }
    assert!(v.rig().unwrap().controller().speed_kmh() > 6.0);
    v
}

/// Tick until the ECU disengages (at most 1 s); the time it did.
fn until_disengaged(rig: &mut SimRig) -> Duration {
    let start = rig.now();
    while rig.ecu().engaged() {
        assert!(rig.now() - start < Duration::from_secs(1), "still engaged");
        rig.tick();
        // The policy keeps acting, so only the ECU's own checks can disengage it.
        rig.act(go(8.0));
    }
    rig.now()
}

/// The ECU's command timeout, the backstop for a dead host: l2d's end of the bus goes
/// silent, one command message stops, or a message's counter freezes; the ECU disengages
/// with COMMAND_TIMEOUT 100 to 110 ms after the last good frame.
#[test]
fn the_ecu_times_out_100_to_110_ms_after_the_last_good_command() {
    let variants: [(&str, LinkFaults); 4] = [
        (
            "muted",
            LinkFaults {
                mute: true,
                ..Default::default()
            },
        ),
        (
            "PEDAL_CMD stops",
            LinkFaults {
                drop_ids: vec![ids::PEDAL_CMD],
                ..Default::default()
            },
        ),
        (
            "STEER_CMD counter frozen",
            LinkFaults {
                freeze_counter_ids: vec![ids::STEER_CMD],
                ..Default::default()
            },
        ),
        (
            "heartbeat checksum bad",
            LinkFaults {
                bad_crc_ids: vec![ids::L2D_HEARTBEAT],
                ..Default::default()
            },
        ),
    ];
    for (name, faults) in variants {
        let mut v = driving();
        let rig = v.rig().unwrap();
        // l2d's frames of the tick that just ended are the last good ones.
        let last_good = rig.now() - TICK;
        rig.l2d_bus().set_faults(faults);
        let at = until_disengaged(rig);
        let after = at - last_good;
        eprintln!("{name}: disengaged {after:?} after the last good frame");
        assert_eq!(rig.ecu().reason(), CarReason::CommandTimeout, "{name}");
        assert!(
            after >= COMMAND_TIMEOUT && after <= COMMAND_TIMEOUT + TICK,
            "{name}: {after:?}"
        );
        // l2d sees the car's report within the same tick.
        assert_eq!(
            rig.controller().end(),
            Some(EpisodeEnd::Disengaged(
                l2d_vehicle::DisengageReason::CarFault
            )),
            "{name}"
        );
        assert_eq!(rig.ecu().world().unwrap().speed_kmh(), 0.0);
    }
}

/// A wheel-speed sensor stuck at 0 that still sends valid frames: the speed limit would
/// never fire and the PID would ask for full throttle. The plausibility check ends the
/// episode within 200 ms whichever way it fails.
#[test]
fn implausible_wheel_speeds_end_the_episode_within_200_ms() {
    let stuck = |l: Option<f32>, r: Option<f32>| EcuFaults {
        stuck_left_kmh: l,
        stuck_right_kmh: r,
    };
    for (name, faults) in [
        ("both at 0 while moving", stuck(Some(0.0), Some(0.0))),
        ("left at 0 while moving", stuck(Some(0.0), None)),
        ("right at 20 km/h", stuck(None, Some(20.0))),
    ] {
        let mut v = driving();
        let rig = v.rig().unwrap();
        let t0 = rig.now();
        rig.ecu_mut().set_faults(faults);
        let s = (0..5)
            .map(|_| v.step(go(8.0)).unwrap())
            .find(|s| s.end.is_some());
        let end = s.map(|s| s.end.unwrap());
        assert_eq!(
            end,
            Some(EpisodeEnd::Watchdog(WatchdogReason::WheelSpeedImplausible)),
            "{name}"
        );
        let rig = v.rig().unwrap();
        let took = rig.controller().ended_at().unwrap() - t0;
        eprintln!("{name}: ended {took:?} after the fault");
        assert!(took <= Duration::from_millis(200), "{name}: {took:?}");
    }
    // Stuck at 0 from rest: the throttle pushes and the wheels "do not turn".
    let mut v = can_sim();
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let rig = v.rig().unwrap();
    rig.ecu_mut().set_faults(stuck(Some(0.0), Some(0.0)));
    let t0 = rig.now();
    let mut end = None;
    for _ in 0..10 {
        end = v.step(go(8.0)).unwrap().end;
        if end.is_some() {
            break;
        }
    }
    assert_eq!(
        end,
        Some(EpisodeEnd::Watchdog(WatchdogReason::WheelSpeedImplausible))
    );
    let rig = v.rig().unwrap();
    let took = rig.controller().ended_at().unwrap() - t0;
    eprintln!("stuck from rest: ended {took:?} after the first action");
    assert!(took <= Duration::from_millis(200), "{took:?}");
    rig.run_for(Duration::from_secs(3));
    assert!(rig.ecu().world().unwrap().speed_kmh() < 0.01);
}

/// Frames that waited in the queue while the controller stalled carry their arrival time:
/// after the car goes silent, the watchdog fires 100 ms after its last frame even when the
/// controller only read that frame 90 ms late.
#[test]
fn frames_read_late_after_a_stall_are_not_fresh() {
    let mut v = driving();
    let rig = v.rig().unwrap();
    rig.act(go(8.0));
    // The car's last frames go out in this ECU tick; then it falls silent.
    rig.stall(TICK);
    let last_frame = rig.now();
    rig.car_bus().set_muted(true);
    rig.stall(Duration::from_millis(80));
    rig.act(go(8.0));
    let start = rig.now();
    while rig.controller().end().is_none() {
        assert!(rig.now() - start < Duration::from_millis(500));
        rig.tick();
    }
    assert_eq!(
        rig.controller().end(),
        Some(EpisodeEnd::Watchdog(WatchdogReason::TelemetryStale))
    );
    let fired = rig.controller().ended_at().unwrap() - last_frame;
    assert!(fired <= Duration::from_millis(100), "{fired:?}");
}

/// Engaged and waiting for the policy's first action, the car and the link are watched too.
#[test]
fn silent_telemetry_before_the_first_action_ends_the_episode() {
    let mut v = can_sim();
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let rig = v.rig().unwrap();
    assert_eq!(rig.controller().phase(), Phase::Engaged);
    let t0 = rig.now();
    rig.car_bus().set_muted(true);
    rig.run_for(Duration::from_millis(300));
    assert_eq!(
        rig.controller().end(),
        Some(EpisodeEnd::Watchdog(WatchdogReason::TelemetryStale))
    );
    assert!(rig.controller().ended_at().unwrap() - t0 <= Duration::from_millis(100));
    let s = v.step(go(8.0)).unwrap();
    assert_eq!(
        s.end,
        Some(EpisodeEnd::Watchdog(WatchdogReason::TelemetryStale))
    );
}

/// Bus off on l2d's side: l2d ends the episode at once (its frames cannot reach the car),
/// and the ECU's command timeout takes the car out of automation.
#[test]
fn bus_off_ends_the_episode_and_the_ecu_times_out() {
    let mut v = driving();
    let rig = v.rig().unwrap();
    let t0 = rig.now();
    rig.l2d_bus().set_faults(LinkFaults {
        bus_off: true,
        ..Default::default()
    });
    rig.tick();
    assert_eq!(
        rig.controller().end(),
        Some(EpisodeEnd::Watchdog(WatchdogReason::LinkFault))
    );
    assert_eq!(rig.controller().ended_at(), Some(t0 + TICK));
    rig.run_for(Duration::from_millis(150));
    assert!(!rig.ecu().engaged());
    assert_eq!(rig.ecu().reason(), CarReason::CommandTimeout);
}

/// While stopping, only a fresh wheel speed says the car is at rest: a last report of 0
/// followed by silence does not take the car out of automation while it may still roll.
#[test]
fn stopping_does_not_trust_a_stale_wheel_speed() {
    let mut v = driving();
    let s = v
        .step(Action {
            steering: f32::NAN,
            speed_setpoint_kmh: 0.0,
        })
        .unwrap();
    assert_eq!(s.end, Some(EpisodeEnd::InvalidAction));
    let rig = v.rig().unwrap();
    assert!(rig.ecu().world().unwrap().speed_kmh() > 3.0);
    // One report of 0, then the wheel speeds stop arriving.
    rig.ecu_mut().set_faults(EcuFaults {
        stuck_left_kmh: Some(0.0),
        stuck_right_kmh: Some(0.0),
    });
    rig.tick();
    rig.car_bus().set_faults(LinkFaults {
        drop_ids: vec![ids::WHEEL_SPEED],
        ..Default::default()
    });
    rig.ecu_mut().set_faults(EcuFaults::default());
    let now = rig.now();
    rig.controller_mut()
        .request_reset(now, 250.0, Duration::from_secs(180));
    rig.run_for(Duration::from_millis(300));
    assert!(
        matches!(rig.controller().phase(), Phase::Stopping { .. }),
        "{:?}",
        rig.controller().phase()
    );
    assert!(rig.ecu().engaged(), "still braking under automation");
}

/// After the route's end the car brakes, engaged; when the agent does not ask for the next
/// reset in `can.ended_timeout_ms`, l2d brings it to rest and asks to leave automation.
#[test]
fn a_car_left_waiting_after_the_route_end_leaves_automation() {
    let mut v = can_sim();
    v.wait_for_reset(EpisodeKind::Test { start_m: 240.0 })
        .unwrap();
    let mut end = None;
    let mut action = go(8.0);
    for _ in 0..200 {
        let s = v.step(action).unwrap();
        end = s.end;
        if end.is_some() {
            break;
        }
        action = l2d_vehicle::sim::bench::lane_follower(&s.truth.unwrap(), 8.0);
    }
    assert_eq!(end, Some(EpisodeEnd::RouteComplete));
    let rig = v.rig().unwrap();
    let ended = rig.controller().ended_at().unwrap();
    rig.run_for(Duration::from_millis(900));
    assert!(rig.ecu().engaged(), "within the hold: engaged, braking");
    rig.run_for(Duration::from_secs(3));
    assert!(!rig.ecu().engaged());
    assert_eq!(rig.ecu().reason(), CarReason::Requested);
    assert_eq!(rig.controller().phase(), Phase::Off);
    assert!(rig.now() - ended < Duration::from_secs(5));
    // The next reset works from there.
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    assert!(v.step(go(8.0)).unwrap().end.is_none());
}

/// A camera that keeps delivering the same picture on time while the car moves is stale.
#[test]
fn a_camera_repeating_one_picture_stops_the_car() {
    let mut v = driving();
    let rig = v.rig().unwrap();
    let t0 = rig.now();
    rig.ecu_mut().repeat_camera(true);
    let mut end = None;
    for _ in 0..10 {
        end = v.step(go(8.0)).unwrap().end;
        if end.is_some() {
            break;
        }
    }
    assert_eq!(end, Some(EpisodeEnd::Watchdog(WatchdogReason::CameraStale)));
    let took = v.rig().unwrap().controller().ended_at().unwrap() - t0;
    assert!(took <= Duration::from_millis(300), "{took:?}");
}

/// The race of `CanVehicle::step`: an episode that ended just before a step (here, in the
/// same tick) is reported by that step's one request, never refused as "not engaged".
#[test]
fn a_step_after_an_end_between_steps_reports_the_end() {
    let mut v = driving();
    let rig = v.rig().unwrap();
    rig.ecu_mut().take_over(CarReason::Brake);
    rig.tick();
    let now = rig.now();
    let begin = rig.controller_mut().begin_step(now, go(8.0), 10);
    let want = EpisodeEnd::Disengaged(l2d_vehicle::DisengageReason::Brake);
    assert_eq!(begin, Begin::Ended(want));
    let s = v.step(go(8.0)).unwrap();
    assert_eq!(s.end, Some(want));
    assert!(v.step(go(8.0)).is_err());
}

/// Watchdog stops and car faults are not the policy's doing: stored as truncations.
#[test]
fn watchdog_and_car_fault_ends_are_not_terminal() {
    use l2d_vehicle::DisengageReason as D;
    for e in [
        EpisodeEnd::Watchdog(WatchdogReason::PolicyStale),
        EpisodeEnd::Watchdog(WatchdogReason::TelemetryStale),
        EpisodeEnd::Watchdog(WatchdogReason::CameraStale),
        EpisodeEnd::Watchdog(WatchdogReason::WheelSpeedImplausible),
        EpisodeEnd::Watchdog(WatchdogReason::LinkFault),
        EpisodeEnd::Disengaged(D::CarFault),
        EpisodeEnd::RouteComplete,
        EpisodeEnd::TimeLimit,
        EpisodeEnd::Stopped,
    ] {
        assert!(!e.is_terminal(), "{e:?}");
    }
    for e in [
        EpisodeEnd::Disengaged(D::LeftLane),
        EpisodeEnd::Disengaged(D::SteeringOverride),
        EpisodeEnd::Disengaged(D::Brake),
        EpisodeEnd::SpeedLimit,
        EpisodeEnd::InvalidAction,
    ] {
        assert!(e.is_terminal(), "{e:?}");
    }
    // Still disengagements in Table I.
    assert!(EpisodeEnd::Watchdog(WatchdogReason::PolicyStale).is_disengagement());
}

/// A candump log on a full disk (`/dev/full`): the log stops, the car drives on and stops
/// normally (the log is written by its own thread, never by the controller's tick).
#[test]
fn a_can_log_on_a_full_disk_stops_the_log_not_the_car() {
    if !std::path::Path::new("/dev/full").exists() {
        eprintln!("skipped: no /dev/full here");
        return;
    }
    let can = CanConfig {
        interface: "sim".into(),
        log: Some("/dev/full".into()),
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
    v.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    // 60 steps: 3,600 frames, several flushes of the log's buffer into the full disk.
    for _ in 0..60 {
        assert_eq!(v.step(go(8.0)).unwrap().end, None);
    }
    v.stop().unwrap();
}
