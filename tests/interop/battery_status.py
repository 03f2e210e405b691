#!/usr/bin/env python3
"""Interop check: socpilot's BATTERY_STATUS, HEARTBEATs and SOCP_KB as
pymavlink decodes them.

Usage: battery_status.py PATH/TO/socpilot

Binds a UDP socket on an ephemeral loopback port, starts `socpilot run`
with a temporary config that sends to it (simulated pack), decodes every
datagram with pymavlink's MAVLink 2 common dialect and checks each field of
BATTERY_STATUS against the rules socpilot follows (src/link/telemetry.rs).
Then SIGTERM must stop the daemon with exit code 0 within 5 s.
"""

import os

os.environ["MAVLINK20"] = "1"

import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from pymavlink import mavutil  # noqa: E402,F401  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from checks import check, summary, stop  # noqa: E402

BATTERY = 180
ONBOARD = 191
WAIT_S = 20.0

def main():
    if len(sys.argv) != 2:
        print("usage: battery_status.py PATH/TO/socpilot", file=sys.stderr)
        return 2
    binary = sys.argv[1]

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]

    tmp = tempfile.TemporaryDirectory(prefix="socpilot-interop-")
    cfg = os.path.join(tmp.name, "socpilot.toml")
    with open(cfg, "w") as f:
        f.write(
            "[sensor]\n"
            'source = "sim"\n'
            "[estimator]\n"
            "rest_time_s = 0.5\n"
            "[mavlink]\n"
            f'endpoints = ["udpout:127.0.0.1:{port}"]\n'
            "battery_status_hz = 5.0\n"
        )

    log = open(os.path.join(tmp.name, "daemon.log"), "w+")
    proc = subprocess.Popen(
        [binary, "run", "--config", cfg],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        status, hb_onboard, hb_battery, kb = receive(sock, proc)
    finally:
        code = stop(proc)
        log.seek(0)
        daemon_log = log.read()
        log.close()
        sock.close()
        tmp.cleanup()

    check_heartbeat("HEARTBEAT 191", hb_onboard, mav.MAV_TYPE_ONBOARD_CONTROLLER)
    check_heartbeat("HEARTBEAT 180", hb_battery, mav.MAV_TYPE_BATTERY)
    if kb is None:
        check("NAMED_VALUE_FLOAT SOCP_KB", False, "not received")
    else:
        check("NAMED_VALUE_FLOAT SOCP_KB", 1.0 <= kb.value <= 1.6, f"{kb.value:.4f} in [1.0, 1.6]")
    if status is None:
        check("BATTERY_STATUS", False, f"none from component {BATTERY} with SOC known")
    else:
        check_battery_status(status)
    check("SIGTERM", code == 0, f"exit code {code} (want 0 within 5 s)")

    return summary(log=daemon_log)


def receive(sock, proc):
    """Reads datagrams until all wanted messages arrived or WAIT_S passed."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    status = hb_onboard = hb_battery = kb = None
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            print(f"daemon exited early with {proc.returncode}")
            break
        if status and hb_onboard and hb_battery and kb:
            break
        sock.settimeout(max(0.01, min(0.5, deadline - time.monotonic())))
        try:
            data = sock.recv(4096)
        except socket.timeout:
            continue
        for msg in parser.parse_buffer(data) or []:
            kind = msg.get_type()
            comp = msg.get_srcComponent()
            if kind == "HEARTBEAT" and comp == ONBOARD:
                hb_onboard = msg
            elif kind == "HEARTBEAT" and comp == BATTERY:
                hb_battery = msg
            elif kind == "NAMED_VALUE_FLOAT" and comp == ONBOARD and name_of(msg) == "SOCP_KB":
                kb = msg
            elif kind == "BATTERY_STATUS" and comp == BATTERY and msg.battery_remaining >= 0:
                status = msg
    return status, hb_onboard, hb_battery, kb


def name_of(msg):
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", "replace")
    return name.rstrip("\x00")


def check_heartbeat(name, hb, mav_type):
    if hb is None:
        check(name, False, "not received")
        return
    check(f"{name} type", hb.type == mav_type, f"{hb.type} (want {mav_type})")
    check(
        f"{name} autopilot",
        hb.autopilot == mav.MAV_AUTOPILOT_INVALID,
        f"{hb.autopilot} (want MAV_AUTOPILOT_INVALID = {mav.MAV_AUTOPILOT_INVALID})",
    )
    check(f"{name} system id", hb.get_srcSystem() == 1, f"{hb.get_srcSystem()} (want 1)")


def check_battery_status(b):
    check("BATTERY_STATUS system id", b.get_srcSystem() == 1, f"{b.get_srcSystem()} (want 1)")
    check("id", b.id == 0, f"{b.id} (want 0)")
    check(
        "battery_function",
        b.battery_function == mav.MAV_BATTERY_FUNCTION_ALL,
        f"{b.battery_function} (want MAV_BATTERY_FUNCTION_ALL = {mav.MAV_BATTERY_FUNCTION_ALL})",
    )
    check(
        "type",
        b.type == mav.MAV_BATTERY_TYPE_LIPO,
        f"{b.type} (want MAV_BATTERY_TYPE_LIPO = {mav.MAV_BATTERY_TYPE_LIPO})",
    )
    check("temperature", b.temperature == 32767, f"{b.temperature} (want INT16_MAX: unknown)")
    v = list(b.voltages)
    check("voltages[0]", 15000 <= v[0] <= 17000, f"{v[0]} mV (full 4S pack: 15000..17000)")
    check("voltages[1..9]", v[1:] == [65535] * 9, f"{v[1:]} (want all UINT16_MAX)")
    ext = list(b.voltages_ext)
    check("voltages_ext", ext == [0] * 4, f"{ext} (want all 0)")
    check(
        "current_battery",
        0 <= b.current_battery <= 4000,
        f"{b.current_battery} cA (0..4000 for the sim's 0-25 A load; -1 only when unknown)",
    )
    check("current_consumed", b.current_consumed >= 0, f"{b.current_consumed} mAh (>= 0)")
    check("energy_consumed", b.energy_consumed >= 0, f"{b.energy_consumed} hJ (>= 0)")
    check("battery_remaining", 0 <= b.battery_remaining <= 100, f"{b.battery_remaining} % (0..100)")
    check("time_remaining", b.time_remaining >= 0, f"{b.time_remaining} s (>= 0, 0 = unknown)")
    check(
        "charge_state",
        b.charge_state == mav.MAV_BATTERY_CHARGE_STATE_OK,
        f"{b.charge_state} (want MAV_BATTERY_CHARGE_STATE_OK = {mav.MAV_BATTERY_CHARGE_STATE_OK})",
    )
    check("mode", b.mode == 0, f"{b.mode} (want 0: MAV_BATTERY_MODE_UNKNOWN)")
    check("fault_bitmask", b.fault_bitmask == 0, f"{b.fault_bitmask} (want 0 while OK)")


if __name__ == "__main__":
    sys.exit(main())
