"""The single error family of bodyfit_ros.

Every failure the package reports on purpose is a :class:`BodyfitError`. The core raises
the specific subclasses below; nodes log them and keep running, tools print them as one
line and exit non-zero.
"""


class BodyfitError(Exception):
    """Base of every error bodyfit_ros raises on purpose."""


class InputError(BodyfitError, ValueError):
    """An array, value or option is malformed: wrong shape, NaN/inf, out of range."""


class ModelError(BodyfitError):
    """A body model file or definition is invalid."""


class CalibrationError(BodyfitError):
    """Camera calibration is missing, degenerate or inconsistent."""


class ImageError(BodyfitError):
    """An image has an unsupported encoding or inconsistent size."""


class BagFormatError(BodyfitError):
    """A bag cannot be read or written, or lacks what is needed."""


class FitError(BodyfitError):
    """A fit could not be set up (not raised for a fit that merely fails to converge)."""


class EvaluationError(BodyfitError):
    """Truth and prediction files are malformed or cannot be paired."""
