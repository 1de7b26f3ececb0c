"""The checkpoint file of a training run (GPF and PPF alike): its format, atomic write, checked
read, the RNG states it carries, and the run-folder bookkeeping a resume needs.

A checkpoint is a ``torch.save`` dict: ``format`` (:data:`CHECKPOINT_FORMAT`), ``kind`` (``gpf``
or ``ppf``), model, EMA, optimiser and scheduler state, step, sampler epoch/position, RNG states,
the run's config, the data-set fingerprint (sha256 of dataset.json) and what the model kind adds
(normalisers, text dimension, tensor shape).
"""
from __future__ import annotations

import json
import logging
import pickle
import random
from pathlib import Path

import numpy as np
import torch

from gp_data.dataset.io import atomic_write, remove_temps, write_text
from gp_data.errors import ConfigError

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "gp_data.train/2"
LEGACY_FORMATS = {"gp_data.train/1": {"norm": "layer", "time_scale": 1000.0, "swiglu": False,
                                      "null_caption": "learned", "pad_tokens": "batch", "caption_subsets": False}}
"""Older checkpoint formats and the values their configs had implicitly (format 1 predates RMSNorm,
t in [0, 1], SwiGLU by default, caption subsets and the empty-caption scheme)."""
# What every reader of a checkpoint needs, and the type each must have.
CHECKPOINT_KEYS = {"step": int, "model": dict, "config": dict, "normalizer": dict, "text_dim": int}
# What torch.load may raise on a file that is not a checkpoint. weights_only refuses code; whatever
# else torch says (its advice to load with weights_only=False included) must not reach the user.
_UNREADABLE = (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError,
               KeyError, IndexError, UnicodeDecodeError)


def save_checkpoint(obj: dict, path: Path) -> None:
    """torch.save, atomically (:func:`gp_data.dataset.io.atomic_write`: never a half-written file)."""
    with atomic_write(path) as tmp:
        torch.save(obj, tmp)


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """A checked checkpoint dict; :class:`ConfigError` naming the file when it is missing, not a
    checkpoint, of another format, or lacks a key every reader needs."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"no checkpoint at {path}")
    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except _UNREADABLE as exc:
        raise ConfigError(f"{path} is not a readable {CHECKPOINT_FORMAT} checkpoint ({type(exc).__name__}; "
                          "corrupt, truncated, or not written by gp_data)") from None
    fmt = ck.get("format") if isinstance(ck, dict) else None
    if fmt in LEGACY_FORMATS and isinstance(ck.get("config"), dict):  # what the old config left implicit
        ck["config"] = {**LEGACY_FORMATS[fmt], **ck["config"]}
    elif fmt != CHECKPOINT_FORMAT:
        raise ConfigError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    bad = [f"{k} ({'missing' if k not in ck else type(ck[k]).__name__})" for k, t in CHECKPOINT_KEYS.items()
           if not isinstance(ck.get(k), t)]
    if bad:
        raise ConfigError(f"{path} is a damaged {CHECKPOINT_FORMAT} checkpoint: wrong or missing {', '.join(bad)}")
    return ck


def write_checkpoints(obj: dict, ckdir: Path, keep: int) -> None:
    """``step-NNNNNNN.pt`` and ``last.pt`` (each atomic), pruned to the newest ``keep`` step files."""
    save_checkpoint(obj, ckdir / f"step-{obj['step']:07d}.pt")
    # last.pt is a second atomic copy rather than a link: survives pruning and copying the folder.
    save_checkpoint(obj, ckdir / "last.pt")
    olds = sorted(ckdir.glob("step-*.pt"))
    for p in olds[: max(0, len(olds) - keep)]:
        p.unlink(missing_ok=True)


def resume_checkpoint(ckdir: Path, kind: str) -> dict:
    """The checkpoint to resume a ``kind`` run from: ``last.pt``, or, when a kill came before the
    first ``last.pt`` was in place (or it is damaged), the newest complete ``step-*.pt``."""
    last, tried = ckdir / "last.pt", []
    for p in [last, *sorted(ckdir.glob("step-*.pt"), reverse=True)]:
        if not p.exists():
            continue
        try:
            ck = load_checkpoint(p)
        except ConfigError as exc:
            tried.append(str(exc))
            continue
        if ck.get("kind", "gpf") != kind:  # GPF checkpoints before the shared loop carry no kind
            raise ConfigError(f"{p} is a {ck.get('kind', 'gpf').upper()} checkpoint, not {kind.upper()}")
        if p != last:
            log.warning("resuming from %s (%s)", p, "; ".join(tried) or f"{last.name} is missing")
        return ck
    raise ConfigError(f"resume=True but {ckdir} holds no usable checkpoint" + (f": {'; '.join(tried)}" if tried else ""))


def remove_partial_writes(out: Path, ckdir: Path) -> None:
    """Delete the temporary files of writes a killed run left (:func:`gp_data.dataset.io.temp_path` names)."""
    remove_temps(out)
    remove_temps(ckdir)


def rng_state() -> dict:
    """torch, Python and numpy (and CUDA) RNG states, in a form ``torch.load(weights_only=True)`` reads."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    st = {"torch": torch.get_rng_state(), "python": random.getstate(),
          "numpy": (kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss))}
    if torch.cuda.is_available():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict) -> None:
    """Restore what :func:`rng_state` saved."""
    torch.set_rng_state(st["torch"])
    random.setstate(tuple(x if not isinstance(x, list) else tuple(x) for x in st["python"]))
    kind, keys, pos, has_gauss, gauss = st["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    if "cuda" in st and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(st["cuda"])


def last_logged_loss(path: Path, step: int) -> float:
    """The loss logged at ``step`` or before in ``log.jsonl`` (what a resumed, finished run reports)."""
    loss = float("nan")
    if path.exists():
        for ln in path.read_text().splitlines():
            try:
                rec = json.loads(ln)
            except ValueError:
                continue
            if rec.get("step", step + 1) <= step:
                loss = float(rec["loss"])
    return loss


def truncate_log(path: Path, step: int) -> None:
    """Keep only the log lines up to ``step`` (a crash may have logged past the last checkpoint)."""
    if not path.exists():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln)["step"] <= step]
    write_text(path, "".join(ln + "\n" for ln in keep))
