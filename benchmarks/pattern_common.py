"""What the pattern benchmarks (pattern_roundtrip.py, recover_noise.py) share: the repository on sys.path,
the real garments under ../shared/data, and GarmentCode's box mesher run as an oracle (never imported)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data"
SPEC_ROOTS = (SHARED / "gcd-specs", SHARED / "garmentcode-sim")


def garment_folders(roots=SPEC_ROOTS) -> list[Path]:
    """Every garment folder under the roots (sorted per root)."""
    return [p for r in roots for p in sorted(Path(r).iterdir()) if p.is_dir()]


def mesh_status(mesher: str, specs: list) -> dict:
    """{spec path: gc-boxmesh's JSON record} for each spec (``mesher``: the gc-boxmesh script)."""
    run = subprocess.run([mesher, *map(str, specs)], check=False, capture_output=True, text=True)
    return {r["spec"]: r for r in map(json.loads, run.stdout.splitlines()) if "spec" in r}


def mesh_pairs(mesher: str, pairs: list, what: str) -> str:
    """Mesh each (original, derived) spec pair; one summary line: both ok counts, the derived ones ok where
    the original is, and the derived errors by type there."""
    st = mesh_status(mesher, [x for pr in pairs for x in pr])
    ok = lambda p: st.get(str(p), {}).get("status") == "ok"
    orig = [ok(o) for o, _ in pairs]
    der = [ok(d) for _, d in pairs]
    errs: dict = {}
    for (_, d), o, r in zip(pairs, orig, der):
        if o and not r:
            t = st.get(str(d), {}).get("error_type")
            errs[t] = errs.get(t, 0) + 1
    n = len(pairs)
    return (f"GarmentCode box mesher: originals ok {sum(orig)}/{n}, {what} ok {sum(der)}/{n}, {what} ok where the "
            f"original is {sum(o and r for o, r in zip(orig, der))}/{sum(orig)}; errors there {errs}")
