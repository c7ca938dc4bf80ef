#!/bin/bash
# The engine at an earlier commit against the working tree, in one sitting: builds the core-only
# example `preset_run` (crates/torquelab-core/examples/) at BASE (with this tree's copy of the
# example and of examples/common/, so that both sides run the same driver) and here, then times
# each SPEC on both, interleaved, best of REPEATS runs in one process, over ROUNDS rounds. Prints
# both times, their ratio (here / BASE) and whether the two results are byte-for-byte equal
# (wall time aside).
# usage: bash benches/engine-ab.sh BASE [SPEC ...]   (from the project root)
#   SPEC: a preset's name, a spec file, ur5-ctc-fuzzy-<seconds>s (e.g. 5s), or mass-matrix-ur5 /
#   mass-matrix-panda (10,000 evaluations of M(q) a repeat); default: paper-case-3 ur5-ctc-fuzzy-5s
#   env: ROUNDS (3), REPEATS (15)
set -euo pipefail
cd "$(dirname "$0")/.."
base=${1:?usage: engine-ab.sh BASE [SPEC ...]}
shift
specs=("$@")
[ ${#specs[@]} -gt 0 ] || specs=(paper-case-3 ur5-ctc-fuzzy-5s)
rounds=${ROUNDS:-3}
repeats=${REPEATS:-15}
work=target/engine-ab
rm -rf "$work/base"
mkdir -p "$work"
git worktree prune
git worktree add --force --detach "$work/base" "$base" >/dev/null
trap 'git worktree remove --force "$work/base"' EXIT
mkdir -p "$work/base/crates/torquelab-core/examples"
cp -r crates/torquelab-core/examples/preset_run.rs crates/torquelab-core/examples/common \
  "$work/base/crates/torquelab-core/examples/"
export TORQUELAB_SHARED_MODELS=${TORQUELAB_SHARED_MODELS:-$(cd .. && pwd)/shared/models}
(cd "$work/base" && CARGO_TARGET_DIR="$(pwd)/../target-base" cargo build --quiet --release --locked \
  -p torquelab-core --example preset_run)
cargo build --quiet --release --locked -p torquelab-core --example preset_run
a="$work/target-base/release/examples/preset_run"
b=target/release/examples/preset_run
for spec in "${specs[@]}"; do
  best_a=1e9 best_b=1e9
  for _ in $(seq "$rounds"); do
    ta=$("$a" "$spec" "$work/base.json" "$repeats" | awk '{print $(NF-1)}')
    tb=$("$b" "$spec" "$work/here.json" "$repeats" | awk '{print $(NF-1)}')
    best_a=$(awk -v x="$ta" -v y="$best_a" 'BEGIN{print (x < y) ? x : y}')
    best_b=$(awk -v x="$tb" -v y="$best_b" 'BEGIN{print (x < y) ? x : y}')
  done
  same=$(cmp -s "$work/base.json" "$work/here.json" && echo "bit-identical" || echo "results differ")
  awk -v s="$spec" -v a="$best_a" -v b="$best_b" -v r="$same" -v base="$base" \
    'BEGIN{printf "%s: %s %.2f ms, here %.2f ms, ratio %.3f, %s\n", s, base, a, b, b / a, r}'
done
