"""Images to poses: the offline pipeline and the online ``Localizer``.

- :mod:`.pipeline`: a dataset's images through the networks and the filter (``predict``, ``localize``);
- :mod:`.localizer`: ``Localizer``, frame by frame with a fixed-lag smoother;
- :mod:`.online_arguments`: the ``Localizer``'s arguments checked and its RPR source chosen.

May import: :mod:`vkfpos_filter.evaluation`, :mod:`vkfpos_filter.vision`, :mod:`vkfpos_filter.networks`,
:mod:`vkfpos_filter.fusion` and every wing below them.
"""
