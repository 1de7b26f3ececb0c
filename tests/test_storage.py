"""Builds from and into object storage: a real S3-compatible server (moto's standalone server) on loopback."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from clusters import free_port, start, stop, tool, wait_for
from conftest import DATA
from test_build import N_FIXTURES, tree

from gp_data.config import DEFAULT
from gp_data.dataset.build import build_dataset, garment_task

s3fs = pytest.importorskip("s3fs")
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """moto_server on 127.0.0.1 and the standard AWS variables pointing at it (no flag of ours)."""
    if not Path(tool("moto_server")).exists() and tool("moto_server") == "moto_server":
        pytest.skip("moto[server] is not installed")
    tmp = tmp_path_factory.mktemp("s3")
    port = free_port()
    proc = start([tool("moto_server"), "-H", "127.0.0.1", "-p", str(port)], tmp / "moto.log")
    env = {"AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}", "AWS_ACCESS_KEY_ID": "testing",
           "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1",
           "GPDATA_CACHE": str(tmp / "cache")}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        def up():
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        wait_for(up, 60, "moto_server", [proc])
        fs = s3fs.S3FileSystem(skip_instance_cache=True)
        for b in ("gp-raw", "gp-out"):
            fs.mkdir(b)
        fs.put(str(DATA) + "/", "gp-raw/data/", recursive=True)
        yield fs
    finally:
        stop(proc)
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "ds"
    build_dataset(DATA, out, jobs=1, progress=False)
    return out


def gpdata(*args) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "gp_data.cli.main", *args], env=env, cwd=REPO, check=False,
                          capture_output=True, text=True, timeout=300)


def download(fs, url: str, dest: Path) -> Path:
    fs.invalidate_cache()
    fs.get(url.removeprefix("s3://") + "/", str(dest) + "/", recursive=True)
    return dest


def same_dataset(local: Path, other: Path, input_root: str) -> None:
    """Every file byte-identical; dataset.json too once its input_root is the local build's.

    README.md (the data-set card) is written by the gpdata CLI, not by build_dataset: left out."""
    a, b = tree(local), tree(other)
    a.pop("README.md", None)
    b.pop("README.md", None)
    assert sorted(a) == sorted(b)
    assert [k for k in a if k != "dataset.json" and a[k] != b[k]] == []
    da, db = json.loads(a["dataset.json"]), json.loads(b["dataset.json"])
    assert db["input_root"] == input_root
    db["input_root"] = da["input_root"]
    assert da == db


def test_build_s3_to_s3_identical_then_validate_filter_load(s3, local, tmp_path):
    r = gpdata("build", "s3://gp-raw/data", "s3://gp-out/ds", "--jobs", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    assert f"{N_FIXTURES} garments" in r.stdout
    same_dataset(local, download(s3, "s3://gp-out/ds", tmp_path / "got"), "s3://gp-raw/data")
    # dataset.json is the last object written: the data set exists only once it is whole
    info = {p: s3.info(p)["LastModified"] for p in s3.find("gp-out/ds")}
    assert info["gp-out/ds/dataset.json"] == max(info.values())

    r = gpdata("build", "s3://gp-raw/data", "s3://gp-out/ds", "--quiet")
    assert r.returncode == 1 and "not empty" in r.stderr and "Traceback" not in r.stderr

    v = gpdata("validate", "s3://gp-out/ds", "--sample", "2", "--quiet")
    assert v.returncode == 0, v.stdout + v.stderr

    f_url = gpdata("filter", "s3://gp-out/ds", str(tmp_path / "f_url"), "--split", "train")
    f_loc = gpdata("filter", str(local), str(tmp_path / "f_loc"), "--split", "train")
    assert f_url.returncode == 0 and f_loc.returncode == 0, f_url.stderr + f_loc.stderr
    a, b = tree(tmp_path / "f_loc"), tree(tmp_path / "f_url")
    a.pop("README.md", None)  # the CLI's data-set card (not written for a URL source yet)
    b.pop("README.md", None)
    assert sorted(a) == sorted(b) and [k for k in a if k != "dataset.json" and a[k] != b[k]] == []

    torch = pytest.importorskip("torch")  # noqa: F841
    from gp_data.train.data import GarmentDataset

    ds_url, ds_loc = GarmentDataset("s3://gp-out/ds", split="all"), GarmentDataset(local, split="all")
    assert len(ds_url) == len(ds_loc) > 0
    for i in range(len(ds_loc)):
        assert (ds_url.read(i) == ds_loc.read(i)).all()


def test_build_local_to_s3_overwrite_and_s3_to_local(s3, local, tmp_path):
    r = gpdata("build", str(DATA), "s3://gp-out/from-local", "--quiet")
    assert r.returncode == 0, r.stderr
    r = gpdata("build", str(DATA), "s3://gp-out/from-local", "--overwrite", "--quiet", "--limit", "3")
    assert r.returncode == 0, r.stderr
    got = download(s3, "s3://gp-out/from-local", tmp_path / "small")
    assert json.loads((got / "dataset.json").read_text())["counts"]["garments"] == 3  # nothing stale left

    s = build_dataset("s3://gp-raw/data", tmp_path / "from-s3", jobs=1, progress=False)
    assert s.garments == N_FIXTURES
    same_dataset(local, tmp_path / "from-s3", "s3://gp-raw/data")


def test_vanished_garment_on_a_store_is_a_failed_row(s3):
    name = min(p.name for p in (DATA / "specs").iterdir())
    s3.put(str(DATA / "specs" / name) + "/", f"gp-raw/vanish/{name}/", recursive=True)
    s3.rm(f"gp-raw/vanish/{name}", recursive=True)  # gone after discovery, before the worker reads it
    out = garment_task(name, name, "s3://gp-raw/vanish", DEFAULT)
    assert out.row["status"] == "failed" and out.row["category"] == "missing_file"
    assert f"s3://gp-raw/vanish/{name}" in out.row["message"] and out.table is None
