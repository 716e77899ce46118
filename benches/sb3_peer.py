"""The Stable-Baselines3 peer benchmark: SAC and TD3 with SB3's MultiInputPolicy (NatureCNN
on the camera image, the speed and steering concatenated) on l2d's simulator through the
gymnasium environment, trained on the training roads of the same seeds as
benches/learning.sh and tested as l2d tests: the noise-free policy (`deterministic=True`)
over the 250 m test route, continued after each disengagement (l2d's TestDrive rule,
`l2d_sim.test_drive`), after each number of training episodes in `--after`.

    benches/sb3_peer.sh                      # every algorithm and setting, seeds 1-5
    python benches/sb3_peer.py --algo sac --setting default --seeds 1 2 --after 10 100

Each (algorithm, setting, seed) writes `OUT/<algo>-<setting>-s<seed>.json`: per test the
episodes trained, environment and gradient steps, the training wall time so far, the
segments, disengagements and metres per disengagement; and every training episode's road,
metres and end. A finished file is read instead of run again. `--table` prints the
Markdown table of what OUT holds.

Settings (`SETTINGS` below): `default` is SB3's defaults but for the replay capacity,
which is set above the transitions 100 episodes can hold (1,800 steps each at most), so
it never wraps and behaves as the default's 1,000,000 without allocating it; `tuned` is
l2d's own schedule and discounting: 500 gradient steps of batch 64 after each episode
(none during it), gamma 0.98 and tau 0.05, and for TD3 l2d's
Ornstein-Uhlenbeck exploration (theta 0.6, sigma 0.4 on the normalised actions).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROUTE_M = 250.0


def settings(algo: str, setting: str, n_actions: int):
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise

    base = {"buffer_size": 200_000}
    if setting == "default":
        return base
    if setting == "tuned":
        kw = dict(
            base,
            learning_starts=0,
            train_freq=(1, "episode"),
            gradient_steps=500,
            batch_size=64,
            gamma=0.98,
            tau=0.05,
        )
        if algo == "td3":
            kw["action_noise"] = OrnsteinUhlenbeckActionNoise(
                np.zeros(n_actions), 0.4 * np.ones(n_actions), theta=0.6, dt=1.0
            )
        return kw
    raise SystemExit(f"unknown --setting {setting!r} (valid: default, tuned)")


def run(algo: str, setting: str, seed: int, after: list[int], out: Path, threads: int) -> dict:
    import torch
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.callbacks import BaseCallback

    import l2d_sim

    torch.set_num_threads(threads)
    env = l2d_sim.LaneKeepingEnv(route="train")
    cls = {"sac": SAC, "td3": TD3}[algo]
    model = cls(
        "MultiInputPolicy",
        env,
        seed=seed,
        verbose=0,
        device="cpu",
        **settings(algo, setting, env.action_space.shape[0]),
    )
    record = {"algo": algo, "setting": setting, "seed": seed, "threads": threads,
              "episodes": [], "tests": []}

    class Episodes(BaseCallback):
        """Records each training episode and stops after `stop_at` of them."""

        def __init__(self):
            super().__init__()
            self.stop_at = 0
            self.metres = 0.0

        def _on_step(self) -> bool:
            self.metres += float(self.locals["rewards"][0])
            if self.locals["dones"][0]:
                info = self.locals["infos"][0]
                record["episodes"].append({
                    "train_episode": info.get("train_episode"),
                    "road_seed": info.get("road_seed"),
                    "distance_m": round(self.metres, 3),
                    "end": info.get("end"),
                    "steps": self.num_timesteps,
                })
                self.metres = 0.0
                if len(record["episodes"]) >= self.stop_at:
                    return False
            return True

    cb = Episodes()
    train_s = 0.0
    for n in after:
        cb.stop_at = n
        t0 = time.perf_counter()
        model.learn(total_timesteps=10**9, callback=cb, reset_num_timesteps=False)
        train_s += time.perf_counter() - t0
        assert len(record["episodes"]) == n, (len(record["episodes"]), n)
        t0 = time.perf_counter()
        drive = l2d_sim.test_drive(lambda obs: model.predict(obs, deterministic=True)[0], seed)
        test_s = time.perf_counter() - t0
        mpd = drive.meters_per_disengagement
        record["tests"].append({
            "after_episodes": n,
            "env_steps": int(model.num_timesteps),
            "gradient_steps": int(model._n_updates),
            "train_wall_s": round(train_s, 1),
            "test_wall_s": round(test_s, 1),
            "distance_m": round(drive.distance_m, 2),
            "disengagements": drive.disengagements,
            "meters_per_disengagement": None if mpd is None else round(mpd, 2),
            "first_segment_m": round(drive.segments[0].distance_m, 2),
            "clean": drive.clean,
        })
        print(f"{algo}-{setting} seed {seed} after {n:3} episodes: {model.num_timesteps} env steps, "
              f"train {train_s:7.1f} s; test: {drive.disengagements} disengagements over "
              f"{drive.distance_m:.1f} m, first segment {drive.segments[0].distance_m:.1f} m",
              file=sys.stderr, flush=True)
        # Written after every test, so an interrupted run keeps what it measured.
        (out / f"{algo}-{setting}-s{seed}.partial.json").write_text(json.dumps(record, indent=1))
    return record


def table(out: Path) -> str:
    rows = {}
    for f in sorted(out.glob("*.json")):
        r = json.loads(f.read_text())
        partial = f.name.endswith(".partial.json")
        if partial and (out / f.name.replace(".partial", "")).exists():
            continue
        for t in r["tests"]:
            key = (r["algo"], r["setting"], t["after_episodes"])
            rows.setdefault(key, []).append((r["seed"], t))
    lines = [
        "| learner | setting | after episodes | seeds | test route clean | mean m per disengagement | mean first segment m | env steps (mean) | training wall time (mean) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (algo, setting, n), v in sorted(rows.items()):
        v.sort()
        seeds = ",".join(str(s) for s, _ in v)
        clean = sum(1 for _, t in v if t["clean"])
        mpd = np.mean([t["meters_per_disengagement"] or ROUTE_M for _, t in v])
        first = np.mean([t["first_segment_m"] for _, t in v])
        steps = np.mean([t["env_steps"] for _, t in v])
        wall = np.mean([t["train_wall_s"] for _, t in v])
        lines.append(f"| SB3 {algo.upper()} | {setting} | {n} | {seeds} | {clean} of {len(v)} | "
                     f"{mpd:.1f} | {first:.1f} | {steps:.0f} | {wall / 60:.1f} min |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", choices=["sac", "td3"], default="sac")
    p.add_argument("--setting", choices=["default", "tuned"], default="default")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument("--after", type=int, nargs="+", default=[10, 100],
                   help="test after this many training episodes (ascending)")
    p.add_argument("--out", type=Path, default=Path(os.environ.get("L2D_SB3_DIR", "/tmp/l2d-sb3-peer")))
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as the l2d bench's jobs)")
    p.add_argument("--table", action="store_true", help="print the table of OUT and exit")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    if a.table:
        print(table(a.out))
        return
    if a.after != sorted(a.after) or a.after[0] < 1:
        raise SystemExit("--after: ascending episode counts from 1")
    for seed in a.seeds:
        done = a.out / f"{a.algo}-{a.setting}-s{seed}.json"
        if done.exists():
            continue
        record = run(a.algo, a.setting, seed, a.after, a.out, a.threads)
        done.write_text(json.dumps(record, indent=1))
        (a.out / f"{a.algo}-{a.setting}-s{seed}.partial.json").unlink(missing_ok=True)
    print(table(a.out))


if __name__ == "__main__":
    main()
