#!/bin/bash
# torquelab's n-joint dynamics beside Pinocchio's C++ on the shared UR5 and Panda, in one
# sitting: `cargo bench --bench simulate` (the dynamics group) and ../shared/bench/pinocchio.sh
# one right after the other, three rounds, best of each; prints the ratios torquelab / Pinocchio
# for M(q) (CRBA), the bias C qdot + G (RNEA) and forward dynamics (ABA in Pinocchio).
# usage: bash benches/against-pinocchio.sh [ROUNDS]   (from the project root)
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
yardstick=../shared/bench/pinocchio.sh
out=$(mktemp -d)
for r in $(seq "$rounds"); do
  cargo bench --quiet --bench simulate -- 'dynamics/(6_ur5|7_panda)' --warm-up-time 1 \
    --measurement-time 3 --noplot 2>/dev/null >"$out/torquelab.$r"
  bash "$yardstick" >"$out/pinocchio.$r" 2>/dev/null
done
python3 - "$out" "$rounds" <<'PY'
import re, sys
out, rounds = sys.argv[1], int(sys.argv[2])
unit = {"ns": 1.0, "µs": 1e3, "us": 1e3, "ms": 1e6}
ours, theirs = {}, {}
for r in range(1, rounds + 1):
    text = open(f"{out}/torquelab.{r}").read()
    # criterion: "<name>  time:   [low unit mid unit high unit]"; the middle value is kept.
    for name, mid, u in re.findall(r"dynamics/(\S+)\s+time:\s+\[\S+ \S+ (\S+) (\S+) \S+ \S+\]", text):
        ours[name] = min(ours.get(name, 1e30), float(mid) * unit[u])
    for model, what, ns in re.findall(r"(\w+)\.urdf nv=\d+ (\w+) ([\d.]+) ns", open(f"{out}/pinocchio.{r}").read()):
        key = f"{model}/{what}"
        theirs[key] = min(theirs.get(key, 1e30), float(ns))
pairs = [("mass_matrix", "crba"), ("bias", "rnea_bias"), ("forward_dynamics", "aba")]
print(f"{'model':<10} {'quantity':<17} {'torquelab ns':>12} {'Pinocchio ns':>12} {'ratio':>6}")
for ours_model, their_model in [("6_ur5_urdf", "ur5_robot"), ("7_panda_urdf", "panda")]:
    for mine, yours in pairs:
        a, b = ours[f"{ours_model}/{mine}"], theirs[f"{their_model}/{yours}"]
        print(f"{their_model:<10} {mine:<17} {a:>12.1f} {b:>12.1f} {a / b:>6.2f}")
PY
