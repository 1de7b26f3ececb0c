"""Real clusters for the tests: Dask scheduler/worker and Ray head/worker processes on loopback.

Every process is started in its own session (process group) and ended by that group's id,
so nothing outlives a test and nothing else on the machine is touched.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

LOOPBACK = ("127.0.0.1", "::ffff:127.0.0.1", "::1")


def tool(name: str) -> str:
    """The console script ``name`` installed beside this Python (else on PATH)."""
    p = Path(sys.executable).parent / name
    return str(p) if p.exists() else (shutil.which(name) or name)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(cmd: list[str], log: Path, **kw) -> subprocess.Popen:
    """Start ``cmd`` in a new session, stdout+stderr to ``log``."""
    f = open(log, "wb")  # noqa: SIM115 -- closed with the process (stop)
    p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, start_new_session=True, **kw)
    p._log = f  # type: ignore[attr-defined]
    return p


def stop(p: subprocess.Popen, grace: float = 10.0) -> None:
    """SIGTERM the process group of ``p``, SIGKILL what is left after ``grace`` seconds."""
    for sig, wait in ((signal.SIGTERM, grace), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            break
        try:
            p.wait(wait)
        except subprocess.TimeoutExpired:
            continue
        if sig == signal.SIGTERM:  # the leader is gone; its group may still hold children
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        break
    log = getattr(p, "_log", None)
    if log is not None:
        log.close()


def listening_outside_loopback(pids: list[int]) -> list[str]:
    """Listening TCP sockets of ``pids`` and their descendants that are not on loopback."""
    import psutil

    procs = []
    for pid in pids:
        try:
            root = psutil.Process(pid)
            procs += [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            pass
    bad = []
    for pr in procs:
        try:
            conns = pr.net_connections(kind="inet")
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        bad += [f"{pr.name()} {c.laddr.ip}:{c.laddr.port}" for c in conns
                if c.status == psutil.CONN_LISTEN and c.laddr.ip not in LOOPBACK]
    return bad


def wait_for(pred, timeout: float, what: str, procs=()) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{what}: a process exited with {p.returncode}")
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.05)
