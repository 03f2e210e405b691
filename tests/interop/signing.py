#!/usr/bin/env python3
"""Interop check: MAVLink 2 signing between socpilot and pymavlink.

Usage: signing.py PATH/TO/socpilot

Starts `socpilot run` (simulated pack) with a signing key file, link id 3
and signing enforced, sending to a pymavlink UDP connection on an
ephemeral loopback port that has set up signing with the same key
(setup_signing). Checks that:
- socpilot's BATTERY_STATUS and HEARTBEATs pass pymavlink's signature
  check, on link id 3;
- a pymavlink-signed COMMAND_LONG (MAV_CMD_REQUEST_MESSAGE for
  BATTERY_INFO) from the allowed ground station (255) is answered with a
  signed COMMAND_ACK ACCEPTED (pymavlink 2.4.41's common dialect has no
  BATTERY_INFO to decode, so the ACK is the answer checked);
- the same command unsigned, or signed with another key, or the signed
  frame sent again (a replay), gets no answer;
- the daemon's log totals exactly those refusals (unsigned=1,
  bad_signature=1, replayed=1) when it stops on SIGTERM with exit code 0;
- a key file readable by others is refused (exit 69, the chmod fix named).
"""

import os

os.environ["MAVLINK20"] = "1"

import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

from pymavlink import mavutil  # noqa: E402  (MAVLINK20 must be set first)
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from checks import check, summary, stop  # noqa: E402

KEY = bytes(range(0x40, 0x60))
OTHER_KEY = bytes(range(0x41, 0x61))
LINK_ID = 3
GCS = 255
BATTERY = 180
BATTERY_INFO = 372
QUIET_S = 0.8

def write_config(tmp, port, key_mode):
    key = os.path.join(tmp, "signing.key")
    with open(key, "w") as f:
        f.write(KEY.hex() + "\n")
    os.chmod(key, key_mode)
    cfg = os.path.join(tmp, "socpilot.toml")
    with open(cfg, "w") as f:
        f.write(
            "[sensor]\n"
            'source = "sim"\n'
            "[estimator]\n"
            "rest_time_s = 0.5\n"
            "[persistence]\n"
            f'state_file = "{os.path.join(tmp, "state.json")}"\n'
            "[mavlink]\n"
            f'endpoints = ["udpout:127.0.0.1:{port}"]\n'
            "battery_status_hz = 5.0\n"
            f"command_systems = [{GCS}]\n"
            "[mavlink.signing]\n"
            f'key_file = "{key}"\n'
            f"link_id = {LINK_ID}\n"
            "enforce = true\n"
        )
    return cfg


def request_battery_info(encoder):
    """A packed COMMAND_LONG asking socpilot's battery for BATTERY_INFO."""
    msg = mav.MAVLink_command_long_message(
        1, BATTERY, mav.MAV_CMD_REQUEST_MESSAGE, 0, BATTERY_INFO, 0, 0, 0, 0, 0, 0
    )
    return msg.pack(encoder)


def encoder(key):
    """A pymavlink encoder as system 255, signing with `key` (or not)."""
    m = mav.MAVLink(None, srcSystem=GCS, srcComponent=190)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.link_id = 9
        m.signing.timestamp = int((time.time() - 1420070400) * 100000)
    return m


def answer(conn, within):
    """The COMMAND_ACK for MAV_CMD_REQUEST_MESSAGE to us, if one comes
    within `within` seconds."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        if m is not None and m.command == mav.MAV_CMD_REQUEST_MESSAGE and m.target_system == GCS:
            return m
    return None


def main():
    if len(sys.argv) != 2:
        print("usage: signing.py PATH/TO/socpilot", file=sys.stderr)
        return 2
    binary = sys.argv[1]
    started = time.monotonic()
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=GCS, source_component=190)
    conn.setup_signing(KEY, sign_outgoing=True, link_id=7)
    port = conn.port.getsockname()[1]
    tmp = tempfile.TemporaryDirectory(prefix="socpilot-signing-")
    cfg = write_config(tmp.name, port, 0o600)
    log = open(os.path.join(tmp.name, "daemon.log"), "w+")
    proc = subprocess.Popen([binary, "run", "--config", cfg], stdout=log, stderr=subprocess.STDOUT)
    try:
        exercise(conn)
    finally:
        code = stop(proc)
        log.seek(0)
        daemon_log = log.read()
        log.close()
    check("SIGTERM", code == 0, f"exit code {code} (want 0 within 5 s)")
    totals = [
        line for line in daemon_log.splitlines() if "MAVLink frames refused" in line
    ]
    last = totals[-1] if totals else ""
    counts = {k: int(v) for k, v in re.findall(r"(unsigned|bad_signature|replayed)=(\d+)", last)}
    check(
        "refusals in the daemon's log",
        counts == {"unsigned": 1, "bad_signature": 1, "replayed": 1},
        f"{counts} (want one each; line: {last.strip()!r})",
    )

    # A key others can read is refused before anything is sent.
    cfg = write_config(tmp.name, port, 0o644)
    out = subprocess.run([binary, "run", "--config", cfg], capture_output=True, text=True, timeout=10)
    check(
        "key readable by others",
        out.returncode == 69 and "chmod 600" in out.stderr,
        f"exit {out.returncode}, {out.stderr.strip()!r}",
    )
    tmp.cleanup()
    conn.close()

    return summary(f" in {time.monotonic() - started:.1f} s", log=daemon_log)


def exercise(conn):
    # socpilot's frames, through pymavlink's signature check.
    status = conn.recv_match(type="BATTERY_STATUS", blocking=True, timeout=10)
    check("BATTERY_STATUS verified", status is not None, "received through a signing connection")
    if status is None:
        return
    check(
        "BATTERY_STATUS signed",
        getattr(status, "_signed", False) and status._link_id == LINK_ID,
        f"signed={getattr(status, '_signed', None)} link_id={getattr(status, '_link_id', None)} (want True, {LINK_ID})",
    )
    check(
        "BATTERY_STATUS from the battery",
        (status.get_srcSystem(), status.get_srcComponent()) == (1, BATTERY),
        f"{status.get_srcSystem()}/{status.get_srcComponent()}",
    )
    stats = conn.mav.signing
    check(
        "no signature failures",
        stats.badsig_count == 0 and stats.goodsig_count > 0,
        f"good {stats.goodsig_count}, bad {stats.badsig_count}",
    )

    # A signed request is answered.
    signed = encoder(KEY)
    frame = request_battery_info(signed)
    conn.write(frame)
    ack = answer(conn, 3.0)
    check(
        "signed COMMAND_LONG answered",
        ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED and ack._signed,
        f"ack {ack and ack.result}, signed {ack and ack._signed} (want {mav.MAV_RESULT_ACCEPTED}, True)",
    )
    # The same request unsigned, wrongly signed, and replayed: silence.
    for name, data in [
        ("unsigned", request_battery_info(encoder(None))),
        ("wrong key", request_battery_info(encoder(OTHER_KEY))),
        ("replayed", frame),
    ]:
        conn.write(data)
        ack = answer(conn, QUIET_S)
        check(f"{name} COMMAND_LONG ignored", ack is None, f"ack {ack}")


if __name__ == "__main__":
    sys.exit(main())
