//! Learning on the simulator: the learner with its default settings, on the default
//! simulator's roads, car, safety driver and reward, learns to keep its lane in a few
//! training episodes and then drives the test route clearly further before its first
//! disengagement than the zero policy (straight ahead at 8 km/h) does on the same route.
//!
//! The state here is the car's true pose relative to the lane (lateral offset, heading
//! error) plus the measured steering and speed, through a small MLP encoder, instead of the
//! camera frame: the same DDPG, replay, noise, termination and reward as from pixels, at a
//! cost that fits CI (about 10 s; the dev profile builds l2d-agent, l2d-vehicle and every
//! dependency at opt-level 3). It catches what breaks learning in the learner, the
//! done/terminal handling or the simulator's reward; learning from pixels is checked by the
//! root crate's `tests/learning_pixels.rs` and measured by `benches/learning.sh`.
//!
//! `cargo test -p l2d-agent --test learning`

use l2d_agent::policy::{ActionScale, ZeroPolicy};
use l2d_agent::{Learner, LearnerConfig, Obs, ObsSpec};
use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use l2d_vehicle::{EpisodeKind, GroundTruth, Observation, Vehicle};

/// The state: lateral offset and heading error (scaled to about ±1 at a disengagement),
/// measured steering, speed over the top set-point.
fn state(truth: Option<GroundTruth>, obs: &Observation, scale: &ActionScale) -> [f32; 4] {
    let t = truth.unwrap_or_default();
    [
        t.lateral_offset_m / 1.5,
        t.heading_error_rad / 0.6,
        obs.steering,
        obs.speed_kmh / scale.max_setpoint_kmh,
    ]
}

/// Drive one episode; training episodes act with exploration noise and remember every
/// transition (terminal at a disengagement). Returns the metres driven.
fn episode(
    veh: &mut SimVehicle,
    learner: &mut Learner,
    kind: EpisodeKind,
    scale: &ActionScale,
) -> f32 {
    let train = matches!(kind, EpisodeKind::Train { .. });
    let obs = veh.wait_for_reset(kind).unwrap();
    let mut s = state(None, &obs, scale);
    learner.begin_episode();
    let mut metres = 0.0;
    loop {
        let a = learner.act(&Obs::vector(&s), train).unwrap();
        let step = veh.step(scale.to_action(&a)).unwrap();
        let s2 = state(step.truth, &step.obs, scale);
        metres += step.reward_m;
        if train {
            let terminal = step.end.is_some_and(|e| e.is_disengagement());
            learner
                .remember(
                    &Obs::vector(&s),
                    &scale.normalise(&step.applied),
                    step.reward_m,
                    &Obs::vector(&s2),
                    terminal,
                )
                .unwrap();
        }
        s = s2;
        if step.end.is_some() {
            return metres;
        }
    }
}

/// Metres the zero policy drives on the test route before its first disengagement.
fn zero_policy_m(veh: &mut SimVehicle) -> f32 {
    let zero = ZeroPolicy { speed_kmh: 8.0 };
    veh.wait_for_reset(EpisodeKind::Test { start_m: 0.0 })
        .unwrap();
    let mut metres = 0.0;
    loop {
        let step = veh.step(zero.act()).unwrap();
        metres += step.reward_m;
        if step.end.is_some() {
            return metres;
        }
    }
}

#[test]
fn ten_training_episodes_drive_further_than_the_zero_policy() {
    const SEED: u64 = 1;
    const EPISODES: u64 = 10;
    let (sim, cam, ctl) = (
        SimConfig::default(),
        CameraConfig::default(),
        ControlConfig::default(),
    );
    let scale = ActionScale {
        max_setpoint_kmh: ctl.max_setpoint_kmh,
    };
    let mut veh = SimVehicle::new(&sim, &cam, &ctl, SEED);
    let zero = zero_policy_m(&mut veh);
    let cfg = LearnerConfig {
        mlp_encoder: vec![64],
        // The LayerNorm is for the conv encoder's features; on these 64 MLP features it
        // hurt (truth-state proxy, seeds 1–5: 2 of 5 drove the route with it, 4 without).
        layer_norm: false,
        // The truth-state figures (README, `LearnerConfig::gamma`) were measured with the
        // paper's 8 hidden units and no policy delay.
        hidden: 8,
        policy_delay: 1,
        ..LearnerConfig::default()
    };
    let spec = ObsSpec {
        image: None,
        scalars: 4,
        action_dim: 2,
    };
    let mut learner = Learner::new(&cfg, spec, SEED).unwrap();
    let mut train_m = vec![];
    for e in 0..EPISODES {
        train_m.push(episode(
            &mut veh,
            &mut learner,
            EpisodeKind::Train { episode: e },
            &scale,
        ));
        learner.end_training_episode();
        if !learner.exploring() {
            learner.optimise(&mut |_| true).unwrap();
        }
    }
    let test = episode(
        &mut veh,
        &mut learner,
        EpisodeKind::Test { start_m: 0.0 },
        &scale,
    );
    assert!(
        test > 2.0 * zero,
        "after {EPISODES} training episodes (metres {train_m:?}) the test drive went \
         {test:.1} m before its first disengagement; the zero policy goes {zero:.1} m"
    );
}
