//! Car dynamics: a kinematic bicycle model of a Renault Twizy (reference point midway between
//! the axles), a rate-limited steering actuator, and a longitudinal model with motor force
//! (torque- then power-limited, governed at the top speed), brakes, rolling resistance and
//! aerodynamic drag, with a first-order lag on the pedals.

use serde::{Deserialize, Serialize};

/// What the car's actuators are asked for (one controller tick).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Actuators {
    /// Steering target, normalised -1 (full left) .. 1 (full right); the actuator moves
    /// towards it at its rate limit.
    pub steering_target: f32,
    /// Throttle pedal, 0..1.
    pub throttle: f32,
    /// Brake pedal, 0..1.
    pub brake: f32,
}

impl Actuators {
    /// Clamp into range; a non-finite number becomes "hold the wheel, full brake".
    pub fn sanitised(self, current_steering: f32) -> Actuators {
        let ok =
            self.steering_target.is_finite() && self.throttle.is_finite() && self.brake.is_finite();
        if !ok {
            return Actuators {
                steering_target: current_steering,
                throttle: 0.0,
                brake: 1.0,
            };
        }
        Actuators {
            steering_target: self.steering_target.clamp(-1.0, 1.0),
            throttle: self.throttle.clamp(0.0, 1.0),
            brake: self.brake.clamp(0.0, 1.0),
        }
    }
}

/// The car's physical parameters (defaults: a Renault Twizy 80 with its driver).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Mass with driver, kg.
    pub mass_kg: f32,
    /// Wheelbase, metres.
    pub wheelbase_m: f32,
    /// Body width, metres (the safety driver checks the body's corners against the lane).
    pub width_m: f32,
    /// Body length, metres.
    pub length_m: f32,
    /// Turning radius on full lock (rear axle), metres; sets the maximum steering angle
    /// `atan(wheelbase / radius)`.
    pub turning_radius_m: f32,
    /// Steering actuator rate limit at the road wheels, degrees per second.
    pub steering_rate_deg_s: f32,
    /// Top speed (the motor is governed above it), km/h.
    pub top_speed_kmh: f32,
    /// Largest motor force at the wheels (peak torque × reduction / wheel radius), N.
    pub max_motor_force_n: f32,
    /// Peak motor power, W (limits the force at speed).
    pub max_power_w: f32,
    /// Largest braking force, N.
    pub max_brake_force_n: f32,
    /// Rolling resistance coefficient.
    pub rolling_resistance: f32,
    /// Drag coefficient × frontal area, m².
    pub drag_area_m2: f32,
    /// Time constant of the motor and brake response, seconds.
    pub pedal_time_constant_s: f32,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            mass_kg: 500.0,
            wheelbase_m: 1.686,
            width_m: 1.24,
            length_m: 2.34,
            turning_radius_m: 3.4,
            steering_rate_deg_s: 40.0,
            top_speed_kmh: 80.0,
            // 57 N·m × 9.23 reduction / 0.28 m wheel radius.
            max_motor_force_n: 1880.0,
            max_power_w: 13_000.0,
            max_brake_force_n: 4000.0,
            rolling_resistance: 0.015,
            drag_area_m2: 0.9,
            pedal_time_constant_s: 0.1,
        }
    }
}

impl DynamicsConfig {
    /// The road-wheel angle on full lock, radians.
    pub fn max_steer_rad(&self) -> f32 {
        (self.wheelbase_m / self.turning_radius_m).atan()
    }
}

/// The car's state. Position is the point midway between the axles.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct CarState {
    /// World x, metres.
    pub x: f32,
    /// World y, metres.
    pub y: f32,
    /// Heading, radians counter-clockwise from +x.
    pub yaw: f32,
    /// Forward speed, m/s (never negative: no reverse gear in this model).
    pub speed_mps: f32,
    /// Actual steering, normalised -1 (full left) .. 1 (full right).
    pub steering: f32,
    /// Net pedal force after the actuator lag (motor minus brake demand), N.
    pub pedal_force_n: f32,
}

/// The car: parameters and state, stepped by [`Car::tick`].
#[derive(Clone, Debug)]
pub struct Car {
    cfg: DynamicsConfig,
    max_steer: f32,
    /// The current state.
    pub state: CarState,
}

impl Car {
    /// A car at rest at `(x, y)` heading `yaw`, wheels straight.
    pub fn new(cfg: &DynamicsConfig, x: f32, y: f32, yaw: f32) -> Car {
        Car {
            cfg: cfg.clone(),
            max_steer: cfg.max_steer_rad(),
            state: CarState {
                x,
                y,
                yaw,
                ..Default::default()
            },
        }
    }

    /// The parameters.
    pub fn config(&self) -> &DynamicsConfig {
        &self.cfg
    }

    /// Speed in km/h.
    pub fn speed_kmh(&self) -> f32 {
        self.state.speed_mps * 3.6
    }

    /// Stop at once (the safety driver's emergency stop in simulation).
    pub fn halt(&mut self) {
        self.state.speed_mps = 0.0;
        self.state.pedal_force_n = 0.0;
    }

    /// Advance `dt` seconds with the given actuator demands.
    pub fn tick(&mut self, act: Actuators, dt: f32) {
        let c = &self.cfg;
        let st = &mut self.state;
        let act = act.sanitised(st.steering);
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        // Steering actuator: rate-limited towards the target.
        let rate = c.steering_rate_deg_s.to_radians() / self.max_steer * dt;
        st.steering += (act.steering_target - st.steering).clamp(-rate, rate);
        st.steering = st.steering.clamp(-1.0, 1.0);

        // Longitudinal: pedal demand with a first-order lag.
        let v = st.speed_mps;
        let top = c.top_speed_kmh / 3.6;
        let mut motor = c.max_motor_force_n.min(c.max_power_w / v.max(0.1));
        if v >= top {
            motor = 0.0;
        }
        let demand = act.throttle * motor - act.brake * c.max_brake_force_n;
        let k = (dt / c.pedal_time_constant_s.max(dt)).min(1.0);
        st.pedal_force_n += (demand - st.pedal_force_n) * k;
        let f = st.pedal_force_n;
        let drive = f.max(0.0);
        let brake = (-f).max(0.0);
        let resist = c.rolling_resistance * c.mass_kg * 9.81 + 0.5 * 1.2 * c.drag_area_m2 * v * v;
        // Resistance and brakes only slow the car: they never push it backwards.
        let v1 = (v + (drive - resist - brake) / c.mass_kg * dt).max(0.0);

        // Kinematic bicycle, reference midway between the axles (slip angle beta).
        let delta = -st.steering * self.max_steer; // positive steering is to the right
        let beta = (0.5 * delta.tan()).atan();
        let vm = 0.5 * (v + v1);
        let yaw_rate = vm * beta.cos() * delta.tan() / c.wheelbase_m;
        let yaw_mid = st.yaw + 0.5 * yaw_rate * dt;
        st.x += vm * (yaw_mid + beta).cos() * dt;
        st.y += vm * (yaw_mid + beta).sin() * dt;
        st.yaw += yaw_rate * dt;
        st.speed_mps = v1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(car: &mut Car, act: Actuators, seconds: f32) {
        for _ in 0..(seconds * 100.0) as usize {
            car.tick(act, 0.01);
        }
    }

    #[test]
    fn full_throttle_reaches_but_does_not_exceed_top_speed() {
        let mut car = Car::new(&DynamicsConfig::default(), 0.0, 0.0, 0.0);
        run(
            &mut car,
            Actuators {
                throttle: 1.0,
                ..Default::default()
            },
            5.0,
        );
        let v5 = car.speed_kmh();
        assert!(
            (30.0..60.0).contains(&v5),
            "0-45 km/h takes the Twizy about 6 s: {v5}"
        );
        run(
            &mut car,
            Actuators {
                throttle: 1.0,
                ..Default::default()
            },
            120.0,
        );
        let v = car.speed_kmh();
        assert!((78.0..=80.5).contains(&v), "top speed {v}");
        // Full brake stops it and it stays stopped without rolling back.
        run(
            &mut car,
            Actuators {
                brake: 1.0,
                ..Default::default()
            },
            10.0,
        );
        assert_eq!(car.state.speed_mps, 0.0);
    }

    #[test]
    fn full_lock_turns_on_the_twizy_radius() {
        let cfg = DynamicsConfig::default();
        let mut car = Car::new(&cfg, 0.0, 0.0, 0.0);
        car.state.speed_mps = 2.0;
        car.state.steering = -1.0;
        let act = Actuators {
            steering_target: -1.0,
            throttle: 0.1,
            brake: 0.0,
        };
        let (mut min_y, mut max_y) = (0.0_f32, 0.0_f32);
        for _ in 0..2000 {
            car.tick(act, 0.01);
            min_y = min_y.min(car.state.y);
            max_y = max_y.max(car.state.y);
        }
        // Turning left (negative steering): the circle's centre lies to the left (+y). The
        // centre point's radius is a little larger than the rear axle's 3.4 m.
        let diameter = max_y - min_y;
        let expect = 2.0 * (3.4_f32.powi(2) + (0.5 * cfg.wheelbase_m).powi(2)).sqrt();
        assert!(
            (diameter - expect).abs() < 0.1,
            "diameter {diameter} vs {expect}"
        );
        assert!((0.5 * (max_y + min_y) - 3.4).abs() < 0.1);
    }

    #[test]
    fn steering_actuator_respects_its_rate_limit() {
        let cfg = DynamicsConfig::default();
        let mut car = Car::new(&cfg, 0.0, 0.0, 0.0);
        let per_tick = cfg.steering_rate_deg_s.to_radians() / cfg.max_steer_rad() * 0.01;
        let mut last = car.state.steering;
        for k in 0..300 {
            let target = if k < 150 { 1.0 } else { -1.0 };
            car.tick(
                Actuators {
                    steering_target: target,
                    ..Default::default()
                },
                0.01,
            );
            assert!((car.state.steering - last).abs() <= per_tick + 1e-6);
            last = car.state.steering;
        }
        assert!(last < 0.0);
        // NaN demands hold the wheel and brake.
        car.state.speed_mps = 3.0;
        let before = car.state.steering;
        car.tick(
            Actuators {
                steering_target: f32::NAN,
                throttle: 1.0,
                brake: 0.0,
            },
            0.01,
        );
        assert_eq!(car.state.steering, before);
        assert!(car.state.pedal_force_n < 0.0);
    }
}
