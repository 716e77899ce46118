#!/usr/bin/env bash
# The benchmark-level learning goal (issue 3): after 10 training episodes from pixels the
# 250 m test route is driven without disengagement on at least 4 of 5 seeds.
#
#   benches/learning.sh [SEEDS...] [-- extra `l2d run` arguments, e.g. --set learner.tau=0.01]
#
# Runs `l2d run --tasks "train*10,test" --seed N` (release build) for each seed (default
# 1 2 3 4 5) into $L2D_BENCH_DIR/sN (default /tmp/l2d-learning-bench), then prints per seed
# the training distances, the test drive's first-segment distance, its disengagements over
# the route and metres per disengagement, and the count of seeds that drove the route
# clean. Each run takes minutes (10 × 500 optimisation steps of batch 64 on the CPU).
#
# Measured 2026-12-12 on the shared 2-core machine (4 helpers running; 40–100 s per
# optimisation), seed 1 and 2, 10 training episodes from pixels, test drive continued after
# each disengagement (figures from `cargo run --release -p l2d-agent --example drive_diag --
# --seed N --episodes 10 --segments 20|30 [--learner JSON]`, same learner, sim and tasks;
# this script itself was not run end to end for lack of time):
#   zero policy (8 km/h):     seed 1: first segment 26.1 m, 23 disengagements (10.9 m each)
#                              seed 2: first segment 22.4 m, 24 disengagements (10.4 m each)
#   before (DDPG, τ 0.005, 250 steps): seed 1: 1.6 m, 100 disengagements over 157 m
#                              seed 2: 1.7 m, 100 disengagements over 171 m (steering at ±1)
#   TD3, τ 0.05, 500 steps, pre-tanh penalty 0.3, no LayerNorm, no shifts:
#                              seed 1: 11.5 m, ≥ 20 disengagements (run capped at 20)
#                              seed 2: 11.3 m, 19 disengagements over 250 m (13.2 m each)
#   now (the defaults: the above + `layer_norm` + `augment_pad` 4):
#                              seed 1: 64.0 m, 8 disengagements over 250 m (31 m each)
#                              seed 2: 103.0 m, 3 disengagements over 250 m (83 m each)
# This script end to end (`benches/learning.sh 1 2 3`, the same defaults, load ~4), i.e. the
# real `l2d run` path, does NOT reproduce the drive_diag figures: first segments 11.9, 9.0,
# 10.5 m; 25, 27, 27 disengagements (10.0, 9.3, 9.3 m each) — no better than zero.
# The goal (4 of 5 seeds without disengagement) is not met.
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=()
while [[ $# -gt 0 && "$1" != "--" ]]; do seeds+=("$1"); shift; done
[[ "${1:-}" == "--" ]] && shift
[[ ${#seeds[@]} -eq 0 ]] && seeds=(1 2 3 4 5)
out="${L2D_BENCH_DIR:-/tmp/l2d-learning-bench}"
mkdir -p "$out"
cargo build --release --quiet
for s in "${seeds[@]}"; do
  rm -rf "$out/s$s"
  ./target/release/l2d run --tasks "train*10,test" --seed "$s" --run-dir "$out/s$s" "$@" \
    > "$out/s$s.log" 2>&1
done
python3 - "$out" "${seeds[@]}" <<'PY'
import json, sys
out, seeds = sys.argv[1], sys.argv[2:]
clean = 0
for s in seeds:
    d = json.load(open(f"{out}/s{s}/summary.json"))
    eps = [e for e in d["episodes"] if not e["undone"]]
    train = [round(e["distance_m"], 1) for e in eps if e["task"] == "train"]
    test = [e for e in eps if e["task"] == "test"]
    t = d["table"]["test"]
    first = test[0]["distance_m"] if test else 0.0
    clean += t["disengagements"] == 0
    mpd = t["meters_per_disengagement"]
    print(f"seed {s}: train {train} m; test first segment {first:.1f} m, "
          f"{t['disengagements']} disengagements over {t['distance_m']:.1f} m"
          + (f", {mpd:.1f} m per disengagement" if mpd else ""))
print(f"{clean}/{len(seeds)} seeds drove the test route without disengagement")
PY
