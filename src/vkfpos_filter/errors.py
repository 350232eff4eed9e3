"""Exceptions raised by vkfpos_filter.

Every error the library raises on bad input derives from :class:`VkfposError`, so
a caller can catch the library's errors in one place; input errors are also
``ValueError`` so that generic code keeps working.
"""

__all__ = ["VkfposError", "InputError", "FileFormatError", "ModelError"]


class VkfposError(Exception):
    """Root of every error vkfpos_filter raises on purpose."""


class InputError(VkfposError, ValueError):
    """An argument has the wrong shape, value or type."""


class FileFormatError(InputError):
    """A file does not follow the format it claims (names the file, key or line)."""


class ModelError(InputError):
    """An ONNX model does not fit the vkfpos contract."""
