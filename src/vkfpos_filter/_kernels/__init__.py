"""Compiled (numba) kernels for the sequential loops of the filter and the smoother.

The filter and the RTS recursions are sequential in time, so numpy cannot vectorize them over frames,
and on 4x4 / 6x6 arrays numpy's per-call overhead dominates (hundreds of microseconds a step). Each
kernel mirrors a numpy reference, named in its docstring, and has a parity test against it
(``tests/kernels/test_kernels.py``, to 1e-10). The layers:

- :mod:`.memory`: views without reference counts (:func:`.memory.unmanaged`), plain copies;
- :mod:`.linalg`: fixed-size products that skip the zero blocks of SE(3) Jacobians, a 6x6 Cholesky;
- :mod:`.lie`: SE(3) maps of :mod:`vkfpos_filter.lie._se3` and the pose-vector conversion of
  :mod:`vkfpos_filter.lie.gaussian`, in place;
- :mod:`.ekf`: the forward pass of :mod:`vkfpos_filter.filtering.ekf` with the sequence policy of
  :mod:`vkfpos_filter.filtering.forward`;
- :mod:`.smoother`: the recursions of :mod:`vkfpos_filter.filtering.smoother`, and the fixed-lag window of
  :class:`vkfpos_filter.localization.localizer.Localizer`;
- :mod:`.noise`: the E-step of :mod:`vkfpos_filter.noise.scales` (lag-one covariances, residual ratios, the
  log-likelihood);
- :mod:`.constant_velocity`: the constant-velocity EKF of :mod:`vkfpos_filter.filtering.constant_velocity` (an
  APR alone);
- :mod:`.decoding`: one row of :class:`vkfpos_filter.networks.preprocessing.Decoder` (the Localizer's frames).

``benchmarks/RESULTS.md`` tells what each of the EKF step's choices bought.

numba caches the compiled kernels in a per-user folder, never in the package (which may be read-only):
``NUMBA_CACHE_DIR`` where the user set it, else ``$XDG_CACHE_HOME/vkfpos_filter/numba`` (``~/.cache``
without it), else a folder of this user's under the temporary folder (:func:`cache_dir`).

May import: :mod:`vkfpos_filter.filtering` (the policies the passes mirror), :mod:`vkfpos_filter.lie`
and the root's helpers.
"""

import os
import sys
import tempfile
from pathlib import Path


def cache_dir() -> str:
    """The folder numba caches the kernels in (the module notes): the user's NUMBA_CACHE_DIR, else the first
    of the per-user cache folder and a folder under the temporary one that can be written."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given:
        return given
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    user = getattr(os, "getuid", lambda: "user")()
    for folder in (Path(base) / "vkfpos_filter" / "numba", Path(tempfile.gettempdir()) / f"vkfpos_filter-{user}"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if os.access(folder, os.W_OK):
                return str(folder)
        except OSError:
            continue
    return str(Path(tempfile.mkdtemp(prefix="vkfpos_filter-numba-")))


def _use_cache_dir() -> None:
    """Point numba's cache at :func:`cache_dir` before the kernels are defined (once, at import)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    folder = cache_dir()
    os.environ["NUMBA_CACHE_DIR"] = folder  # read by numba at its import, and by child processes
    if "numba" in sys.modules:  # numba already read its configuration: tell it
        sys.modules["numba"].core.config.CACHE_DIR = folder


_use_cache_dir()


def cold(kernels=None):
    """Whether some of ``kernels`` (numba dispatchers; by default the filter's and the smoother's) have no
    compiled copy yet, in this process or in numba's cache (their first use then compiles them: about
    14 s on two cores for those two). False where the cache cannot be told."""
    if kernels is None:
        from .ekf import forward_into
        from .smoother import rts_backward

        kernels = (forward_into, rts_backward)
    try:
        return any(not k.signatures and not os.path.exists(k._cache._cache_file._index_path) for k in kernels)
    except AttributeError:  # another numba's cache layout: say nothing
        return False
