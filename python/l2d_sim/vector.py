"""The vector ``l2d/LaneKeeping-v0``: N simulators stepped together in Rust, on rayon's
threads with the interpreter released (``gym.make_vec("l2d/LaneKeeping-v0", num_envs=N)``).

Each sub-environment is a :class:`~l2d_sim.env.LaneKeepingEnv` of the same config; they
differ only in their seeds (``reset(seed=s)`` gives sub-environment ``i`` the run seed
``s + i``, or pass a list). Autoreset is gymnasium's next-step mode: the step after a
sub-environment's episode ended returns the first observation of its next episode (reward
0, neither terminated nor truncated; ``info["reset"]`` marks it) and ignores its action.
``info`` holds arrays: ``end`` (labels, None while driving), ``applied``, ``road_seed``
and the ground truth (``lateral_offset_m``, ``heading_error_rad``, ``progress_m``).
"""

from __future__ import annotations

import json
from typing import Any, Dict, Optional, Sequence, Union

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from .config import compose
from .env import action_space, observation_space


class LaneKeepingVectorEnv(VectorEnv):
    """``num_envs`` simulated cars of one config (keyword arguments as
    :class:`~l2d_sim.env.LaneKeepingEnv`)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, route: str = "train", config: Any = None, **kwargs: Any):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs {num_envs}: expected at least 1")
        self.config = compose(config, **kwargs)
        self.route = route
        self.num_envs = int(num_envs)
        self._batch = _native.SimBatch(json.dumps(self.config), route, self.num_envs)
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space(self.config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seeded = False

    def _out(self, images, speed, steering):
        return {
            "image": images,
            "speed": speed.reshape(-1, 1),
            "steering": steering.reshape(-1, 1),
        }

    def reset(
        self,
        *,
        seed: Optional[Union[int, Sequence[Optional[int]]]] = None,
        options: Optional[Dict[str, Any]] = None,
    ):
        if options:
            raise ValueError(f"reset: the vector environment takes no options, got {sorted(options)}")
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset: {len(seeds)} seeds for {self.num_envs} environments")
        super().reset(seed=seeds[0] if seeds and seeds[0] is not None else None)
        if not self._seeded:
            seeds = [
                int(self.np_random.integers(0, 2**63 - 1)) if s is None else s for s in seeds
            ]
        images, speed, steering, _, _, _, info = self._batch.reset(seeds)
        self._seeded = True
        return self._out(images, speed, steering), _infos(info, self.num_envs)

    def step(self, actions: Any):
        a = np.ascontiguousarray(actions, dtype=np.float32)
        if a.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, 2) (steering, set-point km/h), got {a.shape}"
            )
        images, speed, steering, reward, term, trunc, info = self._batch.step(a)
        return (
            self._out(images, speed, steering),
            reward.astype(np.float64),
            term,
            trunc,
            _infos(info, self.num_envs),
        )


def _infos(info: Dict[str, Any], n: int) -> Dict[str, Any]:
    """Gymnasium's vector info: each array with a ``_key`` mask of the envs it is valid for."""
    out: Dict[str, Any] = {}
    for key, value in info.items():
        if key == "end":
            ends = np.array(value, dtype=object)
            out[key] = ends
            out["_end"] = np.array([e is not None for e in value], dtype=bool)
        else:
            out[key] = value
            out[f"_{key}"] = np.ones(n, dtype=bool)
    return out
