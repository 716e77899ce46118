//! The built-in procedural simulator: roads from a seed, a ground-plane camera renderer,
//! Twizy dynamics and the simulated safety driver.

use serde::{Deserialize, Serialize};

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
    /// Episode time limit, seconds of simulated time.
    pub time_limit_s: f32,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            test_route_seed: None,
            test_route_length_m: 250.0,
            train_road_seed: None,
            time_limit_s: 180.0,
        }
    }
}
