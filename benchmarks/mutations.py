"""Mutation testing of the flow: does the test suite catch a wrong flow?

Each mutation below changes one line of the flow, the sampler, guidance or the model (a flipped sign,
a wrong time, a dropped term). For every mutation the repository is copied to a temporary folder
(the files git tracks plus untracked, non-ignored ones), the one line is replaced there, and the
learning tests are run on the copy (``pytest -x``; by default tests/test_flow.py,
tests/test_train_model.py and tests/test_image.py, which catches the image mutations). A mutation is *caught* when the tests fail. The working tree is never
modified.

    python benchmarks/mutations.py                      # all mutations, the default tests
    python benchmarks/mutations.py --only target_sign dps_final_t --tests tests/test_flow.py

Prints one line per mutation (caught or MISSED, the first failing test, seconds) and writes
``--out`` (JSON) when given. Figures: docs/training.md ("Tests that catch a wrong flow").
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# name: (file, original text, mutated text, what it means)
MUTATIONS = {
    "target_sign": ("gp_data/train/flow.py", "return per_garment_loss(pred, x1 - x0, mask)",
                    "return per_garment_loss(pred, x0 - x1, mask)", "velocity target x0 − x1 instead of x1 − x0"),
    "interpolant_reversed": ("gp_data/train/flow.py", "return t * x1 + (1 - t) * x0", "return (1 - t) * x1 + t * x0",
                             "X_t = (1 − t) X_1 + t X_0 (noise and data swapped)"),
    "loss_ignores_mask": ("gp_data/train/flow.py",
                          ("err = torch.where(mask, err, torch.zeros((), dtype=err.dtype, device=err.device))"),
                          "err = err", "padding counted in the loss"),
    "sampler_one_minus_t": ("gp_data/train/flow.py", "v = guided_velocity(model, x, float(ts[i]), mask,",
                            "v = guided_velocity(model, x, float(1.0 - ts[i]), mask,", "the sampler feeds 1 − t"),
    "euler_sign": ("gp_data/train/flow.py", "x = x + float(ts[i + 1] - ts[i]) * v",
                   "x = x - float(ts[i + 1] - ts[i]) * v", "Euler step against the velocity"),
    "euler_next_t": ("gp_data/train/flow.py", "v = guided_velocity(model, x, float(ts[i]), mask,",
                     "v = guided_velocity(model, x, float(ts[i + 1]), mask,", "velocity evaluated at t + Δt"),
    "shift_inverted": ("gp_data/train/flow.py", "sigma = shift * sigma / (1.0 + (shift - 1.0) * sigma)",
                       "sigma = sigma / (shift + (1.0 - shift) * sigma)", "time shift s instead of 1 / s"),
    "cfg_reversed": ("gp_data/train/flow.py", "return v_u + cfg_scale * (v_c - v_u)",
                     "return v_c + cfg_scale * (v_u - v_c)", "guidance away from the condition"),
    "caption_subsets_ignored": ("gp_data/train/flow.py", "if not self.caption_subsets or not caption:",
                                "if True:", "training always sees the full caption"),
    "dps_final_t": ("gp_data/train/edit.py", "return t_next * x1g + (1.0 - t_next) * x0",
                    "return t * x1g + (1.0 - t) * x0", "final DPS update with t instead of t + Δt"),
    "dps_posterior_t": ("gp_data/train/edit.py", "x1 = x + (1.0 - t) * v", "x1 = x + t * v",
                        "X̂_1 = X + t·v"),
    "dps_renoise_t": ("gp_data/train/edit.py",
                      "x0 = math.sqrt(t_next) * x0 + math.sqrt(max(0.0, 1.0 - t_next)) * eps",
                      "x0 = math.sqrt(t) * x0 + math.sqrt(max(0.0, 1.0 - t)) * eps", "re-noising at t"),
    "guidance_sign": ("gp_data/train/edit.py", "y = torch.cat([y[:, :5] - self.step_cm * grad[:, :5] / self.std",
                      "y = torch.cat([y[:, :5] + self.step_cm * grad[:, :5] / self.std", "paper step uphill"),
    "adam_blend_reversed": ("gp_data/train/edit.py", "x1g = (1.0 - t) * x1g + t * x1", "x1g = t * x1g + (1.0 - t) * x1",
                            "official blend weights swapped"),
    "image_ignored": ("gp_data/train/image.py",
                      "x = pictures.to(device) if encoder is None else encoder.encode(pictures, device)",
                      "x = (0 * pictures).to(device) if encoder is None else encoder.encode(pictures, device)",
                      "the model is shown blank pictures"),
    "image_keep_ignored": ("gp_data/train/models.py", "m = keep.to(tok.device)[:, None].expand(B, tok.shape[1])",
                           "m = torch.ones(B, tok.shape[1], dtype=torch.bool, device=tok.device)",
                           "a dropped image stays visible"),
    "image_attention_open": ("gp_data/train/models.py", "nn.init.zeros_(b.image_attn.proj.weight)", "pass",
                             "the extra image cross-attention starts open"),
    "back_view_is_front": ("gp_data/train/views.py", "        P = view_matrix(v)\n        q = p[:, 2:5] @ P",
                           "        P = view_matrix(\"front\")\n        q = p[:, 2:5] @ P", "every view rendered from the front"),
    "picture_frame_ignored": ("gp_data/train/views.py", 'if "gp_data:bounds" in text:\n        src', 'if False:\n        src',
                              "a PNG's cm extent ignored"),
    "time_embedding_x1000": ("gp_data/train/models.py", "self.freq_dim, self.scale = freq_dim, float(scale)",
                             "self.freq_dim, self.scale = freq_dim, 1000.0", "t embedded as 1000·t"),
}


def copy_repo(dst: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, check=True,
                           capture_output=True, text=True).stdout.splitlines()
    for rel in files:
        src = REPO / rel
        if src.is_file() and not src.is_symlink():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    (dst / "shared").mkdir(exist_ok=True)
    if (dst / "cli").is_dir() and not (dst / "gp_data" / "cli").exists():  # gp_data.cli, as the install maps it
        (dst / "gp_data" / "cli").symlink_to("../cli")


def run_one(name: str, tests: list[str], timeout: int) -> dict:
    file, old, new, what = MUTATIONS[name]
    with tempfile.TemporaryDirectory(prefix=f"mut_{name}_") as tmp:
        root = Path(tmp)
        copy_repo(root)
        path = root / file
        text = path.read_text()
        if text.count(old) != 1:
            return {"mutation": name, "what": what, "status": "stale", "detail": f"{old!r} found {text.count(old)}x"}
        path.write_text(text.replace(old, new))
        env = {**os.environ, "PYTHONPATH": str(root), "PYTHONDONTWRITEBYTECODE": "1"}
        t0 = time.perf_counter()
        try:
            p = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                               cwd=root, env=env, capture_output=True, text=True, timeout=timeout, check=False)
            rc, out = p.returncode, p.stdout + p.stderr
        except subprocess.TimeoutExpired:
            rc, out = -1, "timeout"
        seconds = time.perf_counter() - t0
    failed = re.findall(r"^FAILED (\S+)", out, flags=re.MULTILINE)
    status = "caught" if rc not in (0, -1) else ("timeout" if rc == -1 else "MISSED")
    return {"mutation": name, "what": what, "status": status, "first_failure": failed[0] if failed else None,
            "seconds": round(seconds, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", default=None, choices=sorted(MUTATIONS), help="mutations to run")
    ap.add_argument("--tests", nargs="+",
                    default=["tests/test_flow.py", "tests/test_train_model.py", "tests/test_image.py"],
                    help="the learning tests run on each mutated copy (pytest -x, in this order)")
    ap.add_argument("--timeout", type=int, default=1200, help="seconds per mutation")
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    a = ap.parse_args(argv)
    rows = []
    for name in a.only or list(MUTATIONS):
        r = run_one(name, a.tests, a.timeout)
        rows.append(r)
        print(f"{r['status']:7s} {name:24s} {r.get('seconds', 0):7.1f} s  {r['what']}"
              + (f"  <- {r['first_failure']}" if r.get("first_failure") else ""), flush=True)
    caught = sum(r["status"] == "caught" for r in rows)
    print(f"caught {caught} of {len(rows)}")
    if a.out:
        a.out.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
