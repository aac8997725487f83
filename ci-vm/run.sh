#!/usr/bin/env bash
# ci-vm/run.sh — SocketCAN for real in CI (issue 4): boot Debian's kernel in a
# qemu VM (TCG, no KVM), load the CAN modules, bring up vcan0 and run
# ci-vm/scenarios.sh there with can-utils as the peer of `rig`.
#
#   bash ci-vm/run.sh [PATH/TO/rig]
#
# Exit 0 only if the guest reported every scenario PASS and the host-side
# MCAP checks passed. Exit 1 otherwise: a FAIL, a SKIP (every scenario runs
# now, the hip drive included; CI_VM_ALLOW_SKIP=1 tolerates one that names
# why), and also when qemu cannot run at all (never a silent skip). The
# `latency` scenario's figures are printed at the end (report only). See
# docs/socketcan-vm.md.
#
# Environment (all optional):
#   CI_VM_SCENARIOS  comma-separated scenario names (default: all), e.g. selftest
#   CI_VM_TIMEOUT    seconds before the VM is killed (default 300)
#   CI_VM_CACHE      downloads and unpacked packages (default target/ci-vm-cache)
#   CI_VM_OUT        initramfs, console log, artifacts (default target/ci-vm)
#   CI_VM_MEM        guest memory, MiB (default 512)
#   CI_VM_SMP        guest CPUs (default 2)
#   CI_VM_ALLOW_SKIP 1: a SKIP does not fail the run
#   CI_VM_DRIVE_RATE, CI_VM_DRIVE_SAMPLE_TIMEOUT_S, CI_VM_DRIVE_MAX_LAG_MS, CI_VM_LATENCY_RATE,
#   CI_VM_LATENCY_SAMPLES  passed to the guest's scenarios (see scenarios.sh)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(dirname "$here")
cache=${CI_VM_CACHE:-$root/target/ci-vm-cache}
out=${CI_VM_OUT:-$root/target/ci-vm}
vm_timeout=${CI_VM_TIMEOUT:-300}
mem=${CI_VM_MEM:-512}
smp=${CI_VM_SMP:-2}
accel=${CI_VM_ACCEL:-tcg}
scenarios=${CI_VM_SCENARIOS:-all}
t_start=$(date +%s.%N)

say() { printf 'ci-vm: %s\n' "$*" >&2; }
die() {
  say "ERROR: $*"
  exit 1
}
elapsed() { awk -v a="$t_start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }

# ---------------------------------------------------------------------------
# 1. Host tools (installed from Debian's packages when missing).
# ---------------------------------------------------------------------------
apt_updated=0
apt_update_once() {
  if [ "$apt_updated" = 0 ]; then
    say "apt-get update"
    apt-get update -qq >&2 || die "apt-get update failed"
    apt_updated=1
  fi
}
apt_install() {
  command -v apt-get >/dev/null || die "need $* but apt-get is not available: install them by hand"
  [ "$(id -u)" = 0 ] || die "need $* (apt-get install needs root): sudo apt-get install $*"
  say "installing $*"
  if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >&2; then
    apt_update_once
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >&2 ||
      die "apt-get install $* failed"
  fi
}

missing=()
for pair in qemu-system-x86_64:qemu-system-x86 cpio:cpio xz:xz-utils objcopy:binutils \
  strip:binutils dpkg-deb:dpkg ldd:libc-bin timeout:coreutils; do
  cmd=${pair%%:*} pkg=${pair#*:}
  command -v "$cmd" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  # shellcheck disable=SC2207
  missing=($(printf '%s\n' "${missing[@]}" | sort -u))
  apt_install "${missing[@]}"
fi
command -v qemu-system-x86_64 >/dev/null ||
  die "qemu-system-x86_64 is not available (package qemu-system-x86): cannot run the SocketCAN VM"

# ---------------------------------------------------------------------------
# 2. The rig binary.
# ---------------------------------------------------------------------------
rig=${1:-}
if [ -z "$rig" ]; then
  rig=$root/target/release/rig
  if [ ! -x "$rig" ]; then
    say "no $rig: cargo build --release -p rig"
    (cd "$root" && cargo build --release -p rig) >&2 || die "cargo build --release -p rig failed"
  fi
fi
[ -x "$rig" ] || die "rig binary $rig is not an executable"
rig=$(cd "$(dirname "$rig")" && pwd)/$(basename "$rig")
# The latency reader (drivers/examples/can_latency.rs), next to rig's build.
latency_bin=${CI_VM_CAN_LATENCY:-$(dirname "$rig")/examples/can_latency}
if [ ! -x "$latency_bin" ] && [ -z "${CI_VM_CAN_LATENCY:-}" ]; then
  say "no $latency_bin: cargo build --release -p rig-drivers --example can_latency"
  (cd "$root" && cargo build --release -p rig-drivers --example can_latency) >&2 ||
    die "cargo build --release -p rig-drivers --example can_latency failed"
fi
[ -x "$latency_bin" ] || die "no latency reader $latency_bin"

# ---------------------------------------------------------------------------
# 3. Guest packages: downloaded and unpacked, never installed on the host.
# ---------------------------------------------------------------------------
debs=$cache/debs
mkdir -p "$debs"
apt_download() { # PACKAGE -> path of its .deb in the cache
  local pkg=$1 f
  f=$(find "$debs" -maxdepth 1 -name "${pkg}_*.deb" | sort | tail -n 1)
  if [ -z "$f" ]; then
    say "apt-get download $pkg"
    (cd "$debs" && apt-get -o APT::Sandbox::User=root download "$pkg" >&2) ||
      { apt_update_once && (cd "$debs" && apt-get -o APT::Sandbox::User=root download "$pkg" >&2); } ||
      die "apt-get download $pkg failed"
    f=$(find "$debs" -maxdepth 1 -name "${pkg}_*.deb" | sort | tail -n 1)
  fi
  [ -n "$f" ] || die "no .deb for $pkg in $debs"
  printf '%s\n' "$f"
}
unpack() { # DEB DIR [tar patterns...]: unpack once (a stamp marks a finished unpack)
  local deb=$1 dir=$2
  shift 2
  if [ ! -e "$dir/.unpacked" ] || [ "$(cat "$dir/.unpacked")" != "$(basename "$deb")" ]; then
    rm -rf "$dir" && mkdir -p "$dir"
    if [ $# -gt 0 ]; then
      dpkg-deb --fsys-tarfile "$deb" | tar -x -C "$dir" --wildcards "$@" ||
        die "unpacking $deb failed"
    else
      dpkg-deb -x "$deb" "$dir" || die "unpacking $deb failed"
    fi
    basename "$deb" >"$dir/.unpacked"
  fi
}

# The kernel: the package linux-image-amd64 points at (e.g. linux-image-6.1.0-58-amd64),
# or the one already in the cache.
kdeb=$(find "$debs" -maxdepth 1 -name 'linux-image-[0-9]*-amd64_*.deb' | sort | tail -n 1)
if [ -z "$kdeb" ]; then
  kpkg=$(apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ { print $2; exit }')
  if [ -z "$kpkg" ]; then
    apt_update_once
    kpkg=$(apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/ { print $2; exit }')
  fi
  [ -n "$kpkg" ] || die "cannot resolve the kernel package of linux-image-amd64 (apt-cache depends)"
  kdeb=$(apt_download "$kpkg")
fi
kdir=$cache/kernel
unpack "$kdeb" "$kdir" '*/vmlinuz-*' '*/kernel/net/can/*' '*/kernel/drivers/net/can/*'
vmlinuz=$(find "$kdir" -path '*/boot/vmlinuz-*' | head -n 1)
[ -n "$vmlinuz" ] || die "no vmlinuz in $kdeb"

udir=$cache/userland
for pkg in busybox-static can-utils iproute2; do
  unpack "$(apt_download "$pkg")" "$udir/$pkg"
done

# ---------------------------------------------------------------------------
# 4. The initramfs.
# ---------------------------------------------------------------------------
rootfs=$out/rootfs
rm -rf "$rootfs"
mkdir -p "$out" "$rootfs"/{bin,sbin,usr/bin,lib/modules/ci-vm,etc/ci-vm,proc,sys,dev,tmp,root,ci-vm,fixtures}

cp "$udir/busybox-static/bin/busybox" "$rootfs/bin/busybox"

# Kernel modules: vcan, can-raw and all they depend on, read from each
# module's .modinfo (the .deb ships no modules.dep), in load order.
declare -A modpath=()
while IFS= read -r f; do
  name=$(basename "$f")
  name=${name%%.ko*}
  modpath[${name//-/_}]=$f
done < <(find "$kdir" -name '*.ko' -o -name '*.ko.xz' -o -name '*.ko.zst')
declare -A loaded=()
order=()
mod_file() { # a module as an uncompressed .ko in the rootfs, echoing its file name
  local src=$1 dst
  dst=$rootfs/lib/modules/ci-vm/$(basename "${src%.xz}")
  dst=${dst%.zst}
  case $src in
    *.xz) xz -dc "$src" >"$dst" ;;
    *.zst) zstd -qdc "$src" >"$dst" ;;
    *) cp "$src" "$dst" ;;
  esac
  basename "$dst"
}
add_module() {
  local m=${1//-/_} f deps d
  [ -n "${loaded[$m]:-}" ] && return 0
  f=${modpath[$m]:-}
  [ -n "$f" ] || die "kernel module $m is not in $kdeb (looked under net/can and drivers/net/can)"
  loaded[$m]=1
  local ko
  ko=$(mod_file "$f")
  deps=$(objcopy -O binary --only-section=.modinfo "$rootfs/lib/modules/ci-vm/$ko" /dev/stdout |
    tr '\0' '\n' | sed -n 's/^depends=//p' | tr ',' ' ')
  for d in $deps; do add_module "$d"; done
  order+=("$ko")
}
for m in can can_raw can_dev vcan; do add_module "$m"; done
printf '%s\n' "${order[@]}" >"$rootfs/etc/ci-vm/modules.order"

# Dynamic binaries and their shared libraries (ldd), plus the ELF interpreter.
copy_libs() {
  local bin=$1 lib
  for lib in $(ldd "$bin" 2>/dev/null | awk '/=> \// { print $3 } /^[[:space:]]*\// { print $1 }'); do
    if [ ! -e "$rootfs$lib" ]; then
      mkdir -p "$rootfs$(dirname "$lib")"
      cp -L "$lib" "$rootfs$lib"
    fi
  done
  if ldd "$bin" 2>/dev/null | grep -q 'not found'; then
    die "$bin needs libraries this host lacks: $(ldd "$bin" | grep 'not found' | tr -s ' \t' ' ')"
  fi
}
add_bin() { # SRC [NAME]
  local src=$1 dst=$rootfs/usr/bin/${2:-$(basename "$1")}
  [ -x "$src" ] || die "missing $src"
  cp "$src" "$dst"
  copy_libs "$src"
}
add_bin "$(find "$udir/iproute2" -path '*bin/ip' -type f | head -n 1)" ip
for t in cansend candump canplayer cangen; do
  add_bin "$udir/can-utils/usr/bin/$t"
done
# rig, without its debug info (the release profile keeps line tables: 40 MB -> ~8 MB).
strip -o "$rootfs/usr/bin/rig" "$rig" 2>/dev/null || cp "$rig" "$rootfs/usr/bin/rig"
copy_libs "$rig"
strip -o "$rootfs/usr/bin/can_latency" "$latency_bin" 2>/dev/null || cp "$latency_bin" "$rootfs/usr/bin/can_latency"
copy_libs "$latency_bin"

cp "$here/scenarios.sh" "$rootfs/ci-vm/scenarios.sh"
for f in acc8r_swing.candump.log acc8r_swing.expected.csv acc8r.dbc; do
  cp "$root/fixtures/$f" "$rootfs/fixtures/$f"
done

cat >"$rootfs/init" <<'INIT'
#!/bin/busybox sh
# Guest /init written by ci-vm/run.sh.
/bin/busybox --install -s /bin
export PATH=/usr/bin:/bin:/sbin HOME=/root TMPDIR=/tmp
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
mount -t tmpfs tmpfs /tmp
echo "CI-VM: guest up: kernel $(uname -r), uptime $(cut -d' ' -f1 /proc/uptime) s, $(nproc) cpu(s)"
finish() {
  echo "CI-VM RESULT: $*"
  sync
  poweroff -f
  sleep 10
}
while read -r m; do
  insmod "/lib/modules/ci-vm/$m" || finish "FAIL boot: insmod $m failed"
done </etc/ci-vm/modules.order
echo "CI-VM: modules loaded: $(tr '\n' ' ' </etc/ci-vm/modules.order)"
# /usr/bin/ip is iproute2's: busybox sh would run its own `ip` applet first.
/usr/bin/ip link add dev vcan0 type vcan || finish "FAIL boot: ip link add dev vcan0 type vcan"
/usr/bin/ip link set up vcan0 || finish "FAIL boot: ip link set up vcan0"
/usr/bin/ip -details link show vcan0
# Socket receive buffers of 4 MiB (the kernel's default is 208 KiB, ~70 ms of
# the board's 3000 frames/s): the emulated CPU is many times slower than the
# hardware it stands for, and a receiver descheduled for 100 ms would lose
# frames here that it would not lose on a real machine.
echo 4194304 >/proc/sys/net/core/rmem_default
echo 4194304 >/proc/sys/net/core/rmem_max
echo "CI-VM: net.core.rmem_default $(cat /proc/sys/net/core/rmem_default)"
export CI_VM_GUEST=1 CI_VM_ARTIFACTS=/tmp/ci-vm-artifacts CAN_IF=vcan0
mkdir -p "$CI_VM_ARTIFACTS"
# Kernel command-line words with '=' arrive as environment variables.
scen=${ci_vm_scenarios:-all}
[ "$scen" = all ] && scen=
cd /tmp
echo "CI-VM: scenarios start at uptime $(cut -d' ' -f1 /proc/uptime) s"
: >/tmp/scenarios.out
sh /ci-vm/scenarios.sh $(echo "$scen" | tr ',' ' ') >/tmp/scenarios.out 2>&1 &
spid=$!
tail -f /tmp/scenarios.out &
tpid=$!
wait $spid
src=$?
sleep 1
kill $tpid 2>/dev/null
echo "CI-VM: scenarios done at uptime $(cut -d' ' -f1 /proc/uptime) s (exit $src)"
# Artifacts (recordings for the host-side MCAP checks) go out on the second
# serial port, base64 of a tar.
if [ -e /dev/ttyS1 ] && [ -n "$(ls "$CI_VM_ARTIFACTS")" ]; then
  stty -F /dev/ttyS1 raw -echo 2>/dev/null
  { echo "BEGIN-CI-VM-ARTIFACTS"; tar -c -C "$CI_VM_ARTIFACTS" . | base64; echo "END-CI-VM-ARTIFACTS"; } >/dev/ttyS1
  echo "CI-VM: artifacts sent ($(du -sk "$CI_VM_ARTIFACTS" | cut -f1) KiB)"
fi
pass=$(grep -c '^SCENARIO [^ ]*: PASS' /tmp/scenarios.out)
fail=$(grep -c '^SCENARIO [^ ]*: FAIL' /tmp/scenarios.out)
skip=$(grep -c '^SCENARIO [^ ]*: SKIP' /tmp/scenarios.out)
defer=$(grep -c '^SCENARIO [^ ]*: DEFERRED' /tmp/scenarios.out)
total=$((pass + fail + skip))
if [ "$total" -gt 0 ] && [ "$fail" = 0 ]; then
  finish "PASS $pass/$total ($skip skipped, $defer deferred to the host)"
else
  finish "FAIL $pass/$total passed, $fail failed ($skip skipped, $defer deferred to the host)"
fi
INIT
chmod +x "$rootfs/init"

initrd=$out/initrd.cpio
(cd "$rootfs" && find . -mindepth 1 | LC_ALL=C sort | cpio -o -H newc --quiet -R 0:0) >"$initrd"
say "initramfs $(du -h "$initrd" | cut -f1) ($(du -sh "$rootfs" | cut -f1) unpacked); kernel $(basename "$vmlinuz"); modules: ${order[*]}; prepared in $(elapsed) s"

# ---------------------------------------------------------------------------
# 5. Boot (TCG by default: CI has no KVM, and nested KVM hangs the guest here;
#    CI_VM_ACCEL=kvm where KVM works).
# ---------------------------------------------------------------------------
log=$out/console.log
art=$out/artifacts.b64
rm -f "$log" "$art"
cmdline="console=ttyS0 panic=-1 quiet loglevel=4 ci_vm_scenarios=$scenarios"
# Scenario settings: kernel command-line words with '=' reach /init's environment.
for v in CI_VM_DRIVE_RATE CI_VM_DRIVE_SAMPLE_TIMEOUT_S CI_VM_DRIVE_MAX_LAG_MS CI_VM_LATENCY_RATE CI_VM_LATENCY_SAMPLES; do
  [ -n "${!v:-}" ] && cmdline="$cmdline $v=${!v}"
done
t_boot=$(date +%s.%N)
say "booting: qemu-system-x86_64 -accel $accel -m $mem -smp $smp (timeout ${vm_timeout}s), console log $log"
set +e
timeout --kill-after=10 "$vm_timeout" qemu-system-x86_64 -accel "$accel" -m "$mem" -smp "$smp" \
  -nodefaults -no-user-config -display none -no-reboot \
  -kernel "$vmlinuz" -initrd "$initrd" -append "$cmdline" \
  -chardev stdio,id=con,signal=off -serial chardev:con -serial "file:$art" \
  </dev/null 2>"$out/qemu.stderr" | tee "$log"
qrc=${PIPESTATUS[0]}
set -e
t_vm=$(awk -v a="$t_boot" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
  say "the VM did not finish within ${vm_timeout}s (timeout); see $log"
elif [ "$qrc" != 0 ]; then
  say "qemu failed to run (exit $qrc): $(tr '\n' ' ' <"$out/qemu.stderr")"
  die "qemu-system-x86_64 could not run the VM: the SocketCAN tests did not run"
fi
[ -s "$out/qemu.stderr" ] && say "qemu stderr: $(tr '\n' ' ' <"$out/qemu.stderr")"

# ---------------------------------------------------------------------------
# 6. Verdict: the guest's lines, then the host-side MCAP checks it deferred.
# ---------------------------------------------------------------------------
tr -d '\r' <"$log" >"$log.clean"
boot_s=$(sed -n 's/^CI-VM: guest up: .*uptime \([0-9.]*\) s.*/\1/p' "$log.clean" | head -n 1)
result=$(grep '^CI-VM RESULT:' "$log.clean" | tail -n 1 || true)
if [ -z "$result" ]; then
  say "the guest printed no CI-VM RESULT line (qemu exit $qrc after ${t_vm}s): see $log"
  echo "ci-vm: 0 passed, 1 failed"
  exit 1
fi

host_pass=0 host_fail=0
if grep -q '^SCENARIO [^ ]*: DEFERRED' "$log.clean"; then
  artdir=$out/artifacts
  rm -rf "$artdir" && mkdir -p "$artdir"
  if [ -s "$art" ] && sed -n '/^BEGIN-CI-VM-ARTIFACTS/,/^END-CI-VM-ARTIFACTS/p' "$art" | tr -d '\r' |
    sed '1d;$d' | base64 -d | tar -x -C "$artdir"; then
    if python3 -c 'import mcap' >/dev/null 2>&1; then
      while read -r name file args; do
        [ -n "$name" ] || continue
        # shellcheck disable=SC2086
        if line=$(cd "$artdir" && python3 "$here/check_mcap.py" "$file" $args 2>&1); then
          verdict="PASS ${line##*$'\n'}"
          host_pass=$((host_pass + 1))
        else
          verdict="FAIL ${line##*$'\n'}"
          host_fail=$((host_fail + 1))
        fi
        printf '%s\n' "$line" | sed '$d' | sed 's/^/    /'
        echo "SCENARIO $name: $verdict (host check)"
      done <"$artdir/manifest"
    else
      echo "SCENARIO host-mcap-checks: FAIL the Python mcap reader is missing (pip install 'mcap>=1.1')"
      host_fail=$((host_fail + 1))
    fi
  else
    echo "SCENARIO host-mcap-checks: FAIL no artifacts came back from the guest ($art)"
    host_fail=$((host_fail + 1))
  fi
fi

g_pass=$(grep -c '^SCENARIO [^ ]*: PASS' "$log.clean" || true)
g_fail=$(grep -c '^SCENARIO [^ ]*: FAIL' "$log.clean" || true)
g_skip=$(grep -c '^SCENARIO [^ ]*: SKIP' "$log.clean" || true)
n_pass=$((g_pass + host_pass)) n_fail=$((g_fail + host_fail))
say "boot to /init ${boot_s:-?} s (guest uptime); VM ${t_vm} s; total $(elapsed) s; $result"
# The latency figures (report only: an emulated guest, see docs/benchmarks.md).
grep '^    can_latency:' "$log.clean" | sed 's/^ *can_latency:/ci-vm: latency (TCG guest, report only):/' || true
if [ "$g_skip" -gt 0 ]; then
  grep '^SCENARIO [^ ]*: SKIP' "$log.clean" | sed 's/^/ci-vm: /'
  [ "${CI_VM_ALLOW_SKIP:-0}" = 1 ] || say "a skipped scenario fails the run (CI_VM_ALLOW_SKIP=1 to tolerate it)"
fi
echo "ci-vm: $n_pass passed, $n_fail failed, $g_skip skipped"
case $result in
  "CI-VM RESULT: PASS"*) [ "$n_fail" = 0 ] && { [ "$g_skip" = 0 ] || [ "${CI_VM_ALLOW_SKIP:-0}" = 1 ]; } && exit 0 ;;
esac
exit 1
