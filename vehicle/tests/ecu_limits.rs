//! The simulated ECU as the reference implementation of `dbw.dbc`'s contract: its own
//! limits hold whatever the host sends. Frames are injected with valid counters and
//! checksums, as a misbehaving host would send them.

use std::sync::Arc;
use std::time::Duration;

use l2d_vehicle::EpisodeKind;
use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::can::ecu::{SimEcu, limits};
use l2d_vehicle::can::protocol::{
    CarReason, Decoder, Heartbeat, Message, Node, PedalCmd, Sequencer, SteerCmd, StopReason,
    SysState,
};
use l2d_vehicle::can::{BusEnd, SimBus, Transport};
use l2d_vehicle::clock::{Clock, SimClock};
use l2d_vehicle::sim::SimConfig;

const TICK: Duration = Duration::from_millis(10);

/// A host that sends whatever the test says, correctly framed.
struct Host {
    clock: Arc<SimClock>,
    ecu: SimEcu,
    host: BusEnd,
    car: BusEnd,
    seq: Sequencer,
    rx: Decoder,
}

impl Host {
    fn new() -> Host {
        let clock = Arc::new(SimClock::new(1_700_000_000.0));
        let (host, car) = SimBus::pair_with_clock("sim", Some(clock.clone() as Arc<dyn Clock>));
        let ecu = SimEcu::new(
            &SimConfig::default(),
            &CameraConfig::default(),
            3,
            clock.clone(),
            Duration::from_millis(100),
        );
        Host {
            clock,
            ecu,
            host,
            car,
            seq: Sequencer::new(),
            rx: Decoder::new(Node::L2d),
        }
    }

    /// One tick: send the three command messages, let the ECU run; the car's DBW_STATE.
    fn tick(&mut self, state: SysState, steer_deg: f32, throttle: f32, brake: f32) -> (bool, bool) {
        for m in [
            Message::SteerCmd(SteerCmd {
                angle_deg: steer_deg,
            }),
            Message::PedalCmd(PedalCmd {
                throttle_pct: throttle,
                brake_pct: brake,
            }),
            Message::Heartbeat(Heartbeat {
                state,
                stop_reason: StopReason::None,
            }),
        ] {
            self.host.send(&self.seq.encode(&m).unwrap()).unwrap();
        }
        self.clock.advance(TICK);
        self.ecu.tick(TICK, &mut self.car);
        let mut out = (false, false);
        while let Some(f) = self.host.try_recv().unwrap() {
            if let Message::DbwState(s) = self.rx.decode(&f).unwrap().msg {
                out = (s.engaged, s.ready);
            }
        }
        assert_eq!(
            self.ecu.decoder().stats().total(),
            0,
            "the frames are valid"
        );
        out
    }

    /// Placed and engaged at rest.
    fn engaged() -> Host {
        let mut h = Host::new();
        h.ecu.reset(EpisodeKind::Test { start_m: 0.0 });
        for _ in 0..3 {
            h.tick(SysState::Ready, 0.0, 0.0, 50.0);
        }
        assert!(h.ecu.engaged());
        h
    }

    fn measured_deg(&self) -> f32 {
        -self.ecu.world().unwrap().steering() * self.ecu.max_steer_angle_deg()
    }
}

#[test]
fn the_steering_moves_at_most_one_step_per_frame_from_where_the_wheels_are() {
    let mut h = Host::engaged();
    for i in 0..60 {
        let before = h.measured_deg();
        // A host that asks for full lock at once, then the other way.
        let cmd = if i < 30 { 25.0 } else { -25.0 };
        h.tick(SysState::Driving, cmd, 0.0, 0.0);
        let applied = h.ecu.applied().steer_deg;
        assert!(
            (applied - before).abs() <= limits::STEER_STEP_SLOW_DEG + 1e-4,
            "tick {i}: set-point {applied} from {before}"
        );
        assert!(applied.abs() < 25.0);
    }
    assert!(
        h.measured_deg() < 10.0,
        "the wheels followed, slowly: {}",
        h.measured_deg()
    );
}

#[test]
fn above_ten_km_h_the_steering_step_halves_and_the_throttle_is_capped() {
    assert_eq!(limits::steer_step_deg(12.0), limits::STEER_STEP_FAST_DEG);
    let mut h = Host::engaged();
    h.ecu.world_mut().unwrap().set_speed_mps(12.0 / 3.6);
    let before = h.measured_deg();
    h.tick(SysState::Driving, 20.0, 100.0, 0.0);
    let a = h.ecu.applied();
    assert!((a.steer_deg - before).abs() <= limits::STEER_STEP_FAST_DEG + 1e-4);
    let cap = limits::throttle_cap(12.0);
    assert!((cap - 0.6).abs() < 1e-6);
    assert!(
        a.throttle <= cap + 1e-6,
        "throttle {} over the cap {cap}",
        a.throttle
    );
    // No throttle at all at 15 km/h; the brake always goes through, and wins.
    h.ecu.world_mut().unwrap().set_speed_mps(15.0 / 3.6);
    h.tick(SysState::Driving, 0.0, 100.0, 0.0);
    assert_eq!(h.ecu.applied().throttle, 0.0);
    h.tick(SysState::Driving, 0.0, 100.0, 30.0);
    let a = h.ecu.applied();
    assert_eq!((a.throttle, a.brake), (0.0, 0.3));
}

#[test]
fn over_the_speed_cap_the_ecu_disengages_with_a_fault() {
    let mut h = Host::engaged();
    h.ecu
        .world_mut()
        .unwrap()
        .set_speed_mps((limits::SPEED_CAP_KMH + 0.5) / 3.6);
    let (engaged, _) = h.tick(SysState::Driving, 0.0, 0.0, 0.0);
    assert!(!engaged);
    assert_eq!(h.ecu.reason(), CarReason::Fault);
}

#[test]
fn the_ecu_engages_only_from_ready_at_rest() {
    let mut h = Host::new();
    h.ecu.reset(EpisodeKind::Test { start_m: 0.0 });
    // Heartbeats other than READY never let it engage.
    for state in [SysState::Off, SysState::Driving, SysState::Stopping] {
        for _ in 0..5 {
            assert_eq!(h.tick(state, 0.0, 0.0, 50.0), (false, false), "{state:?}");
        }
    }
    // READY while the car rolls: not ready, not engaged.
    h.ecu.world_mut().unwrap().set_speed_mps(1.0);
    assert_eq!(h.tick(SysState::Ready, 0.0, 0.0, 0.0), (false, false));
    // READY at rest: ready, and the driver engages.
    h.ecu.world_mut().unwrap().set_speed_mps(0.0);
    let (_, ready) = h.tick(SysState::Ready, 0.0, 0.0, 50.0);
    assert!(ready);
    assert!(h.ecu.engaged());
    // After a takeover the mode switch is disarmed until the driver resets the car.
    h.ecu.take_over(CarReason::Brake);
    h.tick(SysState::Driving, 0.0, 0.0, 0.0);
    assert!(!h.ecu.engaged());
    for _ in 0..5 {
        assert_eq!(h.tick(SysState::Ready, 0.0, 0.0, 50.0), (false, false));
    }
    h.ecu.reset(EpisodeKind::Test { start_m: 5.0 });
    h.tick(SysState::Ready, 0.0, 0.0, 50.0);
    assert!(h.ecu.engaged());
    assert!(h.clock.now() > Duration::ZERO);
}
