#!/bin/sh
# Renders a report.html to PNG in headless Chromium with the network blocked
# (every host resolves nowhere, proxy to a dead port), and fails when
# Chromium logs a network request or a page error. Skips (exit 0, with a
# message) when no chromium is installed.
#   tests/report_chromium.sh REPORT.html OUT.png
set -eu
html=$1
png=$2
bin=$(command -v chromium || command -v chromium-browser || true)
if [ -z "$bin" ]; then
    echo "SKIP: chromium not installed (apt-get install -y chromium)"
    exit 0
fi
log=$(mktemp)
profile=$(mktemp -d)
"$bin" --headless --no-sandbox --disable-gpu --user-data-dir="$profile" \
    --proxy-server=127.0.0.1:9 --host-resolver-rules="MAP * ~NOTFOUND" \
    --enable-logging=stderr --v=0 --window-size=1000,4000 \
    --screenshot="$png" "file://$(realpath "$html")" >"$log" 2>&1 || { cat "$log"; exit 1; }
rm -rf "$profile"
if grep -Ei 'uncaught|net::ERR_|Failed to load resource' "$log"; then
    echo "FAIL: chromium reported errors or network requests"
    exit 1
fi
[ -s "$png" ] || { echo "FAIL: no screenshot"; exit 1; }
echo "ok: $png"
