"""The image condition of GPF: which encoder a config gets, the frozen vision model, and the model
input of a batch of rendered or read pictures.

``cnn``: the pixels go into the model, whose :class:`~gp_data.train.models.PatchCNN` is trained
with it. ``vision``: a frozen local vision transformer (a CLIP vision tower or DINOv2, transformers
format, local files only) turns the pictures into token features outside the model, which owns
their projection. Pictures are (B, V, R, R) in [0, 1]: V views of :class:`~gp_data.train.views.ImageFrame`.
"""
from __future__ import annotations

import os
from pathlib import Path

import torch

from gp_data.errors import ConfigError
from gp_data.train.views import ImageFrame

VISION_ENV = "GP_DATA_VISION_PATH"


def vision_path(cfg) -> str | None:
    """The configured vision-model folder (``image_model_path`` or $GP_DATA_VISION_PATH), or None."""
    return getattr(cfg, "image_model_path", None) or os.environ.get(VISION_ENV) or None


def image_kind(cfg) -> str:
    """``none``, ``cnn`` or ``vision``: ``cfg.image_encoder`` with ``auto`` resolved (``vision``
    when the vision-model folder exists, ``cnn`` otherwise)."""
    kind = getattr(cfg, "image_encoder", "none")
    if kind == "auto":
        p = vision_path(cfg)
        return "vision" if p and Path(p).is_dir() else "cnn"
    return kind


def image_frame(cfg, normalizer) -> ImageFrame | None:
    """The frame the run's images are rendered in (from the data set's statistics), or None."""
    if image_kind(cfg) == "none":
        return None
    return ImageFrame.for_data(normalizer.mean, normalizer.std, tuple(cfg.image_views), cfg.image_resolution,
                               cfg.image_mode)


class VisionEncoder:
    """A frozen vision transformer from a local folder: pictures -> (B, V, T, D) token features."""

    def __init__(self, path: str):
        if not path or not Path(path).is_dir():
            raise ConfigError(f"image_encoder 'vision' needs image_model_path (or ${VISION_ENV}): a local folder "
                              "with CLIP-vision or DINOv2 weights in transformers format")
        os.environ.setdefault("HF_HUB_OFFLINE", "1")  # local files only: never reach for the hub
        try:
            import transformers
        except ImportError as e:
            raise ImportError("image_encoder 'vision' needs `transformers` (pip install gp_data[text])") from e
        self.processor = transformers.AutoImageProcessor.from_pretrained(path, local_files_only=True)
        model = transformers.AutoModel.from_pretrained(path, local_files_only=True)
        self.model = getattr(model, "vision_model", model).eval().requires_grad_(False)  # CLIP: its vision tower
        self.dim = int(getattr(self.model.config, "hidden_size", 0))
        self._device = torch.device("cpu")

    @torch.no_grad()
    def encode(self, pictures: torch.Tensor, device=None) -> torch.Tensor:
        """(B, V, R, R) in [0, 1] -> (B, V, T, D) float32 on ``device`` (grey replicated to RGB)."""
        device = torch.device(device) if device is not None else self._device
        if device != self._device:
            self.model.to(device)
            self._device = device
        B, V = pictures.shape[:2]
        rgb = pictures.flatten(0, 1)[:, None].expand(-1, 3, -1, -1).float().cpu().numpy()
        px = self.processor(images=list(rgb), return_tensors="pt", do_rescale=False, input_data_format="channels_first")
        out = self.model(pixel_values=px["pixel_values"].to(device)).last_hidden_state.float()
        return out.view(B, V, out.shape[1], out.shape[2])


def get_image_encoder(cfg) -> VisionEncoder | None:
    """The frozen encoder of a config (``vision``), or None (``cnn``: in the model; ``none``)."""
    return VisionEncoder(vision_path(cfg)) if image_kind(cfg) == "vision" else None


def model_image(encoder: VisionEncoder | None, pictures: torch.Tensor, keep: torch.Tensor, device) -> tuple:
    """The ``image`` argument of :meth:`gp_data.train.models.GPF.forward` for pictures (B, V, R, R):
    (pixels or vision features on ``device``, keep (B,) bool)."""
    x = pictures.to(device) if encoder is None else encoder.encode(pictures, device)
    return x, torch.as_tensor(keep, dtype=torch.bool).to(device)
