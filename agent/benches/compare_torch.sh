#!/usr/bin/env bash
# Runs the PyTorch reference step (shared/bench/torch_ddpg.py) and l2d's real learner
# (`l2d bench --json --only optimise|inference`, i.e. agent::bench::learner_optimise and
# learner_inference_ms) alternately, ROUNDS times per size and thread count, printing every
# JSON line with the load average before each run, then the medians and the ratio.
#
# usage: agent/benches/compare_torch.sh [SIZES=3x64x64] [ROUNDS=3] [THREADS="2 1"]
# env:   TORCH_PY (default /tmp/tv/bin/python: python3 -m venv /tmp/tv && /tmp/tv/bin/pip install torch)
#        TORCH_BENCH (default ../shared/bench/torch_ddpg.py next to the checkout, else /work/shared/bench/torch_ddpg.py)
set -euo pipefail
cd "$(dirname "$0")/../.."
sizes=${1:-3x64x64}
rounds=${2:-3}
threads=${3:-2 1}
py=${TORCH_PY:-/tmp/tv/bin/python}
tb=${TORCH_BENCH:-../shared/bench/torch_ddpg.py}
[ -f "$tb" ] || tb=/work/shared/bench/torch_ddpg.py
cargo build --release -q --bin l2d
out=$(mktemp)
for r in $(seq "$rounds"); do
  for s in ${sizes//,/ }; do
    for t in $threads; do
      echo "# round $r $s threads $t torch, load $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$out"
      "$py" "$tb" --sizes "$s" --threads "$t" --infer 1000 2>/dev/null | tee -a "$out"
      echo "# round $r $s threads $t l2d, load $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$out"
      RAYON_NUM_THREADS=$t target/release/l2d bench --json --only optimise --input "$s" | tee -a "$out"
      RAYON_NUM_THREADS=$t target/release/l2d bench --json --only inference --input "$s" | tee -a "$out"
    done
  done
done
python3 - "$out" <<'PY'
import json, statistics, sys
torch, l2d, inf = {}, {}, {}
last = None
for line in open(sys.argv[1]):
    if not line.startswith("{"):
        continue
    d = json.loads(line)
    if d.get("impl") == "torch":
        torch.setdefault((d["size"], d["threads"]), []).append(d)
    elif "optimise_250_steps_s" in d:
        last = (d["input"], d["threads"])
        l2d.setdefault(last, []).append(d)
    elif "actor_inference_ms" in d and last:
        inf.setdefault(last, []).append(d["actor_inference_ms"])
med = statistics.median
for k in sorted(set(torch) & set(l2d)):
    t, l = torch[k], l2d[k]
    mt, ml = med(d["train_s"] for d in t), med(d["optimise_250_steps_s"] for d in l)
    print(f"{k[0]} threads {k[1]}: 250 steps median torch {mt:.2f} s, l2d {ml:.2f} s, "
          f"l2d/torch {ml/mt:.3f} (torch {[d['train_s'] for d in t]}, "
          f"l2d {[round(d['optimise_250_steps_s'], 2) for d in l]}, "
          f"l2d CPU-s {[d.get('optimise_cpu_s') for d in l]}); inference median torch "
          f"{med(d['infer_median_ms'] for d in t):.3f} ms, l2d {med(inf.get(k, [float('nan')])):.3f} ms")
PY
