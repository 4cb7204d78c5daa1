"""Errors that users see as one line: what, where, and what to do."""


class HmcpsoError(Exception):
    """Base class for errors reported to the user without a traceback."""


class CaptureError(HmcpsoError):
    """A capture folder or one of its files is missing or malformed."""


class CalibrationError(CaptureError):
    """A calibration file is missing or malformed."""


class ResultError(HmcpsoError):
    """A result folder cannot be written or read."""
