//! The built-in procedural simulator: roads from a seed ([`road`]), light and weather
//! ([`weather`]), a ground-plane camera renderer ([`render`]), Twizy dynamics
//! ([`dynamics`]), the plant with the simulated safety driver ([`World`]), the
//! [`crate::Vehicle`] built on it ([`SimVehicle`]) and its benchmark ([`mod@bench`]).
//!
//! Layers, bottom up: [`World::tick`] takes raw [`Actuators`] (steering target, throttle,
//! brake) for one controller tick — what a simulated ECU behind CAN drives at 100 Hz.
//! [`SimVehicle`] puts the shared [`crate::control`] code in front of it (action limiter,
//! speed PID) and runs 10 ticks per 100 ms policy step in simulated time.

pub mod bench;
pub mod dynamics;
pub mod noise;
pub mod render;
pub mod road;
pub mod vehicle;
pub mod weather;
pub mod world;

use std::sync::Arc;

use serde::{Deserialize, Serialize};

pub use dynamics::{Actuators, CarState, DynamicsConfig};
pub use road::{Projection, Road, RoadPose, RoadStyle, Traffic};
pub use vehicle::SimVehicle;
pub use weather::{ParseWeatherError, Weather};
pub use world::World;

use crate::EpisodeKind;

/// Settings of the simulator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of the fixed test route; `None` uses the run's seed.
    pub test_route_seed: Option<u64>,
    /// Length of the test route, metres (the paper's road: 250 m).
    pub test_route_length_m: f32,
    /// Seed of the training roads (one new road per training episode); `None` uses the run's seed.
    pub train_road_seed: Option<u64>,
    /// Length of each training road, metres (the episode ends at its end).
    pub train_road_length_m: f32,
    /// Every training episode drives the test route from its start, as in the paper's
    /// real-world experiment (one 250 m road for training and testing), instead of a new
    /// road of `train_road_length_m` each.
    pub train_on_test_route: bool,
    /// Episode time limit, seconds of simulated time.
    pub time_limit_s: f32,
    /// Light and weather for every road; `None`: each road's seed chooses.
    pub weather: Option<Weather>,
    /// Which lane of a two-lane road the car keeps to (`left`, as on the paper's UK road).
    pub traffic: Traffic,
    /// The safety driver takes over when a corner of the car's body is more than this
    /// beyond the edge of its lane, metres.
    pub lane_exit_margin_m: f32,
    /// The same margin in training episodes only, metres (the paper's "conservative
    /// termination": a smaller or negative margin ends a training episode before the car
    /// leaves its lane, and test drives keep `lane_exit_margin_m`); `None`: the same as the
    /// test drives'. Measured after 10 episodes (README): 0 and −0.3 drove fewer unseen
    /// roads clean than `None`, 0.6 as many.
    pub train_lane_exit_margin_m: Option<f32>,
    /// The safety driver takes over when the car points more than this off the road's
    /// direction, degrees.
    pub max_heading_error_deg: f32,
    /// The car's physical parameters (a Renault Twizy).
    pub dynamics: DynamicsConfig,
}

impl SimConfig {
    /// The length of an episode's road: the test route's, or a training road's (the test
    /// route's with `train_on_test_route`).
    pub fn road_length_m(&self, kind: EpisodeKind) -> f32 {
        match kind {
            EpisodeKind::Train { .. } if !self.train_on_test_route => self.train_road_length_m,
            _ => self.test_route_length_m,
        }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            test_route_seed: None,
            test_route_length_m: 250.0,
            train_road_seed: None,
            train_road_length_m: 500.0,
            train_on_test_route: false,
            time_limit_s: 180.0,
            weather: None,
            traffic: Traffic::Left,
            lane_exit_margin_m: 0.25,
            train_lane_exit_margin_m: None,
            max_heading_error_deg: 35.0,
            dynamics: DynamicsConfig::default(),
        }
    }
}

/// Chooses and caches the road of each episode: the fixed test route, and the training
/// road of episode `n`, which depends only on the seed and `n` (so undo + redo replays the
/// same road).
#[derive(Clone, Debug)]
pub struct Routes {
    sim: SimConfig,
    run_seed: u64,
    test: Option<Arc<Road>>,
    last_train: Option<(u64, Arc<Road>)>,
}

impl Routes {
    /// The routes of a run.
    pub fn new(sim: &SimConfig, run_seed: u64) -> Routes {
        Routes {
            sim: sim.clone(),
            run_seed,
            test: None,
            last_train: None,
        }
    }

    /// The seed of the test route (`l2d sim render --seed N` shows the route of seed N).
    pub fn test_seed(&self) -> u64 {
        self.sim.test_route_seed.unwrap_or(self.run_seed)
    }

    /// The seed of training episode `episode`'s road.
    pub fn train_seed(&self, episode: u64) -> u64 {
        let base = self.sim.train_road_seed.unwrap_or(self.run_seed);
        noise::mix64(noise::mix64(base, 0x5452_4149_4e00), episode)
    }

    /// The road of an episode.
    pub fn road(&mut self, kind: EpisodeKind) -> Arc<Road> {
        match kind {
            EpisodeKind::Test { .. } => {
                let (seed, len, traffic) = (
                    self.test_seed(),
                    self.sim.test_route_length_m,
                    self.sim.traffic,
                );
                self.test
                    .get_or_insert_with(|| Arc::new(Road::generate(seed, len, traffic)))
                    .clone()
            }
            EpisodeKind::Train { .. } if self.sim.train_on_test_route => {
                self.road(EpisodeKind::Test { start_m: 0.0 })
            }
            EpisodeKind::Train { episode } => {
                if let Some((e, r)) = &self.last_train
                    && *e == episode
                {
                    return r.clone();
                }
                let seed = self.train_seed(episode);
                let r = Arc::new(Road::generate(
                    seed,
                    self.sim.train_road_length_m,
                    self.sim.traffic,
                ));
                self.last_train = Some((episode, r.clone()));
                r
            }
        }
    }

    /// The weather a road is driven in: the config's, else the road seed's choice.
    pub fn weather(&self, road: &Road) -> Weather {
        self.sim
            .weather
            .unwrap_or_else(|| Weather::from_seed(road.seed()))
    }

    /// A world for an episode: its road and weather, the car at its start.
    pub fn world(&mut self, kind: EpisodeKind, cam: &crate::camera::CameraConfig) -> World {
        let road = self.road(kind);
        let (start, margin) = match kind {
            EpisodeKind::Test { start_m } => (start_m, self.sim.lane_exit_margin_m),
            EpisodeKind::Train { .. } => (
                0.0,
                self.sim
                    .train_lane_exit_margin_m
                    .unwrap_or(self.sim.lane_exit_margin_m),
            ),
        };
        let weather = self.weather(&road);
        World::new(road, weather, start, margin, &self.sim, cam)
    }
}
