"""Image and sketch conditioning of GPF on the real fixtures: renders through π_I and a view
(gp_data.train.views), PNG files in and out of a run's frame, the image tokens and their extra
cross-attention, init_from a text model, and a tiny model whose samples follow the picture."""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner
from conftest_train import make_dataset, one_torch_thread  # noqa: F401  (real fixtures; autouse fixture)
from scipy import ndimage

from gp_data.cli.main import main
from gp_data.train import views as V
from gp_data.train.config import SampleConfig, TrainConfig
from gp_data.train.data import GarmentDataset
from gp_data.train.models import build_model
from gp_data.train.sample import load_run, sample
from gp_data.train.train import init_weights, train

N = 128  # particles per garment: 4 of the 5 fixtures build at this size


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("image_data") / "ds", max_points=N)


@pytest.fixture(scope="module")
def garments(dataset):
    ds = GarmentDataset(dataset, split="all", normalize=False)
    return ds, [ds.read(i) for i in range(len(ds))]


def _iou(a, b) -> float:
    a, b = a > 0.5, b > 0.5
    return float((a & b).sum() / max(1, (a | b).sum()))


def test_renders_of_real_garments(garments):
    ds, G = garments
    n = ds.normalizer
    sil = V.ImageFrame.for_data(n.mean, n.std, ("front", "back"), 64, "silhouette")
    dep = V.ImageFrame.for_data(n.mean, n.std, ("front", "back"), 64, "depth")
    ske = V.ImageFrame.for_data(n.mean, n.std, ("front", "back"), 64, "sketch")
    for g in G:
        s, d, k = sil.render(g), dep.render(g), ske.render(g)
        assert s.shape == (2, 64, 64) and s.dtype == np.float32
        # the back view is the front view mirrored (orthographic, frame mirrored with it)
        assert np.mean(s[1] == s[0][:, ::-1]) > 0.98
        # every particle's pixel is covered; nothing is drawn far from the particles
        q = g[:, 2:5] @ V.view_matrix("front")
        b = sil.bounds[0]
        sx, sy = V.pixel_size(b, (64, 64))
        cols = np.floor((q[:, 0] - b[0]) / sx).astype(int)
        rows = np.floor((b[3] - q[:, 1]) / sy).astype(int)
        assert s[0][rows, cols].all()
        assert s[0].sum() < 0.5 * 64 * 64
        # depth is shaded exactly where the silhouette is, in [0.25, 1]
        assert np.array_equal(d > 0, s > 0) and d[d > 0].min() >= 0.25 and d.max() <= 1.0
        # the sketch: the silhouette's outline plus visible seams, all inside the silhouette
        assert (k <= s).all() and 0 < k.sum() < s.sum()
        outline = (s[0] > 0) & ~ndimage.binary_erosion(s[0] > 0, border_value=0)
        assert (k[0][outline] == 1).all()
    # moved to the wearer's left (+x), a garment appears right of centre from the front, left from the back
    moved = G[0].copy()
    moved[:, 2] += 15.0
    cols = np.arange(64)
    s = sil.render(moved)
    front, back = (float((s[k].sum(0) * cols).sum() / s[k].sum()) for k in range(2))
    assert front > 32 + 5 and back < 32 - 5, (front, back)
    # the garments differ in their pictures: each is its own best match
    S = [sil.render(g)[0] for g in G]
    for i in range(len(S)):
        assert np.argmax([_iou(S[i], S[j]) for j in range(len(S))]) == i


def test_png_into_the_frame(tmp_path, garments):
    ds, G = garments
    n = ds.normalizer
    frame = V.ImageFrame.for_data(n.mean, n.std, ("front", "back"), 32, "silhouette")
    img = frame.render(G[0])
    for k in range(2):  # a PNG with its bounds chunk comes back exactly
        V.write_png(tmp_path / f"v{k}.png", img[k], frame.bounds[k], frame.views[k])
        assert np.array_equal(V.read_image(tmp_path / f"v{k}.png", frame, k), img[k])
    # the same garment drawn in another extent and resolution lands in the same pixels of the frame
    big = V.ImageFrame.for_data(n.mean, n.std, ("front",), 128, "silhouette", extent=3.0)
    V.write_png(tmp_path / "big.png", big.render(G[0])[0], big.bounds[0])
    assert _iou(V.read_image(tmp_path / "big.png", frame, 0), img[0]) > 0.8
    # without a bounds chunk the picture is taken as framed already and resized
    V.write_png(tmp_path / "plain.png", np.kron(img[0], np.ones((4, 4))))
    assert np.array_equal(V.read_image(tmp_path / "plain.png", frame, 0) > 0.5, img[0] > 0.5)


def _cfg(**kw):
    return TrainConfig(**{**BASE, **kw})


BASE = {"model": "tiny", "max_points": N, "batch_particles": 4 * 2 * N, "repeat": 2, "warmup_steps": 20, "lr": 3e-3,
        "lr_schedule": "cosine", "ema_decay": 0.99, "split": "all", "quiet": True, "text_encoder": "none",
        "image_encoder": "cnn", "image_mode": "silhouette", "image_resolution": 32, "val_every": 0, "log_every": 50,
        "pairing": "ot", "seed": 0, "ckpt_every": 10**6, "keep_checkpoints": 0}
"""A tiny image-conditioned model without text on the 4 garments, in one batch of 2 draws each."""


def test_init_from_a_text_model_starts_as_that_model(dataset, tmp_path):
    text = _cfg(text_encoder="hash", image_encoder="none", steps=3, pairing="independent")
    train(dataset, text, tmp_path / "text")
    img_model = build_model(text.replace(image_encoder="cnn"), text_dim=64, image_kind="cnn")
    init_weights(img_model, tmp_path / "text")
    txt_model = load_run(tmp_path / "text", use_ema=False).model
    g = torch.Generator().manual_seed(0)
    x, t = torch.randn(2, 50, 6, generator=g), torch.rand(2, generator=g)
    mask = torch.ones(2, 50, dtype=torch.bool)
    tok, tmask = torch.randn(2, 3, 64, generator=g), torch.ones(2, 3, dtype=torch.bool)
    pics = (torch.rand(2, 2, 32, 32, generator=g), torch.ones(2, dtype=torch.bool))
    with torch.no_grad():
        a = txt_model(x, t, mask, tok, tmask)
        b = img_model.eval()(x, t, mask, tok, tmask, image=pics)
    # the extra cross-attention starts closed (zero output projection): the text model, exactly
    assert torch.equal(a, b) and a.abs().max() > 0
    # once open, the picture matters, and a dropped picture (keep False) does not
    for blk in img_model.blocks:
        torch.nn.init.normal_(blk.image_attn.proj.weight, std=0.5)
    other = torch.rand(2, 2, 32, 32, generator=g)
    drop = torch.zeros(2, dtype=torch.bool)
    with torch.no_grad():
        c1 = img_model(x, t, mask, tok, tmask, image=pics)
        c2 = img_model(x, t, mask, tok, tmask, image=(other, pics[1]))
        d1 = img_model(x, t, mask, tok, tmask, image=(pics[0], drop))
        d2 = img_model(x, t, mask, tok, tmask, image=(other, drop))
    assert (c1 - c2).abs().max() > 0.01 * c1.abs().max() and torch.equal(d1, d2)
    assert torch.equal(d1, img_model(x, t, mask, tok, tmask))  # no picture at all = a dropped one
    with pytest.raises(Exception, match="no parameter"):
        init_weights(torch.nn.Linear(3, 3), tmp_path / "text")


def test_image_condition_steers_samples(dataset, garments, tmp_path):
    """A tiny image-conditioned model (no text) trained 300 steps on 4 real garments: a sample drawn
    with garment i's silhouettes is more like garment i than like any other (silhouette IoU)."""
    _, G = garments
    run_dir = tmp_path / "run"
    train(dataset, _cfg(steps=300), run_dir)
    run = load_run(run_dir)
    frame = run.image_frame
    pics = [frame.render(g) for g in G]
    ious = []
    for i, g in enumerate(G):
        s = sample(run_dir, len(g), SampleConfig(steps=40, shift=1.0, image=pics[i], n_samples=2, seed=i),
                   write=False, run=run)
        rs = [frame.render(p)[0] for p in s["particles"]]
        ious.append([np.mean([_iou(r, pics[j][0]) for r in rs]) for j in range(len(G))])
    ious = np.array(ious)
    assert (np.argmax(ious, axis=1) == np.arange(len(G))).all(), ious.round(3)
    # gpdata sample --image: a particle file renders the same pictures as the library (same samples),
    # and the condition PNGs it writes, fed back per view, do too
    out = tmp_path / "cli"
    r = CliRunner().invoke(main, ["sample", str(run_dir), str(out), "--n-points", str(len(G[1])), "--steps", "40",
                                  "--shift", "1", "--seed", "1", "--image", str(dataset), "--quiet"])
    assert r.exit_code == 0, r.output
    lib = sample(run_dir, len(G[1]), SampleConfig(steps=40, shift=1.0, image=pics[0], seed=1), write=False, run=run)
    pq = pytest.importorskip("pyarrow.parquet")
    t = pq.read_table(out / "sample.parquet")
    assert np.allclose(t.column("x").to_numpy(), lib["xyz"][0][:, 0], atol=1e-4)
    r = CliRunner().invoke(main, ["sample", str(run_dir), str(tmp_path / "cli2"), "--n-points", str(len(G[1])),
                                  "--steps", "40", "--shift", "1", "--seed", "1", "--image", str(out / "condition_0.png"),
                                  "--image", str(out / "condition_1.png"), "--quiet"])
    assert r.exit_code == 0, r.output
    assert np.allclose(pq.read_table(tmp_path / "cli2" / "sample.parquet").column("x").to_numpy(),
                       t.column("x").to_numpy(), atol=1e-4)
    r = CliRunner().invoke(main, ["sample", str(run_dir), str(tmp_path / "cli3"), "--n-points", "10",
                                  "--image", str(out / "condition_0.png")])
    assert r.exit_code != 0 and "one picture per view" in r.output


def test_vision_model_slot_and_auto(dataset, tmp_path):
    """``auto`` takes a local vision model when its folder exists (here a real, randomly initialised
    transformers DINOv2, saved to disk), the trainable CNN otherwise; both train, save and sample."""
    transformers = pytest.importorskip("transformers")
    from gp_data.train.checkpoint import load_checkpoint
    from gp_data.train.image import image_kind

    folder = tmp_path / "dinov2-tiny"
    cfg = transformers.Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                                    image_size=56, patch_size=14)
    transformers.Dinov2Model(cfg).save_pretrained(folder)
    transformers.BitImageProcessor(size={"shortest_edge": 56}, crop_size={"height": 56, "width": 56}).save_pretrained(folder)
    assert image_kind(_cfg(image_encoder="auto", image_model_path=str(tmp_path / "missing"))) == "cnn"
    vis = _cfg(image_encoder="auto", image_model_path=str(folder), steps=2, image_mode="depth",
               image_attention="shared")
    assert image_kind(vis) == "vision"
    train(dataset, vis, tmp_path / "run")
    ck = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert ck["image_kind"] == "vision" and ck["image_dim"] == 32 and ck["image_frame"]["mode"] == "depth"
    assert "image_tokens.encoder.weight" in ck["model"]  # the projection of the 32-d DINOv2 tokens
    s = sample(tmp_path / "run", 64, SampleConfig(steps=3, image=(str(dataset),), cfg_scale=2.0), write=False)
    assert s["xyz"].shape == (1, 64, 3) and np.isfinite(s["xyz"]).all()
