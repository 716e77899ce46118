#!/usr/bin/env python3
"""Compare two l2d run folders as tests/resume.rs does: the bytes of
checkpoint/model.safetensors, the summary's episode records and events.jsonl, with the
wall-clock fields left out. Exit 1 naming what differs."""
import json
import sys
from pathlib import Path

WALL = {"optimise_s", "time_s"}


def strip(v):
    if isinstance(v, dict):
        return {k: strip(x) for k, x in v.items() if k not in WALL}
    if isinstance(v, list):
        return [strip(x) for x in v]
    return v


def outcome(d: Path):
    model = (d / "checkpoint/model.safetensors").read_bytes()
    episodes = strip(json.loads((d / "summary.json").read_text())["episodes"])
    events = [strip(json.loads(l)) for l in (d / "events.jsonl").read_text().splitlines()]
    return model, episodes, events


a, b = Path(sys.argv[1]), Path(sys.argv[2])
for name, x, y in zip(("model.safetensors", "episode records", "events"), outcome(a), outcome(b)):
    if x != y:
        print(f"FAIL: {name} differ between {a} and {b}")
        if isinstance(x, list):
            print(f"  {len(x)} against {len(y)} entries")
            for i, (p, q) in enumerate(zip(x, y)):
                if p != q:
                    print(f"  first difference at {i}:\n    {p}\n    {q}")
                    break
        sys.exit(1)
print("same model bytes, episodes and events")
