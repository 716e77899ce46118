#!/usr/bin/env bash
# The Stable-Baselines3 peer benchmark (benches/sb3_peer.py): SAC and TD3, SB3's defaults and
# the tuned setting, on the seeds of benches/learning.sh (default 1-5), each tested as l2d
# tests after 10 and 100 training episodes; one run at a time under nice, then the table.
#
#   python3 -m venv /tmp/sb3 && /tmp/sb3/bin/pip install './python[bench]'
#   L2D_SB3_PY=/tmp/sb3/bin/python benches/sb3_peer.sh [SEEDS...]
#
# $L2D_SB3_DIR (default /tmp/l2d-sb3-peer) keeps one JSON per run; finished runs are read,
# not run again. $L2D_SB3_AFTER (default "10 100") sets the test points.
set -euo pipefail
cd "$(dirname "$0")/.."
py="${L2D_SB3_PY:-python3}"
seeds=("$@")
[[ ${#seeds[@]} -gt 0 ]] || seeds=(1 2 3 4 5)
# shellcheck disable=SC2086
for setting in default tuned; do
  for algo in sac td3; do
    nice -n 19 "$py" benches/sb3_peer.py --algo "$algo" --setting "$setting" \
      --seeds "${seeds[@]}" --after ${L2D_SB3_AFTER:-10 100} > /dev/null
  done
done
"$py" benches/sb3_peer.py --table
