"""One step of each filter with fixed noise: the textbook equations, in numpy.

- :mod:`.forward`: the sequence policy (start at the first APR, gate, count rejections, re-initialize)
  and the forward passes' types;
- :mod:`.ekf`: the SE(3) EKF (RPR = control, APR = measurement); :mod:`.ukf`: its unscented variant;
- :mod:`.smoother`: the SE(3) RTS smoother;
- :mod:`.constant_velocity`: the constant-velocity EKF and smoother, for an APR alone.

May import: :mod:`vkfpos_filter.lie` and the root's helpers.
"""
