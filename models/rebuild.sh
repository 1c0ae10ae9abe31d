#!/usr/bin/env bash
# Rebuilds every bundled reward model from the demos it was fit from.
# Run from the repository root: bash models/rebuild.sh [name ...]
# Each fit is seeded (seed 0), so a rebuild gives the same model.onnx (same sha256)
# on the same library versions.
set -euo pipefail
build() {  # build NAME DEMOS [extra fit options...]
  local name=$1 demos=$2; shift 2
  local tmp; tmp=$(mktemp -d)
  cp "$demos" "$tmp/demos.npz"
  gym-drex fit "$tmp/demos.npz" -o "models/$name" --seed 0 --force --quiet "$@"
  cp "$tmp/demos.npz" "models/$name/demos.npz"
  rm -rf "$tmp"
  echo "built models/$name"
}
want=("$@")
run() { if [ ${#want[@]} -eq 0 ] || [[ " ${want[*]} " == *" $1 "* ]]; then build "$@"; fi; }
run halfcheetah benchmarks/demos/halfcheetah.npz
run hopper benchmarks/demos/hopper.npz
