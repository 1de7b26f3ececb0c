"""PPF (the particles-to-pattern flow) on real garments: normalisation, repair and decoding, a
learning test that fails when the flow's velocity sign is flipped, exact resume, `gpdata pattern`,
and GarmentCode's box mesher on the output (when ../shared/tools is present)."""
from __future__ import annotations

import json
import shutil
import subprocess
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

SIM = Path(__file__).resolve().parent / "data" / "sim"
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
