"""The rough edges a new user hits (issue 14), each checked by running gpdata the way the user did."""
from __future__ import annotations

import json
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import click
import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from conftest import DATA, SIM_FIXTURES, SPEC_FIXTURES

from gp_data.cli.main import main

REPO = Path(__file__).resolve().parent.parent


def run(*args, ok: bool | None = None):
    """gpdata ARGS in-process; stdout and stderr apart; ``ok`` asserts the exit code."""
    r = CliRunner().invoke(main, [str(a) for a in args])
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception  # a traceback would have reached the user
    if ok is True:
        assert r.exit_code == 0, r.output + r.stderr
    elif ok is False:
        assert r.exit_code != 0, r.output + r.stderr
    return r


PYTHON_ARGUMENT = re.compile(r"\b[a-z_]+=(True|False|\()|\b[a-z]+_[a-z_]+ \(--")  # resume=True, out_dir (--out)


def one_line_error(r) -> str:
    """The one ``error:`` line of a failed command; it names flags, never the library's Python arguments."""
    assert r.exit_code == 1 and "Traceback" not in r.output + r.stderr, r.output + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, r.stderr
    assert not PYTHON_ARGUMENT.search(lines[0]), lines[0]
    return lines[0]


def flags_named(text: str) -> set[str]:
    return set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", text))


def option_flags(name: str) -> set[str]:
    return {o for p in main.commands[name].params if isinstance(p, click.Option) for o in p.opts}


@pytest.fixture(scope="module")
def ds(tmp_path_factory) -> Path:
    """`gpdata build tests/data DS`: 9 real garments (5 draped, 4 patterns), a third of them held out."""
    tmp = tmp_path_factory.mktemp("ux")
    (tmp / "c.json").write_text(json.dumps({"val_fraction": 0.3}))
    run("build", DATA, tmp / "ds", "--config", tmp / "c.json", "--quiet", "--jobs", "2", ok=True)
    return tmp / "ds"


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """The draped fixtures at <= 256 particles (for training)."""
    tmp = tmp_path_factory.mktemp("ux_small")
    cfg = tmp / "build.json"
    cfg.write_text(json.dumps({"max_particles": 256}))
    run("build", DATA / "sim", tmp / "ds", "--config", cfg, "--quiet", ok=True)
    return tmp / "ds"


@pytest.fixture(scope="module")
def run_dir(small, tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    tmp = tmp_path_factory.mktemp("ux_run")
    cfg = tmp / "train.json"
    cfg.write_text(json.dumps({"train": {"model": "tiny", "max_points": 256, "batch_particles": 1024, "steps": 4,
                                         "warmup_steps": 1, "num_workers": 0, "log_every": 1, "ckpt_every": 100,
                                         "text_encoder": "hash", "hash_dim": 16, "split": "all"}}))
    r = run("train", small, "--config", cfg, "--out", tmp / "run", "--quiet", ok=True)
    assert r.stdout.startswith("step 4, loss ")
    return tmp / "run"


# ----------------------------------------------------------------------------- 1. empty input
def test_empty_build_fails_unless_allowed_and_validates(tmp_path):
    (tmp_path / "e").mkdir()
    err = one_line_error(run("build", tmp_path / "e", tmp_path / "out", "--quiet"))
    assert "no garment folders found" in err and "pass --allow-empty to write an empty data set" in err
    assert not (tmp_path / "out").exists()  # nothing written
    run("build", tmp_path / "e", tmp_path / "out", "--quiet", "--allow-empty", ok=True)
    r = run("validate", tmp_path / "out", "--quiet", ok=True)
    assert r.stdout.startswith("VALID")


def test_build_with_no_ok_garment_exits_1(tmp_path):
    g = tmp_path / "raw" / SIM_FIXTURES[0].name
    shutil.copytree(SIM_FIXTURES[0], g)
    (g / f"{g.name}_specification.json").write_text("{")
    r = run("build", tmp_path / "raw", tmp_path / "out", "--quiet")
    assert r.exit_code == 1 and "1 garments (failed 1" in r.output
    assert "is empty: no garment" in one_line_error(r) and "--allow-empty" in r.stderr
    assert "failed (bad_json): " + g.name in r.stderr and "list them all" in r.stderr  # which one; all of them
    run("build", tmp_path / "raw", tmp_path / "out2", "--quiet", "--allow-empty", ok=True)


def test_validate_of_a_zero_garment_filter_result(ds, tmp_path):
    r = run("filter", ds, tmp_path / "none", "--min-particles", 10**9, "--quiet", ok=True)
    assert r.stdout.startswith("kept 0/9 garments")
    assert run("validate", tmp_path / "none", "--quiet", ok=True).output.startswith("VALID")


def test_symlinked_garment_folders_are_followed_or_reported(tmp_path):
    raw = tmp_path / "raw"
    (raw / "real").mkdir(parents=True)
    shutil.copytree(SPEC_FIXTURES[0], raw / "real" / SPEC_FIXTURES[0].name)
    (raw / "alias").symlink_to(raw / "real", target_is_directory=True)  # inside the root: the same garment
    (raw / "loop").symlink_to(raw, target_is_directory=True)  # a cycle must not hang the discovery
    (raw / "sim").symlink_to(DATA / "sim", target_is_directory=True)  # outside the root: reported
    r = run("build", raw, tmp_path / "out", "--quiet", ok=True)
    g = pq.read_table(tmp_path / "out" / "garments.parquet",
                      columns=["garment", "source", "status", "category"]).to_pylist()
    name = SPEC_FIXTURES[0].name
    # the real folder and the link to it, once each (not once more through the loop), one identical-input group
    assert sorted((x["source"], x["garment"]) for x in g if x["status"] == "ok") == [
        (f"alias/{name}", name), (f"real/{name}", f"{name}~2")]
    info = json.loads((tmp_path / "out" / "dataset.json").read_text())
    assert info["duplicates"]["identical_inputs"]["list"] == [[name, f"{name}~2"]]
    bad = [x for x in pq.read_table(tmp_path / "out" / "garments.parquet").to_pylist() if x["status"] != "ok"]
    assert [(x["garment"], x["category"]) for x in bad] == [("sim", "outside_root")]
    assert f"not followed" in bad[0]["message"] and f"build {(DATA / 'sim').resolve()} itself" in bad[0]["message"]
    assert "failed (outside_root): sim" in r.stderr and "list them all: duckdb" in r.stderr
    assert "symbolic links that leave the input folder are not followed" in r.stderr


def test_a_raw_folder_holding_only_a_link_to_the_garments(tmp_path):
    """The user's steps: `ln -s .../garmentcode-sim raw/sim && gpdata build raw out`: not a silent 0."""
    (tmp_path / "raw").mkdir()
    (tmp_path / "raw" / "sim").symlink_to(DATA / "sim", target_is_directory=True)
    r = run("build", tmp_path / "raw", tmp_path / "out", "-q")
    assert "is empty: no garment" in one_line_error(r) and "--allow-empty" in r.stderr
    assert r.stdout.startswith("1 garments (failed 1, filtered 0, ok 0) — outside_root 1")
    assert "failed (outside_root): sim" in r.stderr and "gpdata build TARGET OUT" in r.stderr


# ----------------------------------------------------------------------------- 2. no train garments
def test_train_on_a_set_without_train_garments(small, tmp_path):
    pytest.importorskip("torch")
    run("filter", small, tmp_path / "val", "--split", "val", "--quiet", ok=True)
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": {"model": "tiny", "steps": 1, "num_workers": 0}}))
    err = one_line_error(run("train", tmp_path / "val", "--config", cfg, "--out", tmp_path / "run", "--quiet"))
    assert f"no train-split garments in {tmp_path / 'val'}" in err


# ----------------------------------------------------------------------------- 3 + 13. show
def _png_ok(path: Path):
    from PIL import Image

    assert stat.S_IMODE(path.stat().st_mode) == 0o644 & ~_umask()
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] > 300


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_show_data_set_folder_garment_and_unknown_id(ds, tmp_path):
    first_ok = pq.read_table(ds / "garments.parquet", columns=["garment"]).column("garment")[0].as_py()
    r = run("show", ds, "--png", tmp_path / "a.png", ok=True)
    assert r.stdout.startswith(f"{first_ok} (ds): ")
    _png_ok(tmp_path / "a.png")
    gid = SIM_FIXTURES[-1].name
    r = run("show", ds, "--garment", gid, "--png", tmp_path / "b.png", ok=True)
    n = pq.read_table(ds / "garments.parquet", filters=[("garment", "=", gid)]).column("n_particles")[0].as_py()
    assert r.stdout.startswith(f"{gid} (ds): {n} particles")
    err = one_line_error(run("show", ds, "--garment", "nope", "--png", tmp_path / "c.png"))
    ids = pq.read_table(ds / "garments.parquet", columns=["garment"]).column("garment").to_pylist()
    assert "'nope'" in err and ", ".join(ids[:5]) + ", ... (9 in all)" in err
    assert not (tmp_path / "c.png").exists()


def test_show_shard_title_is_the_garment_id(ds, tmp_path):
    shard = next((ds / "particles").glob("*.parquet"))
    r = run("show", shard, "--png", tmp_path / "s.png", ok=True)
    first = pq.read_table(shard, columns=["garment"]).column("garment")[0].as_py()
    assert r.stdout.startswith(f"{first}: ") and "part-" not in r.stdout.split(":")[0]
    err = one_line_error(run("show", shard, "--garment", "nope", "--png", tmp_path / "t.png"))
    assert "'nope'" in err and f"the file holds {first}" in err


def test_show_and_recover_pngs_are_0644(tmp_path):
    run("particles", SIM_FIXTURES[0], tmp_path / "g", ok=True)
    run("show", tmp_path / "g", "--png", tmp_path / "show.png", ok=True)
    run("recover", tmp_path / "g" / "particles.parquet", "--png", tmp_path / "rec.png", "--quiet", ok=True)
    for p in ("show.png", "rec.png"):
        _png_ok(tmp_path / p)


def test_show_a_folder_of_garments_says_what_it_holds(tmp_path):
    err = one_line_error(run("show", DATA, "--png", tmp_path / "x.png"))
    assert "holds 9 garment folder(s)" in err and "gpdata build" in err


# ----------------------------------------------------------------------------- 4 + 3 + 7: sample, edit
def test_sample_refuses_a_non_empty_folder_and_overwrites_cleanly(run_dir, tmp_path, monkeypatch):
    out = tmp_path / "samples"
    r = run("sample", run_dir, out, "--n-points", 64, "--steps", 3, "--n-samples", 3, "--quiet", ok=True)
    assert r.stderr == ""  # --quiet: no bar
    assert sorted(p.name for p in out.iterdir()) == ["sample.parquet"] + [f"sample_{k:05d}.ply" for k in range(3)]
    err = one_line_error(run("sample", run_dir, out, "--n-points", 64, "--steps", 3))
    assert "not empty" in err and flags_named(err) <= option_flags("sample") and "--overwrite" in err
    monkeypatch.setattr("gp_data.progress.DELAY_S", 0.0)  # bars wait 1 s; these 3 steps take less
    r = run("sample", run_dir, out, "--n-points", 64, "--steps", 3, "--overwrite", ok=True)
    assert "sample: 100%" in r.stderr and "3/3" in r.stderr  # the progress bar over the Euler steps
    assert sorted(p.name for p in out.iterdir()) == ["sample.parquet", "sample_00000.ply"]  # no stale files
    (out / "notes.txt").write_text("mine")
    assert "notes.txt" in one_line_error(run("sample", run_dir, out, "--n-points", 64, "--overwrite", "-q"))
    assert (out / "notes.txt").read_text() == "mine"
    # show opens the sample output folder (sample.parquet), titled by the sample's id
    (out / "notes.txt").unlink()
    r = run("show", out, "--png", tmp_path / "sample.png", ok=True)
    assert r.stdout.startswith("sample_00000: 64 particles")


def test_edit_silhouette_with_bounds_garment_and_n_samples(run_dir, small, tmp_path):
    from PIL import Image

    mask = np.zeros((64, 48), np.uint8)
    mask[8:56, 12:36] = 255
    Image.fromarray(mask, mode="L").save(tmp_path / "mask.png")  # a plain PNG: no gp_data:bounds chunk
    args = ["edit", run_dir, tmp_path / "e", "--task", "silhouette", "--observation", tmp_path / "mask.png",
            "--n-points", 64, "--steps", 4, "--quiet"]
    err = one_line_error(run(*args))
    assert "--bounds" in err and flags_named(err) <= option_flags("edit")
    r = run(*args, "--bounds", "-40,40,-20,140", "--n-samples", 2, ok=True)
    assert "2 sample(s)" in r.output
    assert len(pq.read_table(tmp_path / "e" / "edit.parquet").column("garment").unique()) == 2
    assert "not empty" in one_line_error(run(*args, "--bounds", "-40,40,-20,140"))
    run(*args, "--bounds", "-40,40,-20,140", "--overwrite", ok=True)
    assert not (tmp_path / "e" / "edit_00001.ply").exists()  # the earlier second sample is gone
    shard = next((small / "particles").glob("*.parquet"))
    gid = pq.read_table(shard, columns=["garment"]).column("garment").to_pylist()[-1]
    r = run("edit", run_dir, tmp_path / "p", "--task", "pattern", "--observation", shard, "--garment", gid,
            "--n-points", 64, "--steps", 4, "--quiet", ok=True)
    assert json.loads((tmp_path / "p" / "edit.json").read_text())["observation"]["garment"] == gid


def test_show_run_draws_the_loss_curve(run_dir, tmp_path):
    from gp_data.analysis.show import read_log

    r = run("show", run_dir, "--png", tmp_path / "loss.png", ok=True)
    assert "loss curve" in r.output
    _png_ok(tmp_path / "loss.png")
    curves = read_log(run_dir)
    assert curves["step"].tolist() == [1, 2, 3, 4] and np.isfinite(curves["loss"]).all()


def test_training_logs_validation_loss_and_tensorboard(tmp_path):
    """Item 8: a run with val garments logs `val_loss`; TensorBoard (when installed) holds the same curves;
    `gpdata show RUN` draws both (every logged step on the training curve)."""
    pytest.importorskip("torch")
    (tmp_path / "b.json").write_text(json.dumps({"max_particles": 256, "val_fraction": 0.4}))
    run("build", DATA / "sim", tmp_path / "ds", "--config", tmp_path / "b.json", "-q", ok=True)
    assert json.loads((tmp_path / "ds" / "dataset.json").read_text())["counts"]["split"]["val"] >= 1
    (tmp_path / "t.json").write_text(json.dumps({"train": {
        "model": "tiny", "max_points": 256, "batch_particles": 1024, "steps": 4, "warmup_steps": 1,
        "num_workers": 0, "log_every": 1, "val_every": 2, "text_encoder": "hash", "hash_dim": 16}}))
    run("train", tmp_path / "ds", "--config", tmp_path / "t.json", "--out", tmp_path / "run", "-q", ok=True)
    log = [json.loads(ln) for ln in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4] and [("val_loss" in r) for r in log] == [False, True, False, True]
    from gp_data.analysis.show import read_log

    curves = read_log(tmp_path / "run")
    assert curves["step"].tolist() == [1, 2, 3, 4] and curves["val_step"].tolist() == [2, 4]
    assert "loss curve" in run("show", tmp_path / "run", "--png", tmp_path / "loss.png", ok=True).output
    ea = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    acc = ea.EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    acc.Reload()
    assert {"train/loss", "val/loss"} <= set(acc.Tags()["scalars"])
    assert [(e.step, e.value) for e in acc.Scalars("train/loss")] == [
        (r["step"], pytest.approx(r["loss"], rel=1e-6)) for r in log]
    assert [(e.step, e.value) for e in acc.Scalars("val/loss")] == [
        (r["step"], pytest.approx(r["val_loss"], rel=1e-6)) for r in log if "val_loss" in r]


def test_a_refused_training_start_leaves_no_folder(small, tmp_path):
    pytest.importorskip("torch")
    run("filter", small, tmp_path / "none", "--max-particles", 0, "-q", ok=True)  # 0 garments, no statistics
    (tmp_path / "t.json").write_text(json.dumps({"train": {"model": "tiny", "steps": 1, "num_workers": 0}}))
    one_line_error(run("train", tmp_path / "none", "--config", tmp_path / "t.json", "--out", tmp_path / "run", "-q"))
    assert not (tmp_path / "run").exists()


def test_tiny_config_fits_a_laptop_and_the_docs_say_how_to_shorten_it():
    """Item 8: configs/tiny.json trains in the training process (DataLoader workers compete with the
    model for a laptop's cores; docs/training.md has the figure) and docs/training.md shows --steps."""
    from gp_data.train.config import TrainConfig

    cfg = TrainConfig.load(REPO / "configs" / "tiny.json")
    assert cfg.num_workers == 0 and cfg.val_every > 0 and cfg.tensorboard
    doc = (REPO / "docs" / "training.md").read_text()
    assert re.search(r"gpdata train \S+ --config configs/tiny\.json --out \S+ --steps \d+", doc)
    assert "`--steps N` overrides" in doc and "val_loss" in doc and "tensorboard --logdir" in doc
    assert "--steps" in run("train", "--help", ok=True).output


# ----------------------------------------------------------------------------- 5 + 6. errors, help, options
def test_error_messages_name_only_flags_that_exist(ds, tmp_path, run_dir):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("x")
    err = one_line_error(run("filter", ds, tmp_path / "busy"))
    assert "--overwrite" in err and "--resume" not in err and "resume=True" not in err
    assert flags_named(err) <= option_flags("filter")
    err = one_line_error(run("build", DATA, tmp_path / "busy", "-q"))
    assert {"--resume", "--overwrite"} <= flags_named(err) <= option_flags("build")
    cfg = run_dir / "config.json"
    train_cfg = tmp_path / "t.json"
    train_cfg.write_text(json.dumps({"train": json.loads(cfg.read_text())["train"]}))
    err = one_line_error(run("train", ds, "--config", train_cfg, "--out", run_dir, "-q"))
    assert "pass --resume to continue it, or a new --out" in err and flags_named(err) <= option_flags("train")
    err = one_line_error(run("filter", ds, tmp_path / "busy"))
    assert "pass --overwrite to replace it" in err


def test_command_line_message_keeps_only_the_flags():
    from gp_data.errors import command_line_message

    assert command_line_message("pass resume=True (--resume) to finish it, or overwrite=True (--overwrite)") == \
        "pass --resume to finish it, or --overwrite"
    assert command_line_message("its extent: bounds=(left, right, bottom, top) (gpdata edit --bounds L,R,B,T) [m.png]") \
        == "its extent: --bounds L,R,B,T [m.png]"
    assert command_line_message("or a new out_dir (--out)") == "or a new --out"
    kept = "choose another split (--split train / all); max_points=8192 [a_b.json at x]"
    assert command_line_message(kept) == kept


def _walk(cmd: click.Command, path: tuple[str, ...] = ()):
    yield path, cmd
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _walk(sub, (*path, name))


def test_every_option_has_help_and_every_help_an_example():
    walked = list(_walk(main))
    assert {p[0] for p, _ in walked if p} == set(main.commands) and len(walked) > 10
    missing = [f"gpdata {' '.join(path)} {p.opts[0]}" for path, cmd in walked for p in cmd.params
               if isinstance(p, click.Option) and not (p.help or "").strip()]
    assert missing == []
    assert [path for path, cmd in walked if not (cmd.help or "").strip()] == []
    for path, cmd in walked:
        text = run(*path, "--help", ok=True).output
        assert "Example" in text, path
        for o in cmd.params:  # each option's help is what --help prints for it
            if isinstance(o, click.Option) and not o.hidden:
                words = o.help.split()[:3]
                assert re.search(r"\s+".join(map(re.escape, words)), text), (path, o.opts, words)


def test_quiet_wherever_there_is_long_work():
    for name in ("build", "filter", "validate", "recover", "train", "sample", "edit", "eval"):
        assert "--quiet" in option_flags(name), name


def test_filter_status_default_keeps_every_status(tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(SPEC_FIXTURES[0], raw / SPEC_FIXTURES[0].name)
    bad = raw / "broken"
    shutil.copytree(SPEC_FIXTURES[1], bad)
    for f in bad.iterdir():
        f.rename(bad / f.name.replace(SPEC_FIXTURES[1].name, "broken"))
    (bad / "broken_specification.json").write_text("[]")
    run("build", raw, tmp_path / "ds", "-q", ok=True)
    assert "default: every status" in run("filter", "--help").output
    r = run("filter", tmp_path / "ds", tmp_path / "all", "-q", ok=True)
    assert r.stdout.startswith("kept 2/2 garments")
    r = run("filter", tmp_path / "ds", tmp_path / "ok", "--status", "ok", "-q", ok=True)
    assert r.stdout.startswith("kept 1/2")


def test_particles_takes_a_config_and_build_a_chunk_size(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("density_cm2: 20.0\n")
    fine = json.loads(run("particles", SIM_FIXTURES[0], tmp_path / "a", "--json", ok=True).output)
    coarse = json.loads(run("particles", SIM_FIXTURES[0], tmp_path / "b", "--config", cfg, "--json", ok=True).output)
    assert coarse["n_particles"] < 0.5 * fine["n_particles"]
    # the command line wins over the file
    same = json.loads(run("particles", SIM_FIXTURES[0], tmp_path / "c", "--config", cfg, "--density", 5.4,
                          "--json", ok=True).output)
    assert same["n_particles"] == fine["n_particles"]
    run("build", DATA / "specs", tmp_path / "d1", "-q", ok=True)
    run("build", DATA / "specs", tmp_path / "d2", "-q", "--chunk-size", 1, ok=True)
    assert (tmp_path / "d1" / "dataset.json").read_bytes() == (tmp_path / "d2" / "dataset.json").read_bytes()


# ----------------------------------------------------------------------------- 7. progress and output
def test_resumed_build_bar_counts_the_whole_build(tmp_path):
    """An interrupted build (killed after its first chunk) resumes with a bar whose counts match the summary."""
    raw = tmp_path / "raw"
    raw.mkdir()
    for f in SPEC_FIXTURES[:3]:
        shutil.copytree(f, raw / f.name)
    out = tmp_path / "out"
    code = ("import sys, gp_data.dataset.build as b\n"
            "orig = b.process_chunk\n"
            "def one(i, *a):\n"
            "    s = orig(i, *a)\n"
            "    if i == 1: import os; os._exit(9)\n"
            "    return s\n"
            "b.process_chunk = one\n"
            f"b.build_dataset({str(raw)!r}, {str(out)!r}, chunk_size=1, progress=False)\n")
    p = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(REPO)}, check=False,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 9, p.stderr[-2000:]
    assert (out / ".staging" / "chunk-00000.json").is_file() and not (out / "dataset.json").exists()
    r = run("build", raw, out, "--resume", ok=True)
    final = [seg for seg in re.split(r"[\r\n]", r.stderr) if "build" in seg and "ok=" in seg][-1]
    assert "3/3" in final and "ok=3" in final, r.stderr
    assert r.stdout.startswith("3 garments (failed 0, filtered 0, ok 3)")


def test_eval_defaults_to_val_prints_pattern_figures_and_no_bars_for_short_work(run_dir, ds, small, tmp_path):
    run("sample", run_dir, tmp_path / "s", "--n-points", 64, "--steps", 2, "--n-samples", 2, "-q", ok=True)
    r = run("eval", tmp_path / "s", ds, "--n-points", 64, ok=True)
    n_val = json.loads((ds / "dataset.json").read_text())["counts"]["split"]["val"]
    assert n_val >= 1
    assert f"(2 generated vs {n_val} reference" in r.output
    assert "pattern round trip, generated:" in r.output and "pattern round trip, reference:" in r.output
    assert r.stderr == ""  # sub-second work: no progress bars
    r = run("eval", tmp_path / "s", ds, "--n-points", 64, "--split", "all", "--json", "-q", ok=True)
    assert json.loads(r.stdout)["n_reference"] == 9
    info = json.loads((small / "dataset.json").read_text())
    assert info["counts"]["split"]["val"] == 0  # the draped fixtures are all train garments: a clear error
    assert "no val-split garments in" in one_line_error(run("eval", tmp_path / "s", small, "-q"))


def test_torchrun_style_entry_point_prints_the_summary_line(run_dir, small, tmp_path):
    cfg = tmp_path / "t.json"
    cfg.write_text(json.dumps({"train": {**json.loads((run_dir / "config.json").read_text())["train"], "steps": 1}}))
    p = subprocess.run([sys.executable, "-m", "gp_data.train.train", str(small), "--config", str(cfg), "--out",
                        str(tmp_path / "r"), "--quiet", "--device", "cpu"], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=300, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    last = p.stdout.strip().splitlines()[-1]
    assert last.startswith("step 1, loss ") and "1 process(es)" in last and not last.startswith("{")
    p = subprocess.run([sys.executable, "-m", "gp_data.train.train", str(small), "--config", str(cfg), "--out",
                        str(tmp_path / "r"), "--quiet", "--device", "cpu"], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=300, check=False)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr[-2000:]
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "pass --resume" in err[0] and not PYTHON_ARGUMENT.search(err[0]), p.stderr


def test_pytest_q_prints_no_caption_table():
    if not (REPO.parent / "shared" / "data" / "gcd-specs").is_dir():
        pytest.skip("../shared/data/gcd-specs not present (the table's test skips too)")
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        "tests/test_captions.py::test_phrase_frequencies_over_shared_specs"], cwd=REPO,
                       capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stdout[-2000:]
    assert "phrase frequencies" not in p.stdout and len(p.stdout.splitlines()) < 10


def test_no_test_prints_past_pytest_capture():
    """Item 7: under `pytest -q` a test's prints are shown with its failure only; none bypasses the capture."""
    bypass = re.compile(r"cap(sys|fd)\.disabled\(|sys\.__std(out|err)__|/dev/tty")
    own = Path(__file__).name
    hits = [f"{f.name}:{k}" for f in sorted((REPO / "tests").glob("*.py")) if f.name != own
            for k, line in enumerate(f.read_text().splitlines(), 1) if bypass.search(line)]
    assert hits == []


# ----------------------------------------------------------------------------- 14. CI installs what the tests need
def test_ci_installs_chromium_and_the_test_extras():
    import tomllib

    ci = (REPO / ".ci" / "run").read_text()
    assert re.search(r"apt-get update\b", ci) and re.search(r"apt-get install -y( -q)? chromium\b", ci)
    assert 'export CI="${CI:-true}"' in ci and '".[test,train]"' in ci
    extra = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]["test"]
    names = {re.split(r"[<>=\[ ]", x)[0] for x in extra}
    assert {"datasets", "tensorboard", "duckdb", "pytest"} <= names


@pytest.mark.parametrize("browser", ["none", "does_not_start"])
def test_report_test_fails_not_skips_under_ci_without_a_browser(tmp_path, browser):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    if browser == "does_not_start":
        (bin_dir / "chromium").write_text("#!/bin/sh\necho 'cannot open display' >&2\nexit 1\n")
        (bin_dir / "chromium").chmod(0o755)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_report_chromium.py"]
    for ci, want in (("true", "2 errors"), ("", "2 skipped")):
        p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300, check=False,
                           env={**os.environ, "CI": ci, "PATH": str(bin_dir), "PYTHONPATH": str(REPO)})
        last = p.stdout.strip().splitlines()[-1]
        assert want in last and (ci == "" or ("skipped" not in last and p.returncode == 1)), p.stdout[-2000:]


# ----------------------------------------------------------------------------- 9. Hugging Face card
def test_build_writes_a_dataset_card_that_datasets_loads(ds, tmp_path):
    datasets = pytest.importorskip("datasets")
    card = (ds / "README.md").read_text()
    head = card.split("---")[1]
    import yaml

    meta = yaml.safe_load(head)
    assert [c["config_name"] for c in meta["configs"]] == ["particles", "garments", "panels", "patterns", "stitches"]
    assert meta["license"] == "cc-by-4.0"
    info = json.loads((ds / "dataset.json").read_text())
    assert f"| garments | {info['counts']['garments']} (ok 9" in card and "CC BY 4.0" in card
    # a cache of this test's own: datasets keys its cache by folder name and configs, not by content
    load = lambda *a, **kw: datasets.load_dataset(str(ds), *a, split="full", cache_dir=str(tmp_path / "hf"), **kw)
    parts = load()
    assert parts.num_rows == info["counts"]["particles"]
    assert parts.column_names == ["garment", "panel", "u", "v", "x", "y", "z", "boundary"]
    g = load("garments")
    assert g.num_rows == 9 and sum(s == "val" for s in g["split"]) == info["counts"]["split"]["val"]
    for name in ("panels", "patterns", "stitches"):
        n = pq.read_metadata(ds / f"{name}.parquet").num_rows
        assert load(name).num_rows == n, name


# ----------------------------------------------------------------------------- 10. Python API
def test_public_api_mirrors_the_cli(ds, tmp_path):
    import gp_data

    assert set(gp_data.COMMANDS) == set(main.commands)
    assert set(gp_data.__all__) == {"BuildConfig", "ConfigError", "GPDataError", "GarmentError", "__version__",
                                    *gp_data._API}
    for cmd, name in gp_data.COMMANDS.items():
        assert callable(getattr(gp_data, name)), (cmd, name)
    s = gp_data.filter(ds, tmp_path / "f", max_particles=4000)
    cli = run("filter", ds, tmp_path / "g", "--max-particles", 4000, "-q", ok=True)
    assert cli.output.startswith(f"kept {s.garments}/9 garments")
    assert (tmp_path / "f" / "dataset.json").read_bytes() == (tmp_path / "g" / "dataset.json").read_bytes()
    gid = SIM_FIXTURES[0].name
    t = gp_data.read(ds, garment=gid)
    assert set(t.column("garment").to_pylist()) == {gid}
    r = gp_data.particles(SIM_FIXTURES[0])
    assert r.status == "ok" and len(r.particles) == t.num_rows
    assert gp_data.validate(ds, sample=0, progress=False)["ok"]


def test_api_defaults_are_the_options_defaults():
    """Items 10 and 11: an API argument named as a command's option has the option's default
    (``gp_data.evaluate`` scores against ``val`` like ``gpdata eval``)."""
    import inspect

    import gp_data

    def cli_default(p: click.Option):
        d = p.default
        if type(d).__name__ == "Sentinel" or d is None:  # click's "no default"
            return False if p.is_flag else None
        return d

    differ, compared = [], 0
    for cmd, api in gp_data.COMMANDS.items():
        sig = inspect.signature(getattr(gp_data, api)).parameters
        for p in main.commands[cmd].params:
            if isinstance(p, click.Option) and p.name in sig and sig[p.name].default is not inspect.Parameter.empty:
                compared += 1
                if cli_default(p) != sig[p.name].default:
                    differ.append((cmd, p.opts[0], cli_default(p), sig[p.name].default))
    assert differ == [] and compared > 30
    assert inspect.signature(gp_data.evaluate).parameters["split"].default == "val"


def test_readme_python_quickstart_runs(tmp_path):
    pytest.importorskip("torch")
    block = re.search(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.DOTALL).group(1)
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "data").symlink_to(DATA, target_is_directory=True)
    p = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, check=False)
    assert p.returncode == 0, p.stderr[-3000:]
    assert (tmp_path / "out" / "garment.png").is_file() and (tmp_path / "out" / "small" / "dataset.json").is_file()


# ----------------------------------------------------------------------------- 12 + 13
def test_bbox_drops_are_listed_with_the_query_that_lists_them_all(tmp_path):
    duckdb = pytest.importorskip("duckdb")
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"bbox": [-40.0, 40.0, -40.0, 40.0]}))  # too small for every garment
    r = run("build", DATA / "specs", tmp_path / "ds", "--config", cfg, "-q")
    assert r.exit_code == 1  # nothing ok
    assert re.search(r"4 garment\(s\) filtered \(out_of_bbox\): rand_\w+, rand_\w+, rand_\w+, \.\.\. \(4 in all\)",
                     r.stderr), r.stderr
    sql = re.search(r"duckdb -c \"(.*)\"", r.stderr).group(1)
    listed = duckdb.sql(sql).fetchall()
    assert sorted(x[0] for x in listed) == sorted(p.name for p in SPEC_FIXTURES)


def test_inspect_a_folder_of_garments_hints(tmp_path):
    r = run("inspect", DATA / "sim")
    assert r.exit_code == 1
    assert "missing_file: missing_file" not in r.output and "missing_file: specification file not found" in r.stdout
    assert "holds 5 garment folder(s)" in r.stderr and f"gpdata inspect {SIM_FIXTURES[0]}" in r.stderr


def test_top_level_help_examples_use_paths_that_exist():
    text = run("--help", ok=True).output
    paths = re.findall(r"\btests/data\S*", text)
    assert paths and all((REPO / p).exists() for p in paths), paths
    assert "gpdata build tests/data out/sample" in text  # as in the README
    assert "gpdata build tests/data out/sample" in (REPO / "README.md").read_text()
    for path, _ in _walk(main):  # every command's examples: real paths, and out/sample is the README's build
        text = run(*path, "--help", ok=True).output
        assert all((REPO / p).exists() for p in re.findall(r"\btests/data\S*", text)), path
        assert set(re.findall(r"gpdata build (\S+) out/sample\b", text)) <= {"tests/data"}, path
