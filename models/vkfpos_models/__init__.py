"""PyTorch side of vkfpos: the VKFPos networks, their losses, training and ONNX export.

This package is the only place that imports torch; the library ``vkfpos_filter``
never imports it and consumes the exported ONNX models.
"""

__version__ = "0.1.0"
