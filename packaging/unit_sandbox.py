#!/usr/bin/env python3
"""Runs `socpilot run` under strace the way systemd/socpilot.service would
(Type=notify with a watchdog, StateDirectory=, a UDP and a serial endpoint)
and checks what it did against the unit's restrictions:

- every system call is in the unit's SystemCallFilter= (allow list minus
  the ~deny lists, groups expanded by `systemd-analyze syscall-filter`);
- every socket family is in RestrictAddressFamilies=;
- every file opened for writing, created, renamed or removed lies in the
  state directory or is a device (ProtectSystem=strict leaves nothing else
  writable);
- READY=1 and WATCHDOG=1 arrive on the notify socket, BATTERY_STATUS on the
  UDP endpoint, the state file is written, and SIGTERM exits 0.

Only loopback and a pseudo-terminal; the daemon's simulated sensor.
Usage: unit_sandbox.py SOCPILOT UNIT_FILE
"""

import os
import re
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

BIN, UNIT = sys.argv[1], sys.argv[2]
DEADLINE_S = 30.0
failures = []


def fail(msg):
    failures.append(msg)
    print("FAIL: " + msg)


def ok(msg):
    print("ok:   " + msg)


def unit_values(key):
    """Every value of KEY= in the unit (in order; an empty one resets)."""
    out = []
    with open(UNIT) as f:
        for line in f:
            line = line.strip()
            if line.startswith(key + "="):
                out.append(line[len(key) + 1 :])
    return out


def syscall_groups():
    """`systemd-analyze syscall-filter` as {"@group": [members]}."""
    text = subprocess.run(
        ["systemd-analyze", "syscall-filter", "--no-pager"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    groups, current = {}, None
    for line in text.splitlines():
        if line.startswith("@"):
            current = line.split()[0]
            groups[current] = []
        elif current and line.startswith("    ") and not line.strip().startswith("#"):
            groups[current].append(line.strip())
    return groups


def expand(names, groups, seen=None):
    seen = set() if seen is None else seen
    out = set()
    for n in names:
        if n.startswith("@"):
            if n in seen:
                continue
            seen.add(n)
            out |= expand(groups.get(n, []), groups, seen)
        elif n:
            out.add(n)
    return out


def allowed_syscalls():
    groups = syscall_groups()
    allow, deny = None, set()
    for v in unit_values("SystemCallFilter"):
        if not v:
            allow, deny = None, set()
        elif v.startswith("~"):
            deny |= expand(v[1:].split(), groups)
        else:
            names = expand(v.split(), groups)
            allow = names if allow is None else allow | names
    if allow is None:
        sys.exit("the unit has no SystemCallFilter= allow list")
    return allow - deny, deny


tmp = tempfile.mkdtemp(prefix="socpilot-unit-")
state_dir = os.path.join(tmp, "state")
os.mkdir(state_dir, 0o700)

udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
udp.bind(("127.0.0.1", 0))
notify_path = os.path.join(tmp, "notify")
notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
notify.bind(notify_path)
master, slave = os.openpty()
slave_path = os.ttyname(slave)

config = os.path.join(tmp, "socpilot.toml")
with open(config, "w") as f:
    f.write(
        f"""[sensor]
source = "sim"
[mavlink]
endpoints = ["udpout:127.0.0.1:{udp.getsockname()[1]}", "serial:{slave_path}:921600"]
[persistence]
save_interval_s = 0.5
"""
    )

trace = os.path.join(tmp, "trace")
env = dict(os.environ)
env.update(
    NOTIFY_SOCKET=notify_path,
    WATCHDOG_USEC="2000000",
    STATE_DIRECTORY=state_dir,
    RUST_LOG="warn",
)
env.pop("WATCHDOG_PID", None)
proc = subprocess.Popen(
    ["strace", "-f", "-qq", "-s", "256", "-o", trace, BIN, "run", "--config", config],
    env=env,
    stdout=subprocess.DEVNULL,
    stderr=subprocess.PIPE,
    text=True,
)

# The serial peer: drain what the daemon writes, as an autopilot would.
serial_bytes = [0]


def drain():
    while True:
        try:
            r, _, _ = select.select([master], [], [], 0.2)
            if r:
                serial_bytes[0] += len(os.read(master, 4096))
        except OSError:
            return
        if proc.poll() is not None:
            return


threading.Thread(target=drain, daemon=True).start()

seen = {"READY=1": False, "WATCHDOG=1": False, "battery": False, "state": False}
start = time.monotonic()
while not all(seen.values()) and time.monotonic() - start < DEADLINE_S and proc.poll() is None:
    r, _, _ = select.select([udp, notify], [], [], 0.2)
    for s in r:
        data = s.recv(65536)
        if s is notify:
            for line in data.decode(errors="replace").split("\n"):
                if line in seen:
                    seen[line] = True
        # MAVLink 2: STX 0xFD, msgid in bytes 7..9; BATTERY_STATUS is 147.
        elif len(data) >= 10 and data[0] == 0xFD and int.from_bytes(data[7:10], "little") == 147:
            seen["battery"] = True
    seen["state"] = os.path.exists(os.path.join(state_dir, "state.json"))
elapsed = time.monotonic() - start
for what, got in seen.items():
    (ok if got else fail)(f"{what} within {elapsed:.1f} s")

# SIGTERM to the daemon (strace's child), as systemctl stop does.
daemon_pid = None
try:
    with open(f"/proc/{proc.pid}/task/{proc.pid}/children") as f:
        daemon_pid = int(f.read().split()[0])
except (OSError, IndexError, ValueError):
    pass
if daemon_pid:
    os.kill(daemon_pid, signal.SIGTERM)
try:
    _, err = proc.communicate(timeout=15)
except subprocess.TimeoutExpired:
    proc.kill()
    _, err = proc.communicate()
if proc.returncode == 0:
    ok("SIGTERM: exit 0")
else:
    fail(f"exit status {proc.returncode} after SIGTERM; stderr:\n{err}")
ok(f"serial peer read {serial_bytes[0]} bytes")

# --- the trace -------------------------------------------------------------
call_re = re.compile(r"^\d+\s+(?:<\.\.\. )?([a-z_0-9]+)(?:\(| resumed>)")
used = set()
families = set()
writes = []
with open(trace) as f:
    lines = f.readlines()
for line in lines:
    m = call_re.match(line)
    if not m:
        continue
    name = m.group(1)
    used.add(name)
    if name in ("socket", "socketpair"):
        fm = re.search(r"\((AF_[A-Z0-9]+)", line)
        if fm:
            families.add(fm.group(1))
    if name in ("open", "openat", "creat"):
        pm = re.search(r'"([^"]*)", ([A-Z_|]+)', line)
        if pm and re.search(r"O_WRONLY|O_RDWR|O_CREAT|O_TRUNC", pm.group(2)):
            writes.append(pm.group(1))
    elif name in ("rename", "renameat", "renameat2", "unlink", "unlinkat", "mkdir", "mkdirat"):
        writes.extend(re.findall(r'"([^"]*)"', line))

allow, deny = allowed_syscalls()
# execve of the binary itself happens before systemd applies the filter.
blocked = sorted(s for s in used - {"execve"} if s not in allow)
if blocked:
    fail(f"system calls outside SystemCallFilter= (SIGSYS under systemd): {', '.join(blocked)}")
else:
    ok(f"all {len(used)} system calls used are allowed by SystemCallFilter=")
print("      used: " + " ".join(sorted(used)))

allowed_families = set(" ".join(unit_values("RestrictAddressFamilies")).split())
bad_families = sorted(families - allowed_families)
if bad_families:
    fail(f"socket families outside RestrictAddressFamilies=: {', '.join(bad_families)}")
else:
    ok(f"socket families {' '.join(sorted(families))} within RestrictAddressFamilies=")

bad_writes = sorted(
    {
        p
        for p in writes
        if not (
            os.path.abspath(p).startswith(state_dir + "/")
            or os.path.abspath(p) == state_dir
            or p.startswith("/dev/")
        )
    }
)
if bad_writes:
    fail(f"writes outside the state directory (read-only under ProtectSystem=strict): {bad_writes}")
else:
    ok(f"{len(writes)} writes, all in the state directory or to devices")

subprocess.run(["rm", "-rf", tmp], check=False)
if failures:
    print(f"unit sandbox: {len(failures)} check(s) failed")
    sys.exit(1)
print("unit sandbox: all checks passed")
