"""PPF (the particles-to-pattern flow) on real garments: normalisation, repair and decoding, a
learning test that fails when the flow's velocity sign is flipped, exact resume, `gpdata pattern`,
and GarmentCode's box mesher on the output (when ../shared/tools is present)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from click.testing import CliRunner

from gp_data.cli.main import main
from gp_data.pattern.spec import load_pattern
from gp_data.pattern.tensor import (
    DX,
    STITCH,
    TAG,
    VALID,
    decode_pattern,
    encode_pattern,
)

pytest_plugins = ["conftest_train"]

REPO = Path(__file__).resolve().parents[1]
SIM = REPO / "tests" / "data" / "sim"
FOUR_PANEL = ("rand_0NZAEEONY5", "rand_OOBCHDEW8C")  # the two 4-panel draped fixtures
BOXMESH = Path(__file__).resolve().parents[2] / "shared" / "tools" / "gc-boxmesh"
TINY = {"model": "tiny", "width": 32, "depth": 2, "heads": 4, "encoder_depth": 1, "n_context": 128,
        "noise_max": 0.0, "lr": 0.003, "warmup_steps": 10, "ema_decay": 0.0, "steps": 400, "batch_size": 8, "repeat": 4,
        "log_every": 10, "ckpt_every": 1000, "keep_checkpoints": 0, "cpu_threads": 1, "quiet": True}


def _tensor(name: str) -> np.ndarray:
    return np.array(encode_pattern(load_pattern(SIM / name / f"{name}_specification.json")).tensor)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    """``gpdata build`` of the two 4-panel draped fixtures."""
    from gp_data.dataset.build import build_dataset

    raw = tmp_path_factory.mktemp("ppf_raw")
    for g in FOUR_PANEL:
        shutil.copytree(SIM / g, raw / g)
    out = tmp_path_factory.mktemp("ppf_ds") / "ds"
    build_dataset(raw, out, jobs=1, progress=False)
    return out


@pytest.fixture(scope="module")
def ppf_run(small_dataset, tmp_path_factory) -> Path:
    """A tiny PPF trained by `gpdata train` (the config's ppf section picks the model)."""
    cfg = tmp_path_factory.mktemp("ppf_cfg") / "ppf.json"
    cfg.write_text(json.dumps({"kind": "ppf", "ppf": TINY}))
    run = tmp_path_factory.mktemp("ppf_run") / "run"
    r = CliRunner().invoke(main, ["train", str(small_dataset), "--config", str(cfg), "--out", str(run), "--quiet"])
    assert r.exit_code == 0, r.output
    return run


# ----------------------------------------------------------------------------- data
def test_normalizer_round_trip_on_real_tensors():
    from gp_data.train.ppf_data import PatternNormalizer

    raw = np.stack([_tensor(p.name) for p in sorted(SIM.iterdir()) if p.is_dir()])
    norm = PatternNormalizer.from_tensors(raw)
    assert norm.extent == (12, int((raw[:, :, 1:, VALID] > 0.5).sum(axis=2).max()) + 1)
    y = norm.normalize(norm.crop(raw))
    back = norm.uncrop(norm.denormalize(y), raw.shape[1:])
    w = norm.uncrop(norm.weights(norm.crop(raw)), raw.shape[1:]) > 0
    # every value the loss sees comes back (flags exactly, geometry to float32 rounding)...
    np.testing.assert_allclose(back[w], raw[w], atol=1e-3)
    np.testing.assert_array_equal(back[..., VALID], raw[..., VALID])
    # ... and decoding the round trip gives the same panels and stitches
    for k in range(len(raw)):
        a, b = decode_pattern(raw[k]), decode_pattern(back[k])
        assert [len(p.edges) for p in a.panels] == [len(p.edges) for p in b.panels]
        assert len(a.stitches) == len(b.stitches)
    # valid-token geometry is standardised: unit scale where it varies
    valid_edges = y[:, :, 1:][raw[:, : norm.extent[0], 1 : norm.extent[1], VALID] > 0.5]
    assert 0.5 < float(valid_edges[:, DX].std()) < 1.5


def test_repair_closes_loops_and_pairs_stitches():
    from gp_data.train.ppf_sample import repair_tensor

    raw = _tensor("rand_R88D5W5AG0")
    fixed, rep = repair_tensor(raw)
    assert rep["panels_dropped"] == 0 and rep["stitch_flags_cleared"] == 0
    assert rep["max_closure_cm"] < 1e-3 and rep["stitch_pairs"] == len(decode_pattern(raw).stitches)

    bad = raw.copy()
    ev = np.flatnonzero(bad[0, 1:, VALID] > 0.5) + 1
    bad[0, ev[0], DX] += (3.0, -2.0)  # the loop no longer closes by 3.6 cm
    stitched = np.argwhere((bad[:, 1:, VALID] > 0.5) & (np.abs(bad[:, 1:, STITCH]) > 0.5)) + (0, 1)
    lone = tuple(stitched[0])
    partner = min((tuple(s) for s in stitched[1:]),
                  key=lambda s: np.linalg.norm(bad[s[0], s[1], TAG] - bad[lone[0], lone[1], TAG]))
    bad[partner[0], partner[1], STITCH] = 0.0  # one side of a seam forgotten
    bad[3, 0, VALID] = 1.0  # a panel slot switched on with no edges
    fixed, rep = repair_tensor(bad)
    assert rep["max_closure_cm"] == pytest.approx(np.hypot(3.0, 2.0), rel=1e-4)
    assert rep["stitch_flags_cleared"] == 1 and rep["stitch_pairs"] == len(stitched) // 2 - 1
    for i in np.flatnonzero(fixed[:, 0, VALID] > 0.5):
        e = fixed[i, 1:][fixed[i, 1:, VALID] > 0.5]
        assert len(e) >= 3
        np.testing.assert_allclose(e[:, DX].sum(axis=0), 0.0, atol=1e-3)
    flagged = (fixed[:, 1:, VALID] > 0.5) & (np.abs(fixed[:, 1:, STITCH]) > 0.5) & (fixed[:, :1, VALID] > 0.5)
    assert flagged.sum() % 2 == 0
    p = decode_pattern(fixed, name="repaired")
    assert len(p.stitches) == flagged.sum() // 2  # every flagged edge is in exactly one seam
    assert len(p.panels) == 8


def test_repaired_pattern_writes_a_valid_specification(tmp_path):
    from gp_data.pattern.tensor import write_specification
    from gp_data.train.ppf_sample import repair_tensor

    raw = _tensor("rand_LFTCUPK1PE")
    raw[2, 1:][raw[2, 1:, VALID] > 0.5, 4] += 0.7  # open every edge of a panel a little
    fixed, _ = repair_tensor(raw)
    spec = write_specification(decode_pattern(fixed, name="g"), tmp_path / "g_specification.json")
    p = load_pattern(spec)  # closed loops, known stitches, simple outlines: the spec checks pass
    assert len(p.panels) == 11
    assert _boxmesh(spec)["status"] == "ok"  # GarmentCode meshes it (skips without ../shared/tools)


def _skewed_dart() -> np.ndarray:
    """rand_R88D5W5AG0's tensor with its first front dart (slot 7, left_ftorso, legs in rows 2 and 3)
    as a sampled one often is: mouth narrowed from 2.3 to 0.56 cm, one side 0.7 cm higher, apex kept."""
    bad = _tensor("rand_R88D5W5AG0")
    bad[7, 1, DX] += (0.9, 0.7)
    bad[7, 2, DX] += (-0.9, -0.7)
    bad[7, 3, DX] += (-0.9, 0.0)
    bad[7, 4, DX] += (0.9, 0.0)
    return bad


def test_repair_makes_a_skewed_narrow_dart_isosceles(tmp_path):
    """A sampled dart is often skewed (its apex off the mouth's bisector) with a narrow mouth, which
    GarmentCode's box mesher rejects (DegenerateTrianglesError); the repair puts the apex on the
    bisector, legs equally long, loop still closed, and the mesher accepts the pattern."""
    from gp_data.pattern.tensor import write_specification
    from gp_data.train.ppf_sample import repair_tensor

    bad = _skewed_dart()
    fixed, rep = repair_tensor(bad)
    assert rep["darts"] == 8 and rep["stitch_flags_cleared"] == 0
    legs = fixed[7, 2:4, DX]
    assert np.hypot(*legs[0]) == pytest.approx(np.hypot(*legs[1]), abs=1e-4)  # isosceles
    np.testing.assert_allclose(legs.sum(axis=0), bad[7, 2:4, DX].sum(axis=0), atol=1e-5)  # same mouth
    np.testing.assert_allclose(fixed[7, 1:, DX].sum(axis=0), 0.0, atol=1e-4)  # closed
    other = np.ones(bad.shape[:2], bool)
    other[7, 2:4] = False
    np.testing.assert_allclose(fixed[other][:, DX], bad[other][:, DX], atol=1e-4)  # nothing else moves
    before = write_specification(decode_pattern(bad, name="skewed"), tmp_path / "skewed_specification.json")
    after = write_specification(decode_pattern(fixed, name="repaired"), tmp_path / "repaired_specification.json")
    assert _boxmesh(before)["error_type"] == "DegenerateTrianglesError"
    assert _boxmesh(after)["status"] == "ok"


def test_repair_drops_a_dangling_last_edge():
    """The overfit's last mesher failure: a sampled circle-skirt panel (rand_R88D5W5AG0's skirt_back,
    4 edges, 2 arcs) with a fifth edge copied from the other skirt panel's hem arc, so its loop misses
    by ~27 cm; the repair drops that edge (spreading the error would flatten the panel), and a
    loop that closes within a few cm is left alone."""
    from gp_data.train.ppf_sample import repair_tensor

    raw = _tensor("rand_R88D5W5AG0")
    assert int((raw[3, 1:, VALID] > 0.5).sum()) == 4 and raw[3, 1:5, 6].tolist() == [1.0, 0.0, 1.0, 0.0]
    bad = raw.copy()
    bad[3, 5] = raw[4, 3]  # the front's hem arc as a fifth edge
    bad[3, 5, DX] = (27.3, -3.9)
    fixed, rep = repair_tensor(bad)
    assert rep["trailing_edges_dropped"] == 1 and rep["max_closure_cm"] > 25
    np.testing.assert_allclose(fixed[3], raw[3], atol=1e-4)
    assert [len(p.edges) for p in decode_pattern(fixed).panels] == [len(p.edges) for p in decode_pattern(raw).panels]
    slightly = raw.copy()
    slightly[3, 2, DX] += (2.0, 1.0)  # 2.2 cm open: closed by spreading, no edge dropped
    fixed, rep = repair_tensor(slightly)
    assert rep["trailing_edges_dropped"] == 0 and int((fixed[3, 1:, VALID] > 0.5).sum()) == 4


def test_repair_merges_zero_length_edges():
    from gp_data.train.ppf_sample import repair_tensor

    raw = _tensor("rand_0NZAEEONY5")
    n_edges = int((raw[0, 1:, VALID] > 0.5).sum())
    bad = raw.copy()
    bad[0, 3, DX] += bad[0, 2, DX] - (0.004, 0.0)  # edge 2 shrinks to 0.004 cm, edge 3 takes the rest
    bad[0, 2, DX] = (0.004, 0.0)
    bad[0, 2, STITCH] = 0.0
    fixed, rep = repair_tensor(bad)
    assert rep["edges_merged"] == 1
    ev = fixed[0, 1:, VALID] > 0.5
    assert ev.sum() == n_edges - 1 and ev[: n_edges - 1].all()  # valid rows stay contiguous
    dx = fixed[0, 1:][ev][:, DX]
    assert np.hypot(dx[:, 0], dx[:, 1]).min() > 0.02
    np.testing.assert_allclose(dx.sum(axis=0), 0.0, atol=1e-4)
    assert len(decode_pattern(fixed).panels[0].edges) == n_edges - 1


def _boxmesh(spec: Path) -> dict:
    if not BOXMESH.exists():
        pytest.skip(f"{BOXMESH} not present")
    out = subprocess.run([str(BOXMESH), str(spec)], capture_output=True, text=True, timeout=600, check=False)
    return json.loads(out.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- learning
def _fit_errors(run_dir, dataset):
    """(validity mismatches, mean |dx| error in cm on valid edges) of patterns sampled from the
    garments' own clean particles, against their true tensors."""
    from gp_data.train.ppf_data import pattern_tensors
    from gp_data.train.ppf_sample import generate, load_ppf_run, read_particle_sets

    sets = read_particle_sets(dataset)
    truth = pattern_tensors(dataset, [n for n, _ in sets])
    got = generate(load_ppf_run(run_dir), [q for _, q in sets], steps=20, seed=0)
    valid = truth[..., VALID] > 0.5
    mismatch = int(((got[..., VALID] > 0.5) != valid).sum())
    ev = valid[:, :, 1:]
    return mismatch, float(np.abs(got[:, :, 1:][ev][:, DX] - truth[:, :, 1:][ev][:, DX]).mean()), truth


def test_ppf_flow_learns_the_patterns(ppf_run, small_dataset):
    """Sampled from their own particles, the overfit patterns have every panel and edge slot right
    and edge displacements within a few cm (a flipped velocity sign, in the target or in the
    sampler, leaves them tens of cm off and the validity flags wrong)."""
    mismatch, err, truth = _fit_errors(ppf_run, small_dataset)
    scale = float(np.abs(truth[:, :, 1:][truth[:, :, 1:, VALID] > 0.5][:, DX]).mean())
    assert mismatch == 0
    assert err < 0.25 * scale, (err, scale)
    log = [json.loads(x) for x in (ppf_run / "log.jsonl").read_text().splitlines()]
    assert log[-1]["loss"] < 0.3 * log[0]["loss"]


def test_gpdata_pattern_writes_spec_and_picture(ppf_run, small_dataset, tmp_path):
    out = tmp_path / "patterns"
    g = FOUR_PANEL[0]
    r = CliRunner().invoke(main, ["pattern", str(ppf_run), str(small_dataset), str(out), "--garment", g,
                                  "--steps", "20", "--quiet"])
    assert r.exit_code == 0, r.output
    spec, png = out / f"{g}_specification.json", out / f"{g}_pattern.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a 400-step model's outlines may still cross (the tiny run of docs/ppf.md is the one that meshes);
    # the structure must be right
    p = load_pattern(spec, check_geometry=False)
    assert len(p.panels) == 4
    truth = load_pattern(SIM / g / f"{g}_specification.json")
    assert len(p.stitches) == len(truth.stitches)


def test_pattern_from_a_particles_folder(ppf_run, tmp_path):
    """The other PARTICLES source: a `gpdata particles` output folder."""
    g = FOUR_PANEL[1]
    r = CliRunner().invoke(main, ["particles", str(SIM / g), str(tmp_path / "p")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["pattern", str(ppf_run), str(tmp_path / "p"), str(tmp_path / "o"),
                                  "--steps", "5", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    rows = json.loads(r.output)["garments"]
    assert len(rows) == 1 and Path(rows[0]["specification"]).exists() and Path(rows[0]["png"]).exists()


def test_resume_is_exact(small_dataset, tmp_path):
    import torch

    from gp_data.train.ppf_config import PPFConfig
    from gp_data.train.ppf_train import train_ppf

    cfg = PPFConfig.from_dict({**TINY, "width": 16, "depth": 1, "heads": 2, "steps": 6, "log_every": 1, "batch_size": 3,
                               "noise_max": 0.1, "ema_decay": 0.9})
    train_ppf(small_dataset, cfg, tmp_path / "a")
    train_ppf(small_dataset, cfg, tmp_path / "b", stop_at=3)
    train_ppf(small_dataset, cfg, tmp_path / "b", resume=True)
    la, lb = ((tmp_path / d / "log.jsonl").read_text().splitlines() for d in "ab")
    assert [json.loads(x)["loss"] for x in la] == [json.loads(x)["loss"] for x in lb]
    ka, kb = (torch.load(tmp_path / d / "checkpoints" / "last.pt", weights_only=True) for d in "ab")
    for k, v in ka["model"].items():
        assert torch.equal(v, kb["model"][k]), k
    with pytest.raises(Exception, match="already holds a run"):
        train_ppf(small_dataset, cfg, tmp_path / "a")


def test_torchrun_two_processes_match_one(small_dataset, tmp_path):
    """Real torchrun, 2 CPU processes (gloo): the global batch is split over the ranks and the gradient
    scaled to its per-garment mean, so the loss log and the weights are those of one process."""
    import torch

    from gp_data.train.ppf_config import PPFConfig
    from gp_data.train.ppf_train import train_ppf

    cfg = {**TINY, "width": 16, "depth": 1, "heads": 2, "n_context": 64, "steps": 4, "batch_size": 4, "repeat": 3,
           "log_every": 1, "noise_max": 0.1, "ema_decay": 0.9}
    train_ppf(small_dataset, PPFConfig.from_dict(cfg), tmp_path / "one")
    (tmp_path / "cfg.json").write_text(json.dumps({"kind": "ppf", "ppf": cfg}))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "gp_data.train.train", str(small_dataset), "--config", str(tmp_path / "cfg.json"),
           "--out", str(tmp_path / "two"), "--quiet", "--device", "cpu"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, cwd=REPO, check=False)
    assert p.returncode == 0, p.stderr[-3000:]
    one, two = ([json.loads(x) for x in (tmp_path / d / "log.jsonl").read_text().splitlines()] for d in ("one", "two"))
    assert [r["step"] for r in two] == [1, 2, 3, 4]
    assert [r["garments"] for r in one] == [r["garments"] for r in two] and max(r["garments"] for r in two) >= 2
    for a, b in zip(one, two):
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-4)
        assert b["grad_norm"] == pytest.approx(a["grad_norm"], rel=1e-3)
    ca, cb = (torch.load(tmp_path / d / "checkpoints" / "last.pt", weights_only=True) for d in ("one", "two"))
    assert cb["world_size"] == 2 and cb["kind"] == "ppf"
    for k, v in ca["model"].items():
        # Adam can turn float-summation noise on near-zero gradients into lr-sized moves of single
        # weights (as in GPF's test): half an Adam step bounds every weight, the typical one agrees to 1e-6.
        d = (cb["model"][k] - v).abs()
        assert d.max() <= cfg["lr"] / 2 and d.mean() <= 1e-6, k


def test_eval_reports_the_box_mesher_share(tmp_path):
    """The share of specs GarmentCode's box mesher accepts (what `gpdata eval --patterns` adds)."""
    from gp_data.analysis.simready import find_mesher

    if find_mesher() is None:
        pytest.skip("gc-boxmesh not present")
    out = tmp_path / "gen"
    out.mkdir()
    for g in FOUR_PANEL:
        shutil.copy(SIM / g / f"{g}_specification.json", out)
    bad = json.loads((SIM / FOUR_PANEL[0] / f"{FOUR_PANEL[0]}_specification.json").read_text())
    first = next(iter(bad["pattern"]["panels"].values()))
    first["edges"] = first["edges"][:1]  # a panel the mesher cannot close
    (out / "broken_specification.json").write_text(json.dumps(bad))
    from gp_data.analysis.simready import mesher_share, spec_files

    r = mesher_share(spec_files(out))
    assert r["boxmesh_n"] == 3 and r["boxmesh_ok"] == pytest.approx(2 / 3), r


def test_gpdata_eval_reports_simulation_readiness(tmp_path):
    """`gpdata eval GENERATED REFERENCE --patterns` adds the share of generated specs GarmentCode's box
    mesher accepts: two true patterns and one with a skewed dart (DegenerateTrianglesError)."""
    from gp_data.analysis.simready import find_mesher
    from gp_data.pattern.tensor import write_specification

    if find_mesher() is None:
        pytest.skip("gc-boxmesh not present")
    gen, ref = tmp_path / "gen", tmp_path / "ref"
    gen.mkdir()
    ref.mkdir()
    for g in (*FOUR_PANEL, "rand_R88D5W5AG0"):
        shutil.copy(SIM / g / f"{g}_specification.json", ref)
        if g in FOUR_PANEL:
            shutil.copy(SIM / g / f"{g}_specification.json", gen)
    write_specification(decode_pattern(_skewed_dart(), name="rand_R88D5W5AG0"), gen / "rand_R88D5W5AG0_specification.json")
    r = CliRunner().invoke(main, ["eval", str(gen), str(ref), "--patterns", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["garments"] == 3 and out["missing"] == 0 and out["panel_acc"] == 1.0
    assert out["boxmesh_n"] == 3 and out["boxmesh_ok"] == pytest.approx(2 / 3)
    assert out["boxmesh_errors"] == {"DegenerateTrianglesError": 1}
    r = CliRunner().invoke(main, ["eval", str(gen), str(ref), "--patterns", "--quiet"])
    assert "box-meshed 66.7% of 3 specs" in r.output, r.output
