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
"""

from . import se3, so3
from .errors import FileFormatError, InputError, ModelError, VkfposError

__version__ = "0.1.0"

__all__ = ["so3", "se3", "VkfposError", "InputError", "FileFormatError", "ModelError", "__version__"]
