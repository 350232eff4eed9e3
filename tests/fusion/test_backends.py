"""The numpy references run small calls while the kernels are not compiled yet; either implementation gives
the same trajectories, learned factors and causal refits."""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

import vkfpos_filter._kernels as kernels
from vkfpos_filter import InputError
from vkfpos_filter.cli import main
from vkfpos_filter.data.predictions import save_predictions
from vkfpos_filter.data.trajectory_io import read_trajectory
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.fusion import backends
from vkfpos_filter.fusion.adaptive import learn_noise
from vkfpos_filter.fusion.inputs import vector_inputs
from vkfpos_filter.fusion.sequences import dead_reckoning, filter_sequence, smooth_sequence


def _batch(n=130):
    """Two sequences with outliers, every other APR missing, and one that starts late (a back-fill)."""
    batch = []
    for seed in (61, 62):
        t, T = handheld_trajectory(n, seed=seed)
        p = simulate_predictions(t, T, seed=seed + 10, outlier_rate=0.05, apr_every=2)
        batch.append(p)
    late = batch[1].apr_valid.copy()
    late[:5] = False
    batch[1] = dataclasses.replace(batch[1], apr_valid=late)
    return batch


def _assert_same(a, b):
    assert np.allclose(a.poses, b.poses, rtol=0.0, atol=1e-9)
    assert np.allclose(a.covs, b.covs, rtol=1e-8, atol=1e-13)
    assert np.allclose(a.nis, b.nis, rtol=1e-8, equal_nan=True)
    assert np.array_equal(a.accepted, b.accepted)


@pytest.mark.parametrize("noise", ["fixed", "adaptive"])
def test_the_numpy_references_and_the_kernels_give_the_same_results(monkeypatch, noise):
    batch = _batch(90)  # refits at frames 40 and 80
    results = {}
    for choice in ("numpy", "compiled"):
        monkeypatch.setenv("VKFPOS_KERNELS", choice)
        assert backends.choose().name == choice
        options = {"noise": noise, "em_iterations": 4}  # a few EM steps: numpy takes about 0.1 s each here
        results[choice] = (filter_sequence(batch, **options), smooth_sequence(batch, **options),
                           dead_reckoning(batch))  # fmt: skip
    for ours, theirs in zip(*results.values(), strict=True):
        for a, b in zip(ours, theirs, strict=True):
            _assert_same(a, b)
    filtered = results["numpy"][0]
    assert (~filtered[0].accepted & batch[0].apr_valid).any()  # the gate rejected some updates
    if noise == "adaptive":
        learned = [filtered[0].noise]
        monkeypatch.setenv("VKFPOS_KERNELS", "compiled")
        learned.append(learn_noise(batch, em_iterations=4))
        monkeypatch.setenv("VKFPOS_KERNELS", "numpy")
        learned.append(learn_noise(batch, em_iterations=4))
        assert np.allclose(learned[1].apr + learned[1].rpr, learned[2].apr + learned[2].rpr, rtol=1e-8)
        assert learned[0] is not None and learned[0].identified


def test_the_adaptive_ekf_class_refits_alike_on_either(monkeypatch):
    from vkfpos_filter._kernels.lie import pose_inputs
    from vkfpos_filter.fusion.adaptive import EKF

    apr, valid, rpr = vector_inputs(_batch(90), 1.0, 1.0)
    valid[1, :5] = True  # the class starts at the first frame
    (Z, R), (U, Q) = pose_inputs(*apr), pose_inputs(*rpr)
    states = {}
    for choice in ("numpy", "compiled"):
        monkeypatch.setenv("VKFPOS_KERNELS", choice)
        f = EKF(noise="adaptive", em_iterations=4)
        f.initialize(Z[:, 0], R[:, 0])
        for k in range(1, Z.shape[1]):
            f.predict(U[:, k - 1], Q[:, k - 1])
            f.update(Z[:, k], R[:, k], valid[:, k])
        states[choice] = (f.pose, f.cov, f.scales)
    (X, P, scales), (X_c, P_c, scales_c) = states.values()
    assert scales is not None and np.allclose(scales.apr + scales.rpr, scales_c.apr + scales_c.rpr, rtol=1e-8)
    assert np.allclose(X, X_c, rtol=0.0, atol=1e-9) and np.allclose(P, P_c, rtol=1e-8, atol=1e-13)


def test_a_process_runs_numpy_first_then_looks_at_the_cache_and_says_once_that_it_compiles(monkeypatch):
    from vkfpos_filter.fusion.options import FilterOptions

    monkeypatch.delenv("VKFPOS_KERNELS", raising=False)
    monkeypatch.setattr(backends, "WARM_BUDGET", 300)
    monkeypatch.setattr(backends, "NUMPY_BUDGET", 700)
    looked, said = [], []
    monkeypatch.setattr(kernels, "cold", lambda: looked.append(1) or True)
    monkeypatch.setattr(backends, "ANNOUNCE", lambda: said.append(1))
    monkeypatch.setattr(backends, "PROCESS", backends.ProcessBudget(300, False))
    apr, valid, rpr = vector_inputs(_batch(100), 1.0, 1.0)  # 200 sequence-steps
    backend = backends.choose()
    assert backend.name == "auto"
    passed = backend.vector_forward(apr, valid, rpr, FilterOptions(), True)
    assert backends.PROCESS.numpy_left == 100 and not looked  # numpy, within the first budget
    F = np.concatenate(
        (np.broadcast_to(np.eye(6), (2, 1, 6, 6)), backend.adjoint_inverse(backend.pose_inputs(*rpr)[0])), 1
    )
    backend.rts_smooth(passed.X, passed.P, passed.X_prior, passed.P_prior, F, F)  # over it: the kernels are cold
    assert looked == [1] and backends.PROCESS.numpy_left == 300 and not said  # so numpy up to NUMPY_BUDGET
    backend.vector_forward(apr, valid, rpr, FilterOptions(), False)
    backend.rts_smooth(passed.X, passed.P, passed.X_prior, passed.P_prior, F, F)  # over that: compiles
    assert backends.PROCESS.numpy_left == 0 and said == [1] and looked == [1, 1]
    backend.rts_smooth(passed.X, passed.P, passed.X_prior, passed.P_prior, F, F)
    assert backends.choose().name == "compiled" and said == [1]  # once a process

    looked.clear(), said.clear()
    monkeypatch.setattr(kernels, "cold", lambda: looked.append(1) or False)
    monkeypatch.setattr(backends, "PROCESS", backends.ProcessBudget(300, False))
    backend = backends.choose()
    backend.vector_forward(apr, valid, rpr, FilterOptions(), False)
    assert backends.PROCESS.numpy_left == 100 and not looked
    backend.vector_forward(apr, valid, rpr, FilterOptions(), False)  # over it, compiled already: the kernels
    assert looked and backends.PROCESS.numpy_left == 0 and not said
    assert backends.choose().name == "compiled"
    monkeypatch.setenv("VKFPOS_KERNELS", "numpy")
    assert backends.choose().name == "numpy"
    monkeypatch.setenv("VKFPOS_KERNELS", "fast")
    with pytest.raises(InputError, match=r"VKFPOS_KERNELS='fast': expected one of auto, compiled, numpy"):
        backends.choose()


def test_a_job_known_to_be_long_takes_the_kernels_at_once(monkeypatch):
    """choose(steps): a call that will run more sequence-steps than the budget left skips the numpy warm-up
    (a 20000-frame adaptive filter spent 1.5 s of it in its first refits' small passes); a short one
    keeps it."""
    looked = []
    monkeypatch.setattr(backends, "ANNOUNCE", None)  # (the command line sets it: it looks at the cache too)
    monkeypatch.setattr(kernels, "cold", lambda: looked.append(1) or False)
    monkeypatch.setattr(backends, "PROCESS", backends.ProcessBudget(1500, False))
    assert backends.choose(300).name == "auto" and backends.PROCESS.numpy_left == 1500 and not looked
    assert backends.choose(20000).name == "compiled" and backends.PROCESS.numpy_left == 0 and looked == [1]
    looked.clear()
    monkeypatch.setattr(kernels, "cold", lambda: looked.append(1) or True)  # no compiled copy: the larger budget
    monkeypatch.setattr(backends, "PROCESS", backends.ProcessBudget(1500, False))
    assert backends.choose(3000).name == "auto" and backends.PROCESS.numpy_left == 4000
    assert backends.choose(5000).name == "compiled" and looked == [1]


def test_a_short_job_does_not_import_numba(tmp_path):
    t, T = handheld_trajectory(200, seed=65)
    save_predictions(tmp_path / "pred.npz", simulate_predictions(t, T, seed=66))
    argv = ["filter", str(tmp_path / "pred.npz"), "-o", str(tmp_path / "out.tum"), "--noise", "fixed"]
    probe = "import sys\nfrom vkfpos_filter.cli import main\nmain(sys.argv[1:])\nprint('numba' in sys.modules)\n"
    env = {k: v for k, v in os.environ.items() if k != "VKFPOS_KERNELS"}
    done = subprocess.run([sys.executable, "-c", probe, *argv], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False"  # the cache never looked at, warm or cold
    argv[3] = str(tmp_path / "again.tum")
    assert main(argv) == 0  # this process, whichever it runs
    first, again = (read_trajectory(tmp_path / name) for name in ("out.tum", "again.tum"))
    assert np.allclose(first.poses, again.poses, rtol=0.0, atol=1e-8)


def test_a_first_small_run_compiles_nothing_and_says_nothing(tmp_path):
    t, T = handheld_trajectory(200, seed=63)
    save_predictions(tmp_path / "pred.npz", simulate_predictions(t, T, seed=64))
    listener = (
        "import sys\n"
        "from numba.core import event\n"
        "compiled = []\n"
        "class Listener(event.Listener):\n"
        "    def on_start(self, ev): compiled.append(ev.data['dispatcher'].py_func.__qualname__)\n"
        "    def on_end(self, ev): pass\n"
        "event.register('numba:compile', Listener())\n"
        "from vkfpos_filter.cli import main\n"
        "status = main(sys.argv[1:])\n"
        "print('compiled:', compiled)\n"
        "sys.exit(status)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "VKFPOS_KERNELS"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "empty-cache")
    argv = ["filter", str(tmp_path / "pred.npz"), "-o", str(tmp_path / "out.tum"), "--smooth", "--noise", "fixed"]
    done = subprocess.run([sys.executable, "-c", listener, *argv], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "compiled: []" in done.stdout and "compiling" not in done.stderr
    assert main(argv[:3] + [str(tmp_path / "again.tum")] + argv[4:]) == 0  # this process, whichever it runs
    first, again = (read_trajectory(tmp_path / name) for name in ("out.tum", "again.tum"))
    assert np.allclose(first.poses, again.poses, rtol=0.0, atol=1e-8)
