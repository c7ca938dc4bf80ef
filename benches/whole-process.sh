#!/bin/bash
# Target 1 of issue 16 with more samples than ../shared/bench/ratio.sh's best of 9: the paper's
# case 3 as a whole process (`BIN run --preset paper-case-3 --output /dev/null`), for one or more
# torquelab binaries, against the plain C program ../shared/bench/case3.c built the same way
# ratio.sh builds it. Every binary and the C program run in turn, ROUNDS times, so that the
# machine's slow spells fall on all of them alike. Prints each one's fastest and median time and
# both against the C program's (fastest to fastest, median to median).
# usage: bash benches/whole-process.sh [BIN ...]   (from the project root; default
#   target/release/torquelab, e.g. also target/dist/torquelab after `cargo build --profile dist`)
#   env: ROUNDS (25)
set -euo pipefail
cd "$(dirname "$0")/.."
bins=("$@")
[ ${#bins[@]} -gt 0 ] || bins=(target/release/torquelab)
for bin in "${bins[@]}"; do
  [ -x "$bin" ] || { echo "no executable $bin (build it first)" >&2; exit 1; }
done
c=$(mktemp -d)/case3
gcc -O3 -march=native -o "$c" ../shared/bench/case3.c -lm
python3 - "${ROUNDS:-25}" "$c" "${bins[@]}" <<'PY'
import statistics, subprocess, sys, time
rounds, c, bins = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
commands = {c: [c, "1", "0.001", "20"]}
for b in bins:
    commands[b] = [b, "run", "--preset", "paper-case-3", "--output", "/dev/null"]
times = {name: [] for name in commands}
for _ in range(rounds):
    for name, cmd in commands.items():
        start = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times[name].append(time.perf_counter() - start)
c_min, c_med = min(times[c]), statistics.median(times[c])
print(f"plain C case3.c: fastest {c_min * 1e3:.2f} ms, median {c_med * 1e3:.2f} ms ({rounds} runs each)")
for b in bins:
    b_min, b_med = min(times[b]), statistics.median(times[b])
    print(f"{b}: fastest {b_min * 1e3:.2f} ms, median {b_med * 1e3:.2f} ms; "
          f"ratio fastest {b_min / c_min:.3f}, median {b_med / c_med:.3f}")
PY
