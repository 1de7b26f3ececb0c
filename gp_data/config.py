"""All tolerances and defaults of a build in one place.

The :class:`BuildConfig` is stored verbatim in every data set's ``dataset.json`` (and the
training config in every checkpoint), so a data set says exactly how it was made.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from gp_data.errors import ConfigError


def read_config_file(path: str | Path, what: str = "config"):
    """The document a JSON or YAML (``.yaml``/``.yml``) config file holds (an empty YAML file: ``{}``).

    The one reader of config files (build, GPF and PPF configs). Raises ConfigError naming the file
    when it cannot be read or parsed.
    """
    p = Path(path)
    try:
        text = p.read_text()
        return (yaml.safe_load(text) or {}) if p.suffix in (".yaml", ".yml") else json.loads(text)
    except (OSError, ValueError, yaml.YAMLError) as exc:  # unreadable, bad JSON (a ValueError), bad YAML
        raise ConfigError(f"cannot read {what} {p}: {exc}") from None


def is_number(v) -> bool:
    """A JSON number: an int or float, not a boolean, not a string that float() would read ("NaN")."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# what a config file's value must be for a field annotated so (other annotations are not checked here)
_KINDS = {
    "float": ("a finite number", lambda v: is_number(v) and math.isfinite(v)),
    "int": ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    "bool": ("true or false", lambda v: isinstance(v, bool)),
    "str": ("a string", lambda v: isinstance(v, str)),
}


def _check_type(section: str, key: str, annotation: str, value) -> None:
    """ConfigError naming ``key`` when a file's value has the wrong type for its field
    (``"many"`` for an int, ``1e400``/NaN for a float, ``true`` for a number): without it the
    value reached the build and failed there as an internal error."""
    kinds = [k.strip() for k in str(annotation).split("|")]
    if value is None and "None" in kinds:
        return
    known = [k for k in kinds if k in _KINDS]
    if len(known) != len([k for k in kinds if k != "None"]):
        return  # tuples and other shapes: checked by the class itself
    if not any(_KINDS[k][1](value) for k in known):
        want = " or ".join(_KINDS[k][0] for k in known) + (" or null" if "None" in kinds else "")
        raise ConfigError(f"{section} config key {key!r} must be {want}, got {value!r}")


class ConfigFile:
    """(De)serialisation shared by gp_data's frozen config dataclasses.

    Subclasses name their section in a combined config file (``_section``) and the fields
    stored as tuples (``_tuples``; JSON gives lists back).
    """

    _section = ""
    _tuples: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k in self._tuples:
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict):
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown {cls._section} config keys: {sorted(unknown)}")
        d = dict(d)
        types = {f.name: f.type for f in dataclasses.fields(cls)}
        for k, v in d.items():
            _check_type(cls._section, k, types[k], v)
        for k in cls._tuples:
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    @classmethod
    def load(cls, path: str | Path | None, **overrides):
        """Read a JSON or YAML file (its ``_section`` part if it has one), then apply non-None overrides."""
        d: dict = {}
        if path is not None:
            d = read_config_file(path, what=f"{cls._section} config")
            if not isinstance(d, dict):
                raise ConfigError(f"{cls._section} config {path} must hold an object")
            d = d.get(cls._section, d)
        d.update({k: v for k, v in overrides.items() if v is not None})
        return cls.from_dict(d)


@dataclass(frozen=True)
class BuildConfig(ConfigFile):
    # --- curves / outlines -------------------------------------------------------------
    curve_max_segment_cm: float = 0.5
    """Maximum chord length when an exact curve is discretised for geometry checks (cm)."""

    # --- remeshing ---------------------------------------------------------------------
    density_cm2: float = 5.4
    """Pattern area per particle (cm^2). 5.4 cm^2 = (sqrt(3)/2)(2.5 cm)^2: an equilateral mesh of 2.5 cm spacing."""
    max_particles: int = 8192
    """Per-garment cap; met by coarsening the garment's density, never by dropping particles."""
    target_particles: int | None = None
    """Exact-count mode: aim for this many particles per garment (within a few)."""
    min_angle_deg: float = 25.0
    """Quality bound of the constrained Delaunay triangulation."""

    # --- ingest ------------------------------------------------------------------------
    mesh_format: str = "ply"
    """Which mesh to read when a garment has both: "ply" (GarmentCodeData's released format,
    ~3x faster to parse) or "obj" (the simulator's text output). Both give the same
    correspondence to ~2e-5 cm."""

    uv_fit_tol_cm: float = 1e-3
    outline_tol_cm: float = 0.5
    rigid_tol_cm: float = 1e-3

    # --- guards against hostile input (checked before the work, see docs/guarantees.md) ---
    max_panel_extent_cm: float = 1000.0
    """A panel whose outline (vertices, curve controls, arcs) spans more than this is refused as
    ``too_large`` before any meshing: the layout box is 300 cm a side, so such a panel can never
    be placed, and meshing it at the build's resolution can take gigabytes."""
    min_panel_width_cm: float = 0.1
    """Mean width 2·area/perimeter below which a panel is a sliver (``degenerate_panel``): a
    tenth of a millimetre-wide strip carries no cloth, only boundary particles."""
    max_panels: int = 200
    """More panels than this is ``too_large`` (GarmentCodeData: at most 34); packing is quadratic in them."""
    max_panel_edges: int = 300
    """More edges in one panel is ``too_large`` (GarmentCodeData: at most 33)."""
    max_mesh_bytes_per_cm2: float = 10_000.0
    """A mesh file larger than this times the pattern's area is refused unread as
    ``input_too_large``: GarmentCode's 1 cm meshes take at most ~210 bytes per cm² (OBJ), so
    this allows meshes ~50x denser than any real one (plus 64 KB)."""
    max_file_mb: float = 512.0
    """A garment input file larger than this is refused as ``input_too_large`` unread (the
    largest GarmentCodeData meshes are ~10 MB)."""
    garment_seconds: float = 600.0
    """Wall-clock budget of one garment in a worker (0: none); past it the garment fails as
    ``resource_limit`` and the chunk goes on. Enforced where the worker runs garments on its
    main thread (in-process, loky, Ray)."""
    garment_memory_mb: float = 8192.0
    """Address-space budget (MB) of one garment above what its worker already holds (0: none);
    an allocation past it fails the garment as ``resource_limit``."""

    # --- packing -----------------------------------------------------------------------
    padding_cm: float = 5.0
    pack_steps: int = 500
    side_offset_cm: float = 0.0
    """Shift in u of the back layout relative to the front; 0 means the fixed default
    bbox width + 2 x padding (310 cm), the same for every garment (recorded per garment)."""
    bbox: tuple[float, float, float, float] = (-150.0, 150.0, -80.0, 220.0)
    """(u_min, u_max, v_min, v_max) of the pattern, per side (cm)."""

    # --- data set ----------------------------------------------------------------------
    val_fraction: float = 0.1
    split_seed: int = 0
    shard_rows: int = 4_000_000
    seed: int = 0

    _section = "build"
    _tuples = ("bbox",)

    def __post_init__(self):
        if self.density_cm2 <= 0:
            raise ConfigError("density_cm2 must be > 0")
        if self.max_particles < 16:
            raise ConfigError("max_particles must be >= 16")
        if self.target_particles is not None and not (16 <= self.target_particles <= self.max_particles):
            raise ConfigError("target_particles must lie in [16, max_particles]")
        if not 0 <= self.val_fraction < 1:
            raise ConfigError("val_fraction must lie in [0, 1)")
        if self.padding_cm < 0 or self.pack_steps < 0:
            raise ConfigError("padding_cm and pack_steps must be >= 0")
        if not (self.max_panel_extent_cm > 0 and self.min_panel_width_cm >= 0 and self.max_file_mb > 0
                and self.garment_seconds >= 0 and self.garment_memory_mb >= 0 and self.max_panels >= 1
                and self.max_panel_edges >= 3 and self.max_mesh_bytes_per_cm2 > 0):
            raise ConfigError("max_panel_extent_cm, max_file_mb, max_mesh_bytes_per_cm2 must be > 0; "
                              "min_panel_width_cm, garment_seconds, garment_memory_mb >= 0; max_panels >= 1; "
                              "max_panel_edges >= 3")
        if self.mesh_format not in ("ply", "obj"):
            raise ConfigError("mesh_format must be 'ply' or 'obj'")
        b = self.bbox
        if len(b) != 4 or not all(is_number(x) and math.isfinite(x) for x in b) or not (b[0] < b[1] and b[2] < b[3]):
            raise ConfigError("bbox must be (u_min, u_max, v_min, v_max) with min < max")
        object.__setattr__(self, "bbox", tuple(float(x) for x in b))

    def replace(self, **kw) -> BuildConfig:
        return dataclasses.replace(self, **kw)


DEFAULT = BuildConfig()
