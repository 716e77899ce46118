#!/usr/bin/env bash
# The benchmark-level learning goal (issue 3): after 10 training episodes from pixels the
# 250 m test route is driven without disengagement on at least 4 of 5 seeds — and the
# learning curve beyond it.
#
#   benches/learning.sh [SEEDS...] [-- extra `l2d run` arguments, e.g. --set learner.tau=0.01]
#
# For each seed (default 1 2 3 4 5) runs, with the release build,
#   l2d run --tasks "train*10,test,train*10,test,train*10,test" --seed N
# into $L2D_BENCH_DIR/sN (default /tmp/l2d-learning-bench); the test tasks neither train
# nor touch the learner, so the three test drives are the policy after 10, 20 and 30
# training episodes. $L2D_BENCH_ROUNDS (default 3) sets how many of the 10-episode rounds;
# $L2D_BENCH_TASKS replaces the whole task script (the rows are then "after N episodes" for
# each test task, e.g. "train*10,test,train,test,train,test" for 10, 11 and 12).
# Prints per seed and round the training distance so far, the test drive's first segment,
# its disengagements over the 250 m route and metres per disengagement, then per round the
# seeds that drove the route clean and the mean metres per disengagement (a clean drive
# counts as 250 m). $L2D_BENCH_JOBS (default 1) runs that many seeds at once (each with
# RAYON_NUM_THREADS=1 when more than 1).
#
# The zero policy on the same routes: `benches/learning.sh 1 2 3 4 5 -- --policy zero`
# (the rounds then repeat the same drive).
set -euo pipefail
cd "$(dirname "$0")/.."
source benches/lib.sh
bench_parse "$@"
out="${L2D_BENCH_DIR:-/tmp/l2d-learning-bench}"
rounds="${L2D_BENCH_ROUNDS:-3}"
jobs="${L2D_BENCH_JOBS:-1}"
tasks=$(for _ in $(seq "$rounds"); do printf 'train*10,test,'; done)
tasks="${L2D_BENCH_TASKS:-${tasks%,}}"
mkdir -p "$out"
cargo build --release --quiet
one() {
  local s=$1; shift
  rm -rf "$out/s$s"
  if [[ "$jobs" -gt 1 ]]; then export RAYON_NUM_THREADS=1; fi
  ./target/release/l2d run --tasks "$tasks" --seed "$s" --run-dir "$out/s$s" "$@" \
    > "$out/s$s.log" 2>&1
}
running=0
for s in "${seeds[@]}"; do
  bench_spawn one "$s" "${args[@]}"
done
wait
python3 - "$out" "${seeds[@]}" <<'PY'
import json, sys
out, seeds = sys.argv[1], sys.argv[2:]
ROUTE = 250.0
per_round = {}
for s in seeds:
    d = json.load(open(f"{out}/s{s}/summary.json"))
    eps = [e for e in d["episodes"] if not e["undone"]]
    trained, train_m = 0, 0.0
    for e in eps:
        if e["task"] == "train":
            trained += 1
            train_m += e["distance_m"]
        elif e["task"] == "test" and e["segment"] == 0:
            segs = [x for x in eps if x["task"] == "test" and x["index"] == e["index"]]
            dis = sum(1 for x in segs if x["disengagement"])
            dist = sum(x["distance_m"] for x in segs)
            mpd = dist / dis if dis else ROUTE
            per_round.setdefault(trained, []).append((dis, mpd))
            print(f"seed {s} after {trained:2} episodes ({train_m:6.1f} m trained): first segment "
                  f"{e['distance_m']:6.1f} m, {dis:3} disengagements over {dist:5.1f} m, "
                  f"{mpd:6.1f} m per disengagement")
for n, r in sorted(per_round.items()):
    clean = sum(1 for dis, _ in r if dis == 0)
    mean = sum(m for _, m in r) / len(r)
    print(f"after {n} episodes: {clean}/{len(r)} seeds drove the route without disengagement; "
          f"mean {mean:.1f} m per disengagement")
PY
