#!/usr/bin/env bash
# Regenerate the figures of docs/reproduction.md with the tool itself.
set -euo pipefail
cd "$(dirname "$0")/.."
for c in sacd sacd-improved lqr; do
  hfv-cosim run --scenario nominal --controller "$c" --out "build/docs/$c" > /dev/null
  mkdir -p "docs/figures/$c"
  cp build/docs/$c/*.png build/docs/$c/metrics.json "docs/figures/$c/"
done
hfv-cosim compare --scenario nominal --controllers sacd,nbc,lqr --jobs 2 --out build/docs/compare > /dev/null
mkdir -p docs/figures/compare
cp build/docs/compare/*.png build/docs/compare/comparison.md build/docs/compare/comparison.csv docs/figures/compare/
# The step-timing figure of docs/master.md: a paced run (run it on a quiet machine).
hfv-cosim run --scenario nominal --stop-time 20 --realtime --out build/docs/timing > /dev/null
mkdir -p docs/figures/timing
cp build/docs/timing/step_times.png build/docs/timing/metrics.json docs/figures/timing/
