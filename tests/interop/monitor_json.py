#!/usr/bin/env python3
"""Interop check: BATTERY_STATUS and SOCP_KB sent by pymavlink, as
`socpilot monitor --json` decodes them.

Usage: monitor_json.py PATH/TO/socpilot

Starts `socpilot monitor udpin:127.0.0.1:0 --json --count N`, reads the
port it bound from its start-up line on stderr, sends MAVLink 2 frames
built by pymavlink's common dialect (every BATTERY_STATUS field set; every
field "unknown"; a pack voltage split over two slots; 12 cells through
voltages_ext; kb from the vehicle's onboard computer) and checks every
field of every JSON object the monitor prints against what was sent, by
the MAVLink spec's rules (src/monitor/table.rs). The monitor must stop by
itself after N updates with exit code 0.
"""

import json
import os

os.environ["MAVLINK20"] = "1"

import queue  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402

from pymavlink import mavutil  # noqa: E402,F401  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from checks import check, summary  # noqa: E402

SYSTEM = 42
BATTERY = 180
ONBOARD = 191
WAIT_S = 20.0
NO_CELL = 65535

def close(a, b):
    return a is not None and b is not None and abs(a - b) < 1e-9


def frame(component, build):
    """Packs one message from SYSTEM/component as MAVLink 2."""
    link = mav.MAVLink(None, srcSystem=SYSTEM, srcComponent=component)
    return build(link).pack(link)


def status(link, **over):
    """A BATTERY_STATUS with every field given; `over` replaces some."""
    fields = dict(
        id=0,
        battery_function=mav.MAV_BATTERY_FUNCTION_ALL,
        type=mav.MAV_BATTERY_TYPE_LIPO,
        temperature=32767,
        voltages=[NO_CELL] * 10,
        current_battery=-1,
        current_consumed=-1,
        energy_consumed=-1,
        battery_remaining=-1,
        time_remaining=0,
        charge_state=mav.MAV_BATTERY_CHARGE_STATE_UNDEFINED,
        voltages_ext=[0, 0, 0, 0],
        mode=mav.MAV_BATTERY_MODE_UNKNOWN,
        fault_bitmask=0,
    )
    fields.update(over)
    return link.battery_status_encode(**fields)


# What is sent, in order, and what the monitor must print for it.
FULL = dict(
    id=1,
    battery_function=mav.MAV_BATTERY_FUNCTION_PROPULSION,
    type=mav.MAV_BATTERY_TYPE_LIFE,
    temperature=-1250,
    voltages=[3300, 3310, 3320, 3330, 3340, 3350] + [NO_CELL] * 4,
    current_battery=4321,
    current_consumed=2345,
    energy_consumed=7200,
    battery_remaining=37,
    time_remaining=3600,
    charge_state=mav.MAV_BATTERY_CHARGE_STATE_CRITICAL,
    mode=mav.MAV_BATTERY_MODE_HOT_SWAP,
    fault_bitmask=mav.MAV_BATTERY_FAULT_CELL_FAIL | mav.MAV_BATTERY_FAULT_OVER_TEMPERATURE,
)
CELLS_12 = dict(
    id=2,
    voltages=[3700] * 10,
    voltages_ext=[3800, 1, 0, 0],
    current_battery=-250,
    battery_remaining=100,
    charge_state=mav.MAV_BATTERY_CHARGE_STATE_CHARGING,
)
SPLIT = dict(id=3, voltages=[65534, 34466] + [NO_CELL] * 8, battery_remaining=0)
UNKNOWN = dict(id=1)

SENT = [
    (BATTERY, lambda link: status(link, **FULL)),
    (ONBOARD, lambda link: link.named_value_float_encode(1234, b"SOCP_KB", 1.375)),
    (BATTERY, lambda link: status(link, **CELLS_12)),
    (BATTERY, lambda link: status(link, **SPLIT)),
    (BATTERY, lambda link: status(link, **UNKNOWN)),
]

FULL_CELLS = [3.3, 3.31, 3.32, 3.33, 3.34, 3.35]
EXPECTED = [
    dict(
        event="status", system=SYSTEM, component=BATTERY, battery=1,
        soc_pct=37, voltage_v=19.95, cell_voltages_v=FULL_CELLS, current_a=43.21,
        consumed_mah=2345, energy_wh=200.0, temperature_c=-12.5, time_remaining_s=3600,
        charge_state="critical", faults=["cell_fail", "over_temperature"],
        fault_bitmask=mav.MAV_BATTERY_FAULT_CELL_FAIL | mav.MAV_BATTERY_FAULT_OVER_TEMPERATURE,
        function="propulsion", type="life", mode="hot_swap", kb=None, kb_age_s=None,
        stale=False, messages=1,
    ),
    dict(event="kb", system=SYSTEM, component=BATTERY, battery=1, soc_pct=37, kb=1.375,
         stale=False, messages=1),
    dict(
        event="status", system=SYSTEM, component=BATTERY, battery=2,
        soc_pct=100, voltage_v=40.8, cell_voltages_v=[3.7] * 10 + [3.8, 0.0], current_a=-2.5,
        consumed_mah=None, energy_wh=None, temperature_c=None, time_remaining_s=None,
        charge_state="charging", faults=[], fault_bitmask=0, function="all", type="lipo",
        mode="unknown", kb=1.375, stale=False, messages=1,
    ),
    dict(event="status", system=SYSTEM, component=BATTERY, battery=3, soc_pct=0,
         voltage_v=100.0, cell_voltages_v=None, kb=1.375, messages=1),
    dict(
        event="status", system=SYSTEM, component=BATTERY, battery=1,
        soc_pct=None, voltage_v=None, cell_voltages_v=None, current_a=None,
        consumed_mah=None, energy_wh=None, temperature_c=None, time_remaining_s=None,
        charge_state="undefined", faults=[], fault_bitmask=0, function="all", type="lipo",
        mode="unknown", kb=1.375, stale=False, messages=2,
    ),
]

KEYS = {
    "time_s", "event", "system", "component", "battery", "soc_pct", "voltage_v",
    "cell_voltages_v", "current_a", "consumed_mah", "energy_wh", "temperature_c",
    "time_remaining_s", "charge_state", "faults", "fault_bitmask", "function", "type",
    "mode", "kb", "kb_age_s", "age_s", "stale", "messages",
}


def same(got, want):
    if isinstance(want, bool) or isinstance(got, bool):
        return got is want
    if isinstance(want, float) or isinstance(got, float):
        return close(got, want)
    if isinstance(want, list) and isinstance(got, list):
        return len(got) == len(want) and all(same(g, w) for g, w in zip(got, want))
    return got == want


def reader(stream, out):
    for line in stream:
        out.put(line)
    out.put(None)


def main():
    if len(sys.argv) != 2:
        print("usage: monitor_json.py PATH/TO/socpilot", file=sys.stderr)
        return 2
    proc = subprocess.Popen(
        [sys.argv[1], "monitor", "udpin:127.0.0.1:0", "--json", "--count", str(len(EXPECTED))],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err_lines = queue.Queue()
    threading.Thread(target=reader, args=(proc.stderr, err_lines), daemon=True).start()
    port = None
    stderr_seen = []
    try:
        while port is None:
            line = err_lines.get(timeout=WAIT_S)
            if line is None:
                break
            stderr_seen.append(line)
            if "listening on udpin:" in line:
                port = int(line.split("udpin:")[1].split(";")[0].rsplit(":", 1)[1])
    except queue.Empty:
        pass
    if port is None:
        proc.kill()
        check("monitor start", False, "no 'listening on' line: " + "".join(stderr_seen))
        return 1
    check("monitor start", True, f"listening on 127.0.0.1:{port}")

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for component, build in SENT:
        sock.sendto(frame(component, build), ("127.0.0.1", port))
    sock.close()
    try:
        out, _ = proc.communicate(timeout=WAIT_S)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        code = None
    check("exit", code == 0, f"exit code {code} after --count {len(EXPECTED)} (want 0)")

    objects = [json.loads(line) for line in out.splitlines() if line.strip()]
    check("objects", len(objects) == len(EXPECTED), f"{len(objects)} JSON objects (want {len(EXPECTED)})")
    for i, (got, want) in enumerate(zip(objects, EXPECTED)):
        check(f"#{i} keys", set(got) == KEYS, f"{sorted(set(got) ^ KEYS) or 'all 24 present'}")
        for key, value in want.items():
            check(f"#{i} {key}", same(got.get(key), value), f"{got.get(key)!r} (want {value!r})")
        if want["event"] == "status":
            check(f"#{i} age_s", got.get("age_s") == 0.0, f"{got.get('age_s')} (want 0 on arrival)")
        else:
            # A kb update: the kb is new, the battery's status is as old as it is.
            age, kb_age = got.get("age_s"), got.get("kb_age_s")
            check(f"#{i} age_s", age is not None and 0.0 <= age < 5.0, f"{age} (0 <= age < 5)")
            check(f"#{i} kb_age_s", kb_age == 0.0, f"{kb_age} (want 0 on arrival)")
    times = [o.get("time_s", -1) for o in objects]
    check("time_s", times == sorted(times) and all(t >= 0 for t in times), f"{times} (non-decreasing)")

    return summary()


if __name__ == "__main__":
    sys.exit(main())
