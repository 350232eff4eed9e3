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
"""

import importlib

from . import se3, so3
from .errors import FileFormatError, InputError, ModelError, VkfposError

__version__ = "0.1.0"

#: Public name -> the module that defines it (imported on first access).
_ENTRY_POINTS = {
    "Localizer": "localizer",
    "Estimate": "estimate",
    "EKF": "adaptive",
    "FilterOptions": "options",
    "filter_sequence": "fusion",
    "smooth_sequence": "fusion",
    "learn_noise": "adaptive",
    "single_shot": "fusion",
    "dead_reckoning": "fusion",
    "localize": "pipeline",
    "predict": "pipeline",
    "load_models": "onnx_models",
    "Predictions": "predictions",
    "load_predictions": "predictions",
    "save_predictions": "predictions",
    "open_dataset": "datasets",
    "evaluate": "evaluation",
    "Trajectory": "trajectory",
    "read_trajectory": "trajectory_io",
    "write_trajectory": "trajectory_io",
}

__all__ = ["so3", "se3", "VkfposError", "InputError", "FileFormatError", "ModelError", "__version__", *_ENTRY_POINTS]


def __getattr__(name):
    if name in _ENTRY_POINTS:
        value = getattr(importlib.import_module(f".{_ENTRY_POINTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'vkfpos_filter' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
