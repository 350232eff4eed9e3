"""From images to a trajectory: decode, preprocess, run the networks once per frame, filter.

With shared-encoder models the encoder runs once per frame and its feature
serves that frame's APR and both RPR pairs the frame belongs to; full models
need three encoder passes per frame (APR, and each image of the RPR pair).
Images are decoded and preprocessed in a thread pool while inference runs.

An unreadable image (with ``skip_unreadable``) keeps its place in time: the
frame gets no APR (``apr_valid`` False) and the RPR bridges it, running on the
readable frames on either side and sharing that motion equally between the
steps (each with the variance divided by the number of steps). Without a
readable frame on one side the steps get an identity motion with a variance of
exp(20) (no information).
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np

from .._files import as_path
from ..data.predictions import PRIOR_LOG_VAR, Predictions, log_var_bounds
from ..datasets import ImageReadError, Sequence
from ..errors import InputError, ModelError
from ..fusion.inputs import resolve_options
from ..fusion.sequences import filter_sequence, single_shot, smooth_sequence
from ..lie import se3
from ..networks.onnx_models import as_models
from ..networks.preprocessing import decode_outputs, preprocess, same_preprocessing

if TYPE_CHECKING:
    from .._typing import PathLike
    from ..data.trajectory import Trajectory
    from ..fusion.options import FilterOptions
    from ..networks.onnx_models import Models

__all__ = ["localize", "predict", "MODES"]

MODES = ("single", "filter", "smooth")


def _as_sequence(source):
    if isinstance(source, Sequence):
        return source
    if source is None or isinstance(source, str | bytes) or not hasattr(source, "__iter__"):
        raise InputError(f"`source` must be a dataset Sequence or a list of image paths, got {type(source).__name__}")
    paths = [as_path(p, "source") for p in source]
    if not paths:
        raise InputError("no images given")
    return Sequence("images", np.arange(len(paths)) / 30.0, None, paths)


class _Frames:
    """Frames in order, decoded by a thread pool a few batches ahead and preprocessed for each of ``specs``
    (a list per frame, None for an unreadable one)."""

    def __init__(self, sequence, specs, batch, workers, skip_unreadable):
        self.sequence, self.specs, self.batch, self.skip = sequence, specs, batch, skip_unreadable
        self.pool = ThreadPoolExecutor(max_workers=workers) if workers > 0 else None

    def _load(self, i):
        try:
            image = self.sequence.read_image(i)
        except ImageReadError:
            if not self.skip:
                raise
            return None
        try:
            return [preprocess(image, spec) for spec in self.specs]  # decoded once, preprocessed per model
        except ModelError as error:
            raise ModelError(f"{self.sequence.name} frame {i}: {error}") from error

    def batches(self):
        """Yield (indices, images) with None for an unreadable image."""
        n = len(self.sequence)
        starts = list(range(0, n, self.batch))
        if self.pool is None:
            for start in starts:
                indices = range(start, min(n, start + self.batch))
                yield list(indices), [self._load(i) for i in indices]
            return
        pending, submitted = deque(), 0
        for _ in starts:
            while submitted < len(starts) and len(pending) <= 3:  # keep three batches decoding ahead
                indices = list(range(starts[submitted], min(n, starts[submitted] + self.batch)))
                pending.append((indices, [self.pool.submit(self._load, i) for i in indices]))
                submitted += 1
            indices, futures = pending.popleft()
            yield indices, [f.result() for f in futures]

    def close(self):
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


def _stack(images):
    return np.stack(images).astype(np.float32, copy=False)


def _rpr_across_gaps(n, readable, run_pair, spec):
    """RPR pose vectors, log-variances and validity for all n-1 steps, across unreadable frames.

    The RPR runs on each pair of consecutive readable frames; a pair that spans unreadable frames gives
    each step it covers an equal share of its motion and of its variance. A step no readable pair covers
    (before the first readable frame, after the last) has no relative pose: it is missing (``rpr_valid``
    False), and the filter bridges it as any missing step (:func:`vkfpos_filter.fusion.bridging.bridged_motion`).
    A pose-only RPR gives no log-variances (None) where every step has its own pair; PRIOR_LOG_VAR
    otherwise, as the filter would take it.
    """
    good = np.flatnonzero(readable)
    pose, valid = np.zeros((n - 1, 6)), np.zeros(n - 1, bool)
    pairs = [(a, b) for a, b in zip(good[:-1], good[1:], strict=True)]
    p, lv = decode_outputs(*run_pair(np.array(pairs)), spec) if pairs else (np.zeros((0, 6)), None)
    if lv is None and len(pairs) == n - 1:
        return p, None, None
    if lv is None:
        lv = np.tile(PRIOR_LOG_VAR["rpr"], (len(pairs), 1))
    width = lv.shape[1]
    log_var = np.tile(PRIOR_LOG_VAR["rpr"] if width == 2 else np.repeat(PRIOR_LOG_VAR["rpr"], 3), (n - 1, 1))
    for (a, b), pv, v in zip(pairs, p, lv, strict=True):
        steps = b - a
        valid[a:b] = True
        if steps == 1:
            pose[a], log_var[a] = pv, v
        else:
            step = se3.to_pose_vector(se3.exp(se3.log(se3.from_pose_vector(pv)) / steps))
            pose[a:b] = step
            log_var[a:b] = np.maximum(v - np.log(steps), log_var_bounds(width)[0])  # its share, in range
    return pose, log_var, None if valid.all() else valid


def _absolute_pass(sequence, models, batch, workers, skip_unreadable, progress):
    """Decode, preprocess, encode and run the APR on every frame, in batches: readable (N,), the frames'
    codes for the RPR (dict index -> code: the encoder's feature, or the image preprocessed as the RPR
    model declares), APR pose vectors (N, 6) and log-variances."""
    from tqdm import tqdm

    n = len(sequence)
    own_rpr = models.has_rpr and not models.shared and not same_preprocessing(models.image_spec, models.rpr.spec)
    specs = [models.image_spec] + ([models.rpr.spec] if own_rpr else [])
    frames = _Frames(sequence, specs, batch, workers, skip_unreadable)
    readable = np.zeros(n, bool)
    apr_pose, apr_log_var, codes = np.full((n, 6), np.nan), None, {}
    bar = tqdm(total=n, desc=sequence.name, unit="frame", disable=not progress)
    try:
        for indices, batch_images in frames.batches():
            ok = [i for i, image in zip(indices, batch_images, strict=True) if image is not None]
            readable[ok] = True
            if ok:
                code = models.encode(_stack([images[0] for images in batch_images if images is not None]))
                rpr_code = [images[-1] for images in batch_images if images is not None] if own_rpr else code
                codes.update(zip(ok, rpr_code, strict=True))
                pose, log_var = decode_outputs(*models.absolute(code), models.apr_spec)
                apr_pose[ok] = pose
                if log_var is not None:  # a pose-only APR leaves apr_log_var None
                    if apr_log_var is None:
                        apr_log_var = np.full((n, log_var.shape[1]), np.nan)
                    apr_log_var[ok] = log_var
            bar.update(len(indices))
    finally:
        frames.close()
        bar.close()
    if not readable.any():
        raise ImageReadError(f"{sequence.name}: none of the {n} images could be read")
    return readable, codes, apr_pose, apr_log_var


def predict(
    source: Sequence | list[PathLike], models: Models | PathLike, *, batch: int = 16, workers: int | None = None,
    skip_unreadable: bool = False, progress: bool = True,
) -> Predictions:  # fmt: skip
    """Run the networks over a sequence and return its :class:`Predictions`.

    Parameters
    ----------
    source : Sequence or list of image paths
    models : Models or path
        From :func:`vkfpos_filter.networks.onnx_models.load_models`, or the folder or file it loads them from.
    batch : int
        Frames per inference call.
    workers : int, optional
        Decoding threads (0: decode in the main thread, without overlap). By
        default one thread where the machine has more than two cores, else 0:
        with two cores onnxruntime's threads already use both, and a decoding
        thread only competes with them (measured in benchmarks/pipeline.py).
    skip_unreadable : bool
        Count unreadable images and treat them as frames without APR instead of failing.
    progress : bool
        Show a tqdm progress bar with frames/s.
    """
    sequence = _as_sequence(source)
    models = as_models(models)
    n = len(sequence)
    if batch < 1:
        raise InputError(f"batch must be >= 1, got {batch}")
    if workers is None:
        workers = 1 if (os.cpu_count() or 1) > 2 else 0
    readable, codes, apr_pose, apr_log_var = _absolute_pass(sequence, models, batch, workers, skip_unreadable, progress)

    def run_pairs(pairs):
        outputs = []
        for start in range(0, len(pairs), batch):
            a, b = pairs[start : start + batch].T
            outputs.append(models.relative(_stack([codes[i] for i in a]), _stack([codes[i] for i in b])))
        log_vars = [log_var for _, log_var in outputs]
        return np.concatenate([pose for pose, _ in outputs]), None if log_vars[0] is None else np.concatenate(log_vars)

    rpr_valid = None
    if not models.has_rpr:  # an APR alone: the filter uses a constant-velocity prior
        rpr_pose, rpr_log_var = None, None
    elif n > 1:
        rpr_pose, rpr_log_var, rpr_valid = _rpr_across_gaps(n, readable, run_pairs, models.rpr_spec)
    else:
        rpr_pose, rpr_log_var = np.zeros((0, 6)), np.zeros((0, 2))
    gt = None if sequence.poses is None else se3.to_pose_vector(sequence.poses)
    return Predictions(
        timestamps=np.asarray(sequence.timestamps, float),
        apr_pose=apr_pose,
        apr_log_var=apr_log_var,
        rpr_pose=rpr_pose,
        rpr_log_var=rpr_log_var,
        apr_valid=readable,
        rpr_valid=rpr_valid,
        gt_pose=gt,
        source=sequence.name,
    )


def localize(
    source: Sequence | list[PathLike], models: Models | PathLike, mode: str = "filter",
    options: FilterOptions | None = None, *, batch: int = 16, workers: int | None = None,
    skip_unreadable: bool = False, progress: bool = True,
) -> tuple[Trajectory, Predictions]:  # fmt: skip
    """Localize a sequence of images: (Trajectory, Predictions).

    Parameters
    ----------
    source : Sequence or list of image paths
    models : Models or path
        As :func:`predict`.
    mode : {"single", "filter", "smooth"}
        APR alone, the causal EKF, or the offline smoother.
    options : FilterOptions, optional
        How to filter (:class:`~vkfpos_filter.fusion.options.FilterOptions`; the defaults when omitted).
    """
    if mode not in MODES:
        raise InputError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    options = resolve_options(options, {})  # checked before the networks run
    predictions = predict(
        source, models, batch=batch, workers=workers, skip_unreadable=skip_unreadable, progress=progress
    )
    run = {"single": single_shot, "filter": filter_sequence, "smooth": smooth_sequence}[mode]
    return run(predictions, options), predictions
