"""Hostile input (issue 16): every odd garment gets its own category naming its file and field,
fails in seconds, and changes nothing about the good garments built beside it.

Cases are generated in ``tmp_path`` from real fixtures (tests/hostile_inputs.py). Permission
cases run the build in a child process without CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH when the
tests run as root (root reads any file otherwise), so they test real permission errors.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import broken_inputs as bi
import hostile_inputs as hi
import hostile_more as hm

from gp_data.config import DEFAULT
from gp_data.dataset.build import build_dataset
from gp_data.dataset.reader import read_garment, read_info
from gp_data.errors import CATEGORIES, GarmentError
from gp_data.pattern.table import read_patterns, read_stitches
from gp_data.stages import ingest
from gp_data.stages.particles import process_garment

REPO = Path(__file__).resolve().parents[1]
GOOD = [("sim", hi.SHIRT), ("specs", "rand_023FMIGQK0"), ("specs", "rand_033UAN6C0K")]


rename_garment = hi.rename_garment


# ----------------------------------------------------------------------------- one garment at a time
ALL_CASES = hi.CASES + hm.CASES


@pytest.mark.parametrize("make,category,suffix,field,prefer", ALL_CASES, ids=[c[0].__name__ for c in ALL_CASES])
def test_hostile_garment(tmp_path, make, category, suffix, field, prefer):
    g = make(tmp_path)
    assert category in CATEGORIES
    t0 = time.perf_counter()
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g, DEFAULT, prefer=prefer)
    err = info.value
    assert err.category == category, str(err)
    assert err.file is not None and Path(err.file).name == f"{g.name}{suffix}", str(err)
    if field is not None:
        assert err.field is not None and err.field.startswith(field), str(err)
    assert g.name in str(err)
    # the build's per-garment entry point records the same category, without raising
    r = process_garment(g, DEFAULT.replace(mesh_format=prefer))
    assert (r.status, r.category) == ("failed", category), r.message
    assert len(r.message) < 7000 and f"{g.name}{suffix}" in r.message  # clipped input text, the file still named
    assert time.perf_counter() - t0 < 20, "a hostile garment must fail in seconds"


@pytest.mark.parametrize("make", hm.OK_CASES, ids=[m.__name__ for m in hm.OK_CASES])
def test_odd_but_valid_garment_builds(tmp_path, make):
    """Odd input that is still valid (another encoding, CRLF, -0.0, odd panel names) or that only a
    file the build does not read or only the caption reads: the garment is ok and, where the
    content is the same, its particles are those of the unedited garment. Nothing is executed."""
    why, same = hm.BUILDS_OK[make.__name__]
    g = make(tmp_path / "edited")
    pwned = [Path("/tmp/gp_pwned_labels"), Path("/tmp/gp_pwned_design")]
    r = process_garment(g)
    assert r.status == "ok", (why, r.message)
    assert not any(p.exists() for p in pwned), "a YAML tag ran code"
    if make.__name__ in hm.CAPTION_WARNS:
        assert r.caption is None and any("_design_params.yaml" in w and "no caption" in w for w in r.warnings), \
            r.warnings
    if same:
        name, kind, drop = make.base
        ref = process_garment(bi.copy_garment(tmp_path / "ref", name, kind, drop=drop))
        assert (r.particles.xyz == ref.particles.xyz).all() and (r.particles.uv == ref.particles.uv).all()
        assert r.input_hash != ref.input_hash or make.__name__.startswith(("labels_", "sparse_10gb_vertex",
                                                                           "sparse_10gb_sim_props", "fifo_",
                                                                           "directory_", "dev_zero", "sim_props",
                                                                           "outside_file")), why


def test_memory_bomb_fails_before_meshing(tmp_path):
    """units_in_meter 1 (a pattern 100x too large): refused from the outline alone, in well under a second."""
    g = hi.memory_bomb_units(tmp_path)
    t0 = time.perf_counter()
    r = process_garment(g)
    assert (r.status, r.category) == ("failed", "too_large") and "units_in_meter" in r.message
    assert time.perf_counter() - t0 < 2.0


def test_mesh_far_denser_than_its_pattern_is_refused_unread(tmp_path):
    """A mesh file far larger than its pattern's area can need is refused before it is parsed."""
    g = hi._sim(tmp_path)
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g, DEFAULT.replace(max_mesh_bytes_per_cm2=1.0))
    assert info.value.category == "input_too_large" and info.value.file.endswith("_boxmesh.ply")
    assert ingest.load_garment(g).source_kind == "sim"  # the default bound leaves real meshes alone


def test_caption_failure_is_a_warning(tmp_path):
    """Issue item 11: a design_params.yaml that cannot be read leaves the particles and says why."""
    g = hi._sim(tmp_path)
    ref = process_garment(g)
    bi.path_of(g, "_design_params.yaml").write_text("design: [unclosed\n  - : :\n")
    r = process_garment(g)
    assert r.status == "ok" and r.caption is None and ref.caption
    assert any("_design_params.yaml" in w and "no caption" in w for w in r.warnings), r.warnings
    assert (r.particles.xyz == ref.particles.xyz).all() and (r.particles.uv == ref.particles.uv).all()


def test_missing_drape_with_sim_props_is_a_warning(tmp_path):
    """A simulated garment (sim_props.yaml) without its draped mesh builds from the box mesh, and says so."""
    g = bi.copy_garment(tmp_path, drop=("_sim.obj", "_sim.ply"))
    r = process_garment(g)
    assert r.status == "ok" and not r.draped
    assert any("sim_props.yaml" in w and "no draped mesh" in w for w in r.warnings), r.warnings


def test_resource_budget_fails_the_garment_not_the_chunk(tmp_path):
    """Past garment_seconds the garment fails as resource_limit and the next garment of the chunk is built."""
    raw = tmp_path / "raw"
    bi.copy_garment(raw, hi.SHIRT)
    shutil.copytree(bi.DATA / "specs" / "rand_023FMIGQK0", raw / "zz" / "rand_023FMIGQK0")
    # 2 ms: far below what meshing and lifting the shirt takes on any machine (a fast, idle CI box
    # builds it in well under 50 ms, so a larger budget made this test depend on the load)
    s = build_dataset(raw, tmp_path / "ds", config=DEFAULT.replace(garment_seconds=0.002), progress=False,
                      chunk_size=8)
    g = {r["garment"]: r for r in pq.read_table(tmp_path / "ds" / "garments.parquet").to_pylist()}
    assert g[hi.SHIRT]["category"] == "resource_limit" and "garment_seconds" in g[hi.SHIRT]["message"]
    assert s.chunks == 1 and s.garments == 2
    # the alarm is gone: nothing fires after the build
    time.sleep(0.1)


def test_memory_budget(tmp_path):
    """An address-space budget below what meshing needs: MemoryError becomes resource_limit."""
    g = hi._sim(tmp_path)
    from gp_data.dataset.budget import garment_budget
    from gp_data.errors import classify

    with pytest.raises(MemoryError), garment_budget(0, 64):
        bytearray(256 << 20)
    assert classify(MemoryError())[0] == "resource_limit"
    bytearray(256 << 20)  # the limit is restored after the block
    assert process_garment(g).status == "ok"


# ----------------------------------------------------------------------------- many at once
def _good_raw(root: Path) -> Path:
    for kind, name in GOOD:
        shutil.copytree(bi.DATA / kind / name, root / "good" / name)
    return root


def _mix_raw(root: Path, outside: Path) -> tuple[Path, list[str]]:
    """Good garments + every hostile case (renamed so they sort before the good ones) + an exact
    copy of each good garment sorting first + folder-level attacks. Returns (root, expected row ids)."""
    _good_raw(root)
    ids = [n for _, n in GOOD]
    for k, (make, *_rest) in enumerate(hi.CASES):
        work = root / "a" / f"c{k:02d}"
        work.mkdir(parents=True)
        g = make(work)
        new = f"aa{k:02d}_{make.__name__}"
        rename_garment(g, new)
        ids.append(new)
    # identical copies that sort first (issue item 5: the first of an identical-input group used to
    # move the good one between splits, and its duplicate_of column named the copy)
    for k, (kind, name) in enumerate(GOOD):
        twin = bi.copy_garment(root / "a" / f"twin{k}", name, kind)
        ids.append(rename_garment(twin, f"a_twin{k}").name)
    # a garment that lost its spec: found by its meshes, not silently skipped
    ids.append(rename_garment(bi.copy_garment(root / "a" / "lost", drop=(hi.SPEC,)), "ab_lost_spec").name)
    # a garment folder that links outside the input root, a dangling link, a loop back to the root
    far = bi.copy_garment(outside, hi.SHIRT)
    far = rename_garment(far, "far_away")
    (root / "b").mkdir()
    (root / "b" / "far_away").symlink_to(far, target_is_directory=True)
    (root / "b" / "gone").symlink_to(root / "nothing_here", target_is_directory=True)
    (root / "b" / "loop").symlink_to(root, target_is_directory=True)
    ids += ["far_away", "gone"]
    return root, ids


ADDRESS = {"shard", "row_offset", "row_group"}  # where a garment's rows sit in this data set's files


def test_mixed_corpus_keeps_good_garments_identical(tmp_path):
    """A good garment's row (every column but its address), particles, panels, pattern and split are
    the same in a build of the good garments alone and in one mixed with hostile cases and with
    identical copies of every good garment sorting before it."""
    good = build_dataset(_good_raw(tmp_path / "good_raw"), tmp_path / "good_ds", progress=False)
    raw, ids = _mix_raw(tmp_path / "mix_raw", tmp_path / "outside")
    s = build_dataset(raw, tmp_path / "mix_ds", progress=False)
    rows = {r["garment"]: r for r in pq.read_table(tmp_path / "mix_ds" / "garments.parquet").to_pylist()}
    assert sorted(rows) == sorted(ids), "every input folder gets exactly one row"
    assert "internal_error" not in s.category
    for k, (make, category, suffix, *_r) in enumerate(hi.CASES):
        r = rows[f"aa{k:02d}_{make.__name__}"]
        assert (r["status"], r["category"]) == ("failed", category), r["message"]
        assert f"aa{k:02d}_{make.__name__}{suffix}" in r["message"]
    assert rows["far_away"]["category"] == "outside_root" and str(tmp_path / "outside") in rows["far_away"]["message"]
    assert rows["gone"]["category"] == "unreadable"
    assert rows["ab_lost_spec"]["category"] == "missing_file" and f"ab_lost_spec{hi.SPEC}" in rows["ab_lost_spec"]["message"]
    ref = {r["garment"]: r for r in pq.read_table(tmp_path / "good_ds" / "garments.parquet").to_pylist()}
    assert good.garments == len(GOOD) and set(ref) == {n for _, n in GOOD}
    panels_a, panels_b = (pq.read_table(tmp_path / d / "panels.parquet").to_pylist() for d in ("good_ds", "mix_ds"))
    twin_of = {name: f"a_twin{k}" for k, (_, name) in enumerate(GOOD)}
    for name, a in ref.items():
        b = rows[name]
        assert a.keys() == b.keys()
        assert {c: a[c] for c in a.keys() - ADDRESS} == {c: b[c] for c in b.keys() - ADDRESS}, name
        assert read_garment(tmp_path / "good_ds", name).equals(read_garment(tmp_path / "mix_ds", name))
        assert [p for p in panels_a if p["garment"] == name] == [p for p in panels_b if p["garment"] == name]
        if a["status"] == "ok":  # its sewing pattern (tensor and stitches) too
            pa_, pb = (read_patterns(tmp_path / d, name) for d in ("good_ds", "mix_ds"))
            assert pa_["panel_names"] == pb["panel_names"] and np.array_equal(pa_["tensor"], pb["tensor"])
            assert read_stitches(tmp_path / "good_ds", name).equals(read_stitches(tmp_path / "mix_ds", name))
        # the copy sorting first: same content, same split, its own row; the group is the data set's record
        twin = rows[twin_of[name]]
        assert (twin["input_hash"], twin["split"]) == (a["input_hash"], a["split"])
        assert [twin_of[name], name] in read_info(tmp_path / "mix_ds")["duplicates"]["identical_inputs"]["list"]
    # the splits are the good-only build's: no mixed-in folder can move a good garment
    assert {n: rows[n]["split"] for n in ref} == {n: r["split"] for n, r in ref.items()}


def test_odd_folder_names_and_text_keep_the_build(tmp_path):
    """A garment folder whose name is not UTF-8, hidden garment folders ("...", ".hidden"), folders
    named like data-set files, a newline in a name, and a spec whose panel name is a lone UTF-16
    surrogate: before, the non-UTF-8 name and the surrogate each stopped the whole build at its
    assembly (UnicodeEncodeError, exit 2) and the hidden folders had no row. Now each has one row,
    the good garment is unchanged, ``validate`` passes and ``--resume`` sees the inputs unchanged."""
    good = build_dataset(_good_raw(tmp_path / "good_raw"), tmp_path / "good_ds", progress=False)
    raw = _good_raw(tmp_path / "raw")
    names = ["undecodable\udcff\udcfe", "...", ".hidden", "dataset.json", "part-00000.parquet", "new\nline"]
    for k, n in enumerate(names):
        rename_garment(bi.copy_garment(raw / "odd" / f"n{k}", "rand_033UAN6C0K", "specs"), n)
    lone = rename_garment(hm._ALL["spec2_panel_name_lone_surrogate"][0](raw / "odd" / "lone"), "lone_surrogate")
    build_dataset(raw, tmp_path / "ds", progress=False)
    rows = {r["garment"]: r for r in pq.read_table(tmp_path / "ds" / "garments.parquet").to_pylist()}
    escaped = "undecodable\\xff\\xfe"  # the id: the undecodable bytes as escapes
    assert sorted(rows) == sorted([n for _, n in GOOD] + [escaped] + names[1:] + [lone.name])
    for n in [escaped] + names[1:]:
        assert rows[n]["status"] == "ok", rows[n]["message"]
    assert rows[escaped]["source"] == f"odd/n0/{escaped}"
    r = rows["lone_surrogate"]
    assert (r["status"], r["category"]) == ("failed", "bad_json") and "lone_surrogate_specification.json" in r["message"]
    assert "$.pattern.panels.p\\ud800q" in r["message"]
    ref = {r["garment"]: r for r in pq.read_table(tmp_path / "good_ds" / "garments.parquet").to_pylist()}
    assert good.garments == len(ref)
    for name, a in ref.items():
        assert {c: a[c] for c in a.keys() - ADDRESS} == {c: rows[name][c] for c in a.keys() - ADDRESS}, name
        assert read_garment(tmp_path / "good_ds", name).equals(read_garment(tmp_path / "ds", name))
    v = subprocess.run([sys.executable, "-m", "gp_data.cli.main", "validate", str(tmp_path / "ds"), "--sample", "0",
                        "--quiet"], capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert v.returncode == 0, v.stdout + v.stderr
    again = build_dataset(raw, tmp_path / "ds", resume=True, progress=False)  # unchanged: nothing redone
    assert again.garments == len(rows)
    # one garment at a time (gpdata particles, gpdata show): the same escaped id (before: exit 2)
    from gp_data.stages.particles import show_source, write_garment

    u = next((raw / "odd" / "n0").iterdir())
    assert write_garment(u, tmp_path / "one")["garment"] == escaped
    assert pq.read_table(tmp_path / "one" / "particles.parquet").column("garment")[0].as_py() == escaped
    assert show_source(u)[0].startswith(escaped)


@pytest.mark.parametrize("text,key", [('{"max_particles": "many"}', "max_particles"),
                                      ('{"max_particles": 1e400}', "max_particles"),
                                      ('{"split_seed": NaN}', "split_seed"), ('{"density_cm2": true}', "density_cm2"),
                                      ('{"mesh_format": 3}', "mesh_format"), ('{"bbox": [1, "x", 3, 4]}', "bbox"),
                                      ('{"garment_seconds": Infinity}', "garment_seconds")])
def test_wrong_typed_build_config_is_one_config_error(tmp_path, text, key):
    """A build config typed wrong (a string, 1e400, NaN, a boolean for a number) is a ConfigError
    naming the key (before: a TypeError or ValueError deep in the build, reported as a bug)."""
    from gp_data.config import BuildConfig
    from gp_data.errors import ConfigError

    p = tmp_path / "build.json"
    p.write_text(text)
    with pytest.raises(ConfigError, match=key):
        BuildConfig.load(p)


# ----------------------------------------------------------------------------- permissions
def _run_unprivileged(args: list[str], **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    pre = hi.drop_dac if os.geteuid() == 0 else None
    return subprocess.run([sys.executable, "-m", "gp_data.cli.main", *args], capture_output=True, text=True, check=False,
                          env=env, preexec_fn=pre, timeout=300, **kw)


def test_permission_cases_get_rows(tmp_path):
    """Issue item 3: folders without read or execute permission, inside an unreadable parent, an
    unreadable spec, an unreadable design_params.yaml: each gets a row, none is silent."""
    raw = tmp_path / "raw"
    shutil.copytree(bi.DATA / "specs" / "rand_023FMIGQK0", raw / "ok" / "rand_023FMIGQK0")
    cases = {}
    for name, how in [("no_read", 0o300), ("no_exec", 0o600), ("parent", None), ("spec", "spec"),
                      ("caption", "caption")]:
        g = bi.copy_garment(raw / name, "rand_033UAN6C0K", "specs")
        g = rename_garment(g, f"p_{name}")
        cases[name] = g
    bi.path_of(cases["spec"], hi.SPEC).chmod(0)
    bi.path_of(cases["caption"], "_design_params.yaml").chmod(0)
    chmods = [(cases["no_read"], 0o300), (cases["no_exec"], 0o600), (raw / "parent", 0o000)]
    for p, mode in chmods:
        p.chmod(mode)
    try:
        r = _run_unprivileged(["build", str(raw), str(tmp_path / "ds"), "--quiet"])
    finally:
        for p, _ in chmods:
            p.chmod(0o755)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    rows = {x["garment"]: x for x in pq.read_table(tmp_path / "ds" / "garments.parquet").to_pylist()}
    assert rows["rand_023FMIGQK0"]["status"] == "ok"
    for name in ("no_read", "no_exec", "spec"):
        assert rows[f"p_{name}"]["category"] == "unreadable", rows[f"p_{name}"]
    assert rows["parent"]["category"] == "unreadable"  # its garments cannot be seen; the folder is recorded
    cap = rows["p_caption"]
    assert cap["status"] == "ok" and cap["caption"] is None and "_design_params.yaml" in cap["warnings"]
    assert "failed" in r.stderr and "unreadable 4" in r.stderr


# ----------------------------------------------------------------------------- concurrency, exit codes
def test_second_build_refuses_naming_the_holder(tmp_path):
    """Issue item 7: two builds into one OUT; the second refuses at once, naming the first."""
    raw = _good_raw(tmp_path / "raw")
    # enough work that the first build still holds the lock while the second starts, on an idle
    # machine too (copies under their own parents: ids name~2, name~3, ..., one identical-input group)
    for k in range(60):
        shutil.copytree(bi.DATA / "specs" / "rand_033UAN6C0K", raw / "pad" / f"p{k:02d}" / "rand_033UAN6C0K")
    out = tmp_path / "ds"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "gp_data.cli.main", "build", str(raw), str(out), "--quiet", "--jobs", "1"]
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lock = out / ".gpdata.lock"
        t0 = time.perf_counter()
        while not (lock.exists() and lock.read_text()) and time.perf_counter() - t0 < 60:
            time.sleep(0.02)
        t1 = time.perf_counter()
        second = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, timeout=120)
        assert first.poll() is None, "the first build ended before the second started; the test proves nothing"
        assert second.returncode == 1
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and f"pid {first.pid}" in lines[0] and "in use by another build" in lines[0], lines
        assert time.perf_counter() - t1 < 30
    finally:
        _, err1 = first.communicate(timeout=300)
    assert first.returncode == 0, err1
    assert "Traceback" not in err1 + second.stderr
    assert not (out / ".gpdata.lock").exists()
    r = subprocess.run([sys.executable, "-m", "gp_data.cli.main", "validate", str(out), "--sample", "0"],
                       env=env, capture_output=True, text=True, check=False, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_internal_error_exits_nonzero(tmp_path, monkeypatch):
    """Issue item 9: a build with internal_error rows says so at the end and exits 2."""
    from click.testing import CliRunner

    from gp_data.cli.main import main
    from gp_data.stages import remesh

    raw = _good_raw(tmp_path / "raw")

    def bug(*a, **k):
        raise ZeroDivisionError("simulated bug")  # stands for a defect in gp_data, not in the input

    monkeypatch.setattr(remesh, "remesh_garment", bug)
    r = CliRunner().invoke(main, ["build", str(raw), str(tmp_path / "ds"), "--quiet"])
    assert r.exit_code == 2, r.output
    assert "internal error" in r.output and "simulated bug" in r.output
    monkeypatch.undo()
    r = CliRunner().invoke(main, ["build", str(raw), str(tmp_path / "ds2"), "--quiet", "--strict"])
    assert r.exit_code == 0, r.output


def test_a_bug_reaches_the_user_as_one_line(tmp_path, monkeypatch):
    """An unexpected exception in a command (a bug, e.g. one a hostile data set trips) is one line and
    exit 2, never a traceback; GPDATA_DEBUG=1 lets it through."""
    from click.testing import CliRunner

    from gp_data.analysis import validate
    from gp_data.cli.main import main

    def bug(*a, **k):
        raise ValueError("'x' must be finite")  # what cKDTree said about a NaN row before the outline check skipped it

    monkeypatch.setattr(validate, "validate_dataset", bug)
    r = CliRunner().invoke(main, ["validate", str(tmp_path)])
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "internal error" in lines[0] and "ValueError" in lines[0] and "must be finite" in lines[0]
    monkeypatch.setenv("GPDATA_DEBUG", "1")
    r = CliRunner().invoke(main, ["validate", str(tmp_path)])
    assert isinstance(r.exception, ValueError)


# ----------------------------------------------------------------------------- resume sees changed inputs
def test_resume_redoes_chunks_whose_inputs_changed(tmp_path, monkeypatch):
    """Issue item 6: a garment made invalid after it was staged does not stay ok on resume."""
    from gp_data.dataset import build

    raw = _good_raw(tmp_path / "raw")
    out = tmp_path / "ds"

    def interrupted(*a, **k):
        raise KeyboardInterrupt  # stop after staging every chunk

    monkeypatch.setattr(build, "_assemble", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_dataset(raw, out, progress=False, chunk_size=1)
    monkeypatch.undo()
    victim = raw / "good" / "rand_033UAN6C0K"
    p = bi.path_of(victim, hi.SPEC)
    p.write_text(p.read_text()[:100])
    s = build_dataset(raw, out, resume=True, progress=False)
    assert s.chunks_done_before == len(GOOD) - 1
    g = {r["garment"]: r for r in pq.read_table(out / "garments.parquet").to_pylist()}
    assert g["rand_033UAN6C0K"]["category"] == "bad_json"
    # a finished data set: --resume re-hashes the inputs and refuses when they changed
    p.write_text(json.dumps({"pattern": {}}))
    from gp_data.errors import GPDataError

    with pytest.raises(GPDataError, match="inputs of 1 garment"):
        build_dataset(raw, out, resume=True, progress=False)
