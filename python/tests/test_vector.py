"""The vector environment: N simulators stepped in Rust give, car for car, what N single
environments give, with gymnasium's next-step autoreset; it runs with the interpreter
released (another Python thread runs meanwhile)."""

import threading
import time

import gymnasium as gym
import numpy as np
import pytest

from l2d_sim.env import LaneKeepingEnv
from l2d_sim.vector import LaneKeepingVectorEnv

ID = "l2d/LaneKeeping-v0"


def policy(k, n):
    """A weaving open-loop action per car, different per car."""
    return np.array(
        [[0.5 * np.sin(0.13 * k + i), 6.0 + 3.0 * np.cos(0.07 * k + 2 * i)] for i in range(n)],
        np.float32,
    )


def test_make_vec_uses_the_rust_vector_env():
    envs = gym.make_vec(ID, num_envs=3, sim_weather="fog")
    assert isinstance(envs.unwrapped, LaneKeepingVectorEnv)
    obs, info = envs.reset(seed=10)
    assert obs["image"].shape == (3, 64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["speed"].shape == (3, 1)
    assert envs.single_action_space.shape == (2,)
    assert envs.observation_space.contains(obs)
    assert list(info["road_seed"]) == [int(s) for s in info["road_seed"]]


@pytest.mark.parametrize("route", ["train", "test"])
def test_vector_matches_single_envs_with_next_step_autoreset(route):
    n, steps = 3, 400
    vec = LaneKeepingVectorEnv(num_envs=n, route=route, sim_time_limit_s=6.0)
    singles = [LaneKeepingEnv(route=route, sim_time_limit_s=6.0) for _ in range(n)]
    vobs, _ = vec.reset(seed=20)
    sobs = [e.reset(seed=20 + i)[0] for i, e in enumerate(singles)]
    pending = [False] * n
    ends = 0
    for k in range(steps):
        acts = policy(k, n)
        vobs, vr, vterm, vtrunc, vinfo = vec.step(acts)
        for i, e in enumerate(singles):
            if pending[i]:
                o, _ = e.reset()
                r, term, trunc = 0.0, False, False
                assert vinfo["reset"][i]
            else:
                o, r, term, trunc, info = e.step(acts[i])
                assert vinfo["end"][i] == info["end"]
                assert vinfo["_end"][i] == (info["end"] is not None)
                assert vinfo["progress_m"][i] == np.float32(info["truth"]["progress_m"])
            assert np.array_equal(vobs["image"][i], o["image"]), (k, i)
            assert vobs["speed"][i, 0] == o["speed"][0]
            assert (vr[i], vterm[i], vtrunc[i]) == (np.float32(r), term, trunc)
            pending[i] = term or trunc
            ends += term or trunc
    assert ends >= n, "every car finished at least one episode"


def test_bad_actions_and_seeds():
    vec = LaneKeepingVectorEnv(num_envs=2, route="test")
    vec.reset(seed=[3, 8])
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        vec.step(np.zeros((3, 2), np.float32))
    _, r, term, _, info = vec.step(np.array([[np.nan, 5.0], [9.0, 99.0]], np.float32))
    assert (term[0], info["end"][0]) == (True, "invalid_action")
    assert not term[1] and info["applied"][1].tolist() == [1.0, 10.0]
    with pytest.raises(ValueError, match="3 seeds for 2"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(TypeError, match="unknown keyword argument 'camera_widht'"):
        LaneKeepingVectorEnv(num_envs=2, camera_widht=3)


def test_steps_run_with_the_interpreter_released():
    vec = LaneKeepingVectorEnv(num_envs=4, camera_width=160, camera_height=120)
    vec.reset(seed=1)
    ticks, spans = [], []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.0002)

    t = threading.Thread(target=count)
    t.start()
    try:
        for k in range(30):
            a = policy(k, 4)
            t0 = time.perf_counter()
            vec._batch.step(a)  # the native call alone
            spans.append((t0, time.perf_counter()))
    finally:
        stop.set()
        t.join()
    # A thread that held the interpreter through the call would leave no tick inside it.
    tk = np.array(ticks)
    inside = sum(int(np.searchsorted(tk, b) - np.searchsorted(tk, a, side="right")) for a, b in spans)
    assert inside > 0
