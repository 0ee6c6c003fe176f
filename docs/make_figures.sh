#!/usr/bin/env bash
# Regenerate the figures of docs/reproduction.md with the tool itself.
set -euo pipefail
cd "$(dirname "$0")/.."
for c in sacd sacd-improved lqr; do
  hfv-cosim run --scenario nominal --controller "$c" --out "build/docs/$c" > /dev/null
  mkdir -p "docs/figures/$c"
  cp build/docs/$c/*.png build/docs/$c/metrics.json "docs/figures/$c/"
done
