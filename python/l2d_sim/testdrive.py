"""l2d's test drive on the Python environment: the noise-free policy over the test route,
continued after each disengagement from where the car was taken over, until the route is
complete or ``max_disengagements`` segments were driven (l2d's ``TestDrive`` rule and its
``agent.test_max_disengagements``, 100). The figures are those of ``l2d run --tasks test``'s
``summary.json``: each segment's metres (the rewards summed in float32, as l2d does) and
how it ended, and Table I's metres per disengagement.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List

import numpy as np

from .env import LaneKeepingEnv


@dataclass
class Segment:
    """One part of a test drive: where it started, its metres and how it ended."""

    start_m: float
    distance_m: float
    end: str
    disengagement: bool
    steps: int


@dataclass
class TestDriveResult:
    """A whole test drive over the route."""

    seed: int
    segments: List[Segment] = field(default_factory=list)

    @property
    def distance_m(self) -> float:
        return float(np.float32(sum(s.distance_m for s in self.segments)))

    @property
    def disengagements(self) -> int:
        return sum(1 for s in self.segments if s.disengagement)

    @property
    def meters_per_disengagement(self) -> float | None:
        """Table I's figure; None for a clean drive (the paper's "-")."""
        d = self.disengagements
        return self.distance_m / d if d else None

    @property
    def clean(self) -> bool:
        return self.disengagements == 0


def test_drive(
    policy: Callable[[Dict[str, np.ndarray]], Any],
    seed: int,
    max_disengagements: int = 100,
    **env_kwargs: Any,
) -> TestDriveResult:
    """Drive the test route of run seed ``seed`` with ``policy(obs) -> action``.

    ``env_kwargs`` are :class:`LaneKeepingEnv`'s keyword arguments (``route`` is "test").
    """
    env = LaneKeepingEnv(route="test", **env_kwargs)
    out = TestDriveResult(seed=seed)
    start = np.float32(0.0)
    max_segments = max(1, int(max_disengagements))
    try:
        obs, _ = env.reset(seed=seed, options={"start_m": float(start)})
        while True:
            distance = np.float32(0.0)
            steps = 0
            while True:
                obs, reward, terminated, truncated, info = env.step(policy(obs))
                distance = np.float32(distance + np.float32(reward))
                steps += 1
                if terminated or truncated:
                    break
            seg = Segment(float(start), float(distance), info["end"], bool(terminated), steps)
            out.segments.append(seg)
            start = np.float32(start + max(distance, np.float32(0.0)))
            if not (terminated and len(out.segments) < max_segments):
                return out
            obs, _ = env.reset(options={"start_m": float(start)})
    finally:
        env.close()


# Not pytest tests, whatever their names.
test_drive.__test__ = False  # type: ignore[attr-defined]
TestDriveResult.__test__ = False  # type: ignore[attr-defined]
