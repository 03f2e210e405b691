"""What every interop script shares: PASS/FAIL lines, the summary .ci/run
reads, and stopping the daemon under test the way systemd does.

The scripts run as `python tests/interop/NAME.py`, so this directory is on
sys.path and `from checks import ...` finds this module.
"""

import signal
import subprocess

_results = []


def check(name, ok, detail):
    """Records one check and prints it as a PASS or FAIL line."""
    _results.append(bool(ok))
    print(f"{'PASS' if ok else 'FAIL'} {name}: {detail}")


def summary(suffix="", log=None):
    """Prints 'N passed, M failed' (then `log` if anything failed) and
    returns the script's exit code."""
    failed = _results.count(False)
    print(f"{len(_results) - failed} passed, {failed} failed{suffix}")
    if failed and log is not None:
        print("--- daemon log ---")
        print(log)
    return 1 if failed else 0


def stop(proc):
    """SIGTERM, then SIGKILL after 5 s; the exit code, or None if killed."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None
