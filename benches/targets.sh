#!/bin/bash
# Issue 16's four targets in one sitting, each beside its yardstick, in the order the ninth sitting
# of docs/performance.md ran them: M(q), bias and forward dynamics against Pinocchio (target 2);
# the pool's throughput against one thread (target 4); the whole process against the plain C
# program, and the floor's table (target 1); the UR5's CTC + fuzzy step against 13c1975, the
# commit before the work on it began (target 3); how that step grows with n. Every figure comes
# from a script or bench named in the docs; this only runs them one after another, stamping the
# time and the load before each.
# usage: bash benches/targets.sh   (from the project root, after `cargo build --release --locked`
#   and `cargo build --profile dist --locked --bin torquelab`; about 15 minutes)
set -uo pipefail
cd "$(dirname "$0")/.."
stamp() { echo "=== $1: $(date -u +%FT%TZ), $(uptime | sed 's/.*load/load/')"; }
stamp "target 2: bash benches/against-pinocchio.sh 3"
bash benches/against-pinocchio.sh 3
stamp "target 4: TORQUELAB_BENCH_SWEEP_RUNS=1000 cargo bench --bench sweep_efficiency"
TORQUELAB_BENCH_SWEEP_RUNS=1000 cargo bench --quiet --locked --bench sweep_efficiency 2>/dev/null
stamp "target 1: ROUNDS=30 bash benches/whole-process.sh (release, dist)"
ROUNDS=30 bash benches/whole-process.sh target/release/torquelab target/dist/torquelab
for bin in target/dist/torquelab target/release/torquelab target/dist/torquelab target/release/torquelab; do
  echo "../shared/bench/ratio.sh $bin: $(bash ../shared/bench/ratio.sh "$bin")"
done
stamp "target 1: the floor's table (paper_floor 20 [MODE])"
cargo build --quiet --release --locked -p torquelab-core --example paper_floor
for mode in "" engine-compensator engine-controller engine-derivative; do
  target/release/examples/paper_floor 20 $mode | tail -1
done
stamp "target 3: ROUNDS=4 REPEATS=10 bash benches/engine-ab.sh 13c1975 ur5-ctc-fuzzy-5s ur5-ctc-fuzzy-1s"
ROUNDS=4 REPEATS=10 bash benches/engine-ab.sh 13c1975 ur5-ctc-fuzzy-5s ur5-ctc-fuzzy-1s
stamp "target 3: cargo bench --bench simulate -- ctc_fuzzy_500_steps_by_joints"
cargo bench --quiet --locked --bench simulate -- ctc_fuzzy_500_steps_by_joints --warm-up-time 1 \
  --measurement-time 3 --noplot 2>/dev/null | grep -E "by_joints|time:"
stamp "done"
