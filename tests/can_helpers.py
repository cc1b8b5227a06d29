"""Helpers of the CAN tests: processes on 127.0.0.1, bounded in count and time.

``start_server(...)`` runs ``rig serve-can`` in a subprocess (with ``--port 0``: the server picks a
free port and prints it) and returns once it listens; ``read_log(path)`` reads the server's
JSON-lines log of every frame it produced. Every wait here has a deadline, and every process is
stopped by the test that started it (``stop_process``).
"""
from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_SERVING = re.compile(r"serving socketcand on ([\d.]+):(\d+)")


def start_server(*args: str, log: Path, port: int = 0, timeout_s: float = 30.0):
    """``rig serve-can --port PORT --log LOG ARGS...``; returns ``(process, port)``."""
    cmd = [sys.executable, "-m", "rig.cli", "serve-can", "--host", "127.0.0.1", "--port", str(port),
           "--log", str(log), *args]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        if not select.select([proc.stdout], [], [], left)[0]:
            break  # nothing printed in time
        line = proc.stdout.readline()
        if not line:
            break  # the process ended before it listened
        found = _SERVING.search(line)
        if found:
            return proc, int(found.group(2))
    stop_process(proc)
    raise AssertionError(f"rig serve-can did not start: {proc.stderr.read()[-2000:]}")


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> int:
    """SIGTERM, then SIGKILL after ``timeout_s``; the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
    for stream in (proc.stdout, proc.stderr):
        if stream:
            stream.close()
    return proc.returncode


def read_log(path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def frames_in_log(records: list[dict], status: str | None = None) -> list[dict]:
    return [r for r in records if r["kind"] == "frame" and (status is None or r["status"] == status)]
