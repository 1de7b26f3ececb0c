"""Issue 16's attack run: more than 100 kinds of bad or odd garment folders mixed with good real garments.

Builds the good garments alone, then the same garments mixed with the attack corpus (the hostile
corpora of tests/hostile_inputs.py and tests/hostile_more.py, the broken-input corpus of
tests/test_errors.py, file-level and spec-level mutations generated here, permission cases,
folder-level links, odd folder names, heavy cases, identical copies of good garments sorting first), through the CLI (as an unprivileged child when run as
root, so permission errors are real). Checks and prints:

- every input folder has exactly one row; no ``internal_error``; no traceback on stderr;
- the good garments' rows (every column but their address: shard, row_offset, row_group),
  particles, panel rows and splits equal those of the good-only build;
- each heavy case (``units_in_meter`` 0.01 and 1) fails with a category, and how fast
  (``process_garment`` in this process);
- two concurrent builds into one folder: the second refuses at once naming the holder;
- tests/test_tamper.py's tampered data sets through the CLI: ``gpdata validate`` and ``gpdata train``
  refuse every one (train in one line), ``--resume`` after a changed shard refuses; no traceback.

Usage::

    python benchmarks/attack_run.py            # ~42 good garments (needs ../shared/data)
    python benchmarks/attack_run.py --good 12  # fewer good garments, quicker
    GPDATA_SHARED_DATA=/path/to/shared/data python benchmarks/attack_run.py   # data elsewhere

Figures go to docs/guarantees.md. Timings are upper bounds on a shared machine.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

import broken_inputs as bi
import hostile_inputs as hi
import hostile_more as hm
import pyarrow.parquet as pq
import test_errors as te

from gp_data.dataset.io import utf8_text
from gp_data.dataset.reader import read_garment, read_info
from gp_data.stages.particles import process_garment

ADDRESS = {"shard", "row_offset", "row_group"}


# ----------------------------------------------------------------------------- the corpus
def _spoilings_that_build() -> list:
    """The file spoilings of tests/hostile_inputs.py that are not in its CASES (they build ok: see why_ok)."""
    return [hi.spoiled(sfx, way) for sfx in hi.shirt_files() for way in hi.SPOIL_WAYS
            if (sfx, way) not in hi.SPOIL_FAILS]


def _spec_edits_that_build() -> list:
    def spec_units_missing(tmp):
        g = hi._sim(tmp)
        bi.edit_spec(g, lambda d: d["properties"].pop("units_in_meter"))
        return g

    def spec_bom(tmp):
        g = hi._sim(tmp)
        p = bi.path_of(g, hi.SPEC)
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
        return g

    return [spec_units_missing, spec_bom]


def _heavy() -> list:
    def units_0_01(tmp):
        g = bi.copy_garment(tmp, hi.SPEC_ONLY, "specs")
        bi.edit_spec(g, lambda d: d["properties"].__setitem__("units_in_meter", 0.01))
        return g

    def units_1_draped(tmp):
        g = hi._sim(tmp)
        bi.edit_spec(g, lambda d: d["properties"].__setitem__("units_in_meter", 1))
        return g

    return [units_0_01, units_1_draped]


def _broken(corrupt):
    def make(tmp):
        g = bi.copy_garment(tmp)
        corrupt(g)
        return g
    make.__name__ = corrupt.__name__
    return make


def corpus() -> list:
    """Every make(tmp) -> garment folder of the run, each a distinct kind."""
    makes = [c[0] for c in hi.CASES] + [_broken(c[0]) for c in te.CASES]
    makes += _spoilings_that_build() + _spec_edits_that_build() + _heavy()
    makes += [c[0] for c in hm.all_kinds()]
    names = [m.__name__ for m in makes]
    dup = [n for n, k in Counter(names).items() if k > 1]
    assert not dup, dup
    return makes


def _permission_cases(root: Path) -> tuple[list[tuple[Path, int]], list[str]]:
    """Folders without read or execute permission, inside an unreadable parent, an unreadable spec
    and an unreadable design_params.yaml. Returns (chmods to apply, row ids)."""
    cases = {}
    for name in ("no_read", "no_exec", "parent", "spec", "caption"):
        cases[name] = hi.rename_garment(bi.copy_garment(root / "perm" / name, "rand_033UAN6C0K", "specs"), f"p_{name}")
    bi.path_of(cases["spec"], hi.SPEC).chmod(0)
    bi.path_of(cases["caption"], "_design_params.yaml").chmod(0)
    for name, suffix in (("sim_ply", "_sim.ply"), ("segmentation", "_sim_segmentation.txt")):  # draped files, mode 000
        g = hi.rename_garment(bi.copy_garment(root / "perm" / name, hi.SHIRT), f"p_{name}")
        bi.path_of(g, suffix).chmod(0)
    chmods = [(cases["no_read"], 0o300), (cases["no_exec"], 0o600), (root / "perm" / "parent", 0o000)]
    return chmods, ["p_no_read", "p_no_exec", "parent", "p_spec", "p_caption", "p_sim_ply", "p_segmentation"]


def _links(root: Path, outside: Path) -> list[str]:
    far = hi.rename_garment(bi.copy_garment(outside, hi.SHIRT), "far_away")
    (root / "links").mkdir()
    (root / "links" / "far_away").symlink_to(far, target_is_directory=True)
    (root / "links" / "gone").symlink_to(root / "nothing_here", target_is_directory=True)
    (root / "links" / "loop").symlink_to(root, target_is_directory=True)
    return ["far_away", "gone"]


# odd folder names (the garment id is the folder name): each a copy of a good pattern-only garment
ODD_NAMES = ["dataset.json", "garments.parquet", "part-00000.parquet", "particles", "-rf", "with space",
             "new\nline", "tab\there", "back\\slash", "x" * 200, "caf\u00e9", "cafe\u0301", "Rand_Case", "rand_case",
             "\u202eevil", "nul_sp\u00a0ace", "a~2", "...", ".hidden", "\U0001f600",
             "undecodable\udcff\udcfe"]  # bytes 0xff 0xfe: not UTF-8 (the id gets escapes)


def _odd_names(root: Path) -> list[str]:
    """Garment folders named like data-set files, with separators-like, control, combining,
    bidi or case-colliding characters; plus a folder of the same name at another depth."""
    for k, n in enumerate(ODD_NAMES):
        hi.rename_garment(bi.copy_garment(root / "names" / f"n{k:02d}", "rand_033UAN6C0K", "specs"), n)
    hi.rename_garment(bi.copy_garment(root / "names" / "deep" / "er" / "still", "rand_023FMIGQK0", "specs"), "a")
    hi.rename_garment(bi.copy_garment(root / "names" / "shallow", "rand_03EQU44RFB", "specs"), "a")
    return [utf8_text(n) for n in ODD_NAMES] + ["a", "a~3"]


def good_sources(n: int) -> list[Path]:
    """Up to ``n`` good real garments: tests/data, then ../shared/data (names unique)."""
    seen, out = set(), []
    shared = Path(os.environ.get("GPDATA_SHARED_DATA", REPO.parent / "shared" / "data"))
    roots = [bi.DATA / "sim", shared / "garmentcode-sim", bi.DATA / "specs", shared / "gcd-specs"]
    for r in roots:
        for f in sorted(r.iterdir()) if r.is_dir() else []:
            if f.is_dir() and f.name not in seen and f.name != "rand_GTF0Q12Y8L":
                seen.add(f.name)
                out.append(f)
    return out[:n]


# ----------------------------------------------------------------------------- running
def gpdata(*args, popen: bool = False):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "gp_data.cli.main", *map(str, args)]
    pre = hi.drop_dac if os.geteuid() == 0 else None
    if popen:
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=pre)  # noqa: PLW1509 -- no threads here
    return subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, preexec_fn=pre)


def make_mix(tmp: Path, goods: list[Path]) -> tuple[Path, Path, list[str], list, list[str]]:
    """The good-only input root and the mixed one; returns (good root, mix root, expected ids,
    chmods, attack kind names)."""
    good_raw, mix = tmp / "good_raw", tmp / "mix_raw"
    for g in goods:
        shutil.copytree(g, good_raw / "good" / g.name)
    shutil.copytree(good_raw, mix, symlinks=True)
    ids = [g.name for g in goods]
    kinds = []
    for k, make in enumerate(corpus()):
        work = mix / "attack" / f"k{k:03d}"
        work.mkdir(parents=True)
        ids.append(hi.rename_garment(make(work), f"a{k:03d}_{make.__name__}").name)
        kinds.append(make.__name__)
    for k, g in enumerate(goods[:3]):  # identical copies that sort before the originals
        ids.append(hi.rename_garment(shutil.copytree(g, mix / "twins" / f"t{k}" / g.name), f"a_twin{k}").name)
    kinds.append("identical_copy_sorting_first")
    ids += _links(mix, tmp / "outside")
    kinds += ["link_outside_root", "dangling_link", "link_loop"]
    ids += _odd_names(mix)
    kinds += [f"name:{n!r}" for n in ODD_NAMES] + ["same_name_two_depths"]
    chmods, pids = _permission_cases(mix)
    ids += pids
    kinds += ["no_read", "no_exec", "unreadable_parent", "unreadable_spec", "unreadable_design_params",
              "unreadable_sim_ply", "unreadable_segmentation"]
    return good_raw, mix, ids, chmods, kinds


OBJ_CASES = {c[0].__name__ for c in te.CASES if c[2] == "obj"}


def why_ok(kind: str) -> str | None:
    """Why an attack folder may build ok (the spoiled file is not one the build reads, or the
    content is the same); None: it should have failed."""
    if kind in OBJ_CASES or kind.endswith(("_sim_obj", "_boxmesh_obj")):
        return "an OBJ file spoiled; the build reads the PLY (mesh_format ply)"
    if kind.endswith(("_pattern_png", "_body_measurements_yaml", "_vertex_labels_yaml", "_sim_props_yaml")):
        return "a file the build never reads"
    if kind.endswith("_design_params_yaml") or kind in ("unreadable_design_params", "identical_copy_sorting_first"):
        return "caption only (a warning when it cannot be read), or an identical copy"
    if kind.startswith("name:") or kind == "same_name_two_depths":
        return "a good garment under an odd folder name (its id)"
    if kind in hm.BUILDS_OK:
        return hm.BUILDS_OK[kind][0]
    if kind in ("utf16_specification_json", "spec_bom", "spec_units_missing"):
        return "the same JSON (UTF-16 / BOM are valid encodings) or GarmentCode's default (units_in_meter 100)"
    return None


def compare_good(good_ds: Path, mix_ds: Path) -> list[str]:
    """Differences between the good garments of the two builds (empty: identical)."""
    ref = {r["garment"]: r for r in pq.read_table(good_ds / "garments.parquet").to_pylist()}
    mix = {r["garment"]: r for r in pq.read_table(mix_ds / "garments.parquet").to_pylist()}
    pa_, pb = (pq.read_table(d / "panels.parquet").to_pylist() for d in (good_ds, mix_ds))
    diffs = []
    for name, a in ref.items():
        b = mix.get(name)
        if b is None:
            diffs.append(f"{name}: no row in the mixed build")
            continue
        cols = sorted(c for c in a if c not in ADDRESS and a[c] != b.get(c))
        if cols:
            diffs.append(f"{name}: columns {cols} differ")
        if a["status"] == "ok" and not read_garment(good_ds, name).equals(read_garment(mix_ds, name)):
            diffs.append(f"{name}: particles differ")
        if [p for p in pa_ if p["garment"] == name] != [p for p in pb if p["garment"] == name]:
            diffs.append(f"{name}: panel rows differ")
    return diffs


def heavy_seconds(tmp: Path) -> dict:
    """Category and seconds of each heavy case, built alone in this process."""
    out = {}
    for make in _heavy() + [hi.memory_bomb_units]:
        work = tmp / "heavy" / make.__name__
        work.mkdir(parents=True)
        g = make(work)
        t0 = time.perf_counter()
        r = process_garment(g)
        out[make.__name__] = (r.status, r.category, round(time.perf_counter() - t0, 2))
    return out


def concurrent_builds(mix: Path, out: Path, chmods) -> dict:
    """Two builds of the mixed root into one folder; the second starts once the first holds the lock."""
    for p, mode in chmods:
        p.chmod(mode)
    try:
        first = gpdata("build", mix, out, "--quiet", popen=True)
        lock = out / ".gpdata.lock"
        t0 = time.perf_counter()
        while not (lock.exists() and lock.read_text()) and time.perf_counter() - t0 < 120:
            time.sleep(0.02)
        t1 = time.perf_counter()
        second = gpdata("build", mix, out, "--quiet")
        refuse_s = time.perf_counter() - t1
        still_running = first.poll() is None
        _, err1 = first.communicate()
    finally:
        for p, _ in chmods:
            p.chmod(0o755)
    return {"second_rc": second.returncode, "second_stderr": second.stderr.strip(), "refuse_s": round(refuse_s, 2),
            "first_still_running": still_running, "first_rc": first.returncode,
            "traceback": "Traceback" in err1 + second.stderr, "first_pid": first.pid}


def kinds_by_row(ids: list[str], goods: list[Path], kinds: list[str]) -> list[str]:
    """The attack kind of each non-good row id, in ``ids`` order (twins, links, permission cases last)."""
    n_made = len(corpus())
    out = kinds[:n_made]
    out += ["identical_copy_sorting_first"] * min(3, len(goods))
    out += ["link_outside_root", "dangling_link"]
    out += [f"name:{n!r}" for n in ODD_NAMES] + ["same_name_two_depths"] * 2
    out += ["no_read", "no_exec", "unreadable_parent", "unreadable_spec", "unreadable_design_params",
            "unreadable_sim_ply", "unreadable_segmentation"]
    return out


def tamper_run(tmp: Path) -> bool:
    """tests/test_tamper.py's tamperings through the CLI: ``gpdata validate`` and ``gpdata train`` both
    refuse each, train in one line, neither with a traceback; ``--resume`` after a changed shard refuses."""
    import test_tamper as tt

    base = tmp / "tamper_base"
    bcfg = tmp / "build_config.json"  # the build of tests/test_tamper.py: both splits, small garments
    bcfg.write_text(json.dumps({"split_seed": 1, "max_particles": 256}))
    r = gpdata("build", bi.DATA, base, "--quiet", "--config", bcfg)
    cfg = tmp / "tiny.json"
    cfg.write_text(json.dumps({"train": {**tt.TINY.to_dict(), "steps": 1}}))
    bad, t0 = [], time.perf_counter()
    for tamper in tt.TAMPERINGS:
        ds = tmp / "tamper" / tamper.__name__
        shutil.copytree(base, ds)
        tamper(ds)
        v = gpdata("validate", ds, "--sample", "0", "--quiet")
        t = gpdata("train", ds, "--config", cfg, "--out", tmp / "runs" / tamper.__name__, "--quiet")
        lines = t.stderr.strip().splitlines()
        tb = "Traceback" in v.stdout + v.stderr + t.stdout + t.stderr
        if v.returncode != 1 or t.returncode != 1 or len(lines) != 1 or tb:
            bad.append((tamper.__name__, v.returncode, t.returncode, lines[-1:] if lines else None, tb))
    print(f"tampered data sets: {len(tt.TAMPERINGS)} kinds; validate and train refuse "
          f"{len(tt.TAMPERINGS) - len(bad)} (train in one line, no traceback); {time.perf_counter() - t0:.0f} s; "
          f"exceptions: {bad or 'none'}")
    ds, run = tmp / "resume_ds", tmp / "runs" / "resume"
    shutil.copytree(base, ds)
    first = gpdata("train", ds, "--config", cfg, "--out", run, "--quiet")
    tt.flip_shard_byte(ds)  # dataset.json unchanged: only the shard's bytes tell
    again = gpdata("train", ds, "--config", cfg, "--out", run, "--resume", "--steps", "2", "--quiet")
    ok_resume = first.returncode == 0 and again.returncode == 1 and "Traceback" not in again.stderr
    print(f"resume after a changed shard: first run exit {first.returncode}, resume exit {again.returncode}: "
          f"{again.stderr.strip().splitlines()[-1:]}")
    return r.returncode == 0 and not bad and ok_resume


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--good", type=int, default=42, help="good real garments to mix in (default 42)")
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (default: a temporary one)")
    ap.add_argument("--no-tamper", action="store_true", help="skip the tampered data sets (gpdata train, ~5 min)")
    args = ap.parse_args()
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="gp_attack_"))
    goods = good_sources(args.good)
    good_raw, mix, ids, chmods, kinds = make_mix(tmp, goods)
    print(f"corpus: {len(kinds)} kinds of attack, {len(goods)} good garments, {len(ids)} input folders")

    t0 = time.perf_counter()
    r_good = gpdata("build", good_raw, tmp / "good_ds", "--quiet")
    t_good = time.perf_counter() - t0
    for p, mode in chmods:
        p.chmod(mode)
    try:
        t0 = time.perf_counter()
        r_mix = gpdata("build", mix, tmp / "mix_ds", "--quiet")
        t_mix = time.perf_counter() - t0
    finally:
        for p, _ in chmods:
            p.chmod(0o755)
    rows = pq.read_table(tmp / "mix_ds" / "garments.parquet").to_pylist()
    got = Counter(r["garment"] for r in rows)
    missing = sorted(set(ids) - set(got))
    extra = sorted(set(got) - set(ids))
    twice = sorted(g for g, k in got.items() if k > 1)
    cats = Counter(r["category"] for r in rows if r["status"] != "ok")
    attack = [r for r in rows if r["garment"].startswith(("a", "p_", "far_away", "gone", "parent"))
              and r["garment"] not in {g.name for g in goods}]
    print(f"good-only build: exit {r_good.returncode}, {t_good:.1f} s; mixed build: exit {r_mix.returncode}, "
          f"{t_mix:.1f} s, {len(rows)} rows")
    print(f"rows: missing {missing}, unexpected {extra}, twice {twice}")
    print(f"statuses: {dict(Counter(r['status'] for r in rows))}; attack rows: "
          f"{dict(Counter(r['status'] for r in attack))}")
    print(f"categories ({len(cats)}): {dict(sorted(cats.items()))}")
    print(f"internal_error rows: {cats.get('internal_error', 0)}")
    tb = [n for n, r in (("good", r_good), ("mix", r_mix)) if "Traceback" in r.stdout + r.stderr]
    print(f"tracebacks: {tb or 'none'}")
    diffs = compare_good(tmp / "good_ds", tmp / "mix_ds")
    print(f"good garments identical (rows but address, particles, panels, splits): {not diffs} {diffs[:5]}")
    dups = read_info(tmp / "mix_ds")["duplicates"]["identical_inputs"]
    print(f"identical-input groups: {dups['groups']} ({dups['garments']} garments)")
    kind_of = dict(zip([i for i in ids if i not in {g.name for g in goods}], kinds_by_row(ids, goods, kinds)))
    ok_attack = [kind_of.get(r["garment"], r["garment"]) for r in attack if r["status"] == "ok"]
    reasons = Counter(why_ok(k) for k in ok_attack)
    print(f"attack folders that built ok: {len(ok_attack)}")
    for why, k in reasons.items():
        print(f"  {k:3d}  {why or 'UNEXPLAINED'}")
    unexplained = [k for k in ok_attack if why_ok(k) is None]
    print(f"  unexplained: {unexplained or 'none'}")
    for name, (status, cat, s) in heavy_seconds(tmp).items():
        print(f"heavy {name}: {status} {cat} in {s} s")
    c = concurrent_builds(mix, tmp / "conc_ds", chmods)
    print(f"concurrent: second exit {c['second_rc']} after {c['refuse_s']} s, first still running "
          f"{c['first_still_running']}, first exit {c['first_rc']}, traceback {c['traceback']}")
    print(f"  second's stderr: {c['second_stderr']!r} (first pid {c['first_pid']})")
    v = gpdata("validate", tmp / "mix_ds", "--sample", "0")
    print(f"validate mixed: exit {v.returncode}")
    good = (not unexplained and not missing and not extra and not twice and not cats.get("internal_error") and not tb and not diffs
            and r_mix.returncode == 0 and c["second_rc"] == 1 and f"pid {c['first_pid']}" in c["second_stderr"]
            and not c["traceback"] and v.returncode == 0)
    if not args.no_tamper:
        good &= tamper_run(tmp)
    print("ATTACK RUN", "HOLDS" if good else "FAILS")
    if not args.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if good else 1


if __name__ == "__main__":
    sys.exit(main())
