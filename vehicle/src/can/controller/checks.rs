//! The controller's checks of the car and the link: wheel-speed plausibility (a jump no car
//! makes, the two wheels disagreeing, throttle without motion), a camera repeating the same
//! picture, telemetry freshness, and whether the car is known to be at rest.

use std::time::Duration;

use super::{AT_REST_KMH, Controller};
use crate::can::protocol::WheelSpeed;
use crate::{EpisodeEnd, WatchdogReason};

/// Plausibility: the largest change of the measured speed a car makes, km/h per second
/// (about 1.4 g; the Twizy brakes at under 1 g).
pub(super) const MAX_SPEED_CHANGE_KMH_S: f32 = 50.0;
/// Plausibility: the two rear wheels may differ by this fraction of their mean plus
/// [`WHEEL_DIFF_KMH`] (a tight turn gives about a third)...
pub(super) const WHEEL_DIFF_FRACTION: f32 = 0.5;
/// ... plus this, km/h.
pub(super) const WHEEL_DIFF_KMH: f32 = 1.5;
/// ... for at most this long.
pub(super) const WHEEL_DIFF_TIME: Duration = Duration::from_millis(100);
/// Plausibility: the wheels must turn (above [`MOVING_KMH`]) before this much throttle ×
/// seconds is spent (full throttle moves the car from rest past 0.5 km/h in about 0.1 s).
pub(super) const THROTTLE_WITHOUT_MOTION_S: f32 = 0.15;
/// The wheels turn above this, km/h.
pub(super) const MOVING_KMH: f32 = 0.5;
/// A frozen camera: the same picture for `camera_timeout` while faster than this, km/h.
pub(super) const FROZEN_CAMERA_KMH: f32 = 2.0;

impl Controller {
    /// Plausibility of a new wheel-speed report: a jump from the previous one no car makes,
    /// or the two wheels disagreeing.
    pub(super) fn check_wheels(&mut self, w: &WheelSpeed, at: Duration) {
        if let Some((prev, t0)) = self.telemetry.wheels {
            let dt = at.saturating_sub(t0).as_secs_f32().max(self.ctl.tick_s());
            let change = (w.mean_kmh() - prev.mean_kmh()).abs();
            if change > MAX_SPEED_CHANGE_KMH_S * dt && self.speed_jump.is_none() {
                self.speed_jump = Some(change);
            }
        }
        let diff = (w.rear_left_kmh - w.rear_right_kmh).abs();
        if diff > WHEEL_DIFF_FRACTION * w.mean_kmh() + WHEEL_DIFF_KMH {
            self.wheels_disagree_since.get_or_insert(at);
        } else {
            self.wheels_disagree_since = None;
        }
    }

    /// Why the wheel speeds cannot be trusted, if they cannot.
    pub(super) fn implausible(&self, now: Duration) -> Option<String> {
        if let Some(c) = self.speed_jump {
            return Some(format!(
                "the measured speed jumped by {c:.2} km/h in one report"
            ));
        }
        if let Some(t) = self.wheels_disagree_since
            && now.saturating_sub(t) >= WHEEL_DIFF_TIME
        {
            let w = self.telemetry.wheels.map(|w| w.0).unwrap_or_default();
            return Some(format!(
                "the rear wheels disagree ({:.2} and {:.2} km/h)",
                w.rear_left_kmh, w.rear_right_kmh
            ));
        }
        if self.throttle_without_motion >= THROTTLE_WITHOUT_MOTION_S {
            return Some(format!(
                "throttle applied ({:.2} throttle-seconds) and the wheels report no motion",
                self.throttle_without_motion
            ));
        }
        None
    }

    /// Forget the plausibility state (a new episode).
    pub(super) fn reset_plausibility(&mut self) {
        self.speed_jump = None;
        self.wheels_disagree_since = None;
        self.throttle_without_motion = 0.0;
    }

    /// Keep track of whether the camera's picture changes.
    pub(super) fn watch_camera(&mut self) {
        let Some(f) = self.camera.latest() else {
            return;
        };
        if self.camera_seen.is_some_and(|(t, _, _)| t == f.time) {
            return;
        }
        let hash = {
            use std::hash::{Hash, Hasher};
            let mut h = std::collections::hash_map::DefaultHasher::new();
            f.image.data.hash(&mut h);
            h.finish()
        };
        let since = match self.camera_seen {
            Some((_, h, since)) if h == hash => since,
            _ => f.time,
        };
        self.camera_seen = Some((f.time, hash, since));
    }

    /// Whether every telemetry message is fresher than the telemetry timeout.
    pub(super) fn telemetry_fresh(&self, now: Duration) -> bool {
        let tel = &self.telemetry;
        [
            tel.state.map(|s| s.1),
            tel.wheels.map(|s| s.1),
            tel.steer.map(|s| s.1),
        ]
        .into_iter()
        .all(|t| t.is_some_and(|t| now.saturating_sub(t) < self.set.telemetry_timeout))
    }

    /// Whether the car is known to be at rest: a fresh, plausible wheel speed at rest.
    pub(super) fn known_at_rest(&self, now: Duration) -> bool {
        self.telemetry.wheels.is_some_and(|(w, t)| {
            now.saturating_sub(t) < self.set.telemetry_timeout && w.mean_kmh() <= AT_REST_KMH
        }) && self.speed_jump.is_none()
    }

    /// The link and sensor checks shared by every engaged phase: a link fault, stale
    /// telemetry, implausible wheel speeds.
    pub(super) fn check_link(&self, now: Duration) -> Option<EpisodeEnd> {
        if self.link_fault.is_some() {
            return Some(EpisodeEnd::Watchdog(WatchdogReason::LinkFault));
        }
        if !self.telemetry_fresh(now) {
            return Some(EpisodeEnd::Watchdog(WatchdogReason::TelemetryStale));
        }
        if let Some(why) = self.implausible(now) {
            tracing::warn!("{}: {why}", self.interface);
            return Some(EpisodeEnd::Watchdog(WatchdogReason::WheelSpeedImplausible));
        }
        None
    }

    /// The first end condition that holds while driving.
    pub(super) fn check_end(&self, now: Duration) -> Option<EpisodeEnd> {
        if let Some((s, _)) = self.telemetry.state
            && !s.engaged
        {
            return Some(EpisodeEnd::Disengaged(s.reason.disengage_reason()));
        }
        let stale =
            |t: Option<Duration>, limit: Duration| t.is_none_or(|t| now.saturating_sub(t) >= limit);
        if stale(self.action.map(|a| a.1), self.set.policy_timeout) {
            return Some(EpisodeEnd::Watchdog(WatchdogReason::PolicyStale));
        }
        if let Some(end) = self.check_link(now) {
            return Some(end);
        }
        if stale(
            self.camera.latest().map(|f| f.time),
            self.set.camera_timeout,
        ) {
            return Some(EpisodeEnd::Watchdog(WatchdogReason::CameraStale));
        }
        if self.speed_kmh() > FROZEN_CAMERA_KMH
            && let Some((_, _, since)) = self.camera_seen
            && now.saturating_sub(since) >= self.set.camera_timeout
        {
            tracing::warn!(
                "{}: the camera repeats the same picture while the car moves",
                self.interface
            );
            return Some(EpisodeEnd::Watchdog(WatchdogReason::CameraStale));
        }
        if self.ctl.over_speed_limit(self.speed_kmh()) {
            return Some(EpisodeEnd::SpeedLimit);
        }
        let ep = self.episode.as_ref()?;
        if self.odometer_m >= f64::from(ep.route_m) {
            return Some(EpisodeEnd::RouteComplete);
        }
        if now.saturating_sub(ep.start) >= ep.time_limit {
            return Some(EpisodeEnd::TimeLimit);
        }
        None
    }
}
