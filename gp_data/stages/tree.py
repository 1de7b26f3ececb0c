"""The semantic panel tree used to pack a sewing pattern in the plane.

The tree itself is data (``schemas/panel_tree.json``): an ordered list of regular expressions
over panel names, each naming a *node* such as ``top/torso/sleeve``. A panel's tree path is
``root/<side>/<node>`` (``side`` from :func:`gp_data.pattern.spec.panel_side`), e.g.
``root/front/top/torso/sleeve`` for ``left_sleeve_f``. A name that no rule matches is attached
directly to its side (``root/<side>``) and reported as a fallback; it is never dropped.

The packer needs more than the semantic node: a sleeve cuff must travel with *its* sleeve,
not with both sleeves. :func:`panel_forest` therefore turns the semantic tree into a tree of
panels, per side:

- a panel's parent is a panel of the nearest ancestor node that is present in the garment
  (``sl_left_cuff_f`` -> a ``top/torso/sleeve`` panel), chosen as the candidate sharing the most
  stitches with it, then the nearest by centre, then the lowest index (deterministic);
- when no ancestor node has a panel, the panel hangs from a virtual group node named after the
  first component of its node (``root/front/bottom`` for ``skirt_panel_3``), or, for a
  first-level node such as ``waistband`` and for fallbacks, from the side root itself.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from gp_data.errors import ConfigError
from gp_data.resources import load_schema

SIDES = ("front", "back")


@dataclass(frozen=True)
class PanelTree:
    """The parsed ``panel_tree.json``.

    nodes : dict node path (relative to the side) -> description
    rules : tuple of (compiled regex, node path), tried in order with ``fullmatch``
    """

    nodes: dict
    rules: tuple

    def node_of(self, name: str) -> str | None:
        """Semantic node of a panel name (``"top/torso/sleeve"``), or None when unknown."""
        for rx, node in self.rules:
            if rx.fullmatch(name):
                return node
        return None

    def matching_rules(self, name: str) -> list[int]:
        """Indices of every rule matching ``name`` (for checking that the rules are unambiguous)."""
        return [k for k, (rx, _) in enumerate(self.rules) if rx.fullmatch(name)]

    def tree_path(self, name: str, side: str) -> tuple[str, bool]:
        """(``root/<side>/<node>``, fallback). Unknown names give (``root/<side>``, True)."""
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        node = self.node_of(name)
        if node is None:
            return f"root/{side}", True
        return f"root/{side}/{node}", False


def parse_tree(doc: dict, source: str = "panel_tree.json") -> PanelTree:
    """Check and compile a panel-tree document (see ``schemas/panel_tree.json``).

    Raises
    ------
    ConfigError
        When a rule names an undeclared node, a node's parent is undeclared, or a pattern
        does not compile. The tree is package data, not garment input, hence ConfigError.
    """
    nodes = doc.get("nodes")
    rules = doc.get("rules")
    if not isinstance(nodes, dict) or not isinstance(rules, list) or not rules:
        raise ConfigError(f"{source}: needs a 'nodes' object and a non-empty 'rules' list")
    for node in nodes:
        if not node or node.startswith("/") or node.endswith("/"):
            raise ConfigError(f"{source}: bad node path {node!r}")
        parent = node.rpartition("/")[0]
        if parent and parent not in nodes:
            raise ConfigError(f"{source}: node {node!r} has undeclared parent {parent!r}")
    compiled = []
    for k, r in enumerate(rules):
        try:
            pattern, node = r["pattern"], r["node"]
        except (KeyError, TypeError):
            raise ConfigError(f"{source}: rules[{k}] needs 'pattern' and 'node'") from None
        if node not in nodes:
            raise ConfigError(f"{source}: rules[{k}] names undeclared node {node!r}")
        try:
            compiled.append((re.compile(pattern), node))
        except re.error as exc:
            raise ConfigError(f"{source}: rules[{k}] pattern {pattern!r} does not compile: {exc}") from None
        example = r.get("example")
        if example is not None and not compiled[-1][0].fullmatch(example):
            raise ConfigError(f"{source}: rules[{k}] pattern {pattern!r} does not match its example {example!r}")
    return PanelTree(dict(nodes), tuple(compiled))


@cache
def _load_cached(path: str | None) -> PanelTree:
    if path is None:
        return parse_tree(load_schema("panel_tree.json"))
    return parse_tree(json.loads(Path(path).read_text()), source=str(path))


def load_tree(path: str | Path | None = None) -> PanelTree:
    """The default tree (``schemas/panel_tree.json``) or one read from ``path`` (cached)."""
    return _load_cached(None if path is None else str(path))


def node_of(name: str) -> str | None:
    """Semantic node of a panel name in the default tree, or None when unknown."""
    return load_tree().node_of(name)


def tree_path(name: str, side: str = "front") -> str:
    """``root/<side>/<node>`` of a panel name in the default tree (``root/<side>`` if unknown)."""
    return load_tree().tree_path(name, side)[0]


def ancestors(node: str) -> list[str]:
    """Proper ancestors of a node path, nearest first: ``a/b/c`` -> ``["a/b", "a"]``."""
    parts = node.split("/")
    return ["/".join(parts[:k]) for k in range(len(parts) - 1, 0, -1)]


# ----------------------------------------------------------------------------- panel forest
@dataclass(frozen=True)
class Forest:
    """The tree of panels of one garment (both sides).

    labels : tuple of str, one per forest node: a tree path for virtual nodes
        (``root/front``, ``root/back/bottom``), the panel name for panel nodes
    panel : (k,) int64, panel index of each forest node, -1 for virtual nodes
    parent : (k,) int64, parent forest node, -1 for the two side roots
    roots : dict side -> forest node of ``root/<side>``
    """

    labels: tuple
    panel: np.ndarray
    parent: np.ndarray
    roots: dict

    def children(self, k: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parent == k)]

    def postorder(self, k: int) -> list[int]:
        """Forest nodes of the subtree of ``k``, children before parents, in index order."""
        out: list[int] = []
        stack = [(k, False)]
        while stack:
            n, done = stack.pop()
            if done:
                out.append(n)
                continue
            stack.append((n, True))
            stack.extend((c, False) for c in reversed(self.children(n)))
        return out

    def subtree_panels(self, k: int) -> np.ndarray:
        """Sorted panel indices in the subtree of forest node ``k``."""
        nodes = self.postorder(k)
        p = self.panel[nodes]
        return np.sort(p[p >= 0])


def stitch_counts(pattern) -> np.ndarray:
    """(n, n) int64: number of stitches between each pair of panels (symmetric).

    n is the panel count (at most a few dozen), so a dense table is the simple choice here.
    """
    n = len(pattern.panels)
    index = {p.name: i for i, p in enumerate(pattern.panels)}
    counts = np.zeros((n, n), dtype=np.int64)
    for s in pattern.stitches:
        a, b = index[s.panel_a], index[s.panel_b]
        if a != b:
            counts[a, b] += 1
            counts[b, a] += 1
    return counts


def panel_forest(pattern, sides, nodes, centers) -> Forest:
    """Build the per-side tree of panels (see the module docstring for the rules).

    Parameters
    ----------
    pattern : Pattern
    sides : sequence of str, per panel, ``"front"`` or ``"back"``
    nodes : sequence of (str or None), per panel, the semantic node (None for fallbacks)
    centers : (n, 2) float64, cm, panel centres in the initial layout (tie-break only)
    """
    centers = np.asarray(centers, dtype=np.float64)
    counts = stitch_counts(pattern)
    labels: list[str] = []
    panel: list[int] = []
    parent: list[int] = []
    roots: dict = {}
    for side in SIDES:
        roots[side] = len(labels)
        labels.append(f"root/{side}")
        panel.append(-1)
        parent.append(-1)
    groups: dict = {}
    panel_node = {}
    for i in range(len(pattern.panels)):  # panel nodes first, parents resolved below
        panel_node[i] = len(labels)
        labels.append(pattern.panels[i].name)
        panel.append(i)
        parent.append(-1)
    for i in range(len(pattern.panels)):
        side, node = sides[i], nodes[i]
        if node is None:
            parent[panel_node[i]] = roots[side]
            continue
        chosen = None
        for anc in ancestors(node):
            cand = [j for j in range(len(pattern.panels)) if j != i and sides[j] == side and nodes[j] == anc]
            if cand:
                cand_arr = np.asarray(cand)
                dist = np.hypot(*(centers[cand_arr] - centers[i]).T)
                # most shared stitches, then nearest centre, then lowest index
                key = np.lexsort((cand_arr, dist, -counts[i, cand_arr]))
                chosen = panel_node[int(cand_arr[key[0]])]
                break
        if chosen is None:
            top = node.split("/")[0]
            if top == node:
                chosen = roots[side]
            else:
                gkey = (side, top)
                if gkey not in groups:
                    groups[gkey] = len(labels)
                    labels.append(f"root/{side}/{top}")
                    panel.append(-1)
                    parent.append(roots[side])
                chosen = groups[gkey]
        parent[panel_node[i]] = chosen
    return Forest(tuple(labels), np.asarray(panel, dtype=np.int64), np.asarray(parent, dtype=np.int64), roots)
