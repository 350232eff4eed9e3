"""Images to poses: the offline pipeline and the online ``Localizer``.

- :mod:`.pipeline`: a dataset's images through the networks and the filter (``predict``, ``localize``);
- :mod:`.localizer`: ``Localizer``, frame by frame with a fixed-lag smoother;
- :mod:`.online_frames`: the frames it has seen (the networks' outputs, as a predictions file's rows);
- :mod:`.online_filters`: the filters it steps (the compiled EKF, the constant-velocity prior);
- :mod:`.online_arguments`: its arguments checked, and the rule for where relative poses come from.

May import: :mod:`vkfpos_filter.evaluation`, :mod:`vkfpos_filter.vision`, :mod:`vkfpos_filter.networks`,
:mod:`vkfpos_filter.fusion` and every wing below them.
"""
