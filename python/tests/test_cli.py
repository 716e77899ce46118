"""Determinism against the Rust command line: the environment's frames are those of `l2d
sim render`, and l2d's test drive of the zero policy through the environment drives the
same segments, to the float32 bit, as `l2d run --policy zero --tasks test`.

The `l2d` binary is `$L2D_BIN`, else the workspace's `target/debug/l2d` or
`target/release/l2d`, else it is built with `cargo build`.
"""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from l2d_sim.env import LaneKeepingEnv
from l2d_sim.testdrive import test_drive as drive_test_route

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def l2d():
    env = os.environ.get("L2D_BIN")
    if env:
        return env
    for profile in ("debug", "release"):
        p = ROOT / "target" / profile / "l2d"
        if p.exists():
            return str(p)
    assert shutil.which("cargo"), "no l2d binary and no cargo to build it"
    subprocess.run(["cargo", "build", "--quiet", "--bin", "l2d"], cwd=ROOT, check=True)
    return str(ROOT / "target" / "debug" / "l2d")


@pytest.mark.parametrize(
    "seed,weather,progress,size",
    [(3, None, 0.0, (64, 64)), (4, "rain", 60.0, (64, 64)), (7, "dusk", 12.5, (48, 40))],
)
def test_frames_are_those_of_sim_render(l2d, tmp_path, seed, weather, progress, size):
    out = tmp_path / "f.png"
    cmd = [l2d, "sim", "render", "--seed", str(seed), "--progress", str(progress)]
    cmd += ["--size", f"{size[0]}x{size[1]}", "--out", str(out)]
    kwargs = {"camera_width": size[0], "camera_height": size[1]}
    if weather:
        cmd += ["--weather", weather]
        kwargs["sim_weather"] = weather
    subprocess.run(cmd, check=True, capture_output=True)
    env = LaneKeepingEnv(route="test", **kwargs)
    obs, _ = env.reset(seed=seed, options={"start_m": progress})
    assert np.array_equal(obs["image"], np.asarray(Image.open(out).convert("RGB")))


@pytest.mark.parametrize("seed", [1, 4])
def test_zero_policy_drives_what_l2d_run_drives(l2d, tmp_path, seed):
    run = tmp_path / "run"
    subprocess.run(
        [l2d, "run", "--policy", "zero", "--tasks", "test", "--seed", str(seed), "--run-dir", str(run)],
        check=True,
        capture_output=True,
    )
    summary = json.loads((run / "summary.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    zero = cfg["agent"]["zero_speed_kmh"]
    rust = [e for e in summary["episodes"] if e["task"] == "test"]
    limit = cfg["agent"]["test_max_disengagements"]
    py = drive_test_route(lambda obs: np.array([0.0, zero], np.float32), seed, limit, config=cfg)
    assert len(py.segments) == len(rust) > 1
    for p, r in zip(py.segments, rust):
        assert np.float32(p.start_m) == np.float32(r["start_m"])
        assert np.float32(p.distance_m) == np.float32(r["distance_m"]), (p, r)
        assert p.end == r["end"] and p.steps == r["steps"]
    table = summary["table"]["test"]
    assert py.disengagements == table["disengagements"]
    assert abs(py.distance_m - table["distance_m"]) < 1e-3
