"""The single environment: gymnasium's checker, spaces, seeding and roads, bad actions and
bad keyword arguments."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import l2d_sim
from l2d_sim.env import LaneKeepingEnv

ID = "l2d/LaneKeeping-v0"


def drive(env, actions):
    """Step ``actions`` until the episode ends; returns (rewards, last info, frames)."""
    rewards, frames, info = [], [], {}
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        rewards.append(r)
        frames.append(obs["image"])
        if term or trunc:
            break
    return rewards, info, frames


def test_make_and_check_env():
    env = gym.make(ID)
    check_env(env.unwrapped, skip_render_check=False)
    check_env(gym.make(ID, route="test", render_mode="rgb_array").unwrapped)
    obs, info = env.reset(seed=1)
    assert obs["image"].shape == (64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["speed"].shape == (1,) and obs["steering"].shape == (1,)
    assert env.action_space.low.tolist() == [-1.0, 0.0]
    assert env.action_space.high.tolist() == [1.0, 10.0]
    # Ground truth in info only.
    assert set(obs) == {"image", "speed", "steering"}
    assert set(info["truth"]) == {"lateral_offset_m", "heading_error_rad", "progress_m"}


def test_image_size_and_config_keys_are_keyword_arguments():
    env = LaneKeepingEnv(camera_width=96, camera_height=72, control_max_setpoint_kmh=7.5)
    obs, _ = env.reset(seed=3)
    assert obs["image"].shape == (72, 96, 3)
    assert env.action_space.high.tolist() == [1.0, 7.5]
    assert env.config["camera"]["width"] == 96
    # Every key of the three sections has its keyword argument, nested ones too.
    assert l2d_sim.KEYS["sim_weather"] == "sim.weather"
    assert l2d_sim.KEYS["sim_dynamics_mass_kg"] == "sim.dynamics.mass_kg"
    assert l2d_sim.KEYS["control_speed_kp"] == "control.speed_kp"
    assert len(l2d_sim.KEYS) > 40
    rain = LaneKeepingEnv(route="test", sim_weather="rain")
    _, info = rain.reset(seed=3)
    assert info["weather"] == "rain"


def test_reset_seed_picks_l2d_roads():
    env = LaneKeepingEnv()
    _, a0 = env.reset(seed=5)
    _, a1 = env.reset()
    _, a2 = env.reset()
    assert (a0["train_episode"], a1["train_episode"], a2["train_episode"]) == (0, 1, 2)
    assert len({a0["road_seed"], a1["road_seed"], a2["road_seed"]}) == 3
    # The same seed starts the same sequence of training roads.
    _, b0 = env.reset(seed=5)
    _, b1 = env.reset()
    assert (b0["road_seed"], b1["road_seed"]) == (a0["road_seed"], a1["road_seed"])
    _, k = env.reset(options={"episode": 1})
    assert k["road_seed"] == a1["road_seed"]
    # The test route of seed N is road N, as `l2d sim render --seed N`.
    test = LaneKeepingEnv(route="test")
    _, t = test.reset(seed=5)
    assert t["road_seed"] == 5 and t["route"] == "test"
    _, t2 = test.reset(options={"start_m": 40.0})
    assert t2["road_seed"] == 5
    assert abs(t2["truth"]["progress_m"] - 40.0) < 0.3


def test_same_seed_same_bytes():
    def run(seed):
        env = LaneKeepingEnv()
        obs, _ = env.reset(seed=seed)
        acts = [np.array([0.3 * math.sin(0.2 * k), 8.0], np.float32) for k in range(60)]
        r, info, frames = drive(env, acts)
        return obs["image"], r, frames

    a, b, c = run(11), run(11), run(12)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert all(np.array_equal(x, y) for x, y in zip(a[2], b[2]))
    assert not np.array_equal(a[0], c[0])


def test_reward_is_metres_and_episode_ends_are_reported():
    env = LaneKeepingEnv(route="test")
    env.reset(seed=2)
    rewards, info, _ = drive(env, [[0.0, 8.0]] * 2000)
    # Straight ahead leaves the lane: a disengagement, terminated, with the metres driven.
    assert info["end"].startswith("disengaged:")
    assert info["disengagement"] is True
    assert sum(rewards) > 1.0
    assert abs(sum(rewards) - info["truth"]["progress_m"]) < 0.05
    with pytest.raises(RuntimeError, match="call reset"):
        env.step([0.0, 8.0])
    # A short time limit truncates.
    env = LaneKeepingEnv(route="test", sim_time_limit_s=1.0)
    env.reset(seed=2)
    for _ in range(20):
        _, _, term, trunc, info = env.step([0.0, 5.0])
        if term or trunc:
            break
    assert (term, trunc, info["end"]) == (False, True, "time_limit")


def test_bad_actions_are_handled_as_l2d_does():
    env = LaneKeepingEnv(route="test")
    env.reset(seed=1)
    # Out of range: clamped by the vehicle's limiter, the episode goes on.
    _, _, term, trunc, info = env.step(np.array([3.0, 25.0], np.float32))
    assert info["applied"] == (1.0, 10.0)
    assert not (term or trunc)
    _, _, _, _, info = env.step([-7.0, -4.0])
    assert info["applied"] == (-1.0, 0.0)
    # NaN or infinity: the car is stopped and the episode ends, as l2d's `invalid_action`.
    for bad in ([float("nan"), 5.0], [0.0, float("inf")]):
        env.reset(seed=1)
        env.step([0.0, 8.0])
        obs, r, term, trunc, info = env.step(bad)
        assert (term, trunc, r, info["end"]) == (True, False, 0.0, "invalid_action")
        assert info["disengagement"] is True
        assert obs["speed"][0] == 0.0
    with pytest.raises(ValueError, match="2 numbers"):
        env.step([1.0, 2.0, 3.0])


def test_bad_keyword_arguments_name_the_key():
    with pytest.raises(TypeError, match="'sim_wether'.*did you mean 'sim_weather'"):
        gym.make(ID, sim_wether="rain")
    with pytest.raises(ValueError, match=r"sim_weather='snow'.*unknown variant `snow`"):
        LaneKeepingEnv(sim_weather="snow")
    with pytest.raises(ValueError, match=r"camera_width='wide'.*camera.width"):
        LaneKeepingEnv(camera_width="wide")
    with pytest.raises(ValueError, match=r"camera_width=0.*out of range"):
        LaneKeepingEnv(camera_width=0)
    with pytest.raises(ValueError, match=r"sim_dynamics_mass_kg=None"):
        LaneKeepingEnv(sim_dynamics_mass_kg=None)
    with pytest.raises(ValueError, match="route 'highway'"):
        LaneKeepingEnv(route="highway")
    with pytest.raises(ValueError, match="unknown options"):
        LaneKeepingEnv().reset(seed=1, options={"start": 3})


def test_config_file_of_a_run(tmp_path):
    cfg = tmp_path / "config.json"
    cfg.write_text('{"seed": 9, "learner": {"gamma": 0.9}, "sim": {"weather": "fog"}}')
    env = LaneKeepingEnv(route="test", config=str(cfg), camera_width=32)
    _, info = env.reset(seed=4)
    assert info["weather"] == "fog"
    assert env.observation_space["image"].shape == (64, 32, 3)
    with pytest.raises(ValueError, match="cannot read"):
        LaneKeepingEnv(config=str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="sim.wether"):
        LaneKeepingEnv(config={"sim": {"wether": "fog"}})
