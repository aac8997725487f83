#!/usr/bin/env bash
# rig record --source candump:LOG versus the same work in Python (pipeline.py).
#
# 1. builds rig in release;
# 2. generates the long log once: `rig record --source mock:forced --duration
#    600` (500 Hz: 300 000 samples), encoded as a candump -L log by the
#    independent tests/python/encode_candump.py (cantools + python-can; about
#    900 000 ACC frames plus TIME/STATUS once a second), cached under
#    $CARGO_TARGET_DIR/bench-cache (default target/bench-cache);
# 3. times `rig record --source candump:LOG --duration 604800 --out X.mcap` and
#    `python3 bench/python/pipeline.py LOG fixtures/acc8r.dbc Y.mcap` with
#    hyperfine (apt-get install hyperfine), else a loop of /usr/bin/time
#    (best and mean wall, and user+sys, of N runs after one warm-up);
# 4. checks that the two recordings agree (check_same.py) and prints samples/s
#    for each and the speed ratio.
#
# Options: --regen (rebuild the cached log), --no-build (time the rig binary
# already in $CARGO_TARGET_DIR/release), --duration S (default 600),
# --rig-runs N (default 5), --py-runs N (default 3). Issue 14 asks for 30x,
# best of three each.
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/../.." && pwd)
cd "$ROOT"
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
CACHE=${BENCH_CACHE:-$TARGET/bench-cache}
DURATION=600
RIG_RUNS=5
PY_RUNS=3
REGEN=0
BUILD=1
while [ $# -gt 0 ]; do
    case "$1" in
        --regen) REGEN=1 ;;
        --no-build) BUILD=0 ;;
        --duration) DURATION=$2; shift ;;
        --rig-runs) RIG_RUNS=$2; shift ;;
        --py-runs) PY_RUNS=$2; shift ;;
        *) echo "compare.sh: unknown option $1" >&2; exit 2 ;;
    esac
    shift
done
mkdir -p "$CACHE"

if ! python3 -c "import can, cantools, mcap, numpy, zstandard" 2>/dev/null; then
    echo "compare.sh: installing the Python baseline's packages (bench/python/requirements.txt)" >&2
    python3 -m pip install -q -r bench/python/requirements.txt
fi

if [ "$BUILD" = 1 ]; then
    echo "== building rig (release)" >&2
    cargo build --release -q -p rig
fi
RIG=$TARGET/release/rig

REC=$CACHE/forced-${DURATION}s.mcap
LOG=$CACHE/forced-${DURATION}s.candump.log
if [ "$REGEN" = 1 ] || [ ! -s "$LOG" ]; then
    echo "== generating $LOG (once; --regen to redo)" >&2
    "$RIG" record --source mock:forced --duration "$DURATION" --out "$REC"
    python3 tests/python/encode_candump.py "$REC" fixtures/acc8r.dbc "$LOG.tmp" --fs 500 \
        > "$CACHE/encode-summary.json"
    mv "$LOG.tmp" "$LOG"
fi
FRAMES=$(wc -l < "$LOG")
SAMPLES=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['samples'])" \
    "$CACHE/encode-summary.json")
echo "== log: $LOG, $SAMPLES samples, $FRAMES frames, $(du -h "$LOG" | cut -f1)" >&2

RIG_OUT=$CACHE/rig-out.mcap
PY_OUT=$CACHE/py-out.mcap
RIG_CMD="$RIG record --source candump:$LOG --duration 604800 --out $RIG_OUT"
PY_CMD="python3 $ROOT/bench/python/pipeline.py $LOG $ROOT/fixtures/acc8r.dbc $PY_OUT"

# "mean best cpu" of a command's wall seconds over N runs (after one warm-up
# run); cpu is the mean user+sys
time_loop() {
    local n=$1; shift
    "$@" >/dev/null 2>&1
    local times="" t
    for _ in $(seq "$n"); do
        /usr/bin/time -o "$CACHE/time.txt" -f "%e %U %S" "$@" >/dev/null 2>&1
        t=$(tail -1 "$CACHE/time.txt")
        times="$times $t"
    done
    python3 -c "import sys; v=list(map(float, sys.argv[1:])); w=v[0::3]; c=[u+s for u,s in zip(v[1::3], v[2::3])]; print(sum(w)/len(w), min(w), sum(c)/len(c))" $times
}

if command -v hyperfine >/dev/null; then
    hyperfine --warmup 1 --runs "$RIG_RUNS" --export-json "$CACHE/hf-rig.json" -n rig "$RIG_CMD"
    hyperfine --warmup 1 --runs "$PY_RUNS" --export-json "$CACHE/hf-py.json" -n python "$PY_CMD"
    hf() { python3 -c "import json,sys; r=json.load(open(sys.argv[1]))['results'][0]; print(r['mean'], r['stddev'] or 0, r['user'] + r['system'], min(r['times']))" "$1"; }
    read -r RIG_S RIG_SD RIG_CPU RIG_MIN < <(hf "$CACHE/hf-rig.json")
    read -r PY_S PY_SD PY_CPU PY_MIN < <(hf "$CACHE/hf-py.json")
    TOOL=hyperfine
else
    echo "== hyperfine not found: /usr/bin/time loop" >&2
    read -r RIG_S RIG_MIN RIG_CPU < <(time_loop "$RIG_RUNS" $RIG_CMD); RIG_SD=0
    read -r PY_S PY_MIN PY_CPU < <(time_loop "$PY_RUNS" $PY_CMD); PY_SD=0
    TOOL=/usr/bin/time
fi

echo "== checking that both recordings agree" >&2
# Not fatal: the timing is printed whatever the check finds (pipeline.py
# stamps STATUS with the previous sample's time, rig with the frame's own).
python3 bench/python/check_same.py "$RIG_OUT" "$PY_OUT" || echo "== the recordings differ (above)" >&2

python3 - "$SAMPLES" "$FRAMES" "$RIG_S" "$RIG_SD" "$PY_S" "$PY_SD" "$TOOL" "$RIG_RUNS" "$PY_RUNS" \
    "$RIG_CPU" "$PY_CPU" "$RIG_MIN" "$PY_MIN" <<'EOF'
import sys
samples, frames = int(sys.argv[1]), int(sys.argv[2])
rig_s, rig_sd, py_s, py_sd = map(float, sys.argv[3:7])
tool, rig_runs, py_runs = sys.argv[7], sys.argv[8], sys.argv[9]
rig_cpu, py_cpu, rig_min, py_min = map(float, sys.argv[10:14])
print(f"samples {samples}, frames {frames} ({tool}; rig {rig_runs} runs, python {py_runs} runs)")
print(f"                 wall mean ± sd      wall best   user+sys   samples/s (mean wall)")
print(f"rig record : {rig_s:8.3f} s ± {rig_sd:6.3f}  {rig_min:8.3f} s  {rig_cpu:7.3f} s  {samples / rig_s:12,.0f}")
print(f"pipeline.py: {py_s:8.3f} s ± {py_sd:6.3f}  {py_min:8.3f} s  {py_cpu:7.3f} s  {samples / py_s:12,.0f}")
ratio = py_min / rig_min
print(f"ratio (best wall): rig is {ratio:.1f}x faster (target >= 30x: {'OK' if ratio >= 30 else 'MISSED'}); "
      f"mean wall {py_s / rig_s:.1f}x; user+sys CPU {py_cpu / rig_cpu:.1f}x")
with open("/proc/loadavg") as f:
    print(f"load average at the end: {f.read().split()[0]}")
EOF
