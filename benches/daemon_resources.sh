#!/usr/bin/env bash
# CPU time and peak memory of `socpilot run` sampling the simulated AD7997
# at 512 Hz for DURATION seconds (default 60), with BATTERY_STATUS going to
# a loopback UDP port nobody reads. Prints CPU as a percentage of one core
# and the peak resident set (VmHWM). Usage: benches/daemon_resources.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-60}
cargo build --release --quiet
bin=target/release/socpilot
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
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
ticks=$(getconf CLK_TCK)
sleep 2   # start-up excluded from the measurement
read -r -a s0 < "/proc/$pid/stat"
t0=$(date +%s.%N)
sleep "$duration"
read -r -a s1 < "/proc/$pid/stat"
t1=$(date +%s.%N)
hwm=$(awk '/VmHWM/ {print $2}' "/proc/$pid/status")
kill -TERM "$pid"
wait "$pid"
# Fields 14 and 15 (utime, stime) of /proc/PID/stat, in clock ticks.
cpu_ticks=$(( (s1[13] + s1[14]) - (s0[13] + s0[14]) ))
python3 - "$cpu_ticks" "$ticks" "$t0" "$t1" "$hwm" <<'PY'
import sys
cpu_ticks, hz, t0, t1, hwm = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
wall = t1 - t0
cpu = cpu_ticks / hz
print(f"socpilot run, simulated AD7997 at 512 Hz, {wall:.1f} s: CPU {cpu:.2f} s = {100*cpu/wall:.2f} % of one core; peak RSS {hwm/1024:.1f} MiB")
PY
