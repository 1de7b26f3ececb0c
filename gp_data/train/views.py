"""Pictures of garment particles through the image projection π_I and an orthographic view P
(:func:`gp_data.train.objectives.view_matrix`): silhouette masks (the editing observation and the
sketch-style condition), depth-shaded renders and line sketches (the image condition of GPF), and
their PNG files.

Pixels map to the view plane through ``bounds = (left, right, bottom, top)`` in cm, the outer edges
of the image; a PNG written here records them in the text chunk ``gp_data:bounds`` (and the view in
``gp_data:view``), so a reader can put its pixels back into cm.

Modes of :func:`render_views`
-----------------------------
``silhouette``  1 where a particle (splatted with a disc of about its spacing) covers the pixel, else 0
``depth``       the nearest particle's depth along the view direction, 0.25 (far) .. 1 (near), 0 off
                the garment: a shaded render of the draped shape
``sketch``      lines: the silhouette's outline and the visible boundary particles (hems, seams, panel
                edges), 1 on a line, else 0 — a sketch of the garment as drawn
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from gp_data.analysis.metrics import resample
from gp_data.dataset.io import atomic_write
from gp_data.errors import ConfigError, GarmentError
from gp_data.train.config import IMAGE_MODES
from gp_data.train.objectives import view_matrix


def _pil():
    """PIL's Image module (PNG files; the ``Pillow`` package)."""
    try:
        from PIL import Image
    except ImportError as e:  # pragma: no cover - Pillow comes with matplotlib here
        raise ImportError("PNG images need Pillow (pip install pillow)") from e
    return Image


def read_png(path: str | Path, what: str = "PNG") -> tuple[np.ndarray, dict]:
    """(h, w) float32 in [0, 1] and the PNG's text chunks. The value is the alpha channel when the
    image has a varying one, else the luminance (white garment on black)."""
    Image = _pil()
    path = Path(path)
    if not path.is_file():
        raise GarmentError("missing_file", f"{what} not found", file=str(path))
    try:
        with Image.open(path) as im:
            im.load()
            text = dict(getattr(im, "text", {}) or {})
            bands = im.getbands()
            if "A" in bands and im.getextrema()[bands.index("A")][0] != im.getextrema()[bands.index("A")][1]:
                a = np.asarray(im.getchannel("A"))
            else:
                a = np.asarray(im.convert("L"))
    except OSError as e:  # PIL's UnidentifiedImageError is an OSError
        raise GarmentError("schema_violation", f"not a readable image: {e}", file=str(path)) from None
    return a.astype(np.float32) / 255.0, text


def write_png(path: str | Path, image: np.ndarray, bounds=None, view=None) -> Path:
    """Write an (h, w) image in [0, 1] as an 8-bit grey PNG (atomically), with ``bounds`` and ``view``
    in its ``gp_data:bounds`` / ``gp_data:view`` text chunks when given."""
    Image = _pil()
    from PIL.PngImagePlugin import PngInfo  # Pillow's, with Image

    info = PngInfo()
    if bounds is not None:
        info.add_text("gp_data:bounds", " ".join(f"{x:.6f}" for x in bounds))
    if view is not None:
        info.add_text("gp_data:view", view if isinstance(view, str)
                      else " ".join(f"{x:.9g}" for x in view_matrix(view).reshape(-1)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp:
        pixels = np.clip(np.round(np.asarray(image, dtype=np.float64) * 255), 0, 255).astype(np.uint8)
        Image.fromarray(pixels, mode="L").save(tmp, format="PNG", pnginfo=info)
    return path


def splat_radius_cm(points: np.ndarray, k: int = 1) -> float:
    """1.5 × the median distance of ``points`` (n, d) to their ``k``-th nearest neighbour: a splat
    that closes the gaps (k = 4 sees past the coincident particles of a seam's two panels)."""
    if len(points) <= k:
        return 1.0
    d, _ = cKDTree(points).query(points, k=k + 1)
    return 1.5 * float(np.median(d[:, k]))


def pixel_size(bounds, shape) -> tuple[float, float]:
    """(width, height) of a pixel in cm for image ``bounds`` (left, right, bottom, top) and ``shape`` (h, w)."""
    left, right, bottom, top = bounds
    h, w = shape
    return (right - left) / w, (top - bottom) / h


def parse_bounds(text, path) -> tuple[float, float, float, float]:
    try:
        b = tuple(float(x) for x in str(text).replace(",", " ").split())
    except ValueError:
        b = ()
    if len(b) != 4 or not all(math.isfinite(x) for x in b) or not (b[0] < b[1] and b[2] < b[3]):
        raise GarmentError("schema_violation", f"bounds must be 'left right bottom top' (cm) with left < right, "
                           f"bottom < top; got {text!r}", file=str(path), field="gp_data:bounds")
    return b


def read_silhouette(path: str | Path, n_points: int, bounds=None, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Points sampled uniformly from a silhouette mask PNG, in view-plane cm.

    Parameters
    ----------
    path : PNG (see the module notes for the foreground rule)
    n_points : number of points: foreground pixels drawn without replacement when there are
        enough (all of them plus repeats otherwise), each jittered uniformly inside its pixel
    bounds : (left, right, bottom, top) cm of the image's outer edges; default: the PNG text
        chunk ``gp_data:bounds``
    seed : jitter / selection seed

    Returns
    -------
    points : (n_points, 2) float64 cm (image right, image up)
    info : ``bounds``, ``view`` (the ``gp_data:view`` chunk or None), ``size`` (h, w), ``pixels``
        (foreground count), ``pixel_cm`` (width, height of a pixel)
    """
    path = Path(path)
    gray, text = read_png(path, "silhouette PNG")
    mask = gray >= 0.5
    if bounds is None:
        if "gp_data:bounds" not in text:
            raise GarmentError("schema_violation", "the PNG has no gp_data:bounds text chunk; pass its extent "
                               "in cm: bounds=(left, right, bottom, top) (gpdata edit --bounds L,R,B,T)", file=str(path),
                               field="gp_data:bounds")
        bounds = parse_bounds(text["gp_data:bounds"], path)
    else:
        bounds = parse_bounds(" ".join(str(float(x)) for x in bounds), path)
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise GarmentError("schema_violation", "the silhouette mask is empty (no foreground pixel)", file=str(path))
    if n_points < 1:
        raise ConfigError("n_points must be >= 1")
    rng = np.random.default_rng(seed)
    sel = resample(np.arange(len(rows), dtype=np.float64)[:, None], n_points, rng)[:, 0].astype(np.int64)
    sx, sy = pixel_size(bounds, mask.shape)
    jitter = rng.random((n_points, 2))
    x = bounds[0] + (cols[sel] + jitter[:, 0]) * sx
    y = bounds[3] - (rows[sel] + jitter[:, 1]) * sy  # row 0 is the top of the image
    view = text.get("gp_data:view")
    return np.stack([x, y], axis=1), {"bounds": list(bounds), "view": view, "size": list(mask.shape),
                                      "pixels": len(rows), "pixel_cm": [sx, sy]}


def silhouette_mask(points: np.ndarray, bounds, size: tuple[int, int], radius_px: float) -> np.ndarray:
    """(h, w) bool mask: pixels within ``radius_px`` of a view-plane point (cm), rows from the top."""
    p = np.asarray(points, dtype=np.float64)
    h, w = size
    sx, sy = pixel_size(bounds, size)
    c = np.floor((p[:, 0] - bounds[0]) / sx).astype(np.int64)
    r = np.floor((bounds[3] - p[:, 1]) / sy).astype(np.int64)
    ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    mask = np.zeros((h, w), dtype=bool)
    mask[r[ok], c[ok]] = True
    k = math.ceil(radius_px)
    if k > 0:
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
        mask = ndimage.binary_dilation(mask, structure=(xx * xx + yy * yy) <= radius_px * radius_px)
    return mask


def write_silhouette(path: str | Path, points: np.ndarray, bounds=None, resolution: int = 256,
                     radius_cm: float | None = None, margin: float = 0.05, view=None) -> dict:
    """Render view-plane points (cm) as a silhouette mask PNG with its scale in text chunks.

    Parameters
    ----------
    points : (n, 2) cm, e.g. ``Projection.view("front")(particles)``
    bounds : (left, right, bottom, top) cm; default the points' box grown by ``margin`` × its size
        and widened to square pixels
    resolution : pixels along the longer side
    radius_cm : splat radius; default 1.5 × the median nearest-neighbour spacing of the points
        (closes the gaps between particles)
    view : recorded as ``gp_data:view`` (a view name, or the 6 numbers of P row by row)

    Returns
    -------
    dict: ``path``, ``bounds``, ``size`` (h, w), ``pixels`` (foreground count)
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ConfigError(f"points must be (n >= 2, 2), got {p.shape}")
    lo, hi = p.min(0), p.max(0)
    if bounds is None:
        ext = float(max(hi - lo)) or 1.0
        lo, hi = lo - margin * ext, hi + margin * ext
        size_cm = hi - lo
        px = max(size_cm) / resolution
        w, h = max(1, math.ceil(size_cm[0] / px)), max(1, math.ceil(size_cm[1] / px))
        cx, cy = (lo + hi) / 2
        bounds = (cx - w * px / 2, cx + w * px / 2, cy - h * px / 2, cy + h * px / 2)
    else:
        bounds = parse_bounds(" ".join(str(float(x)) for x in bounds), path)
        px = max(bounds[1] - bounds[0], bounds[3] - bounds[2]) / resolution
        w = max(1, round((bounds[1] - bounds[0]) / px))
        h = max(1, round((bounds[3] - bounds[2]) / px))
    if radius_cm is None:
        radius_cm = splat_radius_cm(p)
    sx, _ = pixel_size(bounds, (h, w))
    mask = silhouette_mask(p, bounds, (h, w), radius_cm / sx)
    path = write_png(path, mask.astype(np.float32), bounds, view)
    return {"path": str(path), "bounds": list(bounds), "size": [h, w], "pixels": int(mask.sum())}


def view_from_text(text: str | None):
    """The view a ``gp_data:view`` chunk names: a view name, a (3, 2) matrix, or None."""
    if text is None:
        return None
    parts = text.split()
    if len(parts) == 1:
        return parts[0]
    return np.array([float(x) for x in parts]).reshape(3, 2)


# ----------------------------------------------------------------------------- image conditions
@dataclass(frozen=True)
class ImageFrame:
    """How a garment becomes the image condition: views, resolution, mode and the cm frame of each view.

    views : view names or azimuths (:func:`~gp_data.train.objectives.view_matrix`), e.g. front and back
    resolution : pixels per side (square images)
    mode : one of :data:`IMAGE_MODES`
    bounds : one (left, right, bottom, top) cm square per view
    depth : one (near, far) cm range of the depth along each view's direction (``depth`` shading)
    """

    views: tuple
    resolution: int
    mode: str
    bounds: tuple
    depth: tuple

    @classmethod
    def for_data(cls, mean, std, views=("front", "back"), resolution: int = 64, mode: str = "depth",
                 extent: float = 2.5) -> ImageFrame:
        """The frame of a data set with column means / stds ``mean``, ``std`` (6,), cm: per view a
        square centred on the mean garment's projection, ``extent`` × the largest projected std on
        each side (every garment of the set is then seen at the same scale and place, as a camera
        fixed on the body would)."""
        if mode not in IMAGE_MODES:
            raise ConfigError(f"image mode must be one of {IMAGE_MODES}, got {mode!r}")
        if resolution < 8:
            raise ConfigError("image resolution must be >= 8")
        m = np.asarray(mean, dtype=np.float64)[2:5]
        s = np.asarray(std, dtype=np.float64)[2:5]
        bounds, depth = [], []
        for v in views:
            P = view_matrix(v)
            c = m @ P
            half = extent * float(np.sqrt((P ** 2 * (s ** 2)[:, None]).sum(0)).max())
            bounds.append(tuple(float(x) for x in (c[0] - half, c[0] + half, c[1] - half, c[1] + half)))
            d = np.cross(P[:, 0], P[:, 1])  # towards the camera
            dm, ds = float(m @ d), float(np.sqrt(((d * s) ** 2).sum()))
            depth.append((dm + extent * ds, dm - extent * ds))
        return cls(tuple(views), int(resolution), mode, tuple(bounds), tuple(depth))

    def render(self, particles: np.ndarray) -> np.ndarray:
        """(V, R, R) float32 in [0, 1]: the garment ``particles`` (n, 6) cm seen in every view."""
        return render_views(particles, self)

    def to_dict(self) -> dict:
        return {"views": [v if isinstance(v, str) else float(v) for v in self.views], "resolution": self.resolution,
                "mode": self.mode, "bounds": [list(b) for b in self.bounds], "depth": [list(d) for d in self.depth]}

    @classmethod
    def from_dict(cls, d: dict) -> ImageFrame:
        return cls(tuple(d["views"]), int(d["resolution"]), str(d["mode"]), tuple(tuple(b) for b in d["bounds"]),
                   tuple(tuple(x) for x in d["depth"]))


def _zbuffer(q: np.ndarray, depth: np.ndarray, bounds, R: int, radius_px: float) -> np.ndarray:
    """(R, R) float64: the largest ``depth`` of the points ``q`` (n, 2) cm splatted with discs of
    ``radius_px`` pixels, -inf where no point lands (a loop over the disc's offsets, not the points)."""
    sx, sy = pixel_size(bounds, (R, R))
    c = np.floor((q[:, 0] - bounds[0]) / sx).astype(np.int64)
    r = np.floor((bounds[3] - q[:, 1]) / sy).astype(np.int64)
    buf = np.full(R * R, -np.inf)
    k = max(0, math.ceil(radius_px))
    for dy in range(-k, k + 1):
        for dx in range(-k, k + 1):
            if dx * dx + dy * dy > radius_px * radius_px and (dx or dy):
                continue
            rr, cc = r + dy, c + dx
            ok = (rr >= 0) & (rr < R) & (cc >= 0) & (cc < R)
            np.maximum.at(buf, rr[ok] * R + cc[ok], depth[ok])
    return buf.reshape(R, R)


def render_views(particles: np.ndarray, frame: ImageFrame) -> np.ndarray:
    """The garment ``particles`` (n, 6) cm (u, v, x, y, z, boundary) in every view of ``frame``.

    Returns
    -------
    (V, R, R) float32 in [0, 1], rows from the top of each view (see the module notes for the modes).
    """
    p = np.asarray(particles, dtype=np.float64)
    R = frame.resolution
    out = np.zeros((len(frame.views), R, R), dtype=np.float32)
    if len(p) == 0:
        return out
    # the spacing on the surface (3D), not in the picture, where the garment's front and back layers overlap
    radius = splat_radius_cm(p[:, 2:5], k=4)
    for i, (v, bounds, (near, far)) in enumerate(zip(frame.views, frame.bounds, frame.depth)):
        P = view_matrix(v)
        q = p[:, 2:5] @ P
        d = p[:, 2:5] @ np.cross(P[:, 0], P[:, 1])
        z = _zbuffer(q, d, bounds, R, radius / pixel_size(bounds, (R, R))[0])
        hit = np.isfinite(z)
        if frame.mode == "silhouette":
            out[i] = hit
        elif frame.mode == "depth":
            shade = 0.25 + 0.75 * np.clip((z - far) / max(near - far, 1e-9), 0.0, 1.0)
            out[i] = np.where(hit, shade, 0.0)
        else:  # sketch: outline of the silhouette and the visible boundary particles
            outline = hit & ~ndimage.binary_erosion(hit, border_value=0)
            b = p[:, 5] >= 0.5
            zb = _zbuffer(q[b], d[b], bounds, R, 0.0)
            # a boundary particle within two splat radii of the front surface is visible
            out[i] = outline | (np.isfinite(zb) & (zb >= z - 2.0 * radius))
    return out


def read_image(path: str | Path, frame: ImageFrame, view: int = 0) -> np.ndarray:
    """An image file as the condition of ``frame``'s view ``view``: (R, R) float32 in [0, 1].

    A PNG carrying ``gp_data:bounds`` (written by :func:`write_png`, :func:`write_silhouette` or
    ``gpdata sample --image``) is resampled from its cm extent into the frame's; any other image is
    taken as framed like the training images (the garment where the frame puts it) and resized.
    """
    gray, text = read_png(path, "image")
    R = frame.resolution
    if "gp_data:bounds" in text:
        src = parse_bounds(text["gp_data:bounds"], path)
        dst = frame.bounds[view]
        x = dst[0] + (np.arange(R) + 0.5) * (dst[1] - dst[0]) / R  # pixel centres, cm
        y = dst[3] - (np.arange(R) + 0.5) * (dst[3] - dst[2]) / R
        h, w = gray.shape
        cols = np.floor((x - src[0]) / (src[1] - src[0]) * w).astype(np.int64)
        rows = np.floor((src[3] - y) / (src[3] - src[2]) * h).astype(np.int64)
        ok = ((rows >= 0) & (rows < h))[:, None] & ((cols >= 0) & (cols < w))[None, :]
        img = gray[np.clip(rows, 0, h - 1)][:, np.clip(cols, 0, w - 1)]
        return np.where(ok, img, 0.0).astype(np.float32)
    Image = _pil()
    pil = Image.fromarray(np.round(gray * 255).astype(np.uint8), mode="L").resize((R, R), Image.BILINEAR)
    return np.asarray(pil).astype(np.float32) / 255.0
