"""Typed errors raised at monocap's public boundaries.

Every error the user can cause derives from :class:`MonocapError`; the CLI turns it into a one-line message
and a non-zero exit status.
"""


class MonocapError(Exception):
    """Base class of every error monocap raises on bad input or an unusable environment."""


class InputFileError(MonocapError):
    """A file or folder given by the user is missing, unreadable or of the wrong kind."""


class VideoError(InputFileError):
    """A video (file, image folder or image) cannot be opened, decoded or has no frames."""


class ShapeError(MonocapError, ValueError):
    """An array has the wrong number of dimensions or the wrong size along a dimension."""


class ValueRangeError(MonocapError, ValueError):
    """An array holds NaN or infinite values, or values outside their documented range."""


class FormatError(InputFileError):
    """A saved monocap file is corrupt, of an unknown format version, or misses required keys."""


class BodyModelError(MonocapError):
    """A body model cannot be built or loaded (missing model files, unknown model name)."""


class MissingDataError(MonocapError):
    """A file that should be shipped with the package, or development data a command needs, is not there."""


class DependencyError(MonocapError):
    """A package that a feature needs is not installed; the message gives the command that installs it."""


class RefineError(MonocapError):
    """The refinement (002) cannot run on this input: a moving camera, no person masks, frame counts that
    disagree."""
