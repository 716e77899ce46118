//! The plant: one road, the car on it, the camera and the simulated safety driver, stepped
//! one controller tick at a time by whoever plays the car's electronics (the simulator's own
//! [`super::SimVehicle`] in simulated time, or the CAN helper's simulated ECU at 100 Hz).

use std::sync::Arc;

use super::SimConfig;
use super::dynamics::{Actuators, Car, CarState};
use super::render::{Camera, Scene};
use super::road::{Projection, Road, wrap_angle};
use super::weather::{Atmosphere, Weather};
use crate::camera::CameraConfig;
use crate::{DisengageReason, GroundTruth, Image};

/// A road with the car on it.
#[derive(Clone, Debug)]
pub struct World {
    scene: Scene,
    camera: Camera,
    haze: Vec<f32>,
    car: Car,
    weather: Weather,
    proj: Projection,
    time_s: f64,
    lane_exit_margin_m: f32,
    max_heading_error_rad: f32,
}

impl World {
    /// The car at rest at the lane centre `start_m` along `road`, aligned with it; the
    /// safety driver takes over `lane_exit_margin_m` beyond the lane edge.
    pub fn new(
        road: Arc<Road>,
        weather: Weather,
        start_m: f32,
        lane_exit_margin_m: f32,
        sim: &SimConfig,
        cam: &CameraConfig,
    ) -> World {
        let start = start_m.clamp(0.0, road.route_length_m());
        let pose = road.pose_at(start);
        let car = Car::new(&sim.dynamics, pose.x, pose.y, pose.heading_rad);
        let proj = road.project_near([pose.x, pose.y], road.segment_at(start));
        let atm = Atmosphere::new(weather, road.seed());
        let scene = Scene::new(road, atm);
        let camera = Camera::new(cam);
        World {
            haze: scene.haze(&camera),
            scene,
            camera,
            car,
            weather,
            proj,
            time_s: 0.0,
            lane_exit_margin_m,
            max_heading_error_rad: sim.max_heading_error_deg.to_radians(),
        }
    }

    /// Advance the car `dt` seconds under the given actuator demands (clamped to their
    /// ranges; non-finite demands hold the wheel and brake fully).
    pub fn tick(&mut self, act: Actuators, dt: f32) {
        self.car.tick(act, dt);
        let st = &self.car.state;
        self.proj = self
            .scene
            .road()
            .project_near([st.x, st.y], self.proj.segment);
        if dt.is_finite() && dt > 0.0 {
            self.time_s += dt as f64;
        }
    }

    /// Draw the camera frame of the current pose (`img` is resized to the camera's size).
    pub fn render(&self, img: &mut Image) {
        let st = &self.car.state;
        self.scene
            .render(&self.camera, &self.haze, st.x, st.y, st.yaw, img);
    }

    /// What each pixel of the current frame shows (tests, tools).
    pub fn surfaces(&self) -> Vec<super::render::Surface> {
        let st = &self.car.state;
        self.scene.surfaces(&self.camera, st.x, st.y, st.yaw)
    }

    /// Measured speed, km/h.
    pub fn speed_kmh(&self) -> f32 {
        self.car.speed_kmh()
    }

    /// Measured steering, normalised -1 (full left) .. 1 (full right).
    pub fn steering(&self) -> f32 {
        self.car.state.steering
    }

    /// The car's full state (position, heading, speed, steering, pedal force).
    pub fn car(&self) -> &CarState {
        &self.car.state
    }

    /// The road.
    pub fn road(&self) -> &Arc<Road> {
        self.scene.road()
    }

    /// The weather drawn.
    pub fn weather(&self) -> Weather {
        self.weather
    }

    /// Simulated seconds since the world was made.
    pub fn time_s(&self) -> f32 {
        self.time_s as f32
    }

    /// Metres along the lane centre from the route start.
    pub fn progress_m(&self) -> f32 {
        self.proj.s
    }

    /// The car's pose relative to the lane (for metrics and the safety driver).
    pub fn truth(&self) -> GroundTruth {
        GroundTruth {
            lateral_offset_m: self.proj.lateral_m,
            heading_error_rad: self.heading_error_rad(),
            progress_m: self.proj.s,
        }
    }

    /// Heading relative to the road, radians, positive pointing right.
    fn heading_error_rad(&self) -> f32 {
        -wrap_angle(self.car.state.yaw - self.proj.heading_rad)
    }

    /// Whether the car has reached the end of the route.
    pub fn route_complete(&self) -> bool {
        self.proj.s >= self.scene.road().route_length_m()
    }

    /// The simulated safety driver: `Some` when they take over because a corner of the car's
    /// body is more than `lane_exit_margin_m` beyond the lane edge ([`DisengageReason::LeftLane`])
    /// or the car points more than `max_heading_error_deg` off the road direction
    /// ([`DisengageReason::HeadingOff`]).
    pub fn safety_driver(&self) -> Option<DisengageReason> {
        let cfg = self.car.config();
        let err = self.heading_error_rad();
        let (sin, cos) = err.sin_cos();
        let reach = 0.5 * cfg.width_m * cos.abs() + 0.5 * cfg.length_m * sin.abs();
        let (l, r) = self.scene.road().style().lane_bounds();
        let lat = self.proj.lateral_m;
        if lat + reach > r + self.lane_exit_margin_m || lat - reach < l - self.lane_exit_margin_m {
            return Some(DisengageReason::LeftLane);
        }
        if err.abs() > self.max_heading_error_rad {
            return Some(DisengageReason::HeadingOff);
        }
        None
    }

    /// Stop the car where it is (the safety driver's emergency stop).
    pub fn halt(&mut self) {
        self.car.halt();
    }

    /// Move the car to `lateral_m` right of the lane centre at `s`, pointing
    /// `heading_error_rad` to the right of the road (tests, tools); speed is kept.
    pub fn place(&mut self, s: f32, lateral_m: f32, heading_error_rad: f32) {
        let road = self.scene.road().clone();
        let p = road.point_at(s, lateral_m);
        let pose = road.pose_at(s);
        let st = &mut self.car.state;
        st.x = p[0];
        st.y = p[1];
        st.yaw = pose.heading_rad - heading_error_rad;
        self.proj = road.project_near(p, road.segment_at(s));
    }

    /// Set the car's speed, m/s (tests, tools).
    pub fn set_speed_mps(&mut self, v: f32) {
        self.car.state.speed_mps = v.max(0.0);
    }
}
