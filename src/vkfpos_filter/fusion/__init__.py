"""Whole sequences through the filter: options, inputs, the backend that runs, the learned noise.

- :mod:`.options`: ``FilterOptions``;
- :mod:`.inputs`: predictions turned into the filter's inputs; :mod:`.bridging`: steps without a relative
  pose bridged;
- :mod:`.backends`: which of the compiled kernels or their numpy references runs;
- :mod:`.passes`: the forward pass, the smoother, dead-reckoning back-fill, trajectories out;
- :mod:`.refit_schedule`: when the noise is learned and taken up, and its driver frame by frame;
- :mod:`.adaptive`: the causal refits and the learning EKF (``vkfpos_filter.EKF``);
- :mod:`.sequences`: ``filter_sequence``, ``smooth_sequence``, ``single_shot``, ``dead_reckoning``.

May import: :mod:`vkfpos_filter.noise`, :mod:`vkfpos_filter._kernels`, :mod:`vkfpos_filter.filtering`,
:mod:`vkfpos_filter.data`, :mod:`vkfpos_filter.lie` and the root's helpers.
"""
