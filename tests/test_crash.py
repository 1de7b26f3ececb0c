"""What survives a full disk, a killed driver, a killed training run and a bad checkpoint (issue 16,
items 8 and 10; docs/guarantees.md names these tests).

Full disks are real: a file-size limit (RLIMIT_FSIZE, EFBIG) on the build process, and, where
the tests may mount one (root with CAP_SYS_ADMIN), a 256 KB tmpfs (ENOSPC) that is grown
afterwards. Each interrupted build is resumed and compared byte for byte with a clean build.
"""
from __future__ import annotations

import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import broken_inputs as bi

from gp_data.config import DEFAULT
from gp_data.dataset.build import build_dataset
from gp_data.errors import GPDataError
from gp_data.train.config import TrainConfig

REPO = Path(__file__).resolve().parents[1]
GOOD = [("sim", bi.SHIRT), ("specs", "rand_023FMIGQK0"), ("specs", "rand_033UAN6C0K"), ("specs", "rand_03EQU44RFB")]
ENV = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
GPDATA = [sys.executable, "-m", "gp_data.cli.main"]


def _raw(root: Path) -> Path:
    for kind, name in GOOD:
        shutil.copytree(bi.DATA / kind / name, root / name)
    return root


def _tree(p: Path) -> dict:
    return {str(f.relative_to(p)): f.read_bytes() for f in sorted(p.rglob("*")) if f.is_file()}


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    return _raw(tmp_path_factory.mktemp("crash_raw"))


@pytest.fixture(scope="module")
def ref(raw, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("crash_ref") / "ds"
    build_dataset(raw, out, progress=False, chunk_size=1)
    return out


def _one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert "Traceback" not in stderr, stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), stderr
    return lines[0]


# ----------------------------------------------------------------------------- full disks
def test_file_size_limit_then_resume(raw, ref, tmp_path):
    """EFBIG (ulimit -f 64 KB) mid-build: one line naming the cause, no dataset.json, resume identical."""
    out = tmp_path / "ds"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 << 10, resource.RLIM_INFINITY))

    r = subprocess.run([*GPDATA, "build", str(raw), str(out), "--quiet"], env=dict(ENV, GPDATA_CHUNK_GARMENTS="1"),
                       capture_output=True, text=True, check=False, preexec_fn=limit, timeout=300)
    assert r.returncode == 1
    line = _one_error_line(r.stderr)
    assert "file too large" in line and "errno 27" in line and str(out) in line and "--resume" in line, line
    assert not (out / "dataset.json").exists()
    build_dataset(raw, out, resume=True, progress=False)
    assert _tree(out) == _tree(ref)


def _mount_tmpfs(path: Path, size: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, check=False)
    return r.returncode == 0


def test_full_tmpfs_then_resume(raw, ref, tmp_path):
    """ENOSPC on a real 256 KB file system: one line, nothing finished lost; grown, the resume is identical."""
    mnt = tmp_path / "mnt"
    if os.geteuid() != 0 or not _mount_tmpfs(mnt, "256k"):
        pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
    try:
        out = mnt / "ds"
        env = dict(ENV, GPDATA_CHUNK_GARMENTS="1")
        r = subprocess.run([*GPDATA, "build", str(raw), str(out), "--quiet"], env=env, capture_output=True,
                           text=True, timeout=300, check=False)
        assert r.returncode == 1
        line = _one_error_line(r.stderr)
        assert "no space left" in line and "errno 28" in line, line
        assert not (out / "dataset.json").exists()
        staged = sorted(p.name for p in (out / ".staging").glob("chunk-*.json"))
        subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
        s = build_dataset(raw, out, resume=True, progress=False)
        assert s.chunks_done_before == len(staged)  # what was finished before the disk filled is kept
        assert _tree(out) == _tree(ref)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, check=False)


# ----------------------------------------------------------------------------- a killed driver
def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            if ppid == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_killed_driver_leaves_no_workers(raw, ref, tmp_path):
    """kill -9 of the driver of a --jobs 2 build: its loky workers exit within seconds (they
    lingered for minutes before); the resumed build is identical."""
    out = tmp_path / "ds"
    env = dict(ENV, GPDATA_CHUNK_GARMENTS="1")
    p = subprocess.Popen([*GPDATA, "build", str(raw), str(out), "--jobs", "2", "--quiet"], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.perf_counter()
        workers: list[int] = []
        while time.perf_counter() - t0 < 120 and p.poll() is None:
            workers = [c for c in _children(p.pid) if "loky" in _cmdline(c) or "joblib" in _cmdline(c)]
            if len(workers) >= 2 and any((out / ".staging").glob("chunk-*.json")):
                break
            time.sleep(0.05)
        if p.poll() is not None:
            pytest.skip("the build finished before its workers could be observed")
        assert workers, "no worker process found"
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        t1 = time.perf_counter()
        while any(_alive(w) for w in workers) and time.perf_counter() - t1 < 15:
            time.sleep(0.1)
        alive = [w for w in workers if _alive(w)]
        assert not alive, f"workers {alive} outlived their driver"
    finally:
        if p.poll() is None:
            p.kill()
    build_dataset(raw, out, resume=True, progress=False)
    assert _tree(out) == _tree(ref)


def _cmdline(pid: int) -> str:
    try:
        return (Path("/proc") / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


# ----------------------------------------------------------------------------- training runs
TINY = TrainConfig(model="tiny", max_points=256, batch_particles=1024, steps=3, warmup_steps=1, split="all",
                   ckpt_every=1, quiet=True, seed=2)


@pytest.fixture(scope="module")
def small_ds(raw, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("crash_train") / "ds"
    build_dataset(raw, out, config=DEFAULT.replace(max_particles=256), progress=False)
    return out


def test_training_leftovers(small_ds, tmp_path):
    """A kill before the first last.pt: resume from the newest complete step checkpoint, remove
    the half-written temporaries; resuming a finished run reports its loss, not nan."""
    from gp_data.train.train import train

    straight = train(small_ds, TINY, tmp_path / "straight")
    run = tmp_path / "run"
    train(small_ds, TrainConfig(**{**TINY.to_dict(), "steps": 2}), run)
    ck = run / "checkpoints"
    (ck / "last.pt").unlink()  # as if killed between step-0000002.pt and last.pt
    from gp_data.dataset.io import temp_path

    junk = temp_path(ck / "step-0000003.pt")
    junk.write_bytes(b"half a checkpoint")
    resumed = train(small_ds, TINY, run, resume=True)
    assert not junk.exists()
    assert resumed["step"] == 3 and resumed["loss"] == straight["loss"]
    again = train(small_ds, TINY, run, resume=True)  # already finished
    assert again["step"] == 3 and again["loss"] == straight["loss"]


def test_bad_checkpoints_are_one_line(small_ds, tmp_path):
    """Garbage, a pickle that would run code, a list, a checkpoint with a wrong type: `gpdata sample`
    says in one line which file is bad; never suggests weights_only=False."""
    from gp_data.train.train import load_checkpoint, train

    run = tmp_path / "run"
    train(small_ds, TrainConfig(**{**TINY.to_dict(), "steps": 1}), run)
    last = run / "checkpoints" / "last.pt"
    good = torch.load(last, weights_only=True)

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned > " + str(tmp_path / "pwned"),))

    cases = {
        "garbage": lambda: last.write_bytes(b"\x00garbage" * 100),
        "truncated": lambda: last.write_bytes(last.read_bytes()[:1000]),
        "code": lambda: torch.save({"format": "gp_data.train/1", "x": Evil()}, last),
        "list": lambda: torch.save([1, 2, 3], last),
        "wrong_type": lambda: torch.save({**good, "model": [1, 2]}, last),
    }
    backup = last.read_bytes()
    for name, make in cases.items():
        make()
        with pytest.raises(GPDataError) as info:
            load_checkpoint(last)
        assert str(last) in str(info.value), name
        r = subprocess.run([*GPDATA, "sample", str(run), str(tmp_path / f"s_{name}"), "--n-points", "64"], env=ENV,
                           capture_output=True, text=True, check=False, timeout=300)
        assert r.returncode == 1, (name, r.stderr)
        line = _one_error_line(r.stderr)
        assert "last.pt" in line and "weights_only" not in line, (name, line)
        last.write_bytes(backup)
    assert not (tmp_path / "pwned").exists()
