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
# rig record --stall-timeout of the live recordings (rig's default 2 s): at
# host load 15-17 the emulated guest took 0.4 s per cansend and held the mock
# board silent for 2.2 s, so a 2 s stall ended recordings there (docs/socketcan-vm.md).
STALL_S=${CI_VM_STALL_TIMEOUT_S:-10}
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
# Every receive list counts: a socket without filters is in rcvlist_all, one
# with filters (candump IF,140:7FF; rig mock-board's MOTOR_CMD listener) in
# rcvlist_sff/eff/fil/inv, error-frame receivers also in rcvlist_err.
rx_count() {
  [ -r /proc/net/can/rcvlist_all ] || { echo -1; return; }
  cat /proc/net/can/rcvlist_* 2>/dev/null | awk -v i="$1" '$1 == i' | wc -l | tr -d ' '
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
  timeout -s INT "$REC_TIMEOUT" "$RIG" record --source "can:$IF" --duration "$dur" --stall-timeout "$STALL_S" --out "$out" "$@" \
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

# MOTOR_CMD frames (ICD 6; fixtures/acc8r.dbc: mode byte 0, counter byte 1,
# setpoint bytes 2-5 signed little-endian, µrad in position mode, bytes 6-7
# zero) in a candump -L log, decoded here independently of rig: mode 0..2,
# the counter stepping by one from frame to frame (mod 256), |position
# setpoint| <= MAX_URAD. Wall-clock gaps are reported, not judged: in an
# emulated guest the whole VM stalls for tens of ms (see docs/socketcan-vm.md).
check_motor_cmds() { # CANDUMP_LOG [MAX_URAD]
  awk -v max_urad="${2:-3141593}" '
    function hex(h,   i, v) { v = 0; h = toupper(h); for (i = 1; i <= length(h); i++) v = v * 16 + index("0123456789ABCDEF", substr(h, i, 1)) - 1; return v }
    function fail(msg) { print "FAIL " msg; bad = 1; exit 1 }
    { split($3, f, "#"); if (f[1] != "140") next
      d = f[2]; n++
      ts = substr($1, 2, length($1) - 2) + 0
      if (length(d) != 16) fail("MOTOR_CMD with DLC " length(d) / 2 ": " $3)
      if (substr(d, 13, 4) != "0000") fail("bytes 6-7 not zero: " $3)
      mode = hex(substr(d, 1, 2)); ctr = hex(substr(d, 3, 2))
      sp = hex(substr(d, 11, 2) substr(d, 9, 2) substr(d, 7, 2) substr(d, 5, 2)); if (sp >= 2147483648) sp -= 4294967296
      if (mode > 2) fail("mode " mode ": " $3)
      if (mode == 0 && sp != 0) fail("disable with setpoint " sp ": " $3)
      if (mode == 2 && (sp > max_urad || -sp > max_urad)) fail("position setpoint " sp " urad beyond " max_urad ": " $3)
      if (n > 1 && ctr != (prev + 1) % 256) fail("counter " prev " then " ctr " (frame " n ")")
      if (n > 1 && ts - pts > gap) gap = ts - pts
      nmode[mode]++; if (mode == 2 && (sp > spmax)) spmax = sp; if (mode == 2 && (-sp > spmax)) spmax = -sp
      prev = ctr; pts = ts; lastmode = mode }
    END { if (bad) exit 1; if (n < 2) { print "FAIL " n + 0 " MOTOR_CMD frames"; exit 1 }
      printf "%d MOTOR_CMD (mode 0: %d, 2: %d), counter +1 each frame, |setpoint| <= %.4f rad, last mode %d, longest wall-clock gap %.1f ms\n", n, nmode[0], nmode[2], spmax * 1e-6, lastmode, gap * 1e3 }' "$1"
}

# MOTOR_FB (ICD 6: state byte 6, bit 0 enabled, bit 1 fault, bit 2 watchdog)
# after the last MOTOR_CMD of a candump -L log: how many feedback frames (one
# per sample) until the drive reports itself disabled, and whether by its
# watchdog. Prints "N_FB WATCHDOG(0|1) FAULTS_BEFORE WATCHDOG_BEFORE".
feedback_after_last_cmd() { # CANDUMP_LOG
  awk '
    function hex(h,   i, v) { v = 0; h = toupper(h); for (i = 1; i <= length(h); i++) v = v * 16 + index("0123456789ABCDEF", substr(h, i, 1)) - 1; return v }
    { split($3, f, "#"); id[NR] = f[1]; d[NR] = f[2]; if (f[1] == "140") last = NR }
    END {
      for (i = 1; i < last; i++) if (id[i] == "141") { s = hex(substr(d[i], 13, 2)); if (int(s / 2) % 2) fb++; if (int(s / 4) % 2) wb++ }
      n = 0; off = -1; wd = 0
      for (i = last + 1; i <= NR; i++) if (id[i] == "141") { n++; s = hex(substr(d[i], 13, 2))
        if (s % 2 == 0) { off = n; wd = int(s / 4) % 2; break } }
      print off, wd, fb + 0, wb + 0 }' "$1"
}

# --- d. hip drive: rig drive against rig mock-board's driven board -------------
# rig mock-board --scenario driven plays the board and its hip drive (samples
# and MOTOR_FB out, MOTOR_CMD taken from the bus); rig drive commands a 0.5 Hz
# position sine. Twice: stopped by SIGINT (rig disables the drive and exits 1,
# "interrupted"), then killed with SIGKILL (nothing is disabled by rig: the
# drive's own 50 ms watchdog must do it). candump logs MOTOR_CMD, MOTOR_FB and
# a marker frame 7FF#0n sent after each rig has gone. The rig file's
# [safety] sample_timeout_s is set explicitly for this guest (docs/socketcan-vm.md).
DRIVE_RATE=${CI_VM_DRIVE_RATE:-250}                   # Hz, the board's sample rate (what the guest holds: docs/socketcan-vm.md)
DRIVE_SAMPLE_TIMEOUT_S=${CI_VM_DRIVE_SAMPLE_TIMEOUT_S:-0.5} # s, safety.sample_timeout_s in the guest
DRIVE_MAX_LAG_MS=${CI_VM_DRIVE_MAX_LAG_MS:-10}        # ms, rig mock-board --max-lag-ms in the guest
# Board and host on one CPU (taskset mask; empty: no pinning), so that the
# emulator stalling a vCPU stalls both alike (docs/socketcan-vm.md).
DRIVE_CPUS=${CI_VM_DRIVE_CPUS-1}
PIN=""
[ -n "$DRIVE_CPUS" ] && command -v taskset >/dev/null 2>&1 && PIN="taskset $DRIVE_CPUS"
DRIVE_AMPL_DEG=10
DRIVE_MAX_URAD=174533                                 # 10 degrees
# Frames the kernel dropped from its receive backlogs (/proc/net/softnet_stat,
# column 2, hex, one line per CPU): a frame dropped there reaches no socket.
backlog_drops() {
  [ -r /proc/net/softnet_stat ] || { echo 0; return; }
  awk '{ v = 0; h = toupper($2); for (i = 1; i <= length(h); i++) v = v * 16 + index("0123456789ABCDEF", substr(h, i, 1)) - 1; n += v } END { print n + 0 }' /proc/net/softnet_stat
}
# Waits until candump's log has a position command (mode 02) after LINE, at
# most 20 s; then MORE seconds more. Fails if PID dies first.
wait_moving() { # LOG LINE PID MORE
  local t=0
  while [ $t -lt 200 ]; do
    kill -0 "$3" 2>/dev/null || return 1
    tail -n "+$(($2 + 1))" "$1" | grep -q ' 140#02' && { sleep "$4"; return 0; }
    sleep 0.1
    t=$((t + 1))
  done
  return 1
}
scenario_drive() {
  w=$WORK/drive
  mkdir -p "$w"
  if [ -n "${CI_VM_DRIVE_CMD:-}" ]; then
    scenario_drive_cmd "$CI_VM_DRIVE_CMD"
    return
  fi
  if ! rig_has_command drive; then
    result drive FAIL "rig has no \`rig drive\` command"
    return
  fi
  cat >"$w/rig.toml" <<RIG
[geometry]
upper_length = 0.40
lower_length = 0.40
[sites]
s1 = 0.10
s2 = 0.30
s3 = 0.10
s4 = 0.30
[safety]
# Emulated guest: the whole VM stalls for 40-100 ms under load (ci-vm, docs/socketcan-vm.md).
sample_timeout_s = $DRIVE_SAMPLE_TIMEOUT_S
RIG
  drops0=$(backlog_drops)
  before=$(rx_count "$IF")
  timeout 90 candump -d -L "$IF,140:7FF,141:7FF,7FF:7FF" >"$w/candump.log" 2>"$w/candump.err" </dev/null &
  cpid=$!
  wait_bound "$IF" "$before" "$cpid" || { result drive FAIL "candump did not bind on $IF"; return; }
  before=$(rx_count "$IF")
  # shellcheck disable=SC2086
  timeout -s INT 80 $PIN "$RIG" mock-board --link "can:$IF" --scenario driven --rate "$DRIVE_RATE" --max-lag-ms "$DRIVE_MAX_LAG_MS" >"$w/mock.out" 2>"$w/mock.err" </dev/null &
  mpid=$!
  wait_bound "$IF" "$before" "$mpid" || { kill "$cpid"; result drive FAIL "rig mock-board did not bind on $IF"; show "$w/mock.err"; return; }
  dcmd="$PIN $RIG drive --source can:$IF --rig $w/rig.toml --mode position --setpoint-deg $DRIVE_AMPL_DEG --sine-hz 0.5 --duration 60"
  note "board: rig mock-board --link can:$IF --scenario driven --rate $DRIVE_RATE --max-lag-ms $DRIVE_MAX_LAG_MS; host: $dcmd (safety.sample_timeout_s = $DRIVE_SAMPLE_TIMEOUT_S)"
  # 1. SIGINT while moving.
  $dcmd >"$w/int.out" 2>&1 </dev/null &
  rpid=$!
  if wait_moving "$w/candump.log" 0 "$rpid" 1.5; then moved1=yes; else moved1=no; fi
  kill -INT "$rpid" 2>/dev/null
  wait "$rpid"
  rc1=$?
  sleep 0.3
  cansend "$IF" 7FF#01
  sleep 0.3
  m1=$(grep -n ' 7FF#01' "$w/candump.log" | head -n 1 | cut -d: -f1)
  # 2. SIGKILL while moving.
  $dcmd >"$w/kill.out" 2>&1 </dev/null &
  rpid=$!
  if wait_moving "$w/candump.log" "${m1:-0}" "$rpid" 1.5; then moved2=yes; else moved2=no; fi
  kill -KILL "$rpid" 2>/dev/null
  wait "$rpid" 2>/dev/null
  rc2=$?
  sleep 0.5
  cansend "$IF" 7FF#02
  sleep 0.3
  kill -INT "$mpid" 2>/dev/null
  wait "$mpid"
  mrc=$?
  sleep 0.2
  kill "$cpid" 2>/dev/null
  wait "$cpid" 2>/dev/null
  note "frames dropped by the kernel's receive backlog: $(($(backlog_drops) - drops0)); candump's socket: $(grep 'DROPCOUNT' "$w/candump.log" | tail -n 1 | sed -n 's/.*total drops \([0-9]*\).*/\1/p' | grep . || echo 0)"
  show "$w/candump.err" 2
  show "$w/int.out" 2
  show "$w/kill.out" 2
  show "$w/mock.err" 2
  m1=$(grep -n ' 7FF#01' "$w/candump.log" | head -n 1 | cut -d: -f1)
  m2=$(grep -n ' 7FF#02' "$w/candump.log" | head -n 1 | cut -d: -f1)
  [ -n "$m1" ] && [ -n "$m2" ] || { result drive FAIL "the marker frames sent after rig had gone were not logged (candump: $(wc -l <"$w/candump.log") lines)"; return; }
  sed -n "1,$((m1 - 1))p" "$w/candump.log" >"$w/int.log"
  sed -n "$((m1 + 1)),$((m2 - 1))p" "$w/candump.log" >"$w/kill.log"
  after=$(sed -n "$m2,\$p" "$w/candump.log" | grep -c ' 140#')
  # SIGINT: exit 1 saying interrupted, counter +1 each frame, the last a disable, taken at once.
  if [ "$moved1" != yes ] || [ "$rc1" != 1 ] || ! grep -q 'interrupted' "$w/int.out"; then
    result drive FAIL "SIGINT run: moving $moved1, rig drive exited $rc1 (expected 1, 'interrupted'): $(tail -n 1 "$w/int.out")"
    return
  fi
  msg1=$(check_motor_cmds "$w/int.log" "$DRIVE_MAX_URAD")
  case $msg1 in FAIL*) result drive FAIL "SIGINT run: ${msg1#FAIL }"; return ;; esac
  case $msg1 in *"last mode 0"*) ;; *) result drive FAIL "SIGINT run: the last MOTOR_CMD is no disable: $msg1"; return ;; esac
  set -- $(feedback_after_last_cmd "$w/int.log")
  fb1=$1 wb1=$4
  note "SIGINT: $msg1; MOTOR_FB disabled $fb1 sample(s) ($(awk -v n="$fb1" -v r="$DRIVE_RATE" 'BEGIN { printf "%.1f", n * 1000 / r }') ms of board time) after the disable; watchdog bits before: $wb1"
  [ "$wb1" = 0 ] || { result drive FAIL "SIGINT run: the drive's watchdog tripped while rig was commanding ($wb1 MOTOR_FB)"; return; }
  lim=$((DRIVE_RATE * 50 / 1000))
  [ "$fb1" -ge 1 ] && [ "$fb1" -le "$lim" ] || { result drive FAIL "SIGINT run: MOTOR_FB shows the drive disabled $fb1 samples after the disable (50 ms: $lim)"; return; }
  # SIGKILL: the commands stop mid-motion; the drive's watchdog disables it.
  [ "$moved2" = yes ] || { result drive FAIL "SIGKILL run: rig drive never commanded a position: $(tail -n 1 "$w/kill.out")"; return; }
  msg2=$(check_motor_cmds "$w/kill.log" "$DRIVE_MAX_URAD")
  case $msg2 in FAIL*) result drive FAIL "SIGKILL run: ${msg2#FAIL }"; return ;; esac
  case $msg2 in *"last mode 2"*) ;; *) result drive FAIL "SIGKILL run: the last MOTOR_CMD before the kill is no motion command: $msg2"; return ;; esac
  set -- $(feedback_after_last_cmd "$w/kill.log")
  fb2=$1 wd2=$2 wb2=$4
  # The drive trips 50 ms of board time after it took the last command; it
  # takes a command at the first sample after mock-board's listener thread
  # handed it over, which in the guest lagged up to 28-40 ms behind candump.
  # So judged here: disabled by the watchdog bit within 100 ms of board time;
  # the exact 50 ms is asserted by rig/tests/drive.rs on every simulated link.
  lim=$((DRIVE_RATE * 100 / 1000))
  note "SIGKILL: $msg2; MOTOR_FB disabled $fb2 sample(s) ($(awk -v n="$fb2" -v r="$DRIVE_RATE" 'BEGIN { printf "%.1f", n * 1000 / r }') ms of board time) after the last command, watchdog bit $wd2"
  [ "$wb2" = 0 ] || { result drive FAIL "SIGKILL run: the drive's watchdog tripped while rig was commanding"; return; }
  [ "$wd2" = 1 ] && [ "$fb2" -ge 1 ] && [ "$fb2" -le "$lim" ] ||
    { result drive FAIL "SIGKILL run: the drive was not disabled by its watchdog within $lim samples (100 ms: its 50 ms and the guest's handover) of the last command (after $fb2, watchdog bit $wd2)"; return; }
  [ "$after" = 0 ] || { result drive FAIL "$after MOTOR_CMD frames after rig had gone"; return; }
  taken=$(sed -n 's/.*drive: \([0-9][0-9]*\) MOTOR_CMD taken.*/\1/p' "$w/mock.err" | head -n 1)
  [ -n "$taken" ] && [ "$taken" -gt 0 ] || { result drive FAIL "the simulated drive took no MOTOR_CMD (mock-board exit $mrc)"; return; }
  result drive PASS "at $DRIVE_RATE Hz: SIGINT: ${msg1%% MOTOR_CMD*} MOTOR_CMD, counter +1 each, the last a disable, drive off $fb1 sample(s) later; SIGKILL: ${msg2%% MOTOR_CMD*} MOTOR_CMD, counter +1 each, the drive's own watchdog off $fb2 samples after the last; none after rig had gone; the simulated drive took $taken"
}

# The drive scenario with a command of the caller's (CI_VM_DRIVE_CMD): the
# MOTOR_CMD checks only.
scenario_drive_cmd() { # CMD
  w=$WORK/drive
  before=$(rx_count "$IF")
  timeout 30 candump -L "$IF,140:7FF" >"$w/candump.log" 2>"$w/candump.err" </dev/null &
  cpid=$!
  wait_bound "$IF" "$before" "$cpid" || { result drive FAIL "candump did not bind"; return; }
  note "$1"
  sh -c "$1" >"$w/drive.out" 2>&1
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

# --- e. latency on the bus: an independent writer, rig's reader ---------------
# canplayer (can-utils) plays a generated LAT_RATE Hz log (ACC_A/B/C per
# sample, TIME every second, counts of the fixture's first sample, seq
# stepping) onto IF; drivers' example can_latency reads it with CanBusSource
# and the streaming estimator and reports, per sample, the kernel receive time
# of its last frame -> estimate out: p50, p90, p99, p99.9, max. Report only:
# PASS means the figures were measured (at least 95 % of the samples); no
# timed assertion (docs/benchmarks.md says what an emulated guest can show).
LAT_RATE=${CI_VM_LATENCY_RATE:-2000}
LAT_SAMPLES=${CI_VM_LATENCY_SAMPLES:-20000}
LAT_WARMUP=1000
scenario_latency() {
  w=$WORK/latency
  mkdir -p "$w"
  lat=${CAN_LATENCY:-}
  if [ -z "$lat" ]; then
    for c in "$(dirname "$RIG")/can_latency" "$(dirname "$RIG")/examples/can_latency"; do
      [ -x "$c" ] && { lat=$c; break; }
    done
  fi
  [ -n "$lat" ] && [ -x "$lat" ] || { result latency FAIL "no can_latency binary (cargo build --release -p rig-drivers --example can_latency; or set CAN_LATENCY)"; return; }
  n=$((LAT_SAMPLES + LAT_WARMUP))
  awk -v n="$n" -v rate="$LAT_RATE" 'BEGIN {
      period = 1 / rate
      for (k = 0; k < n; k++) {
        t = 1700000000 + k * period; s = sprintf("%02X", k % 256)
        if (k % rate == 0) { us = k * 1000000 / rate
          printf "(%.6f) can0 123#%s000000%02X%02X%02X%02X\n", t, s, us % 256, int(us / 256) % 256, int(us / 65536) % 256, int(us / 16777216) % 256 }
        printf "(%.6f) can0 120#%s040D040DB1F600\n", t, s
        printf "(%.6f) can0 121#%sB1F67D057D0500\n", t, s
        printf "(%.6f) can0 122#%sF8F0F8F0430E00\n", t, s
      } }' >"$w/gen.log"
  before=$(rx_count "$IF")
  "$lat" "$IF" --samples "$LAT_SAMPLES" --warmup "$LAT_WARMUP" --idle-s 3 >"$w/lat.out" 2>"$w/lat.err" </dev/null &
  lpid=$!
  wait_bound "$IF" "$before" "$lpid" || { show "$w/lat.err"; result latency FAIL "can_latency did not bind on $IF"; return; }
  note "canplayer -I gen.log $IF=can0: $n samples at $LAT_RATE Hz ($(wc -l <"$w/gen.log" | tr -d ' ') frames); loadavg $(cut -d' ' -f1-3 /proc/loadavg)"
  t0=$(cut -d' ' -f1 /proc/uptime)
  canplayer -I "$w/gen.log" "$IF=can0" || note "canplayer exited $?"
  t1=$(cut -d' ' -f1 /proc/uptime)
  wait "$lpid"
  lrc=$?
  show "$w/lat.err"
  line=$(grep '^can_latency:' "$w/lat.out")
  note "canplayer took $(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }') s for $(awk -v n="$n" -v r="$LAT_RATE" 'BEGIN { printf "%.1f", n / r }') s of log"
  note "$line"
  got=$(printf '%s\n' "$line" | sed -n 's/.*: n \([0-9][0-9]*\) .*/\1/p')
  if [ "$lrc" != 0 ] || [ -z "$got" ]; then
    result latency FAIL "can_latency exited $lrc: $(tail -n 1 "$w/lat.err")"
  elif [ "$got" -lt $((LAT_SAMPLES * 95 / 100)) ]; then
    result latency FAIL "only $got of $LAT_SAMPLES samples measured"
  else
    result latency PASS "report only, at $LAT_RATE Hz: $(printf '%s\n' "$line" | sed -n 's/.*estimate out: \(p50.* us\);.*/\1/p')"
  fi
}

# --- timing (not in the default list): what the guest's clock holds -----------
# Gaps of a 2 ms stream on IF from cangen alone, from rig mock-board alone
# (driven and free-swing, with its CPU time), and of cangen beside the board:
# the figures behind the drive scenario's settings (docs/socketcan-vm.md).
gaps() { # LOG ID: max gap and gaps > 10 ms of frames ID
  awk -v id="$2" '{ ts = substr($1, 2, length($1) - 2) + 0; split($3, f, "#"); if (f[1] != id) next
      n++; if (n > 1) { g = ts - p; if (g > mx) mx = g; if (g > 0.010) big++; if (g > 0.040) huge++ } else t0 = ts; p = ts }
      END { printf "%d frames of %s over %.3f s, max gap %.1f ms, gaps > 10 ms: %d, > 40 ms: %d", n, id, p - t0, mx * 1e3, big, huge }' "$1"
}
cpu_of() { awk '{ print $14 + $15 }' "/proc/$1/stat" 2>/dev/null; }
scenario_timing() {
  w=$WORK/timing
  mkdir -p "$w"
  note "loadavg $(cat /proc/loadavg); CLK_TCK 100 assumed"
  # 1. cangen alone, a frame every 2 ms
  before=$(rx_count "$IF")
  timeout 60 candump -L "$IF" >"$w/gen.log" 2>/dev/null </dev/null & cpid=$!
  wait_bound "$IF" "$before" "$cpid"
  timeout 3 cangen -g 2 -I 555 -L 8 -D i "$IF"
  kill "$cpid"; wait "$cpid"
  note "cangen -g 2 alone: $(gaps "$w/gen.log" 555)"
  # 2, 3. rig mock-board alone, driven (with its MOTOR_CMD listener) and free-swing
  for sc in driven free-swing; do
    before=$(rx_count "$IF")
    timeout 60 candump -L "$IF" >"$w/$sc.log" 2>/dev/null </dev/null & cpid=$!
    wait_bound "$IF" "$before" "$cpid"
    "$RIG" mock-board --link "can:$IF" --scenario "$sc" --duration 30 >/dev/null 2>"$w/$sc.err" </dev/null & mpid=$!
    sleep 1; c0=$(cpu_of "$mpid"); sleep 3; c1=$(cpu_of "$mpid")
    kill -INT "$mpid"; wait "$mpid"; kill "$cpid"; wait "$cpid"
    note "mock-board $sc alone: $(gaps "$w/$sc.log" 120); cpu $((c1 - c0)) ticks in 3 s"
  done
  # 4. cangen while a rig mock-board runs
  before=$(rx_count "$IF")
  timeout 60 candump -L "$IF" >"$w/both.log" 2>/dev/null </dev/null & cpid=$!
  wait_bound "$IF" "$before" "$cpid"
  "$RIG" mock-board --link "can:$IF" --scenario driven --duration 30 >/dev/null 2>"$w/mb.err" </dev/null & mpid=$!
  sleep 1
  timeout 3 cangen -g 2 -I 555 -L 8 -D i "$IF"
  kill -INT "$mpid"; wait "$mpid"; kill "$cpid"; wait "$cpid"
  note "with mock-board: cangen $(gaps "$w/both.log" 555); board $(gaps "$w/both.log" 120)"
  result timing PASS "report only"
}

# --- main -----------------------------------------------------------------
# CI_VM_LIB=1: define the functions only (for checking the checks).
[ -n "${CI_VM_LIB:-}" ] && return 0 2>/dev/null
ALL="selftest replay mock-board inject drive latency"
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
    timing) scenario_timing ;;
    drive)
      if [ -n "${RIG_MISSING:-}" ]; then result drive FAIL "no rig binary (set RIG=...)"; else scenario_drive; fi
      ;;
    latency) scenario_latency ;;
    *) result "$s" FAIL "unknown scenario (known: $ALL)" ;;
  esac
  t1=$(cut -d' ' -f1 /proc/uptime 2>/dev/null || echo 0)
  note "($s took $(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.1f", b - a }') s)"
done
echo "scenarios: $N_PASS passed, $N_FAIL failed, $N_SKIP skipped"
[ "$N_FAIL" = 0 ]
