#!/usr/bin/env bash
# Runs every speed benchmark one after the other (so they do not compete for the CPU)
# and keeps their output in benchmarks/out/. Learning checks (benchmarks/learning.py)
# and the reproduction are separate: they take longer.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p benchmarks/out
pip install -q -e ".[bench]"
for b in env_speed update_speed train_speed conv_in_loop; do
  echo "== $b ($(date -u '+%Y-%m-%d %H:%M UTC'), load: $(cut -d' ' -f1-3 /proc/loadavg))"
  python "benchmarks/$b.py" 2>&1 | tee "benchmarks/out/$b.txt"
done
