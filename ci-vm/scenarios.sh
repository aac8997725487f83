#!/bin/sh
# ci-vm/scenarios.sh — SocketCAN scenarios for rig, with can-utils as the peer
# (issue 4). Runs in the qemu guest that ci-vm/run.sh boots (busybox sh), and
# equally on any Linux machine with a CAN interface (bash or dash):
#
#   modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0
#   bash ci-vm/scenarios.sh [selftest replay mock-board inject drive]
#
# Each scenario prints `SCENARIO name: PASS|FAIL|SKIP reason` (DEFERRED for an
# MCAP check that ci-vm/run.sh makes on the host after the VM), after its own
# output, indented. The last line is `scenarios: N passed, N failed, N skipped`;
# the exit code is 1 if any scenario failed.
#
# Environment: CAN_IF (default vcan0), RIG (default target/release/rig, else
# `rig` on PATH), FIXTURES (default fixtures/ of this repository), WORK (a
# scratch folder; default a new temporary one), CI_VM_MOCK_BOARD_ARGS (the
# arguments of `rig mock-board` after `--link can:IF`, when the guessed ones
# do not fit), CI_VM_DRIVE_CMD (the command that makes rig command the hip
# drive, for scenario `drive`).
# `local` is not POSIX but dash, bash and busybox ash all have it.
# shellcheck disable=SC3043
set -u

HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(dirname "$HERE")
ROOT=${ROOT%/}
FIXTURES=${FIXTURES:-$ROOT/fixtures}
IF=${CAN_IF:-vcan0}
if [ -z "${RIG:-}" ]; then
  if [ -x "$ROOT/target/release/rig" ]; then RIG=$ROOT/target/release/rig; else RIG=$(command -v rig || true); fi
fi
WORK=${WORK:-$(mktemp -d "${TMPDIR:-/tmp}/ci-vm-scenarios.XXXXXX")}
ART=${CI_VM_ARTIFACTS:-}
LOG=$FIXTURES/acc8r_swing.candump.log
EXP=$FIXTURES/acc8r_swing.expected.csv
FIXTURE_RATE=500     # Hz, the fixture's sample rate
REPLAY_S=3.9         # s recorded of the 4 s fixture: rig stops at the first sample with t >= 3.9
REPLAY_ROWS=1950     # so it records rows 0..1949
KNEE_TOL=0.005       # rad: 16-bit counts at 4096/g, knee force >= 4.4 m/s^2 (worst seen 8.5e-4)
REF_TOL=0.002        # rad: resolver 2pi/65536 plus the zero offset found at rest (worst seen 2.2e-4)
REC_TIMEOUT=30       # s: a live recording that has not ended by then is interrupted (a 3.9 s one takes ~4.3 s)
MOCK_S=8             # s of board time recorded from rig mock-board
mkdir -p "$WORK"

N_PASS=0 N_FAIL=0 N_SKIP=0
result() { # NAME PASS|FAIL|SKIP|DEFERRED REASON...
  local name="$1" verdict="$2"
  shift 2
  echo "SCENARIO $name: $verdict $*"
  case $verdict in
    PASS) N_PASS=$((N_PASS + 1)) ;;
    FAIL) N_FAIL=$((N_FAIL + 1)) ;;
    SKIP) N_SKIP=$((N_SKIP + 1)) ;;
  esac
}
note() { echo "    $*"; }
show() { # FILE [LINES]: a file's tail, indented
  [ -s "$1" ] && tail -n "${2:-8}" "$1" | sed 's/^/    | /'
  return 0
}

# --- helpers ---------------------------------------------------------------

# Receivers registered on IF in the kernel (raw sockets bound to it), or -1.
rx_count() {
  [ -r /proc/net/can/rcvlist_all ] || { echo -1; return; }
  awk -v i="$1" '$1 == i' /proc/net/can/rcvlist_all | wc -l | tr -d ' '
}
# Wait until a process (PID) has bound a CAN socket on IF: the receiver count
# grows past BEFORE. 20 s at most; fails if the process dies first.
wait_bound() { # IF BEFORE PID
  local tries=0
  if [ "$2" = -1 ]; then
    sleep 2
    kill -0 "$3" 2>/dev/null
    return
  fi
  while [ $tries -lt 200 ]; do
    kill -0 "$3" 2>/dev/null || return 1
    [ "$(rx_count "$1")" -gt "$2" ] && { sleep 0.3; return 0; }
    sleep 0.1
    tries=$((tries + 1))
  done
  return 1
}

# Does this rig know the record source BACKEND? (An unknown backend is an
# error naming it; any other error, e.g. a missing file or interface, means it does.)
rig_has_source() {
  local msg
  msg=$(timeout 20 "$RIG" record --source "$1:$2" --duration 1 --out "$WORK/probe.mcap" 2>&1 </dev/null)
  rm -f "$WORK/probe.mcap"
  case $msg in
    *"unknown backend"* | *"unknown source"* | *"unrecognized"*) return 1 ;;
  esac
  return 0
}
rig_has_command() { "$RIG" "$1" --help >/dev/null 2>&1; }

# Compare a `rig estimate` CSV with the fixture's expected values.
# MODE exact: rows 0..N-1 exactly; MODE subset: rows from 0 on, missing ones allowed.
compare_expected() { # CSV MODE N
  awk -F, -v mode="$2" -v nexp="$3" -v rate="$FIXTURE_RATE" -v ktol="$KNEE_TOL" -v rtol="$REF_TOL" '
    function wrap(a) { while (a > PI) a -= 2 * PI; while (a <= -PI) a += 2 * PI; return a }
    function abs(a) { return a < 0 ? -a : a }
    function bad(msg) { if (!nbad) first = msg; nbad++ }
    BEGIN { PI = 3.141592653589793; last = -1 }
    FNR == NR { if (FNR > 1) { psi[FNR - 2] = $15; rv[FNR - 2] = $16; nrow = FNR - 1 } next }
    FNR == 1 {
      for (i = 1; i <= NF; i++) col[$i] = i
      if (!("t" in col) || !("knee" in col) || !("valid" in col) || !("reference" in col)) {
        print "FAIL the estimate CSV header is not t,knee,valid,reference,...: " $0; hdr = 1; exit 1
      }
      next
    }
    {
      rows++
      t = $(col["t"]) + 0
      idx = int(t * rate + 0.5)
      if (idx < 0 || idx >= nrow || abs(t - idx / rate) > 1e-6) { bad("row " rows ": t=" $(col["t"]) " s is not a sample time of the fixture"); next }
      if (idx <= last) { bad("row " rows ": t=" $(col["t"]) " s does not increase"); next }
      missing += idx - last - 1; last = idx
      if ($(col["valid"]) != 1) { bad("t=" $(col["t"]) ": knee not valid"); next }
      e = abs(wrap($(col["knee"]) - psi[idx])); if (e > kmax) kmax = e
      if (e > ktol) bad(sprintf("t=%s: knee %s, true %s (error %.3g rad > %g)", $(col["t"]), $(col["knee"]), psi[idx], e, ktol))
      r = $(col["reference"])
      if (rv[idx] == 0) { if (r != "NaN") bad("t=" $(col["t"]) ": reference " r " where the resolver had a fault (expected NaN)") }
      else if (r == "NaN") bad("t=" $(col["t"]) ": no reference where the resolver was fine")
      else { e = abs(wrap(r - psi[idx])); if (e > rmax) rmax = e
             if (e > rtol) bad(sprintf("t=%s: reference %s, true %s (error %.3g rad > %g)", $(col["t"]), r, psi[idx], e, rtol)) }
    }
    END {
      if (hdr) exit 1
      if (rows == 0) { print "FAIL no samples"; exit 1 }
      if (mode == "exact" && (rows != nexp || missing)) bad(rows " rows (" missing " missing), expected rows 0.." nexp - 1)
      if (mode == "subset" && rows < nexp) bad(rows " rows, expected at least " nexp)
      if (nbad) { printf "FAIL %d mismatches, first: %s\n", nbad, first; exit 1 }
      printf "%d samples match the fixture (%d missing); worst knee error %.2e rad, worst reference error %.2e rad\n", rows, missing, kmax, rmax
    }' "$EXP" "$1"
}

# An MCAP-level check with the independent Python reader: here when it is
# installed, else (in the VM) deferred to the host through the artifacts.
mcap_check() { # NAME FILE ARGS...
  local name="$1" file="$2" out
  shift 2
  if command -v python3 >/dev/null 2>&1 && python3 -c 'import mcap' >/dev/null 2>&1; then
    if out=$(python3 "$HERE/check_mcap.py" "$file" "$@" 2>&1); then
      printf '%s\n' "$out" | sed '$d' | sed 's/^/    /'
      result "$name" PASS "$(printf '%s\n' "$out" | tail -n 1)"
    else
      printf '%s\n' "$out" | sed '$d' | sed 's/^/    /'
      result "$name" FAIL "$(printf '%s\n' "$out" | tail -n 1)"
    fi
  elif [ -n "$ART" ]; then
    cp "$file" "$ART/$(basename "$file")"
    echo "$name $(basename "$file") $*" >>"$ART/manifest"
    result "$name" DEFERRED "checked on the host with the Python mcap reader"
  else
    result "$name" FAIL "python3 with the mcap package is needed: python3 -m pip install 'mcap>=1.1'"
  fi
}

# Start `rig record --source can:IF` in the background (pid in REC_PID) and
# wait until its socket is bound. ARGS: OUT DURATION [extra record args].
# It is interrupted (SIGINT: rig finishes the file) after REC_TIMEOUT s.
start_recorder() {
  local out="$1" dur="$2" before
  shift 2
  before=$(rx_count "$IF")
  timeout -s INT "$REC_TIMEOUT" "$RIG" record --source "can:$IF" --duration "$dur" --out "$out" "$@" \
    >"$out.stdout" 2>"$out.stderr" </dev/null &
  REC_PID=$!
  wait_bound "$IF" "$before" "$REC_PID"
}

# --- 0. can-utils self-test: cansend/canplayer -> candump on IF ----------------
scenario_selftest() {
  w=$WORK/selftest
  mkdir -p "$w"
  head -n 40 "$LOG" >"$w/head.log"
  frames="123#DEADBEEF 120#C8040D040DB1F600 7FF# 1ABCDE01#0102030405060708 120#R 5A5#11"
  {
    for f in $frames; do echo "$f"; done
    awk '{ print $3 }' "$w/head.log"
  } >"$w/want"
  n=$(wc -l <"$w/want" | tr -d ' ')
  before=$(rx_count "$IF")
  timeout 30 candump -L -n "$n" "$IF" >"$w/candump.log" 2>"$w/candump.err" </dev/null &
  cpid=$!
  if ! wait_bound "$IF" "$before" "$cpid"; then
    show "$w/candump.err"
    result selftest FAIL "candump did not bind to $IF"
    return
  fi
  for f in $frames; do
    cansend "$IF" "$f" || { result selftest FAIL "cansend $IF $f failed"; kill "$cpid"; return; }
  done
  canplayer -I "$w/head.log" "$IF=can0" || { result selftest FAIL "canplayer failed"; kill "$cpid"; return; }
  wait "$cpid"
  crc=$?
  awk '{ print $3 }' "$w/candump.log" >"$w/got"
  if [ "$crc" != 0 ]; then
    show "$w/candump.err"
    result selftest FAIL "candump -n $n exited $crc (got $(wc -l <"$w/got" | tr -d ' ') of $n frames)"
  elif ! cmp -s "$w/want" "$w/got"; then
    diff "$w/want" "$w/got" | head -n 10 | sed 's/^/    /'
    result selftest FAIL "candump saw other frames than were sent"
  elif awk -v i="$IF" '$2 != i { exit 1 }' "$w/candump.log"; then
    result selftest PASS "$n frames (cansend: standard, extended, empty, RTR; canplayer: 40 fixture lines mapped $IF=can0) came back byte for byte"
  else
    result selftest FAIL "candump logged frames on another interface than $IF"
  fi
}

# --- a. canplayer replay vs the same log read as a file -----------------------
scenario_replay() {
  w=$WORK/replay
  mkdir -p "$w"
  lacks=""
  rig_has_source candump "$w/none.log" || lacks="--source candump:FILE"
  rig_has_source can civmnone0 || lacks="${lacks:+$lacks and }--source can:IFACE"
  if [ -n "$lacks" ]; then
    result replay FAIL "rig lacks $lacks"
    return
  fi
  # The log read as a file.
  "$RIG" record --source "candump:$LOG" --duration "$REPLAY_S" --out "$w/file.mcap" >"$w/file.out" 2>"$w/file.err"
  rc=$?
  show "$w/file.err" 3
  [ "$rc" = 0 ] || { result replay FAIL "rig record --source candump:FILE exited $rc"; return; }
  "$RIG" estimate --input "$w/file.mcap" --output "$w/file.csv" 2>"$w/file-est.err" ||
    { show "$w/file-est.err"; result replay FAIL "rig estimate of the candump:FILE recording failed"; return; }
  if ! msg=$(compare_expected "$w/file.csv" exact "$REPLAY_ROWS"); then
    result replay FAIL "candump:FILE against the fixture: $msg"
    return
  fi
  note "candump:FILE: $msg"
  # The same log replayed onto the bus by canplayer, recorded live.
  if ! start_recorder "$w/live.mcap" "$REPLAY_S"; then
    show "$w/live.mcap.stderr"
    result replay FAIL "rig record --source can:$IF did not start (no socket bound on $IF)"
    return
  fi
  canplayer -I "$LOG" "$IF=can0" || note "canplayer exited $?"
  wait "$REC_PID"
  rc=$?
  show "$w/live.mcap.stderr" 3
  [ "$rc" = 124 ] && { result replay FAIL "rig record --source can:$IF did not finish (interrupted after $REC_TIMEOUT s)"; return; }
  [ "$rc" = 0 ] || { result replay FAIL "rig record --source can:$IF exited $rc"; return; }
  "$RIG" estimate --input "$w/live.mcap" --output "$w/live.csv" 2>"$w/live-est.err" ||
    { show "$w/live-est.err"; result replay FAIL "rig estimate of the can:$IF recording failed"; return; }
  if ! cmp -s "$w/file.csv" "$w/live.csv"; then
    msg=$(compare_expected "$w/live.csv" subset 1)
    diff "$w/file.csv" "$w/live.csv" | head -n 6 | sed 's/^/    /'
    result replay FAIL "the can:$IF recording differs from the candump:FILE one ($(wc -l <"$w/live.csv" | tr -d ' ') vs $(wc -l <"$w/file.csv" | tr -d ' ') lines; against the fixture: $msg)"
    return
  fi
  result replay PASS "can:$IF (canplayer) and candump:FILE give identical estimates; $msg"
  mcap_check replay-mcap "$w/live.mcap" --expected "$EXP" --kernel-time --rate "$FIXTURE_RATE" --min-samples "$REPLAY_ROWS"
}

# --- b. rig mock-board on the bus, rig record from it -------------------------
json_number() { # FILE KEY: the first "KEY": NUMBER of a pretty-printed JSON file
  sed -n "s/^ *\"$2\": *\([-0-9.eE+]*\),*$/\1/p" "$1" | head -n 1
}
scenario_mock_board() {
  w=$WORK/mock-board
  mkdir -p "$w"
  dur=$MOCK_S
  lacks=""
  rig_has_command mock-board || lacks="mock-board"
  rig_has_source can civmnone0 || lacks="${lacks:+$lacks and }--source can:IFACE"
  if [ -n "$lacks" ]; then
    result mock-board FAIL "rig lacks $lacks"
    return
  fi
  help=$("$RIG" mock-board --help 2>&1)
  case $help in
    *can:*) ;;
    *) result mock-board FAIL "rig lacks mock-board --link can:IFACE (its --help names no can: link)"; return ;;
  esac
  if [ -n "${CI_VM_MOCK_BOARD_ARGS:-}" ]; then
    margs=$CI_VM_MOCK_BOARD_ARGS
  else
    margs=""
    case $help in *--scenario*) margs="--scenario free-swing" ;; *--source*) margs="--source mock:free-swing" ;; esac
    case $help in *--duration*) margs="$margs --duration $((dur + 2))" ;; esac
    case $help in *--seed*) margs="$margs --seed 1" ;; esac
  fi
  REC_TIMEOUT=$((dur + 30)) start_recorder "$w/can.mcap" "$dur" ||
    { show "$w/can.mcap.stderr"; result mock-board FAIL "rig record --source can:$IF did not start (no socket bound on $IF)"; return; }
  note "rig mock-board --link can:$IF $margs"
  # shellcheck disable=SC2086
  timeout -s INT $((dur + 30)) "$RIG" mock-board --link "can:$IF" $margs >"$w/board.out" 2>"$w/board.err" </dev/null &
  bpid=$!
  # The board ends first (its own --duration, or an error): give the recorder 3 s more.
  brc=""
  while kill -0 "$REC_PID" 2>/dev/null; do
    if [ -z "$brc" ] && ! kill -0 "$bpid" 2>/dev/null; then
      wait "$bpid"
      brc=$?
      t=0
      while [ $t -lt 30 ] && kill -0 "$REC_PID" 2>/dev/null; do sleep 0.1; t=$((t + 1)); done
      kill -INT "$REC_PID" 2>/dev/null
    fi
    sleep 0.2
  done
  wait "$REC_PID"
  rc=$?
  if [ -z "$brc" ]; then
    kill -INT "$bpid" 2>/dev/null
    wait "$bpid"
    brc=$?
  fi
  show "$w/board.err" 3
  show "$w/can.mcap.stderr" 3
  case $brc in 0 | 130 | 124) ;; *) result mock-board FAIL "rig mock-board exited $brc"; return ;; esac
  [ "$rc" = 124 ] && { result mock-board FAIL "rig record did not finish (interrupted): is the board sending?"; return; }
  [ "$rc" = 0 ] || { result mock-board FAIL "rig record --source can:$IF exited $rc"; return; }
  "$RIG" validate "$w/can.mcap" --json "$w/can.json" >"$w/can.validate" 2>&1
  vrc=$?
  show "$w/can.validate" 4
  [ "$vrc" = 0 ] || { result mock-board FAIL "rig validate of the SocketCAN recording exited $vrc"; return; }
  # The same simulation in process.
  "$RIG" record --source mock:free-swing --duration "$dur" --seed 1 --out "$w/proc.mcap" \
    --validate --json "$w/proc.json" >"$w/proc.validate" 2>&1 ||
    { show "$w/proc.validate"; result mock-board FAIL "the in-process run failed"; return; }
  rms_can=$(json_number "$w/can.json" rms) rms_proc=$(json_number "$w/proc.json" rms)
  lost=$(sed -n '/"sequence"/,/}/s/^ *"lost": *\([0-9]*\).*/\1/p' "$w/can.json" | head -n 1)
  "$RIG" estimate --input "$w/can.mcap" --output "$w/can.csv" 2>/dev/null
  "$RIG" estimate --input "$w/proc.mcap" --output "$w/proc.csv" 2>/dev/null
  n_can=$(($(wc -l <"$w/can.csv") - 1)) n_proc=$(($(wc -l <"$w/proc.csv") - 1))
  same=no
  cmp -s "$w/can.csv" "$w/proc.csv" && same=yes
  note "SocketCAN: $n_can samples, aligned low-pass rms $rms_can rad, lost ${lost:-?}; in process: $n_proc samples, rms $rms_proc rad; estimates identical: $same"
  if [ "${lost:-x}" != 0 ]; then
    result mock-board FAIL "the SocketCAN recording lost ${lost:-an unknown number of} samples"
  elif [ "$n_can" -lt $((n_proc * 99 / 100)) ]; then
    result mock-board FAIL "$n_can samples over SocketCAN against $n_proc in process"
  elif ! awk -v a="$rms_can" -v b="$rms_proc" 'BEGIN { exit !(a != "" && b != "" && a <= 1.1 * b + 1e-5) }'; then
    result mock-board FAIL "rms $rms_can rad over SocketCAN against $rms_proc rad in process"
  elif grep -qiE '(bad[_ ]dlc|unknown[_ ]id|incomplete[_ ]sample|conflicting[_ ]frame|seq[_ ]gap|error[_ ]frame)[^0-9]*[1-9]' "$w/can.mcap.stderr"; then
    result mock-board FAIL "decode problems reported: $(grep -iE 'bad|unknown|incomplete|conflict|gap|error' "$w/can.mcap.stderr" | head -n 2 | tr '\n' ' ')"
  else
    result mock-board PASS "validation exit 0, rms $rms_can rad (in process $rms_proc), 0 lost, $n_can samples, identical estimates: $same"
  fi
  mcap_check mock-board-mcap "$w/can.mcap" --kernel-time --rate "$FIXTURE_RATE" --no-problems --min-samples $((n_proc * 99 / 100))
}

# --- c. bad frames injected with cansend while recording ----------------------
scenario_inject() {
  w=$WORK/inject
  mkdir -p "$w"
  if ! rig_has_source can civmnone0; then
    result inject FAIL "rig lacks --source can:IFACE"
    return
  fi
  if ! start_recorder "$w/rec.mcap" "$REPLAY_S"; then
    show "$w/rec.mcap.stderr"
    result inject FAIL "rig record --source can:$IF did not start (no socket bound on $IF)"
    return
  fi
  # Short ACC_A/B/C/TIME/STATUS frames (bad DLC), unknown standard and
  # extended ids, a remote frame of the map, an error frame
  # (CAN_ERR_FLAG|CAN_ERR_CRTL). One round before the stream starts, two
  # while it runs (each cansend is a process: ~0.1 s apiece under emulation).
  junk="120#C8 121#C80102 122#C801020304 123#C800 12F#01 7FF#0102 0AB#DEADBEEF 1ABCDE01#00 120#R 20000004#0004000000000000"
  rounds=3 sent=0 refused=""
  r=0
  while [ $r -lt $rounds ]; do
    for f in $junk; do
      if cansend "$IF" "$f" 2>>"$w/cansend.err"; then sent=$((sent + 1)); else refused="$refused $f"; fi
    done
    if [ $r = 0 ]; then
      canplayer -I "$LOG" "$IF=can0" &
      ppid=$!
    fi
    sleep 0.2
    r=$((r + 1))
  done
  # All junk went out while rig was still recording (it stops at t = 3.9 s)?
  inside=no
  kill -0 "$REC_PID" 2>/dev/null && inside=yes
  wait "$ppid"
  wait "$REC_PID"
  rc=$?
  show "$w/rec.mcap.stderr" 6
  note "injected $sent frames in $rounds rounds, all while recording: $inside${refused:+; cansend refused:$refused}"
  case $rc in
    0 | 4) ;;
    124) result inject FAIL "rig record did not finish (interrupted after $REC_TIMEOUT s)"; return ;;
    *) result inject FAIL "rig record exited $rc with junk frames on the bus (must be 0 or 4)"; return ;;
  esac
  "$RIG" estimate --recover --input "$w/rec.mcap" --output "$w/rec.csv" 2>"$w/est.err"
  erc=$?
  case $erc in 0 | 4) ;; *) show "$w/est.err"; result inject FAIL "the recording is not readable (rig estimate exited $erc)"; return ;; esac
  if ! msg=$(compare_expected "$w/rec.csv" subset $((REPLAY_ROWS - 60))); then
    result inject FAIL "samples recorded with junk on the bus: $msg"
    return
  fi
  # Counted: rig's final report (its `rig record: can:` line; the stall
  # warnings before it count only what came since the last sample) names
  # each kind with its count. Per round: five frames of the map with a
  # short DLC (bad_dlc), three unknown ids.
  count_of() { grep '^rig record: can:' "$w/rec.mcap.stderr" | tail -n 1 | sed -n "s/.*$1[ =:]*\([0-9][0-9]*\).*/\1/p"; }
  n_dlc=$(count_of 'bad[_ ]dlc') n_unk=$(count_of 'unknown[_ ]id')
  n_rtr=$(count_of 'remote[_ ]frame') n_err=$(count_of 'error[_ ]frame')
  note "reported: bad_dlc ${n_dlc:-none}, unknown_id ${n_unk:-none}, remote_frame ${n_rtr:-none}, error_frame ${n_err:-none}"
  if [ -z "$n_dlc" ] || [ -z "$n_unk" ] || [ "$n_dlc" = 0 ] || [ "$n_unk" = 0 ]; then
    result inject FAIL "rig record exited $rc but did not report the injected frames (bad_dlc ${n_dlc:-absent}, unknown_id ${n_unk:-absent} in its output)"
    return
  fi
  if [ "$inside" = yes ] && [ -z "$refused" ] &&
    { [ "$n_dlc" != $((5 * rounds)) ] || [ "$n_unk" != $((3 * rounds)) ]; }; then
    result inject FAIL "counted bad_dlc $n_dlc and unknown_id $n_unk; sent $((5 * rounds)) and $((3 * rounds))"
    return
  fi
  result inject PASS "rig record exited $rc; $msg; counted bad_dlc $n_dlc, unknown_id $n_unk (sent $((5 * rounds)), $((3 * rounds))), remote_frame ${n_rtr:-0}, error_frame ${n_err:-0}"
  mcap_check inject-mcap "$w/rec.mcap" --expected "$EXP" --subset --max-missing 60 --kernel-time --rate "$FIXTURE_RATE" --min-samples $((REPLAY_ROWS - 60))
}

# MOTOR_CMD frames (ICD 6) in a candump -L log: mode 0..2, a watchdog counter
# that steps by one, bytes 6-7 zero, and never more than 50 ms between
# commands (the drive disables itself after 50 ms without a new counter).
check_motor_cmds() { # CANDUMP_LOG
  awk '
    function hex(h,   i, v) { v = 0; h = toupper(h); for (i = 1; i <= length(h); i++) v = v * 16 + index("0123456789ABCDEF", substr(h, i, 1)) - 1; return v }
    { split($3, f, "#"); d = f[2]; n++
      ts = substr($1, 2, length($1) - 2) + 0
      mode = hex(substr(d, 1, 2)); ctr = hex(substr(d, 3, 2))
      if (f[1] != "140" || length(d) != 16) { print "FAIL bad MOTOR_CMD frame " $3; bad = 1; exit 1 }
      if (substr(d, 13, 4) != "0000") { print "FAIL bytes 6-7 not zero: " $3; bad = 1; exit 1 }
      if (mode > 2) { print "FAIL mode " mode; bad = 1; exit 1 }
      if (n > 1 && ctr != (prev + 1) % 256) { print "FAIL counter " prev " then " ctr; bad = 1; exit 1 }
      if (n > 1 && ts - pts > 0.050) { print "FAIL " ts - pts " s between commands (watchdog 50 ms)"; bad = 1; exit 1 }
      prev = ctr; pts = ts }
    END { if (bad) exit 1; if (n < 2) { print "FAIL " n + 0 " MOTOR_CMD frames seen"; bad = 1; exit 1 } print n " MOTOR_CMD frames, counter stepping by one, gaps <= 50 ms" }' "$1"
}

# --- d. hip-drive commands seen by candump ------------------------------------
scenario_drive() {
  w=$WORK/drive
  mkdir -p "$w"
  cmd=${CI_VM_DRIVE_CMD:-}
  if [ -z "$cmd" ]; then
    # `rig drive` exists, but against `rig mock-board --scenario driven` on
    # this vcan it stopped with "samples stopped (none for 40 ms)" after the
    # first TIME-frame burst (issue 11, open); the scenario that runs it
    # lands with that fix. Until then: SKIP, saying so.
    result drive SKIP "rig drive over SocketCAN in the guest is not yet checked here (issue 11: it stops after the first TIME burst; set CI_VM_DRIVE_CMD to test a command)"
    return
  fi
  before=$(rx_count "$IF")
  timeout 30 candump -L "$IF,140:7FF" >"$w/candump.log" 2>"$w/candump.err" </dev/null &
  cpid=$!
  wait_bound "$IF" "$before" "$cpid" || { result drive FAIL "candump did not bind"; return; }
  note "$cmd"
  sh -c "$cmd" >"$w/drive.out" 2>&1
  drc=$?
  sleep 0.3
  kill "$cpid" 2>/dev/null
  wait "$cpid" 2>/dev/null
  show "$w/drive.out" 3
  [ "$drc" = 0 ] || { result drive FAIL "the drive command exited $drc"; return; }
  msg=$(check_motor_cmds "$w/candump.log")
  case $msg in
    FAIL*) result drive FAIL "${msg#FAIL }" ;;
    *) result drive PASS "$msg" ;;
  esac
}

# --- main -----------------------------------------------------------------
# CI_VM_LIB=1: define the functions only (for checking the checks).
[ -n "${CI_VM_LIB:-}" ] && return 0 2>/dev/null
ALL="selftest replay mock-board inject drive"
LIST=${*:-$ALL}
echo "scenarios: $LIST on $IF; rig ${RIG:-(none)}; fixtures $FIXTURES; work $WORK"
if ! ip link show "$IF" >/dev/null 2>&1; then
  echo "SCENARIO setup: FAIL no interface $IF (modprobe vcan; ip link add dev $IF type vcan; ip link set up $IF)"
  echo "scenarios: 0 passed, 1 failed, 0 skipped"
  exit 1
fi
for f in "$LOG" "$EXP"; do
  [ -r "$f" ] || { echo "SCENARIO setup: FAIL missing fixture $f"; echo "scenarios: 0 passed, 1 failed, 0 skipped"; exit 1; }
done
[ -n "$RIG" ] && [ -x "$RIG" ] || RIG_MISSING=1
for s in $LIST; do
  t0=$(cut -d' ' -f1 /proc/uptime 2>/dev/null || echo 0)
  case $s in
    selftest) scenario_selftest ;;
    replay | mock-board | inject)
      if [ -n "${RIG_MISSING:-}" ]; then
        result "$s" FAIL "no rig binary (set RIG=...)"
      else
        case $s in replay) scenario_replay ;; mock-board) scenario_mock_board ;; inject) scenario_inject ;; esac
      fi
      ;;
    drive)
      if [ -n "${RIG_MISSING:-}" ]; then result drive FAIL "no rig binary (set RIG=...)"; else scenario_drive; fi
      ;;
    *) result "$s" FAIL "unknown scenario (known: $ALL)" ;;
  esac
  t1=$(cut -d' ' -f1 /proc/uptime 2>/dev/null || echo 0)
  note "($s took $(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }') s)"
done
echo "scenarios: $N_PASS passed, $N_FAIL failed, $N_SKIP skipped"
[ "$N_FAIL" = 0 ]
