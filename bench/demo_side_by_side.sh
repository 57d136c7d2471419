#!/usr/bin/env bash
# `make demo` on fresh clones of two commits, one after the other (issue 18's measure):
#   bench/demo_side_by_side.sh [OLD=3d34b20] [NEW=HEAD] [OUT=/tmp/demo-side-by-side]
# Prints the bare simulation's speed and the load before each run, then each run's
# `/usr/bin/time` line and "demo finished" line; the logs stay in OUT. Run it on an
# otherwise idle machine: the two runs share it one after the other.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
old=${1:-3d34b20}
new=${2:-HEAD}
out=${3:-/tmp/demo-side-by-side}
rm -rf "$out"
mkdir -p "$out"
new=$(git -C "$repo" rev-parse --short "$new")
for name in old new; do
  git clone -q "$repo" "$out/$name"
  git -C "$out/$name" checkout -q "${!name}"
done
sim() {
  (cd "$repo" && .venv/bin/python -c \
    "from bench.bench_physics import bench_sim; print('bare simulation [steps/s]:', {k: round(v) for k, v in bench_sim()})")
}
for name in old new; do
  echo "== $name: ${!name}"
  sim
  echo "load: $(cut -d' ' -f1-3 /proc/loadavg)"
  (cd "$out/$name" && /usr/bin/time -f "%e s wall, %U s user, %S s sys" make demo \
    > "$out/$name.log" 2> "$out/$name.time") || echo "make demo failed (see $out/$name.log)"
  tail -1 "$out/$name.time"
  grep "demo finished" "$out/$name.log" || true
done
