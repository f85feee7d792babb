"""One exception type with a stable code, and the one place codes map to exit codes and HTTP statuses."""

from __future__ import annotations

#: Codes for bad input or bad arguments (CLI exit code 2, HTTP 400).
INPUT_CODES = frozenset(
    {
        "FILE_NOT_FOUND",
        "UNKNOWN_FORMAT",
        "BAD_FILE",
        "EMPTY_CLOUD",
        "NO_FINITE_POINTS",
        "TOO_FEW_POINTS",
        "DEGENERATE_CLOUD",
        "UNIT_MISMATCH",
        "BAD_ARGUMENT",
        "BAD_CALIBRATION",
        "BAD_LABELS",
        "BAD_DATASET",
    }
)
#: Codes for "the input was fine but nothing was found" (CLI exit code 3, HTTP 422).
NOT_FOUND_CODES = frozenset({"NO_PLANE", "NO_PIN", "NO_SEGMENT", "NO_MATCH"})


class PinposeError(Exception):
    """An error that users see: a stable ``code`` and a human message.

    Parameters
    ----------
    code : str
        Stable, machine-readable code, e.g. ``"NO_PLANE"``.
    message : str
        What went wrong and, where possible, what to do about it.
    """

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        self.message = message

    def to_dict(self) -> dict:
        """The JSON object printed by ``locate --json`` on failure."""
        return {"status": "error", "code": self.code, "message": self.message}


def exit_code(code: str) -> int:
    """CLI exit code for an error code: 2 bad input, 3 nothing found, 1 anything else."""
    if code in INPUT_CODES:
        return 2
    if code in NOT_FOUND_CODES:
        return 3
    return 1


def http_status(code: str) -> int:
    """HTTP status for an error code: 400 bad input, 422 nothing found, 500 anything else."""
    if code in INPUT_CODES:
        return 400
    if code in NOT_FOUND_CODES:
        return 422
    return 500
