#!/usr/bin/env bash
# Runs the PyTorch reference step (shared/bench/torch_ddpg.py) and l2d's (the bench_step
# example) alternately, ROUNDS times per size, and prints every JSON line with the load
# average before each run, then the medians and the ratio.
#
# usage: agent/benches/compare_torch.sh [SIZES=3x64x64,3x96x128] [ROUNDS=3]
# env:   TORCH_PY (default /tmp/tv/bin/python: python3 -m venv /tmp/tv && /tmp/tv/bin/pip install torch)
#        TORCH_BENCH (default ../shared/bench/torch_ddpg.py next to the checkout, else /work/shared/bench/torch_ddpg.py)
set -euo pipefail
cd "$(dirname "$0")/../.."
sizes=${1:-3x64x64,3x96x128}
rounds=${2:-3}
py=${TORCH_PY:-/tmp/tv/bin/python}
tb=${TORCH_BENCH:-../shared/bench/torch_ddpg.py}
[ -f "$tb" ] || tb=/work/shared/bench/torch_ddpg.py
cargo build --release -q -p l2d-agent --example bench_step
out=$(mktemp)
for r in $(seq "$rounds"); do
  for s in ${sizes//,/ }; do
    echo "# round $r $s torch, load $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$out"
    "$py" "$tb" --sizes "$s" --threads 2 --infer 1000 2>/dev/null | tee -a "$out"
    echo "# round $r $s l2d, load $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$out"
    target/release/examples/bench_step --input "$s" --threads 2 | tee -a "$out"
  done
done
python3 - "$out" <<'PY'
import json, statistics, sys
runs = {}
for line in open(sys.argv[1]):
    if line.startswith("{"):
        d = json.loads(line)
        runs.setdefault((d["size"], d["impl"]), []).append(d)
for size in sorted({s for s, _ in runs}):
    t = runs.get((size, "torch"), []); l = runs.get((size, "l2d-candle"), [])
    if not t or not l:
        continue
    mt = statistics.median(d["train_s"] for d in t); ml = statistics.median(d["train_s"] for d in l)
    it = statistics.median(d["infer_median_ms"] for d in t); il = statistics.median(d["infer_median_ms"] for d in l)
    print(f"{size}: train_s median torch {mt:.3f} s, l2d {ml:.3f} s, l2d/torch {ml/mt:.2f} "
          f"(runs torch {[d['train_s'] for d in t]}, l2d {[round(d['train_s'],3) for d in l]}); "
          f"infer median torch {it:.4f} ms, l2d {il:.4f} ms")
PY
