"""The success rates' thresholds and the medians the benchmarks report (plain data: the command line's
options read them without loading the metrics)."""

__all__ = ["DEFAULT_THRESHOLDS", "THRESHOLD_PRESETS", "MISSING_ERRORS", "MEDIANS"]

#: (metres, degrees) thresholds of the usual success rates.
DEFAULT_THRESHOLDS = ((0.05, 5.0), (0.25, 2.0), (0.5, 5.0), (5.0, 10.0))
#: The benchmarks' thresholds, compared with ``<`` as they compare them: hloc's (7-Scenes and Cambridge),
#: ACE's and DSAC*'s, and the map-free benchmark's.
THRESHOLD_PRESETS = {
    "hloc": ((0.01, 1.0), (0.02, 2.0), (0.03, 3.0), (0.05, 5.0), (0.25, 2.0), (0.5, 5.0), (5.0, 10.0)),
    "ace": ((0.1, 5.0), (0.05, 5.0), (0.02, 2.0), (0.01, 1.0)),
    "mapfree": ((0.25, 5.0),),
}
#: The errors a benchmark gives a frame without an estimate: an infinite translation, 180 degrees.
MISSING_ERRORS = (float("inf"), 180.0)
#: numpy's median (the mean of the middle two), or the upper median ``sorted[N // 2]`` of ACE and DSAC*.
MEDIANS = ("numpy", "upper")
