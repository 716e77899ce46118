# Shared by the benchmark scripts, which source it after `cd` to the repository root; not
# run on its own.

# bench_parse SEEDS... [-- ARGS...]: the seeds (default 1 2 3 4 5) into the array `seeds`,
# the extra `l2d run` arguments into `args`.
bench_parse() {
  seeds=()
  while [[ $# -gt 0 && "$1" != "--" ]]; do seeds+=("$1"); shift; done
  if [[ "${1:-}" == "--" ]]; then shift; fi
  args=("$@")
  if [[ ${#seeds[@]} -eq 0 ]]; then seeds=(1 2 3 4 5); fi
}

# bench_spawn COMMAND...: runs COMMAND in the background, at most $jobs at once (the caller
# sets `jobs` and `running=0`, and `wait`s at the end).
bench_spawn() {
  "$@" &
  running=$((running + 1))
  if [[ "$running" -ge "$jobs" ]]; then
    wait -n
    running=$((running - 1))
  fi
}
