"""The gymnasium environment's cost per step beside the simulator's own: the drive of `l2d
bench --only sim` (the ground-truth lane keeper at 10 km/h over training roads of seed 0,
64x64 frames) through `l2d_sim.LaneKeepingEnv.step`, and through the native call alone
(`env.unwrapped._sim.step`, without gymnasium's checker wrappers and the observation dict).

    python benches/env_overhead.py [--seconds 5] [--vector 8]

Prints steps per CPU-second of this process (the one-core figure on a shared machine, as
the bench's `steps_per_cpu_s`) and per wall-clock second. Compare with `l2d bench --json
--only sim` run alternately: the overhead per step is 1/env - 1/native.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import l2d_sim  # noqa: F401  (registers the environment)


def lane_keeper(truth) -> tuple[float, float]:
    s = -(1.0 * truth["lateral_offset_m"] + 2.5 * truth["heading_error_rad"])
    return max(-1.0, min(1.0, s)), 10.0


def measure(step, reset, seconds: float) -> dict:
    info = reset(0)
    steps = 0
    c0, w0 = time.process_time(), time.perf_counter()
    while True:
        done, info = step(info)
        steps += 1
        if done:
            info = reset(None)
        if steps % 200 == 0 and time.perf_counter() - w0 >= seconds:
            break
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return {"steps": steps, "steps_per_cpu_s": round(steps / cpu), "steps_per_s": round(steps / wall)}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--vector", type=int, default=0, help="also the vector env of N cars (steps counted per car)")
    a = p.parse_args()
    out = {}

    env = gym.make("l2d/LaneKeeping-v0")

    def env_reset(seed):
        return env.reset(seed=seed)[1]["truth"]

    def env_step(truth):
        _, _, term, trunc, info = env.step(np.array(lane_keeper(truth), np.float32))
        return term or trunc, info["truth"]

    out["env"] = measure(env_step, env_reset, a.seconds)

    sim = env.unwrapped._sim

    def nat_reset(seed):
        return sim.reset(seed)[3]["truth"]

    def nat_step(truth):
        r = sim.step(*lane_keeper(truth))
        return r[4] or r[5], r[6]["truth"]

    out["native"] = measure(nat_step, nat_reset, a.seconds)
    e, n = out["env"]["steps_per_cpu_s"], out["native"]["steps_per_cpu_s"]
    out["env_overhead_us_per_step"] = round(1e6 / e - 1e6 / n, 1)

    if a.vector:
        envs = gym.make_vec("l2d/LaneKeeping-v0", num_envs=a.vector)
        obs, info = envs.reset(seed=0)
        steps, w0 = 0, time.perf_counter()
        c0 = time.process_time()
        while time.perf_counter() - w0 < a.seconds:
            s = -(1.0 * info["lateral_offset_m"] + 2.5 * info["heading_error_rad"])
            acts = np.stack([np.clip(s, -1, 1), np.full(a.vector, 10.0)], axis=1).astype(np.float32)
            obs, _, _, _, info = envs.step(acts)
            steps += a.vector
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        out[f"vector_{a.vector}"] = {"car_steps": steps, "car_steps_per_s": round(steps / wall),
                                     "car_steps_per_cpu_s": round(steps / cpu)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
