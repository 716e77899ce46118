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
    print(f"seed {s}: train {train} m; test first segment {first:.1} m, "
          f"{t['disengagements']} disengagements over {t['distance_m']:.1} m"
          + (f", {mpd:.1} m per disengagement" if mpd else ""))
print(f"{clean}/{len(seeds)} seeds drove the test route without disengagement")
PY
