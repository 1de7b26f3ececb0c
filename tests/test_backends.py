"""Builds on real clusters (Dask scheduler + workers, Ray head + node), byte-compared with a local build."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import cloudpickle
import pyarrow.parquet as pq
import pytest
from clusters import free_port, listening_outside_loopback, start, stop, tool, wait_for
from conftest import DATA
from test_build import N_FIXTURES, assert_same_tree

from gp_data.config import DEFAULT
from gp_data.dataset.backends import run_tasks
from gp_data.dataset.build import STAGING, build_dataset
from gp_data.dataset.staging import process_chunk
from gp_data.errors import GPDataError

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
RAW = DATA
cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import this test module


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "ds"
    s = build_dataset(RAW, out, jobs=1, progress=False)
    assert s.garments == N_FIXTURES
    return out


def _env(**kw) -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), **kw)


# ----------------------------------------------------------------------------- run_tasks contract
def square_or_die(x: int) -> int:
    """A real task: dies (the whole worker process) on 3, returns x*x otherwise."""
    if x == 3:
        os._exit(17)
    return x * x


@pytest.mark.parametrize("backend", ["loky", "dask"])
def test_lost_task_reported_once_others_done_once(backend):
    done, lost = {}, {}

    def on_done(i, r):
        assert i not in done
        done[i] = r

    import dask
    import distributed  # noqa: F401 -- its config defaults must exist before dask.config.set

    # allowed-failures 0: Dask gives up on a task at its first worker death (keeps the test short)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        run_tasks(square_or_die, [(x,) for x in range(6)], on_done, lambda i, why: lost.setdefault(i, why),
                  jobs=2, backend=backend)
    assert done == {i: i * i for i in range(6) if i != 3}
    assert list(lost) == [3] and "died" in lost[3]


def test_lost_task_without_handler_raises():
    with pytest.raises(GPDataError, match="task 0 was lost"):
        run_tasks(square_or_die, [(3,)], lambda i, r: None, jobs=2, backend="loky")


# ----------------------------------------------------------------------------- Dask, the CLI users run
@contextlib.contextmanager
def dask_cluster(tmp_path: Path, workers: int = 2, threads: int = 1):
    """`dask scheduler` + ``workers`` `dask worker` processes on loopback; yields (address, procs)."""
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = _env()
    procs = []
    try:
        procs.append(start([tool("dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                            "--dashboard-address", "127.0.0.1:0"],
                           tmp_path / "scheduler.log", env=env, cwd=tmp_path))
        for k in range(workers):
            procs.append(start([tool("dask"), "worker", addr, "--host", "127.0.0.1", "--nworkers", "1",
                                "--nthreads", str(threads), "--dashboard-address", "127.0.0.1:0", "--name", f"w{k}"],
                               tmp_path / f"worker{k}.log", env=env, cwd=tmp_path))
        from distributed import Client

        with Client(addr, timeout="60s") as c:
            c.wait_for_workers(workers, timeout=120)
        bad = listening_outside_loopback([p.pid for p in procs])
        assert not bad, f"listening outside loopback: {bad}"
        yield addr, procs
    finally:
        for p in reversed(procs):
            stop(p)


def test_dask_cli_cluster_kill_worker_mid_build(local, tmp_path):
    """`dask scheduler` + 2 `dask worker` on loopback; one worker is killed (nanny and all) mid-build."""
    with dask_cluster(tmp_path) as (addr, procs):
        out = tmp_path / "ds"
        build = subprocess.Popen([sys.executable, "-m", "gp_data.cli.main", "build", str(RAW), str(out),
                                  "--backend", "dask", "--scheduler", addr, "--quiet"],
                                 env=_env(GPDATA_CHUNK_GARMENTS="1"), cwd=REPO,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        first = out / STAGING / "chunk-00000.json"
        wait_for(lambda: first.exists() or build.poll() is not None, 120, "first staged chunk")
        os.killpg(procs[1].pid, signal.SIGKILL)  # worker 0: its nanny and its worker process
        killed_before_end = not (out / "dataset.json").exists()
        stdout, stderr = build.communicate(timeout=300)
        assert build.returncode == 0, stderr
        assert killed_before_end, "the build finished before the worker could be killed"
        assert f"{N_FIXTURES} garments" in stdout
        assert_same_tree(local, out)


def test_dask_worker_threads_apply_the_time_budget(tmp_path):
    """Dask runs tasks in worker threads (no SIGALRM there): a garment past garment_seconds still
    fails as resource_limit, every garment has its row, and the worker goes on (2 threads, so
    two garments' budgets run side by side in one process). A garment that vanished before the
    remote worker reads it is a missing_file row."""
    # 2 ms: far below what any garment of tests/data takes on any machine (see test_hostile)
    config = DEFAULT.replace(garment_seconds=0.002)
    with dask_cluster(tmp_path, workers=1, threads=2) as (addr, _):
        s = build_dataset(RAW, tmp_path / "ds", config=config, backend="dask", scheduler=addr, progress=False,
                          chunk_size=2)
        rows = pq.read_table(tmp_path / "ds" / "garments.parquet").to_pylist()
        assert s.garments == N_FIXTURES == len(rows) == len({r["garment"] for r in rows})
        assert {r["category"] for r in rows} == {"resource_limit"}
        assert all("garment_seconds=0.002" in r["message"] for r in rows)
        # the same worker then builds normally: no budget left behind in its threads or its rlimit
        s = build_dataset(RAW, tmp_path / "ok", backend="dask", scheduler=addr, progress=False, chunk_size=2)
        rows = pq.read_table(tmp_path / "ok" / "garments.parquet").to_pylist()
        assert s.garments == N_FIXTURES and not any(r["category"] == "resource_limit" for r in rows)
        # a garment folder that vanished before the remote worker reads it: a failed row with its
        # category, its neighbour in the chunk built as usual
        from distributed import Client

        good = next(r["source"] for r in rows if r["status"] == "ok")
        with Client(addr, timeout="60s") as c:
            out = c.submit(process_chunk, 0, [("gone", "specs/gone"), ("good", good)], str(RAW), DEFAULT, None,
                           "plan", pure=False).result(timeout=120)
        got = {r.row["garment"]: r.row for r in out["results"]}
        assert got["gone"]["status"] == "failed" and got["gone"]["category"] == "missing_file"
        assert "specs/gone" in got["gone"]["message"] and got["good"]["status"] == "ok"


# ----------------------------------------------------------------------------- Ray, in a network namespace
def _can_unshare() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], check=False, capture_output=True).returncode == 0


def test_ray_local_and_head_cluster(local, tmp_path):
    """`ray.init()` local and a `ray start --head` + `ray start --address` cluster, in their own netns."""
    pytest.importorskip("ray")
    if not _can_unshare():
        pytest.skip("needs `unshare -n` (root) to keep Ray on loopback")
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    proc = subprocess.run(["unshare", "-n", sys.executable, str(TESTS / "ray_scenario.py"), str(RAW),
                           str(tmp_path / "out"), str(scratch)], env=_env(GPDATA_CHUNK_GARMENTS="1"), cwd=REPO,
                          check=False, capture_output=True, text=True, timeout=540)
    res = json.loads((scratch / "result.json").read_text())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert res["local"]["rc"] == 0, res["local"]["err"]
    assert res["cluster"]["rc"] == 0, res["cluster"]["err"]
    assert res["nodes"] == 2
    assert res["listening_checked"] and res["outside_loopback"] == []
    assert_same_tree(local, tmp_path / "out" / "local")
    assert_same_tree(local, tmp_path / "out" / "cluster")
