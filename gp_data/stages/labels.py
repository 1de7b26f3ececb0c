"""Readers for GarmentCode's per-vertex label files: ``*_sim_segmentation.txt`` (the panel or
seam of every welded vertex, :func:`read_segmentation`) and ``*_vertex_labels.yaml`` (named
vertex sets, :func:`read_vertex_labels`). Vectorised over the file; errors are
:class:`gp_data.errors.GarmentError` naming the file and line.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from gp_data.errors import GarmentError
from gp_data.records import freeze
from gp_data.stages.meshio import read_input


@dataclass(frozen=True)
class Segmentation:
    """Per-welded-vertex labels of ``*_sim_segmentation.txt``.

    labels : tuple of str, the distinct lines in order of first appearance
    index : (n,) int32, label of every welded vertex (index into ``labels``)
    stitches : tuple (aligned with ``labels``) of tuple of int -- the stitch indices named by
        a ``stitch_<k>[,stitch_<j>...]`` label, empty for a panel-name label
    path : the file read
    """

    labels: tuple[str, ...]
    index: np.ndarray
    stitches: tuple[tuple[int, ...], ...]
    path: str

    def __len__(self) -> int:
        return int(self.index.shape[0])

    @property
    def is_stitch(self) -> np.ndarray:
        """(n,) bool, the welded vertex lies on a seam (label ``stitch_*``)."""
        lab = np.array([len(s) > 0 for s in self.stitches], dtype=bool)
        return lab[self.index]


def read_segmentation(path: str | Path) -> Segmentation:
    """Read ``*_sim_segmentation.txt``: one label per welded vertex, in OBJ vertex order.

    A label is a panel name, ``stitch_<k>`` (k indexes ``pattern.stitches``), or a
    comma-joined list of stitch labels where seams meet.

    Raises
    ------
    GarmentError
        ``missing_file``; ``segmentation_mismatch`` (empty lines, malformed stitch labels).
    """
    path = Path(path)
    data = read_input(path, "segmentation file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise GarmentError("segmentation_mismatch", "segmentation file is not UTF-8 text", file=str(path)) from None
    lines = text.replace("\r", "").split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    if not lines:
        raise GarmentError("segmentation_mismatch", "segmentation file is empty", file=str(path))
    if "\x00" in text:  # the labels are the lines as numpy strings hold them: trailing NULs dropped
        lines = [ln.rstrip("\x00") for ln in lines]
    # distinct lines in order of first use (a dict keeps insertion order), each line's number
    # among them: C loops over the lines, ~3x faster than np.unique on the strings
    number = dict.fromkeys(lines)
    for k, key in enumerate(number):
        number[key] = k
    index = np.fromiter(map(number.__getitem__, lines), dtype=np.int32, count=len(lines))
    labels = tuple(key.strip() for key in number)
    stitches = []
    for lab, key in zip(labels, number):
        if not lab:
            raise GarmentError("segmentation_mismatch", "empty label", file=str(path),
                               field=f"line {lines.index(key) + 1}")  # the label's first line
        if lab.startswith("stitch_"):
            try:
                ids = tuple(int(p.strip()[len("stitch_"):]) for p in lab.split(","))
                if any(not p.strip().startswith("stitch_") for p in lab.split(",")) or min(ids) < 0:
                    raise ValueError
            except ValueError:
                raise GarmentError("segmentation_mismatch", f"malformed stitch label {lab!r}", file=str(path),
                                   field=f"line {lines.index(key) + 1}") from None
            stitches.append(ids)
        else:
            stitches.append(())
    freeze(index)
    return Segmentation(labels, index, tuple(stitches), str(path))


def read_vertex_labels(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``*_vertex_labels.yaml``: label (armhole, collar, ...) -> welded vertex indices.

    Returns
    -------
    dict str -> (k,) int64, in file order.

    Raises
    ------
    GarmentError
        ``missing_file``; ``mesh_parse_error`` (not YAML, or not a mapping of index lists).
    """
    path = Path(path)
    data = read_input(path, "vertex label file")
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        doc = yaml.load(data, Loader=loader)
    except yaml.YAMLError as exc:
        raise GarmentError("mesh_parse_error", f"not valid YAML: {exc}", file=str(path)) from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise GarmentError("mesh_parse_error", "vertex labels must be a mapping label -> index list",
                           file=str(path))
    out = {}
    for key, val in doc.items():
        try:
            idx = np.asarray(val if val is not None else [], dtype=np.int64).reshape(-1)
        except (TypeError, ValueError):
            raise GarmentError("mesh_parse_error", "vertex label indices must be integers", file=str(path),
                               field=str(key)) from None
        freeze(idx)
        out[str(key)] = idx
    return out
