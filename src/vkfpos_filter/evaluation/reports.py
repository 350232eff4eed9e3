"""Evaluate an estimated trajectory against ground truth, the way `vkfpos eval` reports it."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import __version__
from .._files import as_path, atomic_savez, npz_array, open_npz, write_json
from ..data.predictions import load_predictions
from ..data.trajectory import Trajectory
from ..data.trajectory_io import associate, detect_format, read_trajectory
from ..datasets import open_sequence
from ..errors import FileFormatError, InputError, VkfposError
from ..fusion.refit_schedule import FIRST_TAKE_UP
from ..lie import se3
from ..noise.motion import MotionNoise
from ..noise.scales import MIN_LEARNING_FRAMES
from . import metrics
from .metrics import calibration_summary, nees, nis_summary

if TYPE_CHECKING:
    from .._typing import PathLike

__all__ = [
    "read_reference",
    "evaluate",
    "paper_table",
    "consistency_lines",
    "apr_consistency_lines",
    "save_results",
    "load_results",
    "saved_results",
    "comparison_table",
]


def _check_evaluation_options(rpe_delta, rpe_unit, n_align):
    """InputErrors for an RPE spacing that is not positive (a whole number of frames) or an alignment on
    fewer than one pose."""
    if rpe_unit not in ("frames", "m"):
        raise InputError(f"`rpe_unit` must be 'frames' or 'm', got {rpe_unit!r}")
    if not isinstance(rpe_delta, int | float) or not math.isfinite(rpe_delta) or rpe_delta <= 0:
        raise InputError(f"the RPE spacing (--rpe-delta) must be positive and finite, got {rpe_delta!r}")
    if rpe_unit == "frames" and int(rpe_delta) != rpe_delta:
        raise InputError(f"the RPE spacing (--rpe-delta) in frames must be a whole number, got {rpe_delta!r}")
    if n_align is not None and (not isinstance(n_align, int | np.integer) or n_align < 1):
        raise InputError(f"`n_align` (--n-align) must be a whole number >= 1, got {n_align!r}")


def evaluate(
    estimate: Trajectory,
    reference: Trajectory,
    *,
    align: str = "none",
    max_diff: float = 0.01,
    offset: float = 0.0,
    rpe_delta: float = 1,
    rpe_unit: str = "frames",
    n_align: int | None = None,
    thresholds: tuple | str = metrics.DEFAULT_THRESHOLDS,
    per_frame: bool = False,
    median: str = "numpy",
) -> dict:
    """Errors of ``estimate`` against ``reference`` after timestamp association.

    Parameters
    ----------
    estimate, reference : Trajectory
    align : {"none", "se3", "sim3"}
        Alignment of the estimate before computing errors (default none: APR
        results live in the scene frame, as in the papers).
    max_diff, offset : float
        Association tolerance and the offset added to the estimate's times (s).
    rpe_delta, rpe_unit
        RPE pair spacing, in frames or metres travelled.
    n_align : int, optional
        Estimate the alignment on the first n matched poses only.
    thresholds : tuple of (float, float) or str
        The success rates' (metres, degrees) thresholds (``<=``), or a preset's name or a list's text
        (:func:`~vkfpos_filter.evaluation.metrics.parse_thresholds`): a preset compares with ``<`` and
        counts the ground truth's frames without an estimate as failures
        (:data:`~vkfpos_filter.evaluation.metrics.MISSING_ERRORS`), in its rates and in the medians.
    median : {"numpy", "upper"}
        numpy's median or the upper one, ``sorted[N // 2]`` (ACE's, DSAC*'s).
    per_frame : bool
        Also return what each frame gave (see below), for saved results.

    Returns
    -------
    dict
        ``frames``, ``translation_m`` and ``rotation_deg`` (median, mean, rmse,
        max; mean, rmse and max over the matched frames), ``ate_rmse_m``, ``rpe_translation_m`` and
        ``rpe_rotation_deg`` (rmse, median), ``success_rates``, ``missing`` (the ground truth's frames
        without an estimate), ``missing_are_failures``, ``median`` (its kind), ``alignment`` and, where the
        estimate has covariances
        and the alignment is rigid, ``calibration``. With ``per_frame``: ``per_frame``
        (``timestamps`` of the ground truth, ``translation_m``, ``rotation_deg``, lists),
        ``alignment_transform`` (``rotation`` 3x3, ``translation``, ``scale``: p -> s R p + t) and
        ``aligned_estimate`` (``pose`` (N, 4, 4) as nested lists).
    """
    for name, value in (("estimate", estimate), ("reference", reference)):
        if not isinstance(value, Trajectory):
            raise InputError(f"`{name}` must be a Trajectory, got {type(value).__name__}")
    _check_evaluation_options(rpe_delta, rpe_unit, n_align)
    i_ref, i_est = associate(
        reference, estimate, max_diff=max_diff, offset=offset, names=("the ground truth", "the estimate")
    )
    T_true = reference.poses[i_ref]
    R, t, s = metrics.alignment(estimate.poses[i_est], T_true, align, n_align=n_align)
    T_est = metrics.apply_alignment(estimate.poses[i_est], R, t, s)
    t_err = metrics.translation_errors(T_est, T_true)
    r_err = metrics.rotation_errors(T_est, T_true)

    def keys(summary, names):
        return {name: summary[name] for name in names}

    result = {
        "frames": int(len(i_ref)),
        "alignment": align,
        "translation_m": keys(metrics.summarize(t_err), ("median", "mean", "rmse", "max")),
        "rotation_deg": keys(metrics.summarize(r_err), ("median", "mean", "rmse", "max")),
        "ate_rmse_m": float(np.sqrt(np.mean(t_err**2))),
    }
    _score(result, t_err, r_err, len(reference) - len(np.unique(i_ref)), thresholds, median)
    try:
        rpe_t, rpe_r = metrics.rpe(T_est, T_true, rpe_delta, rpe_unit)
        result["rpe_translation_m"] = keys(metrics.summarize(rpe_t), ("rmse", "median"))
        result["rpe_rotation_deg"] = keys(metrics.summarize(rpe_r), ("rmse", "median"))
    except InputError:  # too few frames for one pair at this delta
        result["rpe_translation_m"] = {"rmse": float("nan"), "median": float("nan")}
        result["rpe_rotation_deg"] = {"rmse": float("nan"), "median": float("nan")}
    if estimate.covs is not None and align != "sim3":  # right-tangent covariances survive a rigid alignment
        nees = metrics.nees(T_est, estimate.covs[i_est], T_true)
        result["calibration"] = metrics.calibration_summary(nees)
    if per_frame:
        result["per_frame"] = {
            "timestamps": reference.timestamps[i_ref].tolist(),
            "translation_m": t_err.tolist(),
            "rotation_deg": r_err.tolist(),
        }
        result["alignment_transform"] = {"rotation": R.tolist(), "translation": t.tolist(), "scale": s}
        result["aligned_estimate"] = {"pose": T_est.tolist()}
    return result


def paper_table(results: dict[str, dict], written: str | None = None) -> str:
    """Rows (method, median m, median deg, mean m, mean deg) of named :func:`evaluate` results.

    Parameters
    ----------
    results : dict of str -> dict
        Method name to its :func:`evaluate` result.
    written : str, optional
        The method whose trajectory was written: its row is marked "(written)".

    Returns
    -------
    str
        A Markdown table.
    """
    lines = [
        "| method | median translation (m) | median rotation (deg) | mean translation (m) | mean rotation (deg) |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, r in results.items():
        t, q = r["translation_m"], r["rotation_deg"]
        shown = f"{name} (written)" if name == written else name
        lines.append(f"| {shown} | {t['median']:.3f} | {q['median']:.2f} | {t['mean']:.3f} | {q['mean']:.2f} |")
    return "\n".join(lines)


def _percent(x):
    return f"{100 * x:.0f} %"


def consistency_lines(
    label: str, trajectory: Trajectory, gt: Trajectory | None = None, *, smoother: bool = False
) -> list[str]:
    """What a user should know about a filtered trajectory's uncertainty, as printed lines: the learned
    noise factors (or why none could be learned), the mean NIS against its 95 % band and, with ground
    truth (a Trajectory on the same timestamps), the mean NEES and the shares inside 1/2/3 sigma (for a
    causal filter with learned noise also the mean NEES from its first refit's frame on), with a plain warning
    where a mean leaves its band (``smoother=True``: no NIS, they are the forward pass's, and no second
    warning about unresolved persistence)."""

    lines = []
    noise: Any = trajectory.noise  # NoiseScales, MotionNoise or None
    if isinstance(noise, MotionNoise):  # an APR alone
        q, a = noise.acceleration, noise.apr
        how = "learned" if noise.learned else "given"
        lines.append(
            f"{label}: constant-velocity prior (no RPR), {how} acceleration densities ({q[0]:.3g} m^2/s^3, "
            f"{q[1]:.3g} rad^2/s^3), APR x({a[0]:.3g}, {a[1]:.3g}) (translation, rotation)"
        )
        noise = None
    if noise is not None and np.isnan(noise.apr_correlation).all():
        lines.append(f"{label}: {len(trajectory)} frames are too few to learn the noise from (it needs "
                     f"{MIN_LEARNING_FRAMES + 1} with an APR: the first starts the filter, the next "
                     f"{MIN_LEARNING_FRAMES} update it): the networks' variances are taken as given")  # fmt: skip
    elif noise is not None and noise.identified:
        a, q = noise.apr, noise.rpr
        line = f"{label}: learned noise factors APR x({a[0]:.3g}, {a[1]:.3g}), RPR x({q[0]:.3g}, {q[1]:.3g})"
        if max(noise.apr_correlation) > 0.2:
            line += f"; APR errors persist from frame to frame (AR(1) {max(noise.apr_correlation):.2f}), allowed for"
        lines.append(line + " (translation, rotation)")
    elif noise is not None and not smoother:
        lines.append(
            f"warning: {label}: the APR's errors persist beyond what the RPR chain resolves (AR(1) "
            f"{max(noise.apr_correlation):.2f}): the networks' variances are kept"
        )
        lines.append(
            f"{label}: without ground truth nothing could be learned of the noise, so the covariances add the "
            "APR's (its error may persist throughout): they are as honest as the APR's variances, which `vkfpos "
            "calibrate` fits against ground truth"
        )
    nis = nis_summary(trajectory.nis, trajectory.accepted)
    if not smoother and nis["updates"]:
        lo, hi = nis["band"]
        lines.append(
            f"{label}: mean NIS {nis['mean_nis']:.2f} over {nis['updates']} APR updates "
            f"(consistent: 6, 95 % band {lo:.2f}-{hi:.2f})"
        )
        if not nis["consistent"]:
            side = "smaller" if nis["mean_nis"] < lo else "larger"
            why = ""
            if noise is not None and not noise.identified and side == "smaller":
                why = " (as errors that persist from frame to frame give: the innovations miss their slow part)"
            lines.append(f"warning: {label}: the innovations are {side} than the covariances say{why}")
    if gt is not None and trajectory.covs is not None:
        values = nees(trajectory.poses, trajectory.covs, gt.poses)
        summary = calibration_summary(values)
        lo, hi = summary["band"]
        inside = " / ".join(_percent(summary["regions"][f"{k}sigma"]["observed"]) for k in (1, 2, 3))
        line = (
            f"{label}: mean NEES {summary['mean_nees']:.2f} (consistent: 6, 95 % band {lo:.2f}-{hi:.2f}); "
            f"inside 1/2/3 sigma {inside} (ideal 68 / 95 / 99.7 %)"
        )
        if trajectory.noise is not None and not smoother and len(values) > FIRST_TAKE_UP:  # causal learned noise
            first = FIRST_TAKE_UP
            line += f"; from the first refit's frame on (frame {first}) {np.mean(values[first:]):.2f}"
        lines.append(line)
        if not summary["consistent"]:
            kind = "overconfident" if summary["mean_nees"] > hi else "underconfident"
            lines.append(f"warning: {label}: the covariances are {kind} against the ground truth")
    return lines


def apr_consistency_lines(single_shot: Trajectory, gt: Trajectory, label: str = "single-shot (APR)") -> list[str]:
    """:func:`consistency_lines` of the APR alone (:func:`vkfpos_filter.fusion.sequences.single_shot`, on the frames
    with an APR) against ground truth on every frame: the mean NEES that the filter's covariances,
    resting on the APR's, can be no more honest than. No lines where the APR reports no variances."""

    if single_shot.covs is None:
        return []
    keep = np.isin(gt.timestamps, single_shot.timestamps)
    return consistency_lines(label, single_shot, Trajectory(gt.timestamps[keep], gt.poses[keep]))


#: Saved results (:func:`save_results`) say what they are with this key.
RESULTS_KIND = "vkfpos evaluation results"


def save_results(path: PathLike, result: dict, settings: dict) -> None:
    """Write an :func:`evaluate` result made with ``per_frame=True``, with the settings (dict) and the
    library version, to a ``.json`` file or an ``.npz`` archive (per-frame arrays, ``aligned_pose``
    (N, 4, 4) and ``results_json``, the rest as JSON text), atomically."""

    if "per_frame" not in result:
        raise InputError("save_results needs an evaluate(..., per_frame=True) result")
    document = {"kind": RESULTS_KIND, "version": __version__, "settings": settings, **result}
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        write_json(path, document)
    elif suffix == ".npz":
        import json

        frames = document["per_frame"]
        atomic_savez(
            path,
            {
                "timestamps": np.asarray(frames["timestamps"]),
                "translation_m": np.asarray(frames["translation_m"]),
                "rotation_deg": np.asarray(frames["rotation_deg"]),
                "aligned_pose": np.asarray(document["aligned_estimate"]["pose"]),
                "results_json": np.array(json.dumps(document)),
            },
        )
    else:
        raise InputError(f"{path}: saved results are .json or .npz")


def saved_results(path: PathLike) -> dict | None:
    """The results in ``path`` if it is a file written by :func:`save_results` (checked by its content),
    else None."""

    path = Path(path)
    if not path.is_file() or path.suffix.lower() not in (".json", ".npz"):
        return None
    try:
        return load_results(path)
    except VkfposError:
        return None


def load_results(path: PathLike) -> dict:
    """Read results written by :func:`save_results`: the dict (per-frame lists included)."""
    import json

    path = Path(path)
    try:
        if path.suffix.lower() == ".npz":
            with open_npz(path, "saved results (results_json)") as archive:
                if "results_json" not in archive.files:
                    raise FileFormatError(f"{path}: no `results_json`: not saved results")
                text = str(npz_array(archive, "results_json", path, "U"))
        else:
            text = path.read_bytes().decode("utf-8-sig")
        document = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FileFormatError(f"{path}: not saved results ({error})") from error
    if not isinstance(document, dict) or document.get("kind") != RESULTS_KIND or "per_frame" not in document:
        raise FileFormatError(f"{path}: not saved results of `vkfpos eval -o`")
    return document


def rescored(result: dict, *, thresholds: tuple | str, median: str = "numpy") -> dict:
    """Saved results (:func:`save_results`, with their per-frame errors) with their medians and success rates
    scored again, as :func:`evaluate` scores them with these ``thresholds`` and ``median``."""
    out = {**result, "translation_m": dict(result["translation_m"]), "rotation_deg": dict(result["rotation_deg"])}
    t_err = np.asarray(result["per_frame"]["translation_m"], float)
    r_err = np.asarray(result["per_frame"]["rotation_deg"], float)
    _score(out, t_err, r_err, int(result.get("missing", 0)), thresholds, median)
    return out


def _score(result, t_err, r_err, missing, thresholds, median):
    """Put the medians, the success rates and the missing frames' count into ``result``: with a preset's
    thresholds (compared with <) the ``missing`` frames of the ground truth count as failures, in the rates
    and the medians, as the benchmarks count them."""
    pairs, strict = metrics.parse_thresholds(thresholds) if isinstance(thresholds, str) else (thresholds, False)
    if strict and missing:
        t_err = np.concatenate((t_err, np.full(missing, metrics.MISSING_ERRORS[0])))
        r_err = np.concatenate((r_err, np.full(missing, metrics.MISSING_ERRORS[1])))
    result.update(missing=int(missing), missing_are_failures=bool(strict), median=median)
    result["translation_m"]["median"] = metrics.median(t_err, median)
    result["rotation_deg"]["median"] = metrics.median(r_err, median)
    result["success_rates"] = metrics.success_rates(t_err, r_err, pairs, strict=strict)


def comparison_table(results: dict[str, dict]) -> tuple[str, str, dict[str, dict]]:
    """Tables of named :func:`evaluate` results (or loaded saved results), side by side.

    Returns
    -------
    errors : str
        Markdown: frames, alignment, translation and rotation median / mean / RMSE / max, ATE, RPE.
    rates : str
        Markdown: the success rates.
    summary : dict
        Method name -> the numbers of both tables (for ``--json``).
    """
    upper = any(r.get("median") == "upper" for r in results.values())  # the header says which median
    stats = ("upper median" if upper else "median", "mean", "rmse", "max")
    headers = ["method", "frames", "align"]
    headers += [f"{stat} (m)" for stat in stats]
    headers += [f"{stat} (deg)" for stat in stats]
    headers += ["ATE (m)", "RPE t rmse (m)", "RPE r rmse (deg)"]
    rows, rate_rows, summary = [], [], {}
    thresholds = None
    for name, r in results.items():
        t, q = r["translation_m"], r["rotation_deg"]
        row = [name, str(r["frames"]), r["alignment"]]
        row += [f"{t[k]:.4f}" for k in ("median", "mean", "rmse", "max")]
        row += [f"{q[k]:.3f}" for k in ("median", "mean", "rmse", "max")]
        rpe_t, rpe_r = r["rpe_translation_m"]["rmse"], r["rpe_rotation_deg"]["rmse"]
        row += [f"{r['ate_rmse_m']:.4f}"]
        row += [f"{rpe_t:.4f}", f"{rpe_r:.3f}"] if np.isfinite(rpe_t) else ["n/a", "n/a"]  # no pair that far apart
        rows.append(row)
        thresholds = thresholds or list(r["success_rates"])
        rate_rows.append([name] + [f"{100 * r['success_rates'].get(k, float('nan')):.1f} %" for k in thresholds])
        keep = ("frames", "alignment", "translation_m", "rotation_deg", "ate_rmse_m", "rpe_translation_m")
        summary[name] = {k: r[k] for k in keep + ("rpe_rotation_deg", "success_rates")}
        summary[name].update({k: r[k] for k in ("missing", "missing_are_failures", "median") if k in r})
    return _markdown(headers, rows), _markdown(["method"] + (thresholds or []), rate_rows), summary


def _markdown(headers, rows):
    lines = ["| " + " | ".join(headers) + " |", "|---|" + "---:|" * (len(headers) - 1)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def _is_predictions_file(path):
    if path.suffix.lower() != ".npz" and detect_format(path) != "npz":
        return False
    with open_npz(path, "a trajectory or predictions archive") as archive:
        return "apr_pose" in archive.files and "pose" not in archive.files


def read_reference(path: PathLike, format: str | None = None, *, times: PathLike | None = None) -> Trajectory:
    """A ground truth from a trajectory file, a predictions file (its ``gt_pose``) or a dataset
    sequence (a folder :func:`vkfpos_filter.datasets.open_dataset` reads, or one ``seq-XX`` folder of a
    7-Scenes scene): a Trajectory.

    Raises
    ------
    FileFormatError
        If the source holds no poses, or a dataset holds several sequences (naming them).
    """
    path = as_path(path, "path")
    if path.is_dir():
        return _dataset_reference(path)
    if path.is_file() and format in (None, "npz") and _is_predictions_file(path):
        predictions = load_predictions(path)
        if predictions.gt_pose is None:
            raise FileFormatError(f"{path}: a predictions file without `gt_pose` holds no ground truth")
        return Trajectory(predictions.timestamps, se3.from_pose_vector(predictions.gt_pose))
    return read_trajectory(path, format, times=times)


def _dataset_reference(path):
    sequence = open_sequence(path)
    if sequence.poses is None:
        raise FileFormatError(f"{path}: the sequence {sequence.name} has no poses to serve as ground truth")
    return Trajectory(np.asarray(sequence.timestamps, float), sequence.poses)
