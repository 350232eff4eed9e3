"""The motion prior of a hand-held camera: how fast it moves, and the speed no such camera reaches.

:data:`HANDHELD_SPEED` is the monocular RPR's translation prior (zero, with this standard deviation an
axis times the time step: :mod:`vkfpos_filter.vision.monocular`); :data:`DEFAULT_MAX_SPEED`, five times
it, bounds what a geometric motion may imply (``FilterOptions.max_speed``): a faster one is a missing
step. A robot or a car sets its own bound.
"""

__all__ = ["HANDHELD_SPEED", "DEFAULT_MAX_SPEED"]

#: Standard deviation (m/s, an axis) of a hand-held camera's speed.
HANDHELD_SPEED = 1.0
#: The fastest speed (m/s) a hand-held camera's geometric motion may imply: five standard deviations.
DEFAULT_MAX_SPEED = 5.0 * HANDHELD_SPEED
