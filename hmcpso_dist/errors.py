"""Errors that users see as one line: what, where, and what to do."""


class HmcpsoError(Exception):
    """Base class for errors reported to the user without a traceback."""


class CaptureError(HmcpsoError):
    """A capture folder or one of its files is missing or malformed."""


class CalibrationError(CaptureError):
    """A calibration file is missing or malformed."""


class ResultError(HmcpsoError):
    """A result folder cannot be written or read."""


class Interrupted(HmcpsoError):
    """A run stopped by Ctrl-C or SIGTERM; says what was kept and how to continue.

    Attributes
    ----------
    exit_code : int
        128 + the signal number (130 for SIGINT, 143 for SIGTERM), as a shell reports it.
    """

    def __init__(self, message: str, exit_code: int = 130):
        super().__init__(message)
        self.exit_code = exit_code
