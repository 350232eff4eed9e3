"""The Lie groups SO(3) and SE(3): exp, log, (+)/(-), Jacobians and adjoints, and the pose-vector chart.

- :mod:`._so3`, :mod:`._se3`: the core, batched and unchecked (the kernels and the filters call it);
- :mod:`.so3`, :mod:`.se3`: its checked public face (``vkfpos_filter.so3`` and ``vkfpos_filter.se3`` are
  aliases of these);
- :mod:`._arrays`: the shape checks of that face;
- :mod:`.gaussian`: the networks' pose vector ``(t, phi)`` and log-variances as Gaussians on SE(3), and the
  block scaling of covariances.

May import: the root's helpers (``errors``, ``_typing``) alone.
"""
