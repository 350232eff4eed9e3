"""Errors, reports, figures and recordings of the methods compared.

- :mod:`.metrics`: errors as evo computes them (ATE, RPE, success rates), NEES and NIS;
- :mod:`.labels`: the methods' keys, labels and colours (imports nothing of the filter);
- :mod:`.thresholds`: the success rates' thresholds and the medians the benchmarks report (plain data);
- :mod:`.methods`: the methods run on one set of predictions;
- :mod:`.reports`: ``evaluate`` and the tables of ``vkfpos eval`` and ``compare``;
- :mod:`.plots`: matplotlib figures; :mod:`.recording`: Rerun recordings.

May import: :mod:`vkfpos_filter.fusion` and the wings below it, :mod:`vkfpos_filter.datasets` and the
root's helpers.
"""
