"""gp_data's exception hierarchy.

Every failure that a garment's inputs can cause is a :class:`GarmentError` with a stable
``category`` (a short snake_case string recorded in the data-set manifest), the file it
concerns, the JSON path or field inside that file when there is one, and a human reason.
"""
from __future__ import annotations

# The stable categories. Adding one is fine; renaming one breaks manifests.
CATEGORIES = (
    "missing_file",
    "bad_json",
    "bad_yaml",
    "schema_violation",
    "unknown_curvature",
    "open_edge_loop",
    "self_intersecting_panel",
    "degenerate_panel",
    "mesh_parse_error",
    "vertex_count_mismatch",
    "segmentation_mismatch",
    "non_finite",
    "uv_fit_failed",
    "outline_mismatch",
    "degenerate_mesh",  # flat panel mesh with zero-area or flipped faces (ingest)
    "remesh_failed",
    "lift_failed",
    "overlap",
    "out_of_bbox",
    "internal_error",
)


class GPDataError(Exception):
    """Base class of every error gp_data raises on purpose."""


class ConfigError(GPDataError):
    """A bad build/training configuration (not a garment's fault)."""


class GarmentError(GPDataError):
    """A garment's inputs are unusable.

    Parameters
    ----------
    category : str
        One of :data:`CATEGORIES`.
    message : str
        What is wrong, for a person.
    file : str, optional
        The offending file (path as given).
    field : str, optional
        JSON path (``$.pattern.panels.left_ftorso.edges[3].curvature``) or line/field name.
    """

    def __init__(self, category: str, message: str, file: str | None = None, field: str | None = None):
        if category not in CATEGORIES:
            raise ValueError(f"unknown error category {category!r}")
        self.category = category
        self.message = message
        self.file = None if file is None else str(file)
        self.field = field
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.file:
            where = f" [{self.file}"
            where += f" at {self.field}]" if self.field else "]"
        elif self.field:
            where = f" [at {self.field}]"
        return f"{self.category}: {self.message}{where}"

    def to_dict(self) -> dict:
        return {"category": self.category, "message": str(self), "file": self.file, "field": self.field}

    def __reduce__(self):  # picklable across joblib / dask workers
        return (type(self), (self.category, self.message, self.file, self.field))
