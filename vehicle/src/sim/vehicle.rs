//! [`SimVehicle`]: the simulator as a [`Vehicle`]. The shared controller code
//! ([`ActionLimiter`], [`SpeedController`]) in front of a [`World`], 10 controller ticks per
//! 100 ms policy step in simulated time, ending episodes as the safety driver, the speed
//! limit, the route and the clock decide.

use anyhow::bail;

use super::dynamics::Actuators;
use super::{Routes, SimConfig, World};
use crate::camera::CameraConfig;
use crate::control::{ActionLimiter, ControlConfig, SpeedController};
use crate::{Action, EpisodeEnd, EpisodeKind, Image, Observation, Step, Vehicle, VehicleStatus};

/// The simulated car.
pub struct SimVehicle {
    sim: SimConfig,
    cam: CameraConfig,
    ctl: ControlConfig,
    routes: Routes,
    world: Option<World>,
    limiter: ActionLimiter,
    speed: SpeedController,
    frame: Image,
    ended: Option<EpisodeEnd>,
    episode_start_s: f32,
}

impl SimVehicle {
    /// A simulated car for a run with seed `run_seed` (which seeds the roads unless the
    /// config names their seeds).
    pub fn new(
        sim: &SimConfig,
        cam: &CameraConfig,
        ctl: &ControlConfig,
        run_seed: u64,
    ) -> SimVehicle {
        SimVehicle {
            sim: sim.clone(),
            cam: cam.clone(),
            ctl: ctl.clone(),
            routes: Routes::new(sim, run_seed),
            world: None,
            limiter: ActionLimiter::new(ctl),
            speed: SpeedController::new(ctl),
            frame: Image::new(cam.width, cam.height),
            ended: None,
            episode_start_s: 0.0,
        }
    }

    /// The current world (after the first [`Vehicle::wait_for_reset`]).
    pub fn world(&self) -> Option<&World> {
        self.world.as_ref()
    }

    /// The current world, mutably (tests, tools).
    pub fn world_mut(&mut self) -> Option<&mut World> {
        self.world.as_mut()
    }

    /// The routes (test route and training roads) of this run.
    pub fn routes(&mut self) -> &mut Routes {
        &mut self.routes
    }

    fn observe(&mut self) -> Observation {
        let world = self.world.as_ref().expect("a world after reset");
        world.render(&mut self.frame);
        Observation {
            image: self.frame.clone(),
            speed_kmh: world.speed_kmh(),
            steering: world.steering(),
        }
    }
}

impl Vehicle for SimVehicle {
    fn wait_for_reset(&mut self, kind: EpisodeKind) -> anyhow::Result<Observation> {
        let world = self.routes.world(kind, &self.cam);
        self.episode_start_s = world.time_s();
        self.limiter.reset(world.steering());
        self.speed.reset();
        self.world = Some(world);
        self.ended = None;
        Ok(self.observe())
    }

    fn step(&mut self, action: Action) -> anyhow::Result<Step> {
        if let Some(end) = self.ended {
            bail!(
                "sim: the episode has ended ({}); call wait_for_reset first",
                end.label()
            );
        }
        let Some(world) = self.world.as_mut() else {
            bail!("sim: step before the first wait_for_reset");
        };
        let s0 = world.progress_m();
        let applied = match self.limiter.limit(action) {
            Ok(a) => a,
            Err(e) => {
                tracing::warn!("sim: {e}; stopping the car");
                world.halt();
                self.ended = Some(EpisodeEnd::InvalidAction);
                let applied = Action {
                    steering: world.steering(),
                    speed_setpoint_kmh: 0.0,
                };
                let truth = Some(world.truth());
                return Ok(Step {
                    obs: self.observe(),
                    reward_m: 0.0,
                    end: self.ended,
                    applied,
                    truth,
                });
            }
        };
        let dt = self.ctl.tick_s();
        let mut end = None;
        for _ in 0..self.ctl.ticks_per_step() {
            let (throttle, brake) =
                self.speed
                    .tick(applied.speed_setpoint_kmh, world.speed_kmh(), dt);
            world.tick(
                Actuators {
                    steering_target: applied.steering,
                    throttle,
                    brake,
                },
                dt,
            );
            end = if let Some(r) = world.safety_driver() {
                Some(EpisodeEnd::Disengaged(r))
            } else if self.ctl.over_speed_limit(world.speed_kmh()) {
                Some(EpisodeEnd::SpeedLimit)
            } else if world.route_complete() {
                Some(EpisodeEnd::RouteComplete)
            } else if world.time_s() - self.episode_start_s >= self.sim.time_limit_s {
                Some(EpisodeEnd::TimeLimit)
            } else {
                None
            };
            if end.is_some() {
                break;
            }
        }
        let reward_m = world.progress_m() - s0;
        let truth = Some(world.truth());
        if let Some(e) = end
            && e != EpisodeEnd::RouteComplete
            && e != EpisodeEnd::TimeLimit
        {
            // The safety driver (or the speed guard) brings the car to rest.
            world.halt();
        }
        self.ended = end;
        Ok(Step {
            obs: self.observe(),
            reward_m,
            end,
            applied,
            truth,
        })
    }

    fn stop(&mut self) -> anyhow::Result<()> {
        if let Some(w) = self.world.as_mut() {
            w.halt();
        }
        Ok(())
    }

    fn status(&self) -> VehicleStatus {
        let description = match &self.world {
            Some(w) => format!("sim (road {:016x}, {})", w.road().seed(), w.weather()),
            None => "sim".to_string(),
        };
        VehicleStatus {
            description,
            link: None,
        }
    }
}
