#!/usr/bin/env bash
# Crash at any instant: one headless run killed with SIGKILL at 20 random instants (driving,
# optimising, checkpointing: wherever the clock says), resumed with `l2d run --resume`
# after each kill, must end bit-identical to the same run never killed: the bytes of
# checkpoint/model.safetensors, the episode records and the events (wall-clock fields left
# out, as tests/resume.rs does).
#
#   benches/kill20.sh [SEED] [KILLS]      (default seed 17, 20 kills)
#
# Uses target/release/l2d if built, else target/debug/l2d. The kill instants are drawn with
# $RANDOM seeded by SEED, uniformly over the uninterrupted run's duration, so they land in
# every phase in proportion to its time. Prints one line per kill and PASS or FAIL.
set -euo pipefail
cd "$(dirname "$0")/.."
seed="${1:-17}"
kills="${2:-20}"
bin=target/release/l2d
[[ -x "$bin" ]] || bin=target/debug/l2d
[[ -x "$bin" ]] || { echo "error: build l2d first (cargo build --release)" >&2; exit 2; }
RANDOM="$seed"
work="$(mktemp -d -t l2d-kill20-XXXXXX)"
# Kept on a failure, for a look at what differs.
trap 'if [[ "${ok:-0}" == 1 ]]; then rm -rf "$work"; else echo "kept: $work"; fi' EXIT
tiny=(--seed "$seed" --set camera.width=16 --set camera.height=16 --set learner.conv_layers=2
  --set learner.optimise_steps=60 --set learner.batch_size=8 --set learner.exploration_episodes=1
  --set sim.time_limit_s=8 --set sim.test_route_length_m=40)
tasks="train*4,undo,train*2,test"

start_ms=$(date +%s%3N)
"$bin" run --tasks "$tasks" --run-dir "$work/reference" "${tiny[@]}" 2>"$work/reference.err"
total_ms=$(( $(date +%s%3N) - start_ms ))
echo "reference run: ${total_ms} ms"

dir="$work/killed"
n=0
first=1
while [[ $n -lt $kills ]]; do
  if [[ $first -eq 1 ]]; then
    "$bin" run --tasks "$tasks" --run-dir "$dir" "${tiny[@]}" 2>>"$work/killed.err" &
    first=0
  elif [[ -f "$dir/checkpoint/manifest.json" ]]; then
    "$bin" run --resume "$dir" 2>>"$work/killed.err" &
  else
    # Killed before the run's first checkpoint: there is nothing to resume; start again.
    rm -rf "$dir"
    "$bin" run --tasks "$tasks" --run-dir "$dir" "${tiny[@]}" 2>>"$work/killed.err" &
  fi
  pid=$!
  # An instant uniform over the whole run (a resumed run has less left: a kill after its
  # end lets it finish, and the run starts over for the remaining kills).
  at_ms=$(( (RANDOM * 32768 + RANDOM) % (total_ms > 1 ? total_ms : 1) ))
  sleep "$(printf '%d.%03d' $((at_ms / 1000)) $((at_ms % 1000)))"
  if kill -0 "$pid" 2>/dev/null; then
    kill -9 "$pid"
    wait "$pid" 2>/dev/null || true
    n=$((n + 1))
    echo "kill $n at ${at_ms} ms"
  else
    wait "$pid" || { echo "FAIL: the resumed run failed (see below)"; tail -5 "$work/killed.err"; exit 1; }
    # Finished before the kill: compare, then start over for the kills left.
    echo "finished before the kill at ${at_ms} ms; checking, then a new run"
    "$(dirname "$0")/kill20_compare.py" "$work/reference" "$dir" || exit 1
    rm -rf "$dir"
    first=1
  fi
done
# Let the last resume finish.
if [[ -d "$dir" ]]; then
  "$bin" run --resume "$dir" 2>>"$work/killed.err" || { echo "FAIL: the last resume failed"; tail -5 "$work/killed.err"; exit 1; }
else
  "$bin" run --tasks "$tasks" --run-dir "$dir" "${tiny[@]}" 2>>"$work/killed.err"
fi
"$(dirname "$0")/kill20_compare.py" "$work/reference" "$dir"
ok=1
echo "PASS: $kills kills, seed $seed"
