"""The public API: one flat import for the entry points, a light `import vkfpos_filter`, short reprs, and verbs
that import only what they use."""

import subprocess
import sys

import numpy as np

import vkfpos_filter
from vkfpos_filter.data.predictions import save_predictions
from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions


def test_the_entry_points_import_from_the_top_level():
    from vkfpos_filter import (  # noqa: F401
        EKF,
        FilterOptions,
        Localizer,
        Trajectory,
        evaluate,
        filter_sequence,
        load_models,
        load_predictions,
        localize,
        open_dataset,
        smooth_sequence,
    )

    for name in vkfpos_filter.__all__:
        assert getattr(vkfpos_filter, name) is not None, name
    assert set(vkfpos_filter.__all__) <= set(dir(vkfpos_filter))


def _modules_after(code):
    result = subprocess.run([sys.executable, "-c", code + "\nimport sys; print(sorted(sys.modules))"],
                            capture_output=True, text=True, check=True)  # fmt: skip
    return set(eval(result.stdout.strip().splitlines()[-1]))


def test_importing_the_package_loads_no_heavy_module():
    loaded = _modules_after("import vkfpos_filter")
    assert not {"vkfpos_filter.fusion.sequences", "numba", "onnxruntime", "matplotlib", "scipy.stats", "cv2"} & loaded


def test_building_the_command_line_imports_no_scipy_numba_or_onnxruntime():
    loaded = _modules_after("from vkfpos_filter.cli import build_parser; build_parser()")
    assert "vkfpos_filter.fusion.options" in loaded  # the filter options' defaults were read
    assert not {"scipy", "numba", "onnxruntime", "matplotlib", "cv2", "vkfpos_filter.fusion.sequences"} & loaded


def test_the_filter_verb_imports_neither_scipy_stats_nor_matplotlib(tmp_path):
    t, T = handheld_trajectory(30, seed=1)
    save_predictions(tmp_path / "p.npz", simulate_predictions(t, T, seed=2))
    loaded = _modules_after(
        f"from vkfpos_filter.cli import main; main(['filter', {str(tmp_path / 'p.npz')!r}, '-o', "
        f"{str(tmp_path / 'o.tum')!r}, '--noise', 'fixed'])"
    )
    assert "vkfpos_filter.fusion.sequences" in loaded  # it did run
    assert not {"scipy.stats", "matplotlib", "torch"} & loaded


def test_reprs_are_short():
    t, T = handheld_trajectory(400, seed=1)
    p = simulate_predictions(t, T, seed=2)
    trajectory = vkfpos_filter.filter_sequence(p, noise="fixed")
    for value in (p, trajectory):
        text = repr(value)
        assert len(text) < 200 and "400 frames" in text, text
    estimate = vkfpos_filter.Estimate(3, 0.1, np.eye(4), np.eye(6), True, 2.0)
    assert len(repr(estimate)) < 200 and "index=3" in repr(estimate)


def _public_callables():
    """(label, function) of every function in a public module's ``__all__`` and every public method (and
    ``__init__``) of its classes, less what NamedTuple generates."""
    import importlib
    import inspect
    import pkgutil

    for info in pkgutil.walk_packages(vkfpos_filter.__path__, "vkfpos_filter."):
        if any(part.startswith("_") or part == "cli" for part in info.name.split(".")[1:]):
            continue
        module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name)
            if getattr(obj, "__module__", None) != module.__name__:
                continue
            if inspect.isfunction(obj):
                yield f"{module.__name__}.{name}", obj
            elif inspect.isclass(obj):
                generated = {"__new__", "_make", "_replace", "_asdict"} if issubclass(obj, tuple) else set()
                for attribute, member in vars(obj).items():
                    member = getattr(member, "__func__", member)  # classmethod, staticmethod
                    public = not attribute.startswith("_") or attribute == "__init__"
                    if inspect.isfunction(member) and public and attribute not in generated:
                        yield f"{module.__name__}.{name}.{attribute}", member


def test_every_public_signature_has_type_hints():
    import inspect

    missing = []
    for label, function in _public_callables():
        signature = inspect.signature(function)
        plain = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
        parameters = [p for p in signature.parameters.values() if p.name not in ("self", "cls") and p.kind not in plain]
        if any(p.annotation is inspect.Parameter.empty for p in parameters) or (
            signature.return_annotation is inspect.Signature.empty
        ):
            missing.append(label)
    assert len(list(_public_callables())) > 150 and not missing, missing


def test_the_old_module_names_are_aliases_of_the_wings_modules():
    code = (
        "import sys, vkfpos_filter\n"
        "assert 'vkfpos_filter.vision.odometry' not in sys.modules  # loaded on first use\n"
        "import vkfpos_filter.so3, vkfpos_filter.se3\n"
        "from vkfpos_filter import odometry\n"
        "from vkfpos_filter.monocular import monocular_motion\n"
        "from vkfpos_filter.lie import se3, so3\n"
        "from vkfpos_filter.vision import monocular, odometry as wing_odometry\n"
        "assert vkfpos_filter.so3 is so3 and vkfpos_filter.se3 is se3 and odometry is wing_odometry\n"
        "assert monocular_motion is monocular.monocular_motion\n"
        "print('ok')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr
