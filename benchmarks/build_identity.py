"""Byte identity of ``gpdata build``: build the real garments, compare every output file's sha256.

Builds ``../shared/data/gcd-specs`` and ``../shared/data/garmentcode-sim`` (2 jobs) and compares
the sha256 of every file of both data sets with the stored reference ``build_identity.json``
(beside this script). A restructuring must leave these bytes unchanged; a change that is meant
to change the output (a new column, a new table) updates the reference with ``--update``.

Usage::

    python benchmarks/build_identity.py [--out DIR] [--update]

Prints one line per file (``same`` / ``DIFFERENT`` / ``new`` / ``missing``) and exits 1 on any
difference. Takes about 25 s on 2 cores.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gp_data.dataset.build import build_dataset

SHARED = ROOT.parent / "shared" / "data"
SETS = ("gcd-specs", "garmentcode-sim")
REFERENCE = Path(__file__).with_name("build_identity.json")


def build_hashes(out_root: Path, jobs: int = 2) -> dict[str, str]:
    """{"<set>/<relative path>": sha256} of every file of the data sets built into ``out_root``."""
    hashes = {}
    for name in SETS:
        out = out_root / name
        build_dataset(SHARED / name, out, overwrite=True, jobs=jobs, progress=False)
        for p in sorted(out.rglob("*")):
            if p.is_file():
                hashes[f"{name}/{p.relative_to(out).as_posix()}"] = hashlib.sha256(_portable(p, name)).hexdigest()
    return hashes


def _portable(path: Path, name: str) -> bytes:
    """The file's bytes, with ``dataset.json``'s ``input_root`` (an absolute path, so it differs
    between checkouts) replaced by the set's name; every other byte is compared as written."""
    data = path.read_bytes()
    if path.name == "dataset.json":
        root = json.loads(data)["input_root"]
        data = data.replace(json.dumps(root).encode(), json.dumps(f"<shared>/data/{name}").encode())
    return data


def compare(got: dict[str, str], want: dict[str, str]) -> list[str]:
    """One line per file; differing files are marked in capitals."""
    lines = []
    for k in sorted(set(got) | set(want)):
        if k not in want:
            lines.append(f"new        {k}")
        elif k not in got:
            lines.append(f"MISSING    {k}")
        else:
            lines.append(f"{'same' if got[k] == want[k] else 'DIFFERENT':<10} {k}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="build here (default: a temporary folder)")
    ap.add_argument("--update", action="store_true", help="store the hashes as the new reference")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    if not SHARED.is_dir():
        print(f"no real data at {SHARED}: nothing to compare")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        got = build_hashes(args.out or Path(tmp), args.jobs)
        seconds = time.perf_counter() - t0
    if args.update:
        REFERENCE.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        print(f"stored {len(got)} hashes in {REFERENCE}")
        return 0
    want = json.loads(REFERENCE.read_text())
    lines = compare(got, want)
    print("\n".join(lines))
    bad = [ln for ln in lines if not ln.startswith("same")]
    print(f"{len(lines) - len(bad)}/{len(lines)} files byte-identical to {REFERENCE.name} ({seconds:.1f} s)")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
