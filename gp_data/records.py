"""Typed records passed between the ETL stages.

Each stage is a function from one of these frozen records to the next::

    ingest.load_garment(folder)              -> Garment       (pattern + flat panel meshes with 3D)
    remesh.remesh_garment(garment, config)   -> Samples       (particles in panel-local 2D + boundary)
    lift.lift_samples(garment, samples)      -> Samples       (same, with xyz filled in)
    pack.pack_garment(pattern, config)       -> Layout        (a 2D rigid placement per panel)
    particles.assemble(...)                  -> Particles     (the 6-column table + panel index)

Array fields are numpy arrays; shapes and units are given per field. Records are never
mutated after construction (arrays are marked read-only by :func:`freeze`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def freeze(*arrays: np.ndarray) -> None:
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.setflags(write=False)


# ----------------------------------------------------------------------------- pattern
@dataclass(frozen=True)
class Edge:
    """One edge of a panel's closed loop.

    start, end : int
        Indices into the panel's ``vertices``.
    kind : str
        ``"straight"``, ``"quadratic"``, ``"cubic"`` or ``"circle"``.
    controls : (k, 2) float64, cm
        Absolute control points in panel-local coordinates (k = 0, 1 or 2). Empty for
        straight edges and circle arcs.
    circle : (radius_cm, large_arc, right) or None
        SVG-style arc parameters for ``kind == "circle"``.
    label : str or None
    """

    start: int
    end: int
    kind: str
    controls: np.ndarray
    circle: tuple[float, bool, bool] | None = None
    label: str | None = None


def _rotation_matrix(rotation: np.ndarray) -> np.ndarray:
    """:attr:`Panel.rotation_matrix` of Euler angles ``rotation`` (3,) in degrees, read-only."""
    a, b, c = np.deg2rad(rotation)
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    m = rz @ ry @ rx
    m.flags.writeable = False
    return m


@dataclass(frozen=True)
class Panel:
    """A sewing-pattern panel.

    name : str
    vertices : (n, 2) float64, cm, panel-local
    edges : tuple of Edge, a closed loop in order (edge i ends where edge i+1 starts)
    rotation : (3,) float64, degrees, Euler 'xyz' (R = Rz @ Ry @ Rx)
    translation : (3,) float64, cm
    label : str or None   (``body``, ``arm``, ``leg`` ...)
    """

    name: str
    vertices: np.ndarray
    edges: tuple[Edge, ...]
    rotation: np.ndarray
    translation: np.ndarray
    label: str | None = None

    @property
    def rotation_matrix(self) -> np.ndarray:
        """(3, 3) float64: R = Rz(c) @ Ry(b) @ Rx(a) for rotation (a, b, c) in degrees (read-only).

        Cached on the panel with the rotation's bytes (the stages ask ~50 times per garment;
        the check keeps a panel whose rotation array was edited from reusing a stale matrix)."""
        rot = np.asarray(self.rotation)
        key = (rot.dtype.str, rot.shape, rot.tobytes())
        cached = self.__dict__.get("_rotation_matrix")
        if cached is not None and cached[0] == key:
            return cached[1]
        m = _rotation_matrix(rot.copy())
        self.__dict__["_rotation_matrix"] = (key, m)
        return m

    def place(self, local: np.ndarray) -> np.ndarray:
        """Rigid 3D placement of panel-local points: (n, 2) cm -> (n, 3) cm, R·(x, y, 0) + T."""
        local = np.asarray(local, dtype=np.float64)
        r = self.rotation_matrix
        return local @ r[:, :2].T + self.translation


@dataclass(frozen=True)
class Stitch:
    """A seam: edge ``edge_a`` of panel ``panel_a`` sewn to edge ``edge_b`` of ``panel_b``.

    right_wrong : GarmentCode's optional third stitch item ``"right_wrong"`` (the simulator
        then joins the edges without swapping their direction)
    """

    panel_a: str
    edge_a: int
    panel_b: str
    edge_b: int
    right_wrong: bool = False


@dataclass(frozen=True)
class Pattern:
    """A parsed, validated GarmentCode specification (all lengths in cm).

    panels : tuple of Panel, in ``panel_order``
    stitches : tuple of Stitch
    source : path of the specification file
    """

    name: str
    panels: tuple[Panel, ...]
    stitches: tuple[Stitch, ...]
    source: str = ""
    units_in_meter: float = 100.0

    def panel_index(self, name: str) -> int:
        for i, p in enumerate(self.panels):
            if p.name == name:
                return i
        raise KeyError(name)


# ----------------------------------------------------------------------------- meshes
@dataclass(frozen=True)
class PanelMesh:
    """The flat triangle mesh of one panel, carrying draped 3D positions.

    faces : (f, 3) int32, indices into ``local``/``xyz``, counter-clockwise in ``local``
    local : (n, 2) float64, cm, panel-local coordinates (exact, from the fitted uv map)
    xyz : (n, 3) float64, cm, draped position (or box-mesh position when not draped)
    welded : (n,) int64, the welded (OBJ) vertex index of each local vertex
    seam : (n,) bool, vertex is shared with another panel
    uv_fit_residual_cm : max |A·uv + b − local| over non-seam vertices (cm)
    outline_hausdorff_cm : Hausdorff distance spec outline <-> flat-mesh boundary (cm)
    rigid_residual_cm : max |R·(x, y, 0) + T − boxmesh| over non-seam vertices (cm)
    """

    name: str
    faces: np.ndarray
    local: np.ndarray
    xyz: np.ndarray
    welded: np.ndarray
    seam: np.ndarray
    uv_fit_residual_cm: float = 0.0
    outline_hausdorff_cm: float = 0.0
    rigid_residual_cm: float = 0.0


@dataclass(frozen=True)
class Garment:
    """One ingested garment.

    pattern : Pattern
    meshes : tuple of PanelMesh aligned with ``pattern.panels``, or None for a
        pattern-only garment (3D side = rigid placement R·(x, y, 0) + T).
    draped : bool, True only when the 3D side is a simulated drape
    source_kind : "sim" | "box" | "rigid"
    folder : the garment folder
    files : tuple of input file paths (for content hashing)
    """

    name: str
    pattern: Pattern
    meshes: tuple[PanelMesh, ...] | None
    draped: bool
    source_kind: str
    folder: str = ""
    files: tuple[str, ...] = ()


# ----------------------------------------------------------------------------- particles
@dataclass(frozen=True)
class Samples:
    """Particles of a garment before packing.

    local : (n, 2) float64, cm, panel-local pattern position
    panel : (n,) int16, index into ``pattern.panels``
    boundary : (n,) bool, on the panel outline
    xyz : (n, 3) float64, cm, 3D position (None before lifting)
    density_cm2 : float, the area per particle actually used (after capping)
    """

    local: np.ndarray
    panel: np.ndarray
    boundary: np.ndarray
    xyz: np.ndarray | None = None
    density_cm2: float = 0.0


@dataclass(frozen=True)
class Placement:
    """2D rigid placement of a panel: (u, v) = R(angle)·S·p + (tx, ty), S = diag(−1, 1) if mirror."""

    side: str  # "front" | "back"
    angle: float  # radians
    tx: float  # cm
    ty: float  # cm
    mirror: bool
    tree_path: str  # e.g. "root/front/top/torso/sleeve"
    fallback: bool = False  # the panel name was unknown to the tree

    def apply(self, local: np.ndarray) -> np.ndarray:
        """(n, 2) panel-local cm -> (n, 2) packed (u, v) cm."""
        p = np.asarray(local, dtype=np.float64)
        if self.mirror:
            p = p * np.array([-1.0, 1.0])
        c, s = np.cos(self.angle), np.sin(self.angle)
        return p @ np.array([[c, s], [-s, c]]) + np.array([self.tx, self.ty])

    def invert(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) packed (u, v) cm -> (n, 2) panel-local cm."""
        q = np.asarray(uv, dtype=np.float64) - np.array([self.tx, self.ty])
        c, s = np.cos(self.angle), np.sin(self.angle)
        p = q @ np.array([[c, -s], [s, c]])
        if self.mirror:
            p = p * np.array([-1.0, 1.0])
        return p


@dataclass(frozen=True)
class Layout:
    """The packed pattern: one Placement per panel (aligned with ``pattern.panels``).

    overlap : bool, some padded panels still overlap after ``iterations`` steps
    iterations : int, repulsion steps used
    side_offset_cm : float, shift in u applied to the whole back layout
    overflow_cm : float, how far the layout leaves the bbox (0 when inside)
    """

    placements: tuple[Placement, ...]
    overlap: bool
    iterations: int
    side_offset_cm: float
    overflow_cm: float = 0.0
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class Particles:
    """The garment-particle table of one garment.

    uv : (n, 2) float32, cm, packed pattern position
    xyz : (n, 3) float32, cm, draped 3D position
    boundary : (n,) bool
    panel : (n,) int16, index into ``pattern.panels``
    """

    garment: str
    uv: np.ndarray
    xyz: np.ndarray
    boundary: np.ndarray
    panel: np.ndarray
    draped: bool = True

    def __len__(self) -> int:
        return int(self.uv.shape[0])
