"""Work built from the other wings: variance calibration, int8 quantization and the demo.

- :mod:`.calibration`: the networks' variance factors calibrated on a validation split;
- :mod:`.quantization`: int8 encoders and their accuracy check;
- :mod:`.demo`: the demo room, its renders and its report.

May import: every wing but :mod:`vkfpos_filter.cli`.
"""
