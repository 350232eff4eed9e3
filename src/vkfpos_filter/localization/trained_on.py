"""Whether images are what a set of models was trained on: the scene and the image size.

A learned APR knows one scene; on another it answers with poses of its own scene (the demo models on the
default ``vkfpos synth`` room: errors of a metre and 85 deg). The models' ``training.json`` (written by
``vkfpos_models.train``) names the synthetic scene they learned, and ``vkfpos synth`` writes the scene it
rendered into the dataset's ``scene.json``. Models trained on renders take their exact input size;
renders of another size are resized, which changes what their features see (a photo dataset resized as
in training is what such models saw, so the size is checked for renders only).
:func:`training_mismatches` says in one line where either differs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from ..datasets.synthetic import DEMO_SCENE_SEED

if TYPE_CHECKING:
    from .._typing import PathLike
    from ..datasets import Sequence
    from ..networks.onnx_models import Models

__all__ = ["training_mismatches", "trained_scene", "trained_size", "trained_textures", "rendered_scene"]


def trained_scene(models: Models) -> int | None:
    """The seed of the synthetic scene the models were trained on (their folder's ``training.json``), or
    None where that is not known (another dataset, or no record)."""
    model = models.encoder or models.apr
    try:
        scene = _training_record(Path(model.path).parent)["args"]["synthetic_scene"] if model is not None else None
    except (KeyError, TypeError):
        return None
    if scene == "demo":
        return DEMO_SCENE_SEED
    try:
        return int(scene) if scene not in (None, "") else None
    except (TypeError, ValueError):
        return None


def trained_size(folder: PathLike) -> tuple[int, int] | None:
    """(width, height) of the renders the models in ``folder`` were trained on (their ``training.json``'s
    exact resize), or None where they take another size or nothing is recorded."""
    try:
        kind, _, value = _training_record(folder)["stats"]["resize"].partition("=")
        height, width = (int(x) for x in value.lower().split("x"))
    except (ValueError, KeyError, TypeError, AttributeError):
        return None
    return (width, height) if kind == "exact" else None


def trained_textures(folder: PathLike) -> str | None:
    """The texture filter of the renders the models in ``folder`` were trained on (their ``training.json``),
    or None where nothing is recorded."""
    args = _training_record(folder).get("args")
    textures = args.get("textures") if isinstance(args, dict) else None
    return textures if isinstance(textures, str) else None


def _training_record(folder):
    """The models' ``training.json`` in ``folder`` as a dict ({} where there is none or it does not read)."""
    try:
        record = json.loads((Path(folder) / "training.json").read_text())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def rendered_scene(path: PathLike) -> int | None:
    """The seed of the synthetic scene a dataset was rendered in (``scene.json`` in the dataset's folder or
    the one above a sequence's), or None where it is not a synthetic dataset."""
    seed = _scene_record(path).get("scene_seed")
    try:
        return int(seed) if seed is not None else None
    except (TypeError, ValueError):
        return None


def _scene_record(path):
    """The ``scene.json`` of a synthetic dataset at ``path`` (or of the dataset above a sequence), or {}."""
    for folder in (Path(path), Path(path).parent):
        try:
            record = json.loads((folder / "scene.json").read_text())
        except (OSError, ValueError):
            continue
        if isinstance(record, dict):
            return record
    return {}


def training_mismatches(models: Models, sequences: list[Sequence], path: PathLike) -> str | None:
    """One line saying how the sequences' images (from the dataset at ``path``) differ from what the models
    were trained on (another synthetic scene; renders of another size where models trained on renders take
    an exact one) and the ``vkfpos synth`` flags that render what they know; None where nothing is known to
    differ."""
    differences, flags = [], []
    trained, rendered = trained_scene(models), rendered_scene(path)
    if trained is not None and rendered is not None and trained != rendered:
        room = "the demo room" if trained == DEMO_SCENE_SEED else f"scene {trained}"
        differences.append(f"rendered in synthetic scene {rendered}, the models trained on {room}")
        flags.append("--scene demo" if trained == DEMO_SCENE_SEED else f"--scene {trained}")
    model = models.encoder or models.apr
    textures = trained_textures(Path(model.path).parent) if model is not None else None
    rendered_textures = _scene_record(path).get("textures", "nearest") if rendered is not None else None
    if textures is not None and rendered_textures is not None and textures != rendered_textures:
        differences.append(f"its textures sampled {rendered_textures}, the models' {textures}")
        flags.append(f"--textures {textures}")
    spec = models.image_spec
    if trained is not None and rendered is not None and spec.resize[0] == "exact" and sequences:  # renders, as trained
        height, width = spec.resize[1]
        image_height, image_width = sequences[0].read_image(0).shape[:2]
        if (image_height, image_width) != (height, width):
            differences.append(f"images of {image_width}x{image_height}, the models take {width}x{height}")
            flags.append(f"--size {width}x{height}")
    if not differences:
        return None
    hint = f" (`vkfpos synth {' '.join(flags)}` renders what they know)" if rendered is not None else ""
    return f"{path}: not what the models were trained on: {'; '.join(differences)}: expect large errors{hint}"
