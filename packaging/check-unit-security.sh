#!/usr/bin/env bash
# The shipped unit's hardening, checked two ways:
#
# 1. `systemd-analyze security --offline=yes` on systemd/socpilot.service:
#    the overall exposure level must be <= 2.0 (issue 7; override with
#    SOCPILOT_MAX_EXPOSURE).
# 2. The hardening must not break the daemon: packaging/unit_sandbox.py runs
#    `socpilot run` (simulated sensor, a UDP and a serial endpoint, the
#    systemd notify socket and watchdog, the state directory) under strace
#    and checks every system call against the unit's SystemCallFilter=,
#    every socket against RestrictAddressFamilies=, and every file it writes
#    against ProtectSystem=strict + StateDirectory= (a seccomp violation
#    kills the service with SIGSYS; a write elsewhere fails with EROFS).
#
# Installs systemd (for systemd-analyze) and strace from Debian when they
# are missing. Takes a few seconds; .ci/run runs it.
set -euo pipefail
cd "$(dirname "$0")/.."

unit=systemd/socpilot.service
max=${SOCPILOT_MAX_EXPOSURE:-2.0}

need=()
command -v systemd-analyze >/dev/null 2>&1 || need+=(systemd)
command -v strace >/dev/null 2>&1 || need+=(strace)
if [ ${#need[@]} -gt 0 ]; then
  echo "== apt-get install ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y --no-install-recommends "${need[@]}" >/dev/null 2>&1 || {
    apt-get update -qq
    apt-get install -y --no-install-recommends "${need[@]}" >/dev/null
  }
fi

echo "== systemd-analyze security --offline=yes ${unit}"
report=$(systemd-analyze security --offline=yes --no-pager "${unit}" 2>&1 | sed 's/\x1b\[[0-9;]*m//g')
# The findings that still cost exposure (the ✗ lines), for the record.
grep '✗' <<<"${report}" | sed -E 's/ {2,}/  /g' || true
score=$(sed -n 's/.*Overall exposure level for socpilot.service: \([0-9.]*\).*/\1/p' <<<"${report}")
if [ -z "${score}" ]; then
  echo "FAIL: no exposure level in systemd-analyze's output:" >&2
  echo "${report}" >&2
  exit 1
fi
if awk -v s="${score}" -v m="${max}" 'BEGIN { exit !(s <= m) }'; then
  echo "ok:   exposure level ${score} <= ${max}"
else
  echo "FAIL: exposure level ${score} > ${max}" >&2
  exit 1
fi

echo "== the daemon inside the unit's limits (strace)"
cargo build --quiet --bin socpilot
python3 packaging/unit_sandbox.py target/debug/socpilot "${unit}"
