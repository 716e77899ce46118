//! The controller shared by every vehicle: the action limiter (clamps, steering rate limit,
//! NaN guard) and the 100 Hz speed controller that turns a set-point into throttle and brake.
//! The simulator runs it in simulated time (10 ticks per 100 ms policy step); the CAN car runs
//! it on its own 100 Hz thread with the watchdog.
//!
//! Nothing here knows about the simulator: the types are plain numbers in, numbers out, so
//! that the CAN car's controller thread runs exactly the same code.

use serde::{Deserialize, Serialize};

use crate::Action;

/// Limits and gains of the controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// Controller rate, Hz (ticks per second).
    pub rate_hz: f32,
    /// Policy step length, seconds (10 ticks at 100 Hz).
    pub policy_step_s: f32,
    /// Highest speed set-point the vehicle layer accepts, km/h.
    pub max_setpoint_kmh: f32,
    /// The speed limit, km/h: the episode ends when the measured speed exceeds
    /// `speed_limit_kmh + speed_limit_margin_kmh`.
    pub speed_limit_kmh: f32,
    /// How far above `speed_limit_kmh` the measured speed may go before the episode ends,
    /// km/h. It absorbs the controller's small overshoot when the set-point equals the limit
    /// (the speed controller keeps below this margin, see its tests).
    pub speed_limit_margin_kmh: f32,
    /// Largest change of the steering command from one policy step to the next (normalised
    /// units, the full range is 2); `None`: no limit beyond the actuator's own rate limit.
    pub max_steering_change_per_step: Option<f32>,
    /// Speed controller: proportional gain, throttle per km/h of error.
    pub speed_kp: f32,
    /// Speed controller: integral gain, throttle per (km/h · s) of accumulated error.
    pub speed_ki: f32,
    /// Speed controller: derivative gain on the measured speed, throttle per (km/h / s).
    pub speed_kd: f32,
    /// Speed controller: the integral term's output is held within ± this (anti-windup).
    pub speed_integral_limit: f32,
    /// Speed controller: brake per unit of negative controller output (the brakes are
    /// stronger than the motor, so less than 1 keeps braking gentle).
    pub brake_gain: f32,
    /// Speed controller: negative outputs smaller than this coast instead of braking.
    pub brake_deadband: f32,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            policy_step_s: 0.1,
            max_setpoint_kmh: 10.0,
            speed_limit_kmh: 10.0,
            speed_limit_margin_kmh: 0.5,
            max_steering_change_per_step: None,
            speed_kp: 0.3,
            speed_ki: 0.05,
            speed_kd: 0.01,
            speed_integral_limit: 0.5,
            brake_gain: 0.5,
            brake_deadband: 0.02,
        }
    }
}

impl ControlConfig {
    /// Whether a measured speed ends the episode ([`crate::EpisodeEnd::SpeedLimit`]).
    pub fn over_speed_limit(&self, speed_kmh: f32) -> bool {
        speed_kmh > self.speed_limit_kmh + self.speed_limit_margin_kmh
    }

    /// Controller ticks per policy step (10 at 100 Hz and 100 ms), at least 1.
    pub fn ticks_per_step(&self) -> usize {
        ((self.policy_step_s * self.rate_hz).round() as usize).max(1)
    }

    /// The controller tick length, seconds.
    pub fn tick_s(&self) -> f32 {
        1.0 / self.rate_hz
    }
}

/// The policy sent a NaN or infinite number: the car must be stopped.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error(
    "invalid action (steering {steering}, set-point {speed_setpoint_kmh} km/h): not a finite number"
)]
pub struct InvalidAction {
    /// The steering component as sent.
    pub steering: f32,
    /// The set-point component as sent.
    pub speed_setpoint_kmh: f32,
}

/// Clamps every action into the vehicle's range and optionally limits the steering change
/// per policy step. One per vehicle; [`ActionLimiter::reset`] it at the start of an episode.
#[derive(Clone, Debug)]
pub struct ActionLimiter {
    max_setpoint_kmh: f32,
    max_steering_change: Option<f32>,
    last_steering: f32,
}

impl ActionLimiter {
    /// A limiter with the config's limits, the last steering command at 0.
    pub fn new(cfg: &ControlConfig) -> Self {
        Self {
            max_setpoint_kmh: cfg.max_setpoint_kmh.max(0.0),
            max_steering_change: cfg.max_steering_change_per_step.map(|d| d.abs()),
            last_steering: 0.0,
        }
    }

    /// Start an episode: the steering change limit counts from `steering` (the measured
    /// steering, normalised).
    pub fn reset(&mut self, steering: f32) {
        self.last_steering = if steering.is_finite() {
            steering.clamp(-1.0, 1.0)
        } else {
            0.0
        };
    }

    /// The action to apply: steering clamped to [-1, 1] (and to the per-step change limit),
    /// set-point clamped to [0, max_setpoint_kmh]. A NaN or infinite component is an error:
    /// the caller must stop the car.
    pub fn limit(&mut self, action: Action) -> Result<Action, InvalidAction> {
        if !action.is_finite() {
            return Err(InvalidAction {
                steering: action.steering,
                speed_setpoint_kmh: action.speed_setpoint_kmh,
            });
        }
        let mut steering = action.steering.clamp(-1.0, 1.0);
        if let Some(d) = self.max_steering_change {
            steering = steering.clamp(self.last_steering - d, self.last_steering + d);
        }
        self.last_steering = steering;
        Ok(Action {
            steering,
            speed_setpoint_kmh: action.speed_setpoint_kmh.clamp(0.0, self.max_setpoint_kmh),
        })
    }

    /// The last steering command let through.
    pub fn last_steering(&self) -> f32 {
        self.last_steering
    }
}

/// The speed controller: a PID on speed (km/h) with conditional-integration anti-windup and
/// a derivative on the measurement, ticked at the controller rate. Its output is split into
/// throttle (positive) and brake (negative, with a deadband), both in [0, 1].
#[derive(Clone, Debug)]
pub struct SpeedController {
    kp: f32,
    ki: f32,
    kd: f32,
    integral_limit: f32,
    brake_gain: f32,
    brake_deadband: f32,
    /// The integral term's contribution to the output (already multiplied by `ki`).
    integral: f32,
    last_speed: Option<f32>,
}

impl SpeedController {
    /// A controller with the config's gains, at rest.
    pub fn new(cfg: &ControlConfig) -> Self {
        Self {
            kp: cfg.speed_kp,
            ki: cfg.speed_ki,
            kd: cfg.speed_kd,
            integral_limit: cfg.speed_integral_limit.abs(),
            brake_gain: cfg.brake_gain,
            brake_deadband: cfg.brake_deadband.max(0.0),
            integral: 0.0,
            last_speed: None,
        }
    }

    /// Forget the integral and derivative state (a new episode).
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.last_speed = None;
    }

    /// One controller tick: the set-point and the measured speed (km/h) over `dt` seconds
    /// give `(throttle, brake)`, each in [0, 1] and never both positive. Non-finite inputs
    /// give full brake.
    pub fn tick(&mut self, setpoint_kmh: f32, speed_kmh: f32, dt: f32) -> (f32, f32) {
        if !(setpoint_kmh.is_finite() && speed_kmh.is_finite() && dt.is_finite()) || dt <= 0.0 {
            self.reset();
            return (0.0, 1.0);
        }
        let error = setpoint_kmh - speed_kmh;
        let d_speed = match self.last_speed {
            Some(last) => (speed_kmh - last) / dt,
            None => 0.0,
        };
        self.last_speed = Some(speed_kmh);
        let unsat = self.kp * error + self.integral - self.kd * d_speed;
        // Anti-windup: integrate only while the output is not saturated in the direction the
        // error pushes it; at a standstill with a zero set-point there is nothing to hold.
        let saturated_high = unsat >= 1.0 && error > 0.0;
        let saturated_low = unsat <= -1.0 && error < 0.0;
        let resting = setpoint_kmh <= 0.0 && speed_kmh <= 0.05;
        if resting {
            self.integral = 0.0;
        } else if !saturated_high && !saturated_low {
            self.integral = (self.integral + self.ki * error * dt)
                .clamp(-self.integral_limit, self.integral_limit);
        }
        let u = (self.kp * error + self.integral - self.kd * d_speed).clamp(-1.0, 1.0);
        if resting {
            (0.0, 1.0_f32.min(self.brake_gain.max(0.3)))
        } else if u >= 0.0 {
            (u, 0.0)
        } else if -u <= self.brake_deadband {
            (0.0, 0.0)
        } else {
            (
                0.0,
                ((-u - self.brake_deadband) * self.brake_gain).clamp(0.0, 1.0),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn act(steering: f32, speed_setpoint_kmh: f32) -> Action {
        Action {
            steering,
            speed_setpoint_kmh,
        }
    }

    #[test]
    fn limiter_clamps_steering_and_setpoint() {
        let mut l = ActionLimiter::new(&ControlConfig::default());
        assert_eq!(l.limit(act(3.0, 25.0)).unwrap(), act(1.0, 10.0));
        assert_eq!(l.limit(act(-7.0, -4.0)).unwrap(), act(-1.0, 0.0));
        assert_eq!(l.limit(act(0.25, 6.0)).unwrap(), act(0.25, 6.0));
    }

    #[test]
    fn limiter_refuses_nan_and_infinity() {
        let mut l = ActionLimiter::new(&ControlConfig::default());
        assert!(l.limit(act(f32::NAN, 5.0)).is_err());
        assert!(l.limit(act(0.0, f32::INFINITY)).is_err());
        assert!(l.limit(act(f32::NEG_INFINITY, 0.0)).is_err());
        let e = l.limit(act(f32::NAN, 1.0)).unwrap_err();
        assert!(e.to_string().contains("not a finite number"), "{e}");
    }

    #[test]
    fn limiter_limits_steering_change_per_step_when_configured() {
        let cfg = ControlConfig {
            max_steering_change_per_step: Some(0.3),
            ..Default::default()
        };
        let mut l = ActionLimiter::new(&cfg);
        l.reset(0.0);
        assert_eq!(l.limit(act(1.0, 5.0)).unwrap().steering, 0.3);
        assert!((l.limit(act(1.0, 5.0)).unwrap().steering - 0.6).abs() < 1e-6);
        assert!((l.limit(act(-1.0, 5.0)).unwrap().steering - 0.3).abs() < 1e-6);
        // Without the option, a full swing goes through at once.
        let mut free = ActionLimiter::new(&ControlConfig::default());
        assert_eq!(free.limit(act(1.0, 5.0)).unwrap().steering, 1.0);
        assert_eq!(free.limit(act(-1.0, 5.0)).unwrap().steering, -1.0);
    }

    /// A point mass with the Twizy's motor and brakes, enough to check the controller alone.
    fn drive(setpoint: f32, seconds: f32, start_kmh: f32) -> Vec<f32> {
        let cfg = ControlConfig::default();
        let mut c = SpeedController::new(&cfg);
        let dt = 1.0 / cfg.rate_hz;
        let (mut v, mut f_motor) = (start_kmh / 3.6, 0.0_f32);
        let mut out = Vec::new();
        for _ in 0..(seconds / dt) as usize {
            let (thr, brk) = c.tick(setpoint, v * 3.6, dt);
            assert!((0.0..=1.0).contains(&thr) && (0.0..=1.0).contains(&brk));
            assert!(thr == 0.0 || brk == 0.0);
            let target = thr * 1880.0 - brk * 4000.0;
            f_motor += (target - f_motor) * dt / 0.1;
            let resist = 0.015 * 500.0 * 9.81 + 0.54 * v * v;
            v = (v + (f_motor - resist) / 500.0 * dt).max(0.0);
            out.push(v * 3.6);
        }
        out
    }

    #[test]
    fn speed_controller_reaches_setpoint_without_overshoot() {
        let v = drive(10.0, 20.0, 0.0);
        let max = v.iter().cloned().fold(0.0, f32::max);
        assert!(max <= 10.5, "overshoot to {max}");
        assert!(
            (v.last().unwrap() - 10.0).abs() < 0.1,
            "settled at {}",
            v.last().unwrap()
        );
        let v = drive(4.0, 20.0, 9.0);
        assert!(
            (v.last().unwrap() - 4.0).abs() < 0.1,
            "slowed to {}",
            v.last().unwrap()
        );
    }

    #[test]
    fn speed_controller_brakes_to_a_stop_and_holds() {
        let v = drive(0.0, 10.0, 10.0);
        assert!(*v.last().unwrap() < 0.01);
        let mut c = SpeedController::new(&ControlConfig::default());
        let (thr, brk) = c.tick(0.0, 0.0, 0.01);
        assert_eq!(thr, 0.0);
        assert!(brk > 0.0);
        assert_eq!(c.tick(f32::NAN, 3.0, 0.01), (0.0, 1.0));
    }

    #[test]
    fn speed_limit_check_uses_the_margin() {
        let cfg = ControlConfig::default();
        assert!(!cfg.over_speed_limit(10.4));
        assert!(cfg.over_speed_limit(10.6));
        assert_eq!(cfg.ticks_per_step(), 10);
    }
}
