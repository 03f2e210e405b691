#!/usr/bin/env bash
# CPU time and peak memory of `socpilot run` sampling the simulated AD7997
# at 512 Hz for DURATION seconds (default 60), with BATTERY_STATUS going to
# a loopback UDP port nobody reads. Prints CPU as a percentage of one core
# and the peak resident set (VmHWM).
#
# Side by side, over the same window, it runs examples/wake_floor.rs: a
# process that only wakes at 512 Hz on the sampler's clock. Its CPU is the
# host's cost of 512 wake-ups a second (a virtual machine's timer and
# context switch can cost more than the daemon's work), so the daemon is
# also reported against it: the ratio and the CPU per sample above it.
#
# Usage: benches/daemon_resources.sh [SECONDS] [BINARY]
# (BINARY: another socpilot build to measure, e.g. an older revision.)
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-60}
cargo build --release --quiet --bin socpilot --example wake_floor
bin=${2:-target/release/socpilot}
floor_bin=target/release/examples/wake_floor
dir=$(mktemp -d)
pid=
floor_pid=
cleanup() {
    [ -n "$pid" ] && kill "$pid" 2>/dev/null || true
    [ -n "$floor_pid" ] && kill "$floor_pid" 2>/dev/null || true
    rm -rf "$dir"
}
trap cleanup EXIT
# A free loopback port for the endpoint (bound and released by Python).
port=$(python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
cat > "$dir/socpilot.toml" <<TOML
[sensor]
source = "sim"
[sampling]
rate_hz = 512.0
[mavlink]
endpoints = ["udpout:127.0.0.1:$port"]
[persistence]
state_file = "$dir/state.json"
TOML
RUST_LOG=warn "$bin" run --config "$dir/socpilot.toml" &
pid=$!
"$floor_bin" 512 &
floor_pid=$!
sleep 2   # start-up excluded from the measurement
read -r -a s0 < "/proc/$pid/stat"
read -r -a f0 < "/proc/$floor_pid/stat"
t0=$(date +%s.%N)
sleep "$duration"
read -r -a s1 < "/proc/$pid/stat"
read -r -a f1 < "/proc/$floor_pid/stat"
t1=$(date +%s.%N)
hwm=$(awk '/VmHWM/ {print $2}' "/proc/$pid/status")
kill -TERM "$pid"
wait "$pid"
pid=
kill "$floor_pid"
wait "$floor_pid" 2>/dev/null || true
floor_pid=
# Fields 14 and 15 (utime, stime) of /proc/PID/stat, in clock ticks.
cpu_ticks=$(( (s1[13] + s1[14]) - (s0[13] + s0[14]) ))
floor_ticks=$(( (f1[13] + f1[14]) - (f0[13] + f0[14]) ))
python3 - "$cpu_ticks" "$floor_ticks" "$(getconf CLK_TCK)" "$t0" "$t1" "$hwm" <<'PY'
import sys
cpu_ticks, floor_ticks, hz = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
t0, t1, hwm = float(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
wall = t1 - t0
cpu, floor = cpu_ticks / hz, floor_ticks / hz
samples = 512 * wall
print(f"socpilot run, simulated AD7997 at 512 Hz, {wall:.1f} s: CPU {cpu:.2f} s = {100*cpu/wall:.2f} % of one core; peak RSS {hwm/1024:.1f} MiB")
print(f"wake floor (512 wake-ups/s, nothing else), same window: {100*floor/wall:.2f} % of one core")
ratio = f"{cpu/floor:.2f}" if floor > 0 else "n/a"
print(f"daemon / floor: {ratio}; daemon {1e6*cpu/samples:.1f} us per sample, {1e6*(cpu-floor)/samples:.1f} us above the floor")
PY
