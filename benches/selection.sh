#!/usr/bin/env bash
# Does a noise-free check drive on another road tell which policy will drive the test route?
# (issue 3: choosing the policy to keep by a check inside training.)
#
#   benches/selection.sh [SEEDS...] [-- extra `l2d run` arguments]
#
# For each seed (default 1 2 3 4 5) runs, with the release build, the same training twice:
#   l2d run --tasks "train,test,train,test,..." --seed N                (the test route)
#   l2d run ... --seed N --set sim.test_route_seed=$((N + OFFSET))       (a check road)
# into $L2D_BENCH_DIR/{route,check}/sN (default /tmp/l2d-selection-bench). The test tasks
# neither train nor touch the learner and the test route's seed does not touch the
# training roads, so both runs train bit for bit the same policies and test each, after
# every training episode, on the benchmark's 250 m route and on a 250 m road of another
# seed (OFFSET: $L2D_BENCH_CHECK_OFFSET, default 100000) that no training episode drives.
# $L2D_BENCH_EPISODES (default 10) sets the training episodes, $L2D_BENCH_JOBS (default 1)
# how many runs at once (each with RAYON_NUM_THREADS=1 when more than 1), and
# $L2D_BENCH_FROM (default 5) the first episode a selection may choose.
#
# Prints per seed the disengagements on both roads after every episode, the seeds clean on
# each road after the last episode and on both, and what choosing by the check road gives:
# the latest policy, from episode FROM on, with the most metres per disengagement on the
# check road (a clean drive beats any other), then whether that policy drove the test
# route clean, against the last policy and against the best choice knowing the test route.
set -euo pipefail
cd "$(dirname "$0")/.."
source benches/lib.sh
bench_parse "$@"
out="${L2D_BENCH_DIR:-/tmp/l2d-selection-bench}"
offset="${L2D_BENCH_CHECK_OFFSET:-100000}"
episodes="${L2D_BENCH_EPISODES:-10}"
jobs="${L2D_BENCH_JOBS:-1}"
from="${L2D_BENCH_FROM:-5}"
tasks=$(for _ in $(seq "$episodes"); do printf 'train,test,'; done)
tasks="${tasks%,}"
mkdir -p "$out/route" "$out/check"
cargo build --release --quiet
one() {
  local road=$1 s=$2; shift 2
  local extra=()
  [[ "$road" == check ]] && extra=(--set "sim.test_route_seed=$((s + offset))")
  rm -rf "$out/$road/s$s"
  if [[ "$jobs" -gt 1 ]]; then export RAYON_NUM_THREADS=1; fi
  ./target/release/l2d run --tasks "$tasks" --seed "$s" --run-dir "$out/$road/s$s" \
    "${extra[@]}" "$@" > "$out/$road/s$s.log" 2>&1
}
running=0
for s in "${seeds[@]}"; do
  for road in route check; do
    bench_spawn one "$road" "$s" "${args[@]}"
  done
done
wait
python3 - "$out" "$from" "${seeds[@]}" <<'PY'
import json, sys
out, first, seeds = sys.argv[1], int(sys.argv[2]), sys.argv[3:]

def tests(road, s):
    """Episodes trained -> (disengagements, metres) of the test drive after them."""
    d = json.load(open(f"{out}/{road}/s{s}/summary.json"))
    trained, r = 0, {}
    for e in d["episodes"]:
        if e["undone"]:
            continue
        if e["task"] == "train":
            trained += 1
        elif e["task"] == "test":
            dis, m = r.get(trained, (0, 0.0))
            r[trained] = (dis + e["disengagement"], m + e["distance_m"])
    return r

def mpd(t):
    return t[1] / t[0] if t[0] else float("inf")

route_clean = check_clean = both = chosen_clean = oracle = 0
for s in seeds:
    r, c = tests("route", s), tests("check", s)
    last = max(r)
    eligible = [k for k in sorted(r) if k >= first]
    chosen = max(eligible, key=lambda k: (mpd(c[k]), k))
    print(f"seed {s:>3}: route " + " ".join(f"{r[k][0]:3}" for k in sorted(r))
          + " | check " + " ".join(f"{c[k][0]:3}" for k in sorted(c))
          + f" | chosen after {chosen}: {'clean' if r[chosen][0] == 0 else 'not clean'}")
    route_clean += r[last][0] == 0
    check_clean += c[last][0] == 0
    both += r[last][0] == 0 and c[last][0] == 0
    chosen_clean += r[chosen][0] == 0
    oracle += any(r[k][0] == 0 for k in eligible)
n = len(seeds)
print(f"after {last} episodes: {route_clean}/{n} clean on the test route, {check_clean}/{n} on "
      f"the check road, {both}/{n} on both ({route_clean * check_clean / n:.1f} expected if "
      f"the two were independent)")
print(f"test route clean with the policy chosen by the check road (episodes {first}-{last}): "
      f"{chosen_clean}/{n}; with the last policy: {route_clean}/{n}; with the best choice "
      f"knowing the test route: {oracle}/{n}")
PY
