#!/usr/bin/env bash
# How the policies of finished runs drive roads they never saw (issue 3: is a clean test
# drive the policy or the road?).
#
#   benches/roads.sh [RUN_DIRS...]
#
# For each run folder (default: every s<N> of $L2D_BENCH_DIR, default
# /tmp/l2d-learning-bench, as benches/learning.sh leaves them) runs, with the release build,
#   l2d sim roads --run DIR --first $L2D_ROADS_FIRST --count $L2D_ROADS_COUNT --json DIR/roads.json
# (defaults 500000 and 20: the same routes for every run, none of them a training road or
# a run's test route for seeds below 500000): a test drive on each route with the policy
# the run saved after its last task. Prints per run the routes driven clean, per route the
# runs that drove it clean, and the share of all drives that were clean.
# $L2D_BENCH_JOBS (default 1) runs that many at once.
#
# E.g. after `L2D_BENCH_ROUNDS=1 L2D_BENCH_JOBS=2 benches/learning.sh $(seq 1 20)`:
#   L2D_BENCH_JOBS=2 benches/roads.sh
set -euo pipefail
cd "$(dirname "$0")/.."
source benches/lib.sh
first="${L2D_ROADS_FIRST:-500000}"
count="${L2D_ROADS_COUNT:-20}"
jobs="${L2D_BENCH_JOBS:-1}"
runs=("$@")
if [[ ${#runs[@]} -eq 0 ]]; then
  out="${L2D_BENCH_DIR:-/tmp/l2d-learning-bench}"
  for d in "$out"/s*/; do runs+=("${d%/}"); done
fi
cargo build --release --quiet
one() {
  if [[ "$jobs" -gt 1 ]]; then export RAYON_NUM_THREADS=1; fi
  ./target/release/l2d sim roads --run "$1" --first "$first" --count "$count" \
    --json "$1/roads.json" 2> "$1/roads.log"
}
running=0
for d in "${runs[@]}"; do
  bench_spawn one "$d"
done
wait
python3 - "${runs[@]}" <<'PY'
import json, re, sys
runs = sorted(sys.argv[1:], key=lambda d: [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", d)])
reports = {d: json.load(open(f"{d}/roads.json")) for d in runs}
for d, r in reports.items():
    marks = "".join("." if x["disengagements"] == 0 else "X" for x in r["routes"])
    print(f"{d}: {r['clean']:3} of {len(r['routes'])} routes clean  {marks}")
routes = next(iter(reports.values()))["routes"]
print("per route (runs that drove it clean):")
for i, x in enumerate(routes):
    n = sum(1 for r in reports.values() if r["routes"][i]["disengagements"] == 0)
    print(f"  route {x['route']} ({x['weather']}): {n} of {len(reports)}")
clean = sum(r["clean"] for r in reports.values())
total = sum(len(r["routes"]) for r in reports.values())
print(f"{clean} of {total} drives clean ({100 * clean / total:.1f}%) over {len(reports)} runs")
PY
