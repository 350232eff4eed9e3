"""Learned noise (noise="adaptive") against the oracle, on real paths and on the demo scene.

Run: python benchmarks/adaptive.py [--data ../shared/data/trajectories] [--quick]
     [--part accuracy|baseline|cost|demo|short]

Accuracy, on real ground-truth paths (TUM fr1/xyz handheld, EuRoC V1_02 drone) with simulated networks
whose per-frame variances vary (heteroscedastic: sigma exp(0.3 z), 2 % gross APR errors) and are
reported wrong as a learned head would (a constant guess or no variances lose the per-frame shape,
which no method can recover; two rows show them on a truth without one): median translation error of
the APR alone, of the oracle (the fixed filter given the true variances), of the fixed filter given
the reported ones, and of noise="adaptive", for the causal filter and the smoother, with their mean
NEES (for the causal filter also from its first refit on: the frames before it use the reported
variances). In the last three cases the APR's errors persist beyond what the predictions resolve
(AR(1) 0.999): where that is found, the factors stay the reported ones and the covariances allow for
the persistence. The seeds here were never used to choose anything in the method.

Baseline: innovation-based covariance matching (Mehra 1970; Mohamed & Schwarz 1999), the simple
adaptive filter to beat, on the same cases: the EKF stepped with the APR block factors
``a_b = mean tr((R_bb)^-1 (r r^T - H P^- H^T)_bb) / 3`` over the last 40 frames' innovations r
(Jacobian H), from frame 40 on, and the RPR's covariances as reported. (Matching Q as well, with
``Q = K C K^T``, diverged even on calibrated inputs: any Q satisfies it in the steady state, and the
estimate ran away, q to 1000 and a to 0 within 500 frames.)

Cost: the adaptive filter and smoother against the fixed ones on the same sequence (same run).

Short inputs: the first 20, 30, 60 and 120 frames of the real paths, simulated networks with honest
heteroscedastic variances (three seeds): the adaptive smoother's mean NEES against the fixed one's, and
the learned factors (a few frames cannot identify a factor: they must stay near the networks' own).

Demo scene: the shipped models on fresh trajectories of the demo room (seeds never used for a choice):
the default filter and smoother against the APR alone, and the mean NEES of each (the APR's with its
own variances); then, to tell how much a better RPR would buy,
the same filter with the RPR's errors against the true motion shrunk by a factor s (pose vectors
``true + s (predicted - true)``, variances times s^2), the APR as it is.
"""

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from filter import best, filterpy_step_time  # benchmarks/filter.py

from vkfpos_filter import EKF
from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets.simulation import simulate_predictions
from vkfpos_filter.evaluation.metrics import nees, rotation_errors, translation_errors
from vkfpos_filter.fusion.refit_schedule import FIRST_TAKE_UP
from vkfpos_filter.fusion.sequences import filter_sequence, single_shot, smooth_sequence
from vkfpos_filter.lie import se3
from vkfpos_filter.lie.gaussian import scale_blocks, tangent_covariance, variances_from_log_var

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "trajectories"
SEEDS = (101, 102, 103)
DEMO_SEEDS = tuple(range(7001, 7011))
#: Factors on the demo RPR's errors (1: the shipped network).
RPR_ERROR_FACTORS = (1.0, 0.25, 0.05)


def _reported(p, case):
    """The predictions as a network whose variances are off in the way ``case`` names would give them."""
    if case == "calibrated" or "honest marginals" in case:
        return p
    if case.startswith("absent"):
        return dataclasses.replace(p, apr_log_var=None, rpr_log_var=None)
    if case.startswith("constant guess"):
        return dataclasses.replace(
            p, apr_log_var=np.zeros_like(p.apr_log_var), rpr_log_var=np.zeros_like(p.rpr_log_var)
        )
    apr, rpr = {"overconfident x0.1": (0.1, 0.1), "underconfident x10": (10.0, 10.0), "APR x0.1, RPR x10": (0.1, 10.0)}[
        case
    ]
    return dataclasses.replace(p, apr_log_var=p.apr_log_var + np.log(apr), rpr_log_var=p.rpr_log_var + np.log(rpr))


#: (reported variances, spread of the true per-frame sigmas, AR(1) of the APR errors, AR(1) of the sigmas)
CASES = (
    ("calibrated", 0.3, 0.0, 0.0),
    ("overconfident x0.1", 0.3, 0.0, 0.0),
    ("underconfident x10", 0.3, 0.0, 0.0),
    ("APR x0.1, RPR x10", 0.3, 0.0, 0.0),
    ("constant guess", 0.3, 0.0, 0.0),
    ("absent", 0.3, 0.0, 0.0),
    ("constant guess, true sigmas constant", 0.0, 0.0, 0.0),
    ("absent, true sigmas constant", 0.0, 0.0, 0.0),
    ("AR(1) 0.9, honest marginals", 0.3, 0.9, 0.0),
    ("AR(1) 0.999, honest marginals", 0.3, 0.999, 0.0),
    ("AR(1) 0.999, honest marginals, sigmas varying slowly", 0.3, 0.999, 0.999),
    ("AR(1) 0.999, honest marginals, true sigmas constant", 0.0, 0.999, 0.0),
)


def real_paths(data, quick):
    paths = [
        ("TUM fr1/xyz", read_trajectory(data / "freiburg1_xyz-groundtruth.txt"), 3, (0.15, 0.05), (0.005, 0.004)),
        ("EuRoC V1_02", read_trajectory(data / "V102_groundtruth.csv"), 7, (0.2, 0.05), (0.01, 0.005)),
    ]
    for name, trajectory, step, apr, rpr in paths:
        keep = slice(0, 600 * step if quick else None, step)
        yield name, trajectory.timestamps[keep], trajectory.poses[keep], apr, rpr


def _simulated(t, T, apr, rpr, spread, phi, sigma_phi, seed):
    """The simulated networks of the accuracy cases: true variances, 2 % gross APR errors."""
    return simulate_predictions(
        t, T, apr_sigma=apr, rpr_sigma=rpr, outlier_rate=0.02, outlier_distance=(10 * apr[0], 25 * apr[0]),
        heteroscedastic=spread, sigma_correlation=sigma_phi, apr_correlation=phi, seed=seed,
    )  # fmt: skip


def _median(trajectory, T):
    return float(np.median(translation_errors(trajectory.poses, T)))


def _nees(trajectory, T, start=0):
    return float(np.mean(nees(trajectory.poses[start:], trajectory.covs[start:], T[start:])))


def accuracy(data, quick):
    print("\n## Accuracy against the oracle (real paths, simulated networks)\n")
    print(
        "Median translation error (m), over seeds "
        + ", ".join(map(str, SEEDS[:1] if quick else SEEDS))
        + "; in brackets the ratio to the oracle; NEES is the mean over frames and seeds (6 is consistent).\n"
    )
    print(
        "| path | reported variances | APR alone | oracle EKF | fixed EKF | adaptive EKF | NEES fixed / adaptive "
        f"/ adaptive from frame {FIRST_TAKE_UP} | oracle smoother | adaptive smoother | NEES adaptive smoother |"
    )
    print("|---|---|---:|---:|---:|---:|---|---:|---:|---:|")
    for name, t, T, apr, rpr in real_paths(data, quick):
        for case, spread, phi, sigma_phi in CASES:
            rows = []
            for seed in SEEDS[:1] if quick else SEEDS:
                truth = _simulated(t, T, apr, rpr, spread, phi, sigma_phi, seed)
                p = _reported(truth, case)
                oracle_f, oracle_s = filter_sequence(truth, noise="fixed"), smooth_sequence(truth, noise="fixed")
                fixed = filter_sequence(p, noise="fixed") if p.has_variances else None
                adaptive_f, adaptive_s = filter_sequence(p), smooth_sequence(p)
                rows.append(
                    (
                        _median(single_shot(truth), T[truth.apr_valid]),
                        _median(oracle_f, T),
                        _median(fixed, T) if fixed else np.nan,
                        _median(adaptive_f, T),
                        _nees(fixed, T) if fixed else np.nan,
                        _nees(adaptive_f, T),
                        _nees(adaptive_f, T, FIRST_TAKE_UP),
                        _median(oracle_s, T),
                        _median(adaptive_s, T),
                        _nees(adaptive_s, T),
                    )
                )
            a, of, ff, af, nf, na, na_settled, os_, as_, ns = np.mean(rows, axis=0)
            fixed_cell = "n/a (no variances)" if np.isnan(ff) else f"{ff:.3f} ({ff / of:.2f})"
            print(
                f"| {name} ({len(t)}) | {case} | {a:.3f} | {of:.3f} | {fixed_cell} | {af:.3f} ({af / of:.2f}) "
                f"| {nf:.1f} / {na:.1f} / {na_settled:.1f} | {os_:.3f} | {as_:.3f} ({as_ / os_:.2f}) | {ns:.1f} |"
            )


#: Window (frames) of the covariance-matching baseline; its factors apply from this frame on.
MATCHING_WINDOW = 40
_BLOCKS = (slice(0, 3), slice(3, 6))


def _tangent(pose, log_var):
    """Poses (M, 4, 4) and tangent covariances (M, 6, 6) of pose vectors and their log-variances."""
    T = se3.from_pose_vector(pose)
    return T, tangent_covariance(pose, np.apply_along_axis(np.diag, -1, variances_from_log_var(log_var)))


def _block_ratios(C, M):
    """tr(M_bb^-1 C_bb) / 3 for the translation and rotation blocks."""
    return np.array([np.trace(np.linalg.solve(M[b, b], C[b, b])) / 3.0 for b in _BLOCKS])


def covariance_matching(p, window=MATCHING_WINDOW):
    """The EKF (default gate and re-initialization) with block factors on R matched to the innovations
    of the last ``window`` frames with an APR: (poses (N, 4, 4), covariances (N, 6, 6))."""
    Z, R = _tangent(p.apr_pose, p.log_var("apr"))
    U, Q = _tangent(p.rpr_pose, p.log_var("rpr"))
    f = EKF()
    f.initialize(Z[0], R[0])
    a, ratios = np.ones(2), []
    X, P = [f.pose], [f.cov]
    for k in range(1, len(p)):
        f.predict(U[k - 1], Q[k - 1])
        if p.apr_valid[k]:
            prior = f.cov
            r = f.update(Z[k], scale_blocks(R[k], a)).residual
            H = se3.left_jacobian_inv(r)
            ratios.append(_block_ratios(np.outer(r, r) - H @ prior @ H.T, R[k]))
            if k >= window:
                a = np.clip(np.mean(ratios[-window:], axis=0), 1e-3, 1e3)
        X.append(f.pose)
        P.append(f.cov)
    return np.array(X), np.array(P)


def baseline(data, quick):
    print("\n## Covariance matching, the baseline\n")
    print("Median translation error (m) and mean NEES over the same seeds; ratios to the oracle EKF.\n")
    print("| path | reported variances | oracle EKF | adaptive EKF (EM) | covariance matching | NEES EM / matching |")
    print("|---|---|---:|---:|---:|---|")
    for name, t, T, apr, rpr in real_paths(data, quick):
        for case, spread, phi, sigma_phi in CASES:
            if case.startswith("absent"):
                continue
            rows = []
            for seed in SEEDS[:1] if quick else SEEDS:
                truth = _simulated(t, T, apr, rpr, spread, phi, sigma_phi, seed)
                p = _reported(truth, case)
                adaptive = filter_sequence(p)
                X, P = covariance_matching(p)
                matched = np.mean(nees(X, P, T))
                median = float(np.median(translation_errors(X, T)))
                rows.append((_median(filter_sequence(truth, noise="fixed"), T), _median(adaptive, T), median,
                             _nees(adaptive, T), matched))  # fmt: skip
            oracle, em, matching, nees_em, nees_matching = np.mean(rows, axis=0)
            print(
                f"| {name} ({len(t)}) | {case} | {oracle:.3f} | {em:.3f} ({em / oracle:.2f}) "
                f"| {matching:.3f} ({matching / oracle:.2f}) | {nees_em:.1f} / {nees_matching:.1f} |"
            )


def cost(data):
    print("\n## Cost (same run)\n")
    name, t, T, apr, rpr = next(real_paths(data, False))
    p = simulate_predictions(t, T, apr_sigma=apr, rpr_sigma=rpr, seed=1)
    filter_sequence(p), smooth_sequence(p), filter_sequence(p, noise="fixed")  # compile and warm up

    fixed_f, fixed_s = best(lambda: filter_sequence(p, noise="fixed")), best(lambda: smooth_sequence(p, noise="fixed"))
    adaptive_f, adaptive_s = best(lambda: filter_sequence(p)), best(lambda: smooth_sequence(p))
    print(f"{name}, {len(t)} frames:\n")
    print("| pass | fixed (ms) | adaptive (ms) | ratio | per frame, adaptive (us) |")
    print("|---|---:|---:|---:|---:|")
    for label, a, b in (("filter", fixed_f, adaptive_f), ("smoother", fixed_s, adaptive_s)):
        print(f"| {label} | {1e3 * a:.1f} | {1e3 * b:.0f} | {b / a:.0f}x | {1e6 * b / len(t):.0f} |")
    long_recording(data)


#: Frames of the long recording of the cost part.
LONG_FRAMES = 20000


def long_recording(data):
    """The default filter on a 20000-frame recording (EuRoC V1_02 at 200 Hz, there and back), through
    ``filter_sequence`` and through the whole ``vkfpos filter`` process (start-up, reading, writing, the
    summary; no ground truth in the file), against filterpy's plain EKF step, in the same run."""
    import subprocess
    import sys
    import tempfile

    from vkfpos_filter.data.predictions import save_predictions

    truth = read_trajectory(data / "V102_groundtruth.csv")
    back = np.arange(len(truth.timestamps) - 2, -1, -1)
    index = np.concatenate([np.arange(len(truth.timestamps)), back])[:LONG_FRAMES]
    p = _simulated(0.005 * np.arange(LONG_FRAMES), truth.poses[index], (0.2, 0.05), (0.01, 0.005), 0.3, 0.0, 0.0, 5)
    filter_sequence(p)  # compile and warm up
    ours = best(lambda: filter_sequence(p), repeat=2) / LONG_FRAMES
    fixed = best(lambda: filter_sequence(p, noise="fixed")) / LONG_FRAMES
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / "long.npz"
        save_predictions(path, dataclasses.replace(p, gt_pose=None))  # a recording: no ground truth
        command = [sys.executable, "-m", "vkfpos_filter", "filter", str(path), "-o", str(Path(scratch) / "o.tum")]

        def run():
            subprocess.run(command, check=True, capture_output=True)

        whole = best(run, repeat=2) / LONG_FRAMES
    theirs = filterpy_step_time()
    print(f"\n{LONG_FRAMES} frames (simulated EuRoC V1_02 networks, honest variances), per frame:\n")
    print("| default filter | us a frame | x filterpy's EKF step |")
    print("|---|---:|---:|")
    rows = (("filter_sequence", ours), ("`vkfpos filter` (whole process)", whole),
            ("fixed noise, filter_sequence", fixed), ("filterpy ExtendedKalmanFilter step", theirs))  # fmt: skip
    for label, seconds in rows:
        print(f"| {label} | {1e6 * seconds:.1f} | {seconds / theirs:.2f}x |")


def demo(quick):
    from vkfpos_filter.localization.pipeline import predict
    from vkfpos_filter.networks.onnx_models import load_models
    from vkfpos_filter.workflows.demo import DEMO_MODELS, demo_sequence

    print("\n## Demo scene, shipped models, fresh trajectories\n")
    models = load_models(DEMO_MODELS)
    size = models.image_spec.resize[1][::-1] if models.image_spec.resize[0] == "exact" else (128, 96)
    print("Median translation (m) / rotation (deg); `*` where both beat the APR alone.\n")
    print("| seed | APR alone | EKF (default) | smoother (default) | NEES APR / EKF / EKF from frame "
          f"{FIRST_TAKE_UP} / smoother | learned |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    wins = {"ekf": 0, "smoother": 0}
    sharper = []
    seeds = DEMO_SEEDS[:3] if quick else DEMO_SEEDS
    for seed in seeds:
        sequence = demo_sequence(300, seed, size)
        p = predict(sequence, models, progress=False)
        T = p.gt_T
        results = {"apr": single_shot(p), "ekf": filter_sequence(p), "smoother": smooth_sequence(p)}
        errors = {k: (_median(v, T), float(np.median(rotation_errors(v.poses, T)))) for k, v in results.items()}
        cells = []
        for key in ("ekf", "smoother"):
            better = errors[key][0] < errors["apr"][0] and errors[key][1] < errors["apr"][1]
            wins[key] += better
            cells.append(f"{errors[key][0]:.3f} / {errors[key][1]:.2f}" + (" *" if better else ""))
        noise = results["ekf"].noise
        learned = "yes" if noise is not None and noise.identified else "no (persistence unresolved)"
        consistency = [_nees(results["apr"], T), _nees(results["ekf"], T), _nees(results["ekf"], T, FIRST_TAKE_UP),
                       _nees(results["smoother"], T)]  # fmt: skip
        print(
            f"| {seed} | {errors['apr'][0]:.3f} / {errors['apr'][1]:.2f} | {cells[0]} | {cells[1]} "
            f"| {' / '.join(f'{n:.1f}' for n in consistency)} | {learned} |"
        )
        rows = [_errors(filter_sequence(_sharper_rpr(p, s)), T) for s in RPR_ERROR_FACTORS]
        sharper.append((seed, errors["apr"], rows))
    print(f"\nBoth medians better than the APR alone: EKF {wins['ekf']} of {len(seeds)}, smoother {wins['smoother']}.")
    print("\nThe default EKF with the RPR's errors times s, median translation (m) / rotation (deg):\n")
    print("| seed | APR alone | " + " | ".join(f"s = {s:g}" for s in RPR_ERROR_FACTORS) + " |")
    print("|---|---|" + "---|" * len(RPR_ERROR_FACTORS))
    wins = [0] * len(RPR_ERROR_FACTORS)
    for seed, apr, rows in sharper:
        cells = []
        for i, (t, r) in enumerate(rows):
            better = t < apr[0] and r < apr[1]
            wins[i] += better
            cells.append(f"{t:.3f} / {r:.2f}" + (" *" if better else ""))
        print(f"| {seed} | {apr[0]:.3f} / {apr[1]:.2f} | " + " | ".join(cells) + " |")
    print(
        "\nBoth medians better than the APR alone: "
        + ", ".join(f"s = {s:g}: {w} of {len(sharper)}" for s, w in zip(RPR_ERROR_FACTORS, wins, strict=True))
        + "."
    )


def _errors(trajectory, T):
    """Median translation (m) and rotation (deg) errors."""
    return _median(trajectory, T), float(np.median(rotation_errors(trajectory.poses, T)))


def _sharper_rpr(p, s):
    """The predictions with the RPR's errors against the true motion times s (its variances times s^2)."""
    true = se3.to_pose_vector(se3.compose(se3.inverse(p.gt_T[:-1]), p.gt_T[1:]))
    return dataclasses.replace(p, rpr_pose=true + s * (p.rpr_pose - true), rpr_log_var=p.rpr_log_var + 2 * np.log(s))


#: Every track of ../shared/data: (name, file, times file, frame step, APR sigmas, RPR sigmas).
TRACKS = (
    ("TUM fr1/xyz", "freiburg1_xyz-groundtruth.txt", None, 3, (0.15, 0.05), (0.005, 0.004)),
    ("TUM fr1/xyz RGB-D SLAM", "freiburg1_xyz-rgbdslam.txt", None, 1, (0.15, 0.05), (0.005, 0.004)),
    ("KITTI 00", "KITTI_00_gt.txt", "KITTI_00_gt_times.txt", 1, (1.5, 0.03), (0.03, 0.002)),
    ("EuRoC V1_02", "V102_groundtruth.csv", None, 7, (0.2, 0.05), (0.01, 0.005)),
)
#: Seeds of the honest-input part: the method was never tuned on them.
HONEST_SEEDS = (401, 402, 403)


def all_tracks(data, quick):
    for name, file, times, step, apr, rpr in TRACKS:
        trajectory = read_trajectory(data / file, times=data / times if times else None)
        keep = slice(0, 600 * step if quick else None, step)
        yield name, trajectory.timestamps[keep], trajectory.poses[keep], apr, rpr


def honest(data, quick):
    print("\n## Honest inputs (every shared track, honest heteroscedastic variances)\n")
    print("Seeds " + ", ".join(map(str, HONEST_SEEDS[:1] if quick else HONEST_SEEDS))
          + "; median translation (m) / rotation (deg), the ratio default / fixed in brackets.\n")  # fmt: skip
    print("| track (frames) | fixed EKF | default EKF | NEES fixed / default | fixed smoother | default smoother "
          "| NEES fixed / default | learned factors |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, t, T, apr, rpr in all_tracks(data, quick):
        rows, factors = [], []
        for seed in HONEST_SEEDS[:1] if quick else HONEST_SEEDS:
            p = _simulated(t, T, apr, rpr, 0.3, 0.0, 0.0, seed)
            runs = (filter_sequence(p, noise="fixed"), filter_sequence(p), smooth_sequence(p, noise="fixed"),
                    smooth_sequence(p))  # fmt: skip
            rows.append([x for run in runs for x in (*_errors(run, T), _nees(run, T))])
            factors += [*runs[1].noise.apr, *runs[1].noise.rpr, *runs[3].noise.apr, *runs[3].noise.rpr]
        m = np.mean(rows, axis=0)
        cells = []
        for i in (0, 6):
            cells += [f"{m[i]:.3f} / {m[i + 1]:.2f}",
                      f"{m[i + 3]:.3f} / {m[i + 4]:.2f} ({m[i + 3] / m[i]:.3f} / {m[i + 4] / m[i + 1]:.3f})",
                      f"{m[i + 2]:.1f} / {m[i + 5]:.1f}"]  # fmt: skip
        print(f"| {name} ({len(t)}) | " + " | ".join(cells) + f" | x{min(factors):.3g} to x{max(factors):.3g} |")


SHORT_FRAMES = (20, 30, 60, 120)


def short(data, quick):
    print("\n## Short inputs (honest heteroscedastic variances)\n")
    print("| path | frames | NEES smoother fixed | NEES smoother adaptive | ratio | learned APR, RPR factors (t, r) |")
    print("|---|---:|---:|---:|---:|---|")
    for name, t, T, apr, rpr in real_paths(data, quick):
        for n in SHORT_FRAMES:
            fixed, adaptive, factors = [], [], []
            for seed in SEEDS[:1] if quick else SEEDS:
                p = _simulated(t[:n], T[:n], apr, rpr, 0.3, 0.0, 0.0, seed)
                fixed.append(_nees(smooth_sequence(p, noise="fixed"), T[:n]))
                learned = smooth_sequence(p)
                adaptive.append(_nees(learned, T[:n]))
                factors += [*learned.noise.apr, *learned.noise.rpr]
            ratio = np.mean(adaptive) / np.mean(fixed)
            print(f"| {name} | {n} | {np.mean(fixed):.1f} | {np.mean(adaptive):.1f} | {ratio:.2f} | "
                  f"x{min(factors):.3g} to x{max(factors):.3g} |")  # fmt: skip


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder with the shared trajectories")
    parser.add_argument("--quick", action="store_true", help="one seed, shorter paths, three demo seeds")
    parts = ("accuracy", "honest", "baseline", "cost", "demo", "short")
    parser.add_argument("--part", choices=parts, action="append", help="only these parts")
    args = parser.parse_args()
    parts = args.part or parts
    if "accuracy" in parts:
        accuracy(args.data, args.quick)
    if "honest" in parts:
        honest(args.data, args.quick)
    if "baseline" in parts:
        baseline(args.data, args.quick)
    if "cost" in parts:
        cost(args.data)
    if "demo" in parts:
        demo(args.quick)
    if "short" in parts:
        short(args.data, args.quick)


if __name__ == "__main__":
    main()
