#!/usr/bin/env bash
# Best wall time (a run alone) and best task-clock (perf stat, all threads,
# a second run) of
#   BIN record --source mock:free-swing --duration 64 --out X.mcap
# over RUNS runs, the binaries alternating (issue 14, item 3: >= 500x real
# time, i.e. <= 128 ms wall for the 64 s).
#
#   bash bench/record_wall.sh RUNS BIN [BIN...]
#   e.g. bash bench/record_wall.sh 5 ../main/target/release/rig target/release/rig
#
# SOURCE and DURATION override the source and the duration.
set -euo pipefail
runs=$1; shift
SOURCE=${SOURCE:-mock:free-swing}
DURATION=${DURATION:-64}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
declare -A wall cpu
for _ in $(seq "$runs"); do
    for bin in "$@"; do
        # Wall without perf (its start costs ~15 ms), then the task clock.
        s=$(date +%s%N)
        "$bin" record --source "$SOURCE" --duration "$DURATION" --out "$tmp/X.mcap" >/dev/null 2>&1
        e=$(date +%s%N)
        w=$(( (e - s) / 1000000 ))
        rm -f "$tmp/X.mcap"
        perf stat -x, -e task-clock -o "$tmp/perf.txt" \
            "$bin" record --source "$SOURCE" --duration "$DURATION" --out "$tmp/X.mcap" >/dev/null 2>&1
        c=$(grep task-clock "$tmp/perf.txt" | cut -d, -f1 | cut -d. -f1)
        if [ -z "${wall[$bin]:-}" ] || [ "$w" -lt "${wall[$bin]}" ]; then wall[$bin]=$w; fi
        if [ -z "${cpu[$bin]:-}" ] || [ "$c" -lt "${cpu[$bin]}" ]; then cpu[$bin]=$c; fi
        rm -f "$tmp/X.mcap"
    done
done
for bin in "$@"; do
    echo "$bin: best wall ${wall[$bin]} ms ($(( DURATION * 1000 / wall[$bin] ))x real time), best task-clock ${cpu[$bin]} ms ($(( DURATION * 1000 / cpu[$bin] ))x per CPU-second)"
done
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
