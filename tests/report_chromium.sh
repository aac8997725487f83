#!/bin/sh
# Opens a report.html in headless Chromium and fails unless it is
# self-contained and renders cleanly (docs/reports.md, "Headless Chromium
# check"):
#   1. the HTML names nothing to load: no <script>, <link>, <img>, <iframe>,
#      src=, url(, @import, and no http(s) URL but the SVG namespace;
#   2. opened with the network blocked (every host unresolvable, a dead
#      proxy) and Chromium's NetLog on, the page starts no request: every
#      request in the NetLog whose initiator is the page (not Chromium's own
#      background traffic, "not an origin") fails the check;
#   3. no console message at all (the page has no script: any message is a
#      load failure, a CSP report or an error);
#   4. the page's DOM (--dump-dom) holds its figures as inline SVG;
#   5. a screenshot (OUT.png) of the whole page and an A4 print (OUT.pdf,
#      and OUT-N.png pages from pdftoppm when it is installed) are written,
#      for a person to look at.
# Exit 0: all passed.
#   tests/report_chromium.sh REPORT.html OUT   (writes OUT.png, OUT.pdf)
# Exits 1 with the reason on a failure, 2 when Chromium is missing.
set -eu
html=$1
out=$2
bin=$(command -v chromium || command -v chromium-browser || true)
if [ -z "$bin" ]; then
    echo "FAIL: chromium not installed (apt-get install -y chromium)" >&2
    exit 2
fi
[ -s "$html" ] || { echo "FAIL: $html: no such report" >&2; exit 1; }
url="file://$(realpath "$html")"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# 1. Nothing to load named in the HTML (url(#id) is a reference inside the
# page). REPORT_CHROMIUM_NO_STATIC=1 skips this step, to test the others.
static=${REPORT_CHROMIUM_NO_STATIC:-0}
if [ "$static" != 1 ] && grep -Eio '<(script|link|img|iframe|object|embed)[ >]|(src|srcset)=|url\([^#]|@import' "$html" | head -3 | grep .; then
    echo "FAIL: $html names a resource to load" >&2
    exit 1
fi
if [ "$static" != 1 ] && grep -Eo 'https?://[^"'"'"' <>)]*' "$html" | grep -v '^http://www.w3.org/2000/svg$' | head -3 | grep .; then
    echo "FAIL: $html holds an http(s) URL" >&2
    exit 1
fi

chrome() {
    # $1: a name for the logs; the rest: Chromium's arguments.
    name=$1
    shift
    profile="$work/profile-$name"
    mkdir -p "$profile"
    timeout 180 "$bin" --headless --no-sandbox --disable-gpu --disable-quic \
        --no-first-run --disable-background-networking --disable-component-update \
        --disable-sync --user-data-dir="$profile" \
        --proxy-server=127.0.0.1:9 --host-resolver-rules="MAP * ~NOTFOUND" \
        --enable-logging=stderr --v=0 --log-net-log="$work/net-$name.json" \
        "$@" "$url" >"$work/$name.out" 2>"$work/$name.log" || {
        echo "FAIL: chromium ($name) exited with an error:" >&2
        tail -20 "$work/$name.log" >&2
        exit 1
    }
    # 2. No request from the page.
    python3 - "$work/net-$name.json" "$name" <<'EOF' || exit 1
import json, sys
path, name = sys.argv[1], sys.argv[2]
try:
    log = json.load(open(path))
except Exception as e:  # Chromium writes the log at exit
    sys.exit(f"FAIL: chromium ({name}) wrote no readable NetLog ({e})")
types = {v: k for k, v in log["constants"]["logEventTypes"].items()}
bad = sorted({
    e["params"].get("url", "?")
    for e in log["events"]
    if types.get(e["type"]) == "URL_REQUEST_START_JOB"
    and e.get("params", {}).get("initiator", "not an origin") != "not an origin"
})
if bad:
    sys.exit(f"FAIL: chromium ({name}): the page requested {', '.join(bad[:5])}")
EOF
    # 3. No console message, no page error.
    if grep -E 'CONSOLE|Uncaught|net::ERR_|Failed to load resource' "$work/$name.log"; then
        echo "FAIL: chromium ($name) logged a console message or a page error" >&2
        exit 1
    fi
}

# 4. The DOM as Chromium built it.
chrome dom --dump-dom
n_svg=$(grep -o '<svg ' "$work/dom.out" | wc -l)
n_fig=$(grep -o '<figure ' "$work/dom.out" | wc -l)
if [ "$n_svg" -lt 1 ] || [ "$n_svg" -ne "$n_fig" ]; then
    echo "FAIL: the DOM holds $n_svg inline SVG for $n_fig figures" >&2
    exit 1
fi
# 5. A screenshot (an A4-wide window, tall enough for the whole page) and
# an A4 print.
chrome shot --hide-scrollbars --window-size=900,12000 --screenshot="$out.png"
chrome print --no-pdf-header-footer --print-to-pdf="$out.pdf"
[ -s "$out.png" ] || { echo "FAIL: no screenshot" >&2; exit 1; }
[ -s "$out.pdf" ] || { echo "FAIL: no PDF" >&2; exit 1; }
if command -v pdftoppm >/dev/null 2>&1; then
    pdftoppm -r 60 -png "$out.pdf" "$out-page"
fi
echo "ok: $html ($n_svg figures; no request, no console message): $out.png, $out.pdf"
