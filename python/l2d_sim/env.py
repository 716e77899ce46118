"""``l2d/LaneKeeping-v0``: keep the car in its lane on l2d's procedural country roads.

The same simulator, action limiter and 100 Hz speed PID as ``l2d run``: one step is one
100 ms policy step (10 controller ticks), rendered from the forward camera.

- Observation: ``Dict(image=Box(0, 255, (H, W, 3), uint8), speed=Box((1,)) km/h,
  steering=Box(-1, 1, (1,)))``; H×W is the camera's size, the model's 64×64 by default
  (``camera_width``, ``camera_height``).
- Action: ``Box([-1, 0], [1, control_max_setpoint_kmh])``: steering (-1 full left, 1 full
  right) and the speed set-point in km/h. As in l2d's own runs, out-of-range numbers are
  clamped (``info["applied"]`` is what was applied) and a NaN or infinite number stops the
  car and ends the episode: ``terminated``, ``info["end"] == "invalid_action"``.
- Reward: metres progressed along the lane centre during the step.
- ``terminated``: a disengagement (the simulated safety driver took over: ``left_lane``,
  ``heading_off``; the speed limit; an invalid action). ``truncated``: the time limit or the
  route's end. ``info["end"]`` says which (l2d's labels: ``disengaged:left_lane``, ...).
- ``reset(seed=N)`` drives the roads of ``l2d run --seed N``: with ``route="train"`` (the
  default) each reset the next training road (``options={"episode": k}`` picks one), with
  ``route="test"`` the test route (``options={"start_m": x}`` starts x metres along it, as
  l2d's test drive continues after a takeover). The same seed gives the same frames as
  ``l2d sim render --seed N``.
- The ground truth (lateral offset, heading error, progress) is in ``info["truth"]`` only.
"""

from __future__ import annotations

import json
from typing import Any, Dict, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native
from .config import compose


def observation_space(cfg: Dict[str, Any]) -> spaces.Dict:
    """The observation space of a composed config."""
    cam, ctl = cfg["camera"], cfg["control"]
    # The episode ends (and the car is stopped) as soon as the speed exceeds this.
    top = np.float32(ctl["speed_limit_kmh"] + ctl["speed_limit_margin_kmh"])
    return spaces.Dict(
        {
            "image": spaces.Box(0, 255, (cam["height"], cam["width"], 3), np.uint8),
            "speed": spaces.Box(np.float32(0.0), top, (1,), np.float32),
            "steering": spaces.Box(np.float32(-1.0), np.float32(1.0), (1,), np.float32),
        }
    )


def action_space(cfg: Dict[str, Any]) -> spaces.Box:
    """The action space of a composed config: steering, set-point km/h."""
    top = cfg["control"]["max_setpoint_kmh"]
    return spaces.Box(
        np.array([-1.0, 0.0], np.float32), np.array([1.0, top], np.float32), dtype=np.float32
    )


def action_pair(action: Any) -> tuple[float, float]:
    """``(steering, set-point)`` of one action; a wrong shape raises ``ValueError``."""
    a = np.asarray(action, dtype=np.float32)
    if a.shape not in ((2,), (1, 2)):
        raise ValueError(
            f"action must be 2 numbers (steering, set-point km/h), got shape {a.shape}"
        )
    a = a.reshape(2)
    return float(a[0]), float(a[1])


class LaneKeepingEnv(gym.Env):
    """One simulated car on l2d's roads (see the module's documentation).

    Keyword arguments: ``route`` (``"train"`` or ``"test"``), ``config`` (an l2d config
    file or dict), ``render_mode`` (``"rgb_array"``: the camera frame), and every key of
    l2d's ``sim``, ``camera`` and ``control`` sections as ``<section>_<key>``
    (``l2d_sim.KEYS``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        route: str = "train",
        config: Any = None,
        render_mode: Optional[str] = None,
        **kwargs: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: expected None or 'rgb_array'")
        self.config = compose(config, **kwargs)
        self.route = route
        self._sim = _native.Sim(json.dumps(self.config), route)
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.config["control"]["policy_step_s"])}
        self._seeded = False
        self._frame: Optional[np.ndarray] = None

    def _obs(self, image: np.ndarray, speed: float, steering: float) -> Dict[str, np.ndarray]:
        self._frame = image
        return {
            "image": image,
            "speed": np.array([speed], np.float32),
            "steering": np.array([steering], np.float32),
        }

    def reset(self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None):
        super().reset(seed=seed)
        options = dict(options or {})
        episode = options.pop("episode", None)
        start_m = options.pop("start_m", None)
        if options:
            raise ValueError(f"reset: unknown options {sorted(options)} (valid: episode, start_m)")
        if episode is not None and self.route != "train":
            raise ValueError("reset: options['episode'] is for route='train'")
        if start_m is not None and self.route != "test":
            raise ValueError("reset: options['start_m'] is for route='test'")
        run_seed = None
        if seed is not None:
            run_seed = int(seed)
        elif not self._seeded:
            # No seed yet: one from gymnasium's entropy-seeded generator.
            run_seed = int(self.np_random.integers(0, 2**63 - 1))
        if run_seed is not None and not 0 <= run_seed < 2**64:
            raise ValueError(f"reset: seed {run_seed} is not an unsigned 64-bit integer")
        image, speed, steering, info = self._sim.reset(
            run_seed, None if episode is None else int(episode),
            None if start_m is None else float(start_m),
        )
        self._seeded = True
        return self._obs(image, speed, steering), info

    def step(self, action: Any):
        steering, setpoint = action_pair(action)
        image, speed, st, reward, terminated, truncated, info = self._sim.step(steering, setpoint)
        return self._obs(image, speed, st), float(reward), terminated, truncated, info

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode == "rgb_array":
            return None if self._frame is None else self._frame.copy()
        return None
