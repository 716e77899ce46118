"""l2d's procedural driving simulator as a gymnasium environment.

    import gymnasium as gym, l2d_sim
    env = gym.make("l2d/LaneKeeping-v0")                 # training roads, 64x64 camera
    env = gym.make("l2d/LaneKeeping-v0", route="test", sim_weather="rain", camera_width=96)
    envs = gym.make_vec("l2d/LaneKeeping-v0", num_envs=8) # stepped together in Rust

See :mod:`l2d_sim.env` for the spaces, reward and episode ends, :mod:`l2d_sim.config` for
the keyword arguments, and :func:`l2d_sim.test_drive` for l2d's test drive.
"""

import gymnasium as gym

from .config import KEYS, compose
from .env import LaneKeepingEnv
from .testdrive import Segment, TestDriveResult, test_drive
from .vector import LaneKeepingVectorEnv

__all__ = [
    "KEYS",
    "LaneKeepingEnv",
    "LaneKeepingVectorEnv",
    "Segment",
    "TestDriveResult",
    "compose",
    "test_drive",
]

ENV_ID = "l2d/LaneKeeping-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="l2d_sim.env:LaneKeepingEnv",
        vector_entry_point="l2d_sim.vector:LaneKeepingVectorEnv",
    )
