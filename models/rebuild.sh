#!/usr/bin/env bash
# Rebuilds every bundled reward model from the demos it was fit from.
# Run from the repository root: bash models/rebuild.sh [name ...]
# Each fit is seeded (seed 0), so a rebuild gives the same model.onnx (same sha256)
# on the same library versions and CPU kernels (report.json `versions` lists them).
# The files here were fit with the versions in benchmarks/constraints.txt on an
# earlier machine; on another machine a rebuild can give other models, except Ant's,
# which was refit on the current one (fa049a8d).
set -euo pipefail
build() {  # build NAME DEMOS [extra fit options...]
  local name=$1 demos=$2; shift 2
  gym-drex fit "$demos" -o "models/$name" --seed 0 --force --quiet "$@"
  cp "$demos" "models/$name/demos.npz"  # the folder carries the demos it was fit from
  echo "built models/$name"
}
want=("$@")
run() { if [ ${#want[@]} -eq 0 ] || [[ " ${want[*]} " == *" $1 "* ]]; then build "$@"; fi; }
run halfcheetah benchmarks/demos/halfcheetah.npz
run hopper benchmarks/demos/hopper.npz
run walker2d benchmarks/demos/walker2d.npz
# Ant keeps the +1 offset: with the absorbing one (the default) its reward correlates
# at -0.36 on oracle play (0.95 with +1), and PPO on it fell to -1226 at 200k steps
# (-27 with +1). The fit's guard does not catch this case (docs/).
run ant benchmarks/demos/ant.npz --offset floor
# PointMaze is no longer bundled: its reward imitated the demonstrator rather than
# ranking progress (r = -0.14 on oracle play). Its demos stay in benchmarks/demos/.
