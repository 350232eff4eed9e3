"""The geometric RPR: relative poses from the images themselves.

- :mod:`.camera`: intrinsics, lens distortion and calibration files;
- :mod:`.tracking`: corners tracked between frames (Lucas-Kanade);
- :mod:`.rgbd_alignment`: the RGB-D residuals and their Gauss-Newton;
- :mod:`.monocular`: one camera's rotation (the essential matrix and its window);
- :mod:`.odometry`: the motions of a sequence, as an RPR's predictions (``vkfpos_filter.odometry`` and
  ``vkfpos_filter.monocular`` are aliases of this module and of :mod:`.monocular`).

May import: :mod:`vkfpos_filter.datasets`, :mod:`vkfpos_filter.data`, :mod:`vkfpos_filter.lie` and the
root's helpers.
"""
