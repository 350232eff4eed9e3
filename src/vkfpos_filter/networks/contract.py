"""The vkfpos ONNX contract: roles, tensor names and the metadata each model states about itself.

Two forms of model, each describing itself in ONNX ``metadata_props``:

- full models: ``apr`` (input ``image`` [N,3,H,W] -> ``pose`` [N,6], ``log_var``
  [N,2|6]) and ``rpr`` (inputs ``image_prev``, ``image_curr`` -> ``pose``,
  ``log_var``: the current frame in the previous one);
- shared-encoder models: ``encoder`` (``image`` -> ``feature`` [N,D]),
  ``apr_head`` (``feature`` -> ``pose``, ``log_var``) and ``rpr_head``
  (``feature_prev``, ``feature_curr`` -> ``pose``, ``log_var``). The encoder runs
  once per frame.

Metadata keys (``vkfpos.`` prefix): ``role``, ``version``, ``resize``
(``shorter_side=256`` or ``exact=HxW``), ``crop`` (``none`` or ``center=HxW``),
``pixel_mean`` and ``pixel_std`` (three floats, RGB, pixels in [0, 1]),
``rotation`` (``rotvec`` or ``logq``, the half-angle log quaternion of
MapNet/AtLoc), ``log_var`` (``block`` or ``axis``), ``translation_mean`` and
``translation_std`` (three floats: the network predicts (t - mean) / std).
Image models (apr, rpr, encoder) carry the preprocessing keys; pose models
(apr, rpr, apr_head, rpr_head) the output keys.

:class:`ModelSpec` is the parsed metadata: :meth:`ModelSpec.from_metadata` reads it (with every check),
:meth:`ModelSpec.to_metadata` writes it back, and :meth:`ModelSpec.build` makes one from values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from ..errors import ModelError

__all__ = ["ModelSpec", "ROLES", "IMAGE_ROLES", "POSE_ROLES", "IO", "PREFIX", "CONTRACT_VERSION", "article"]

ROLES = ("apr", "rpr", "encoder", "apr_head", "rpr_head")
PREFIX = "vkfpos."
#: The version of the metadata contract that this library writes and reads.
CONTRACT_VERSION = "1"
IMAGE_ROLES = ("apr", "rpr", "encoder")
POSE_ROLES = ("apr", "rpr", "apr_head", "rpr_head")
IO = {
    "apr": (("image",), ("pose", "log_var")),
    "rpr": (("image_prev", "image_curr"), ("pose", "log_var")),
    "encoder": (("image",), ("feature",)),
    "apr_head": (("feature",), ("pose", "log_var")),
    "rpr_head": (("feature_prev", "feature_curr"), ("pose", "log_var")),
}
#: Layouts of a pose model's log-variance output: per block (N, 2), per axis (N, 6), or no such output.
LOG_VAR_LAYOUTS = ("block", "axis", "none")
#: The largest image side (pixels) a resize or crop may ask for.
MAX_SIDE = 8192
INPUT_RANKS = {"image": 4, "image_prev": 4, "image_curr": 4, "feature": 2, "feature_prev": 2, "feature_curr": 2}


def article(role: str) -> str:
    """'an apr', 'a rpr_head': the role with its article."""
    return f"{'an' if role[0] in 'aeiou' else 'a'} {role}"


def _floats(text, key, source):
    try:
        values = np.array([float(x) for x in text.replace(",", " ").split()])
    except ValueError as error:
        raise ModelError(f"{source}: metadata {PREFIX}{key}={text!r} must be three numbers") from error
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise ModelError(f"{source}: metadata {PREFIX}{key}={text!r} must be three finite numbers")
    return values


def _needed(meta, key, role, source):
    """The metadata value ``vkfpos.<key>``, which a model of this role must have."""
    if key not in meta:
        raise ModelError(f"{source}: {article(role)} model needs metadata {PREFIX}{key}")
    return meta[key]


def _resize(meta, role, source):
    """The ``resize`` field from ``vkfpos.resize``: ("shorter_side", N) or ("exact", (H, W))."""
    resize = _needed(meta, "resize", role, source).strip().lower()
    if resize.startswith("shorter_side="):
        try:
            side = int(resize.split("=", 1)[1])
        except ValueError as error:
            raise ModelError(f"{source}: metadata {PREFIX}resize={resize!r}: expected shorter_side=N") from error
        if not 1 <= side <= MAX_SIDE:
            raise ModelError(
                f"{source}: metadata {PREFIX}resize={resize!r}: the side must be in [1, {MAX_SIDE}] pixels"
            )
        return ("shorter_side", side)
    if resize.startswith("exact="):
        return ("exact", _size(resize.split("=", 1)[1], "resize", source))
    raise ModelError(f"{source}: metadata {PREFIX}resize={resize!r}: expected shorter_side=N or exact=HxW")


def _image_fields(meta, role, source):
    """The fields of a model that takes images: resize, crop, pixel_mean, pixel_std."""
    fields: dict[str, Any] = {"resize": _resize(meta, role, source)}
    crop = meta.get("crop", "none").strip().lower()
    if crop == "none":
        fields["crop"] = None
    elif crop.startswith("center="):
        fields["crop"] = _size(crop.split("=", 1)[1], "crop", source)
    else:
        raise ModelError(f"{source}: metadata {PREFIX}crop={crop!r}: expected none or center=HxW")
    fields["pixel_mean"] = _floats(_needed(meta, "pixel_mean", role, source), "pixel_mean", source)
    fields["pixel_std"] = _floats(_needed(meta, "pixel_std", role, source), "pixel_std", source)
    if np.any(fields["pixel_std"] <= 0):
        raise ModelError(f"{source}: metadata {PREFIX}pixel_std must be positive")
    return fields


def _pose_fields(meta, role, source):
    """The fields of a model that outputs poses: rotation, log_var, translation_mean, translation_std."""
    fields: dict[str, Any] = {"rotation": _needed(meta, "rotation", role, source)}
    if fields["rotation"] not in ("rotvec", "logq"):
        raise ModelError(f"{source}: metadata {PREFIX}rotation must be rotvec or logq, got {fields['rotation']!r}")
    fields["log_var"] = _needed(meta, "log_var", role, source)
    if fields["log_var"] not in LOG_VAR_LAYOUTS:
        raise ModelError(
            f"{source}: metadata {PREFIX}log_var must be one of {', '.join(LOG_VAR_LAYOUTS)}, got {fields['log_var']!r}"
        )
    mean = meta.get("translation_mean", "0 0 0")
    std = meta.get("translation_std", "1 1 1")
    fields["translation_mean"] = _floats(mean, "translation_mean", source)
    fields["translation_std"] = _floats(std, "translation_std", source)
    if np.any(fields["translation_std"] <= 0):
        raise ModelError(f"{source}: metadata {PREFIX}translation_std must be positive")
    return fields


def _size(text, key, source):
    try:
        height, width = (int(x) for x in text.lower().split("x"))
    except ValueError as error:
        raise ModelError(f"{source}: metadata {PREFIX}{key} expects HxW, got {text!r}") from error
    if not (1 <= height <= MAX_SIDE and 1 <= width <= MAX_SIDE):
        raise ModelError(f"{source}: metadata {PREFIX}{key}={text!r}: each side must be in [1, {MAX_SIDE}] pixels")
    return height, width


@dataclass(frozen=True)
class ModelSpec:
    """What a model's metadata says (see the module notes for the keys).

    Attributes
    ----------
    role : str
    resize : ("shorter_side", int) or ("exact", (H, W)) or None
    crop : (H, W) or None
    pixel_mean, pixel_std : ndarray of shape (3,) or None
    rotation : {"rotvec", "logq"} or None
    log_var : {"block", "axis", "none"} or None
        "none": a pose-only network (no ``log_var`` output; the filter learns its noise).
    translation_mean, translation_std : ndarray of shape (3,)
    """

    role: str
    resize: tuple | None = None
    crop: tuple | None = None
    pixel_mean: np.ndarray | None = None
    pixel_std: np.ndarray | None = None
    rotation: str | None = None
    log_var: str | None = None
    translation_mean: np.ndarray | None = None
    translation_std: np.ndarray | None = None

    @classmethod
    def from_metadata(cls, metadata: dict[str, str], source: object) -> ModelSpec:
        """Parse and check ``vkfpos.*`` metadata (a dict of strings)."""
        meta: dict[str, Any] = {k[len(PREFIX) :]: v for k, v in metadata.items() if k.startswith(PREFIX)}
        role = meta.get("role")
        if role not in ROLES:
            found = f"{role!r}" if role is not None else "none"
            raise ModelError(f"{source}: metadata {PREFIX}role must be one of {', '.join(ROLES)}, found {found}")

        version = meta.get("version", CONTRACT_VERSION)
        if version != CONTRACT_VERSION:
            raise ModelError(
                f"{source}: metadata {PREFIX}version={version!r}; this library reads version {CONTRACT_VERSION}"
            )
        fields = {"role": role}
        if role in IMAGE_ROLES:
            fields.update(_image_fields(meta, role, source))
        if role in POSE_ROLES:
            fields.update(_pose_fields(meta, role, source))
        return cls(**fields)

    @classmethod
    def build(cls, role: str, *, source: object = "the given values", **values: object) -> ModelSpec:
        """A checked spec from values as the metadata states them, e.g. ``resize="shorter_side=256"``,
        ``pixel_mean=(0.485, 0.456, 0.406)``, ``rotation="logq"`` (None values are left out).

        The values go through :meth:`from_metadata`, so they meet the same checks as a model file's.
        """
        unknown = sorted(set(values) - set(_KEYS))
        if unknown:
            raise ModelError(f"{source}: unknown metadata key(s) {', '.join(unknown)}; known: {', '.join(_KEYS)}")
        metadata = {PREFIX + "role": role}
        for key, value in values.items():
            if value is not None:
                metadata[PREFIX + key] = value if isinstance(value, str) else _format_floats(value)
        return cls.from_metadata(metadata, source)

    @property
    def input_size(self) -> tuple[int, int] | None:
        """The (H, W) every preprocessed image has (crop, else exact resize), or None where it depends on
        the images (shorter_side without crop)."""
        if self.crop is not None:
            return self.crop
        return self.resize[1] if self.resize is not None and self.resize[0] == "exact" else None

    @property
    def outputs(self) -> tuple[str, ...]:
        """The output names this model must have: its role's, less ``log_var`` for a pose-only one."""
        names = IO[self.role][1]
        return tuple(name for name in names if not (name == "log_var" and self.log_var == "none"))

    def to_metadata(self) -> dict[str, str]:
        """The ``vkfpos.*`` metadata (dict of str) that :meth:`from_metadata` reads back as this spec."""
        meta: dict[str, Any] = {"role": self.role, "version": CONTRACT_VERSION}
        if self.role in IMAGE_ROLES:
            kind, value = cast(tuple, self.resize)  # an image model's: set
            meta["resize"] = f"shorter_side={value}" if kind == "shorter_side" else f"exact={value[0]}x{value[1]}"
            meta["crop"] = "none" if self.crop is None else f"center={self.crop[0]}x{self.crop[1]}"
            meta["pixel_mean"] = _format_floats(self.pixel_mean)
            meta["pixel_std"] = _format_floats(self.pixel_std)
        if self.role in POSE_ROLES:
            meta["rotation"], meta["log_var"] = self.rotation, self.log_var
            meta["translation_mean"] = _format_floats(self.translation_mean)
            meta["translation_std"] = _format_floats(self.translation_std)
        return {PREFIX + key: value for key, value in meta.items()}


_KEYS = ("resize", "crop", "pixel_mean", "pixel_std", "rotation", "log_var", "translation_mean", "translation_std")


def _format_floats(values):
    """Three numbers as metadata text, exact to float32."""
    return " ".join(f"{float(v):.9g}" for v in values)
