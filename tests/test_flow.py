"""Direct tests of the rectified flow and of GPF's paper defaults (issue 15).

The flow tests check the maths against exact answers, not against themselves: the exact velocity
has zero loss, Euler steps of the exact velocity field of one- and two-garment data sets land on
the data, one Algorithm-1 step with a known quadratic objective moves the posterior mean by the
expected amount, and a tiny GPF trained on one real garment moves its samples toward it.
benchmarks/mutations.py runs these against mutated copies of the flow (docs/training.md).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import shutil

from conftest_train import SIM_ROOT, one_torch_thread  # noqa: F401  (autouse fixture)

from gp_data.analysis import metrics
from gp_data.train import edit as E
from gp_data.train.config import EditConfig, SampleConfig, TrainConfig
from gp_data.train.data import GarmentDataset, Key
from gp_data.train.flow import (
    DEFAULT_SHIFT,
    DEFAULT_STEPS,
    FlowNoise,
    euler_sample,
    flow_loss,
    guided_velocity,
    interpolate,
    time_grid,
)
from gp_data.train.models import GPF, build_model, timestep_embedding
from gp_data.train.sample import load_run, sample
from gp_data.train.text import HashText, condition
from gp_data.train.train import CHECKPOINT_FORMAT, load_checkpoint, train


# ----------------------------------------------------------------------------- exact fields
class ExactVelocity(torch.nn.Module):
    """v(X, t) = E[X_1 − X_0 | X_t = X] for data = a uniform mixture of whole garments ``centres`` (K, L, C)
    and Gaussian noise: posterior weights w_k ∝ exp(−|X − t·c_k|² / (2 (1 − t)²)), v = (Σ w_k c_k − X) / (1 − t)."""

    def __init__(self, centres: torch.Tensor):
        super().__init__()
        self.c = centres.double()

    def forward(self, x, t, mask, *args):
        x, t = x.double(), t.double().view(-1, 1, 1, 1)
        d2 = ((x[:, None] - t * self.c[None]) ** 2).sum((-1, -2))  # (B, K)
        w = torch.softmax(-d2 / (2 * (1 - t.view(-1, 1)) ** 2), dim=1)
        mean = torch.einsum("bk,klc->blc", w, self.c)
        return ((mean - x) / (1 - t.view(-1, 1, 1))).float()


class OracleVelocity(torch.nn.Module):
    """The conditional velocity of known noise, X_1 − X_0 = (X_t − X_0) / t (t > 0), and junk in padding
    (which the loss must ignore)."""

    def __init__(self, x0):
        super().__init__()
        self.x0 = x0

    def forward(self, x, t, mask, *args):
        return ((x - self.x0) / t.view(-1, 1, 1)).masked_fill(~mask[..., None], 99.0)


def test_the_exact_velocity_has_zero_loss_and_a_wrong_one_does_not():
    g = torch.Generator().manual_seed(0)
    B, L = 3, 17
    x1, x0 = torch.randn(B, L, 6, generator=g), torch.randn(B, L, 6, generator=g)
    mask = torch.arange(L)[None] < torch.tensor([17, 9, 12])[:, None]
    x1, x0 = x1 * mask[..., None], x0 * mask[..., None]
    batch = {"particles": x1, "x0": x0, "t": torch.tensor([0.2, 0.55, 0.9]), "mask": mask}
    assert float(flow_loss(OracleVelocity(x0), batch).max()) < 1e-10
    # v = x0 − x1 (the sign flipped) costs 4 |x1 − x0|² per coordinate
    flipped = flow_loss(lambda x, t, m, *a: (-(x - x0) / t.view(-1, 1, 1)).masked_fill(~m[..., None], 99.0), batch)
    expect = 4 * ((x1 - x0) ** 2).sum((1, 2)) / (mask.sum(1) * 6)
    torch.testing.assert_close(flipped, expect)
    # the interpolant itself: X_t = t X_1 + (1 − t) X_0, noise at t = 0
    torch.testing.assert_close(interpolate(x0, x1, torch.zeros(B)), x0)
    torch.testing.assert_close(interpolate(x0, x1, torch.ones(B)), x1)


def test_one_euler_step_of_a_one_garment_field_lands_on_it():
    c = torch.randn(1, 40, 6, generator=torch.Generator().manual_seed(1))
    x0 = torch.randn(5, 40, 6, generator=torch.Generator().manual_seed(2))
    mask = torch.ones(5, 40, dtype=torch.bool)
    x1, _ = euler_sample(ExactVelocity(c), x0, mask, steps=1)
    torch.testing.assert_close(x1, c.expand(5, -1, -1), atol=1e-5, rtol=0)


def test_euler_on_a_two_garment_field_lands_on_the_data():
    g = torch.Generator().manual_seed(3)
    c = torch.randn(2, 12, 6, generator=g) * 2
    x0 = torch.randn(64, 12, 6, generator=g)
    mask = torch.ones(64, 12, dtype=torch.bool)
    field = ExactVelocity(c)
    one, _ = euler_sample(field, x0, mask, steps=1)  # at t = 0 both garments are equally likely
    torch.testing.assert_close(one, c.mean(0).expand(64, -1, -1), atol=1e-5, rtol=0)
    for shift in (1.0, DEFAULT_SHIFT):
        x1, _ = euler_sample(field, x0, mask, steps=100, shift=shift)
        d = ((x1[:, None] - c[None]) ** 2).sum((-1, -2)).sqrt()  # (64, 2) distance to each garment
        gap = float((c[0] - c[1]).pow(2).sum().sqrt())
        assert float(d.min(1).values.max()) < 1e-3 * gap  # every sample is one of the two garments
        hits = d.argmin(1).bincount(minlength=2)
        assert hits.min() >= 16, hits  # and both are drawn (about half each)


def test_time_shift_is_the_official_one():
    s = 0.3  # the official sampler: t' = s t / (1 + (s − 1) t)
    t = np.linspace(0.0, 1.0, DEFAULT_STEPS + 1)
    np.testing.assert_allclose(time_grid(DEFAULT_STEPS, DEFAULT_SHIFT), s * t / (1 + (s - 1) * t), atol=1e-12)
    assert DEFAULT_STEPS == 250 and SampleConfig().steps == 250 and SampleConfig().shift == DEFAULT_SHIFT
    ts = time_grid(10, DEFAULT_SHIFT)
    assert ts[0] == 0.0 and ts[-1] == 1.0 and np.all(np.diff(ts) > 0)
    assert np.diff(ts)[0] < np.diff(ts)[-1]  # more, finer steps at the noise end


# ----------------------------------------------------------------------------- Algorithm 1
def test_dps_step_with_a_quadratic_objective():
    g = torch.Generator().manual_seed(4)
    x, v, eps, y = (torch.randn(2, 30, 6, generator=g) for _ in range(4))
    t, t_next, eta = 0.3, 0.34, 0.2

    def guide(x1):  # one gradient step on L = ½ |X̂_1 − Y|²
        return x1 - eta * (x1 - y)

    out = E.dps_step(x, v, t, t_next, guide, eps)
    x1_hat, x0_hat = x + (1 - t) * v, x - t * v
    x1_new = x1_hat - eta * (x1_hat - y)
    expect = t_next * x1_new + (1 - t_next) * (math.sqrt(t_next) * x0_hat + math.sqrt(1 - t_next) * eps)
    torch.testing.assert_close(out, expect)
    # without guidance and re-noising the step is exactly Euler's
    torch.testing.assert_close(E.dps_step(x, v, t, t_next, lambda z: z, None), x + (t_next - t) * v)
    # the official variant blends the guided estimate with the unguided one by (1 − t) and does not re-noise
    blended = (1 - t) * x1_new + t * x1_hat
    torch.testing.assert_close(E.dps_step(x, v, t, t_next, guide, None, blend=True),
                               t_next * blended + (1 - t_next) * x0_hat)


def test_guide_moves_the_posterior_mean_by_the_expected_amount():
    """The paper's step on the EMD of squared distances to the estimate shifted by δ cm moves every
    particle by 2ηδ per gradient step, in cm, whatever the data-set scale."""
    from gp_data.train.data import Normalizer
    from gp_data.train.objectives import Projection

    norm = Normalizer(mean=np.array([1.0, 2.0, 3.0, 100.0, -5.0, 0.0]), std=np.array([50.0, 20.0, 30.0, 40.0, 10.0, 1.0]))
    x1 = torch.randn(1, 50, 6, generator=torch.Generator().manual_seed(5))
    cm = norm.denormalize(x1[0].numpy().astype(np.float64))
    delta = np.array([0.5, -1.0, 2.0])
    obj = E.Objective("emd", cm[:, 2:5] + delta, Projection.image(), method="exact", emd_p=2)
    eta = 0.05
    for opt_n in (1, 3):
        guide = E.Guide(obj, norm, EditConfig(update="paper", lr=eta, opt_n=opt_n), opt_n, eta, torch.device("cpu"))
        moved = norm.denormalize(guide(x1.clone())[0].numpy().astype(np.float64))
        shift = moved[:, 2:5] - cm[:, 2:5]
        expect = (1 - (1 - 2 * eta) ** opt_n) * delta  # the offset shrinks by 1 − 2η per step
        np.testing.assert_allclose(shift, np.broadcast_to(expect, shift.shape), atol=1e-3)
        np.testing.assert_allclose(moved[:, :2], cm[:, :2], atol=1e-3)  # u, v untouched by π_I
    # the official Adam variant: its first step moves every coordinate by lr (model units) towards Y
    adam = E.Guide(obj, norm, EditConfig(update="adam"), 1, 0.1, torch.device("cpu"))
    z = adam(x1.clone())
    step = (z - x1)[0, :, 2:5].numpy()
    np.testing.assert_allclose(np.abs(step), 0.1, atol=1e-4)
    assert (np.sign(step) == np.sign(delta)).all()


# ----------------------------------------------------------------------------- fixtures
def build(tmp, names, **config):
    """``gpdata build`` of some of the real draped fixtures (tests/data/sim) into ``tmp / "ds"``."""
    from gp_data.config import BuildConfig
    from gp_data.dataset.build import build_dataset

    raw = tmp / "raw"
    for n in names:
        shutil.copytree(SIM_ROOT / n, raw / n)
    build_dataset(raw, tmp / "ds", config=BuildConfig(**config), jobs=1, progress=False)
    return tmp / "ds"


@pytest.fixture(scope="module")
def one_garment(tmp_path_factory):
    """The real dress rand_R88D5W5AG0 built at <= 256 particles, and its particles (cm)."""
    ds = build(tmp_path_factory.mktemp("one"), ["rand_R88D5W5AG0"], max_particles=256, val_fraction=0.0)
    d = GarmentDataset(ds, split="all", normalize=False)
    assert len(d) == 1
    return ds, {"xyz": d.read(0)[:, 2:5].astype(np.float64), "caption": d.captions[0]}


# ----------------------------------------------------------------------------- paper defaults (items 1-6)
def test_keyword_subset_captions_in_training(one_garment):
    caption = "dress; with sleeves; fitted; long skirt; v-neck"
    phrases = set(caption.split("; "))
    noise = FlowNoise(seed=3, caption_subsets=True)
    seen = {noise.caption(e, 0, caption) for e in range(40)}
    assert len(seen) > 10  # a different subset most epochs
    for c in seen:
        assert c and set(c.split("; ")) <= phrases
    assert noise.caption(5, 0, caption) == noise.caption(5, 0, caption)  # a function of (seed, epoch, index)
    assert FlowNoise(seed=3).caption(5, 0, caption) == caption  # off: the full caption
    assert TrainConfig().caption_subsets and FlowNoise.from_config(TrainConfig()).caption_subsets
    ds, g = one_garment
    d = GarmentDataset(ds, split="all", noise=FlowNoise(seed=0, caption_subsets=True))
    full = set(g["caption"].split("; "))
    assert len(full) >= 4  # the builder's keyword phrases
    got = [d[Key(0, e)]["caption"] for e in range(12)]
    assert all(set(c.split("; ")) <= full for c in got) and len(set(got)) > 1


def test_default_architecture_is_the_papers():
    cfg = TrainConfig(model="xl", text_encoder="clip")
    assert (cfg.norm, cfg.swiglu, cfg.time_scale) == ("rms", True, 1.0)
    with torch.device("meta"):
        m = build_model(cfg, text_dim=768)
    blk = m.blocks[0]
    assert isinstance(blk.norm1, torch.nn.RMSNorm) and isinstance(blk.norm_c, torch.nn.RMSNorm)
    assert blk.mlp.swiglu and blk.mlp.fc2.in_features == 3072  # ⌊2/3 · 4 · 1152⌋
    assert m.t_embed.scale == 1.0 and not m.null_token  # CLIP: the empty caption, no null token
    t = torch.tensor([0.25])
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(128, dtype=torch.float32) / 128)
    torch.testing.assert_close(timestep_embedding(t), torch.cat([torch.cos(0.25 * freqs), torch.sin(0.25 * freqs)])[None])
    legacy = GPF(norm="layer", swiglu=False, time_scale=1000.0)
    assert isinstance(legacy.blocks[0].norm1, torch.nn.LayerNorm) and legacy.t_embed.scale == 1000.0


def test_format_1_checkpoints_load_as_the_model_they_were(tmp_path):
    cfg = {k: v for k, v in TrainConfig(swiglu=False).to_dict().items() if k not in ("norm", "time_scale")}
    path = tmp_path / "old.pt"
    torch.save({"format": "gp_data.train/1", "config": cfg, "step": 0, "model": {}, "normalizer": {},
                "text_dim": 0}, path)
    cfg = TrainConfig.from_dict(load_checkpoint(path)["config"])
    assert (cfg.norm, cfg.time_scale, cfg.null_mode, cfg.pad_mode) == ("layer", 1000.0, "learned", "batch")
    assert CHECKPOINT_FORMAT == "gp_data.train/2"


def test_text_schemes_clip_and_offline():
    assert (TrainConfig(text_encoder="clip").null_mode, TrainConfig(text_encoder="clip").pad_mode) == ("empty", "max")
    assert (TrainConfig().null_mode, TrainConfig().pad_mode) == ("learned", "batch")
    cfg = TrainConfig(null_caption="empty", pad_tokens="max", hash_dim=16)
    enc = HashText(cfg)
    caps = ["dress; fitted", "pants", "skirt; long"]
    tok, tmask, keep = condition(enc, cfg.null_mode, caps, torch.tensor([True, False, True]), "cpu")
    assert tok.shape == (3, 77, 16) and bool(tmask.all()) and bool(keep.all())  # 77 tokens, all attended
    empty, _ = enc.encode([""], "cpu")
    torch.testing.assert_close(tok[1], empty[0])  # the dropped caption is the empty caption's encoding
    torch.testing.assert_close(tok[0], enc.encode(["dress; fitted"], "cpu")[0][0])
    # learned mode: tokens kept, the row masked by keep (the model's null token)
    tok2, _, keep2 = condition(HashText(TrainConfig(hash_dim=16)), "learned", caps, torch.tensor([True, False, True]),
                               "cpu")
    assert tok2.shape[1] == 2 and keep2.tolist() == [True, False, True]
    # classifier-free guidance against the empty caption: v_u + s (v_c − v_u) with v_u of ""
    m = GPF(width=32, depth=1, heads=4, text_dim=16, null_token=False)
    for p in m.parameters():
        torch.nn.init.normal_(p, std=0.1)
    x, mask = torch.randn(3, 10, 6), torch.ones(3, 10, dtype=torch.bool)
    un = enc.encode([""] * 3, "cpu")
    v = guided_velocity(m, x, 0.4, mask, tok, tmask, keep, cfg_scale=3.0, uncond=un)
    tt = torch.full((3,), 0.4)
    vc, vu = m(x, tt, mask, tok, tmask), m(x, tt, mask, un[0], un[1])
    torch.testing.assert_close(v, vu + 3.0 * (vc - vu))


def test_training_with_the_empty_caption_scheme_and_validation_loss(tmp_path):
    names = sorted(p.name for p in SIM_ROOT.iterdir() if p.is_dir() and p.name != "rand_LFTCUPK1PE")
    ds = build(tmp_path, names, max_particles=128, val_fraction=0.5)
    assert len(GarmentDataset(ds, split="val")) >= 1
    cfg = TrainConfig(model="tiny", max_points=256, batch_particles=512, steps=4, warmup_steps=1, split="all",
                      null_caption="empty", pad_tokens="max", hash_dim=16, caption_dropout=0.5, quiet=True,
                      val_every=2, log_every=3, ckpt_every=100)
    train(ds, cfg, tmp_path / "run")
    import json

    log = [json.loads(ln) for ln in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [2, 3, 4] and [("val_loss" in r) for r in log] == [True, False, True]
    assert all(np.isfinite(r["val_loss"]) and r["val_loss"] > 0 for r in log if "val_loss" in r)
    run = load_run(tmp_path / "run")
    assert not run.model.null_token and not hasattr(run.model, "null_context")
    out = sample(tmp_path / "run", 32, SampleConfig(steps=3, cfg_scale=2.0, caption="dress"), write=False)
    assert np.isfinite(out["particles"]).all()


def test_editing_defaults():
    c = EditConfig()
    # the official code's Adam variant (measured best), its squared EMD, Algorithm 1's grid t = δ / T
    assert c.update == "adam" and c.emd_p == 2 and c.sampler.shift == 1.0
    assert E.LOSS_DEFAULTS["adam"]["emd"] == {"lr": 0.3, "opt_n": 2}
    assert E.LOSS_DEFAULTS["paper"]["emd"] == {"lr": 0.05, "opt_n": 2}
    assert E.LOSS_DEFAULTS["paper"]["chamfer"]["opt_n"] == 10
    assert c.replace(steps=40, stop_t=0.5).sampler.steps == 40


# ----------------------------------------------------------------------------- learning (last: the slowest)
def test_a_tiny_model_trained_on_one_garment_moves_samples_toward_it(one_garment, tmp_path):
    ds, g = one_garment
    cfg = TrainConfig(model="tiny", max_points=256, batch_particles=256, steps=200, warmup_steps=20,
                      lr=3e-3, ema_decay=0.95, caption_dropout=0.0, split="all", text_encoder="none",
                      ckpt_every=10_000, quiet=True, seed=0, val_every=0)
    train(ds, cfg.replace(steps=0), tmp_path / "init")
    train(ds, cfg, tmp_path / "run")
    n, xyz = len(g["xyz"]), g["xyz"]

    def cd(run):
        out = sample(run, n, steps=50, seed=7, n_samples=4, write=False)
        return np.mean([metrics.chamfer(p, xyz) for p in out["xyz"]])

    before, after = cd(tmp_path / "init"), cd(tmp_path / "run")
    print(f"Chamfer to the garment: untrained {before:.1f} cm², after 200 steps {after:.1f} cm²")
    assert after < before / 2, (before, after)  # measured 77.0 -> 27.2 cm² (2.8x) on this box
