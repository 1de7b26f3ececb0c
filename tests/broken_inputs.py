"""Build corrupted copies of real fixture garments in a temporary folder (at test time).

Nothing here is committed as data: every broken input is made from a real GarmentCode
fixture (``tests/data/sim/<name>/``) by one precise edit, so a test fails for exactly
one reason.
"""
from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data"
SHIRT = "rand_0NZAEEONY5"  # smallest draped fixture: 4 panels, 1,719 welded vertices


def copy_garment(tmp_path: Path, name: str = SHIRT, kind: str = "sim", drop: tuple[str, ...] = ()) -> Path:
    """Copy fixture ``tests/data/<kind>/<name>/`` to ``tmp_path/<name>/`` (writable).

    drop : file suffixes to leave out, e.g. ``("_sim.obj", "_sim.ply")``.
    """
    src = DATA / kind / name
    dst = tmp_path / name
    dst.mkdir(parents=True)
    for f in sorted(src.iterdir()):
        if not any(f.name.endswith(s) for s in drop):
            shutil.copyfile(f, dst / f.name)
    return dst


def path_of(folder: Path, suffix: str) -> Path:
    """``folder/<name><suffix>``, e.g. ``path_of(g, "_sim.obj")``."""
    return folder / f"{folder.name}{suffix}"


# ----------------------------------------------------------------------------- text files
def edit_lines(path: Path, fn) -> None:
    """Rewrite a text file through ``fn(list_of_lines) -> list_of_lines``."""
    lines = path.read_text().split("\n")
    path.write_text("\n".join(fn(lines)))


def line_indices(lines: list[str], prefix: str) -> list[int]:
    return [i for i, s in enumerate(lines) if s.startswith(prefix)]


def delete_lines(path: Path, prefix: str, which: slice) -> None:
    """Delete the lines starting with ``prefix`` selected by ``which`` (a slice of them)."""
    def fn(lines):
        drop = set(line_indices(lines, prefix)[which])
        return [s for i, s in enumerate(lines) if i not in drop]

    edit_lines(path, fn)


def replace_line(path: Path, prefix: str, k: int, new: str) -> None:
    """Replace the k-th line starting with ``prefix`` by ``new``."""
    def fn(lines):
        lines[line_indices(lines, prefix)[k]] = new
        return lines

    edit_lines(path, fn)


# ----------------------------------------------------------------------------- specification
def edit_spec(folder: Path, fn) -> Path:
    """Load the specification JSON, apply ``fn(doc)`` in place, write it back (NaN allowed)."""
    p = path_of(folder, "_specification.json")
    doc = json.loads(p.read_text())
    fn(doc)
    p.write_text(json.dumps(doc, indent=1, allow_nan=True))
    return p


def first_panel(doc: dict) -> dict:
    pat = doc["pattern"]
    name = (pat.get("panel_order") or sorted(pat["panels"]))[0]
    return pat["panels"][name]


# ----------------------------------------------------------------------------- PLY
def ply_layout(path: Path) -> tuple[int, int, int, int]:
    """(header_bytes, n_vertex, vertex_record_bytes, n_face) of a fixture PLY (x y z float, s t double)."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode()
    nv = int(head.split("element vertex ")[1].split()[0])
    nf = int(head.split("element face ")[1].split()[0])
    return end, nv, 3 * 4 + 2 * 8, nf


def poke_ply(path: Path, offset: int, payload: bytes) -> None:
    data = bytearray(path.read_bytes())
    data[offset: offset + len(payload)] = payload
    path.write_bytes(bytes(data))


def ply_set_vertex_x(path: Path, k: int, value: float) -> None:
    head, _, rec, _ = ply_layout(path)
    poke_ply(path, head + k * rec, struct.pack("<f", value))


def ply_set_face_count(path: Path, k: int, count: int) -> None:
    head, nv, rec, _ = ply_layout(path)
    poke_ply(path, head + nv * rec + k * 13, struct.pack("<B", count))


def shuffle_lines(path: Path, seed: int = 0) -> None:
    lines = path.read_text().rstrip("\n").split("\n")
    perm = np.random.default_rng(seed).permutation(len(lines))
    path.write_text("\n".join(lines[i] for i in perm) + "\n")
