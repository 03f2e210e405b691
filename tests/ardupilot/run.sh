#!/usr/bin/env bash
# The ArduPilot bridge's tests: config/ardupilot/socpilot_battery.lua under
# Lua 5.4 against a mock of ArduPilot's scripting API, fed with real
# BATTERY_STATUS payloads that socpilot builds and serialises
# (examples/battery_status_payloads.rs).
#
# Installs Debian's lua5.4 when it is missing (needs root and the Debian
# archive). Prints "N passed, M failed" and exits non-zero on a failure.
set -euo pipefail
cd "$(dirname "$0")/../.."

if ! command -v lua5.4 >/dev/null 2>&1; then
  echo "== installing lua5.4"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y --no-install-recommends lua5.4 >/dev/null 2>&1 || {
    apt-get update -qq
    apt-get install -y --no-install-recommends lua5.4 >/dev/null
  }
fi

out=target/ardupilot
mkdir -p "${out}"
echo "== BATTERY_STATUS payloads from socpilot"
cargo run --quiet --example battery_status_payloads >"${out}/cases.lua.tmp"
mv "${out}/cases.lua.tmp" "${out}/cases.lua"
echo "== lua5.4 tests/ardupilot/test_socpilot_battery.lua"
lua5.4 tests/ardupilot/test_socpilot_battery.lua \
  config/ardupilot/socpilot_battery.lua "${out}/cases.lua"
