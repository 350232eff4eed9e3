"""vkfpos_filter: camera localization from learned pose networks and an exact SE(3) filter.

Conventions (used everywhere in the library)
--------------------------------------------
- A pose is ``T_wc`` (camera to world) as a 4x4 matrix, batches ``(..., 4, 4)``;
  the camera frame is OpenCV's (x right, y down, z forward). Units: m, rad, s.
- SE(3) tangent vectors are ``(rho, theta)``: translation part first.
- Plus and minus are right-sided: ``X (+) tau = X Exp(tau)``,
  ``Y (-) X = Log(X^-1 Y)``; pose covariances live in the tangent space at the
  pose, in the same order.
- The networks' pose vector is ``(t, phi)``: translation and rotation vector of
  ``T_wc``; it is not the SE(3) logarithm.
- Quaternion order is always named (``order="wxyz"`` or ``order="xyzw"``).


The main entry points import from here (``from vkfpos_filter import Localizer, filter_sequence``); they
load their modules on first use, so that ``import vkfpos_filter`` stays light.

The package is laid out in wings, each a subpackage whose ``__init__`` says what it holds and what it may
import (README, "Layout"). Four modules users import by their old names are served as lazy aliases of
their wing's module: ``vkfpos_filter.so3`` and ``vkfpos_filter.se3`` (:mod:`vkfpos_filter.lie`),
``vkfpos_filter.odometry`` and ``vkfpos_filter.monocular`` (:mod:`vkfpos_filter.vision`). Both
``from vkfpos_filter import odometry`` and ``import vkfpos_filter.odometry`` give the wing's module
itself, loaded on first use.
"""

import importlib
import importlib.abc
import importlib.util
import sys

from .errors import FileFormatError, InputError, ModelError, VkfposError

__version__ = "0.1.0"

#: Public name -> the module that defines it (imported on first access).
_ENTRY_POINTS = {
    "Localizer": "localization.localizer",
    "Estimate": "data.estimate",
    "EKF": "fusion.adaptive",
    "FilterOptions": "fusion.options",
    "filter_sequence": "fusion.sequences",
    "smooth_sequence": "fusion.sequences",
    "learn_noise": "fusion.adaptive",
    "single_shot": "fusion.sequences",
    "dead_reckoning": "fusion.sequences",
    "localize": "localization.pipeline",
    "predict": "localization.pipeline",
    "load_models": "networks.onnx_models",
    "Predictions": "data.predictions",
    "load_predictions": "data.predictions",
    "save_predictions": "data.predictions",
    "open_dataset": "datasets",
    "evaluate": "evaluation.reports",
    "Trajectory": "data.trajectory",
    "read_trajectory": "data.trajectory_io",
    "write_trajectory": "data.trajectory_io",
}

#: Module alias -> the module it names (imported on first access, by attribute or by an import statement).
MODULE_ALIASES = {"so3": "lie.so3", "se3": "lie.se3", "odometry": "vision.odometry", "monocular": "vision.monocular"}

__all__ = ["so3", "se3", "VkfposError", "InputError", "FileFormatError", "ModelError", "__version__", *_ENTRY_POINTS]


class _AliasLoader(importlib.abc.Loader):
    """Loads ``vkfpos_filter.<alias>`` as the module it names: the same object, under both names."""

    def __init__(self, target):
        self.target = target

    def create_module(self, spec):
        return importlib.import_module(f".{self.target}", __name__)

    def exec_module(self, module):
        pass  # the target module ran when it was imported


class _AliasFinder(importlib.abc.MetaPathFinder):
    """Finds the module aliases (``import vkfpos_filter.so3``)."""

    def find_spec(self, fullname, path=None, target=None):
        package, _, alias = fullname.rpartition(".")
        if package != __name__ or alias not in MODULE_ALIASES:
            return None
        return importlib.util.spec_from_loader(fullname, _AliasLoader(MODULE_ALIASES[alias]))


sys.meta_path.insert(0, _AliasFinder())


def __getattr__(name):
    if name in MODULE_ALIASES:
        return importlib.import_module(f".{name}", __name__)
    if name in _ENTRY_POINTS:
        value = getattr(importlib.import_module(f".{_ENTRY_POINTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'vkfpos_filter' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
