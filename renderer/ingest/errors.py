"""One error hierarchy for ingest: every refusal says what was refused and what the user can do.

`code` is a stable machine-readable reason (the API returns it); the message is for people.
Errors cross the sandbox's process boundary as (code, message) and are rebuilt on the other side.
"""

from __future__ import annotations


class IngestError(Exception):
    """Base of every ingest refusal or failure."""

    code = "ingest_failed"

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


class UnsupportedFormat(IngestError):
    """The file's extension or magic bytes are not a scene format we read."""

    code = "unsupported_format"


class MagicMismatch(UnsupportedFormat):
    """The file's first bytes do not match its extension."""

    code = "magic_mismatch"


class UnsafeReference(IngestError):
    """A reference (URI, sublayer, asset path, zip entry) points outside the bundle."""

    code = "unsafe_reference"

    def __init__(self, reference: str, why: str, referrer: str = ""):
        where = f" in {referrer}" if referrer else ""
        super().__init__(
            f"reference {reference!r}{where} refused: {why}; a bundle may only reference files "
            "inside itself by relative path (pack the file into the .zip next to the scene)")
        self.reference = reference


class MissingReference(IngestError):
    """A reference points inside the bundle at a file that is not there."""

    code = "missing_reference"


class LimitExceeded(IngestError):
    """A size or count cap was hit before allocating."""

    code = "limit_exceeded"

    def __init__(self, what: str, value: float, limit: float, hint: str = ""):
        super().__init__(
            f"{what} is {value:,} but the limit is {limit:,}"
            + (f"; {hint}" if hint else "; simplify the scene or ask for a higher limit"))
        self.what, self.value, self.limit = what, value, limit


class CycleError(IngestError):
    """Node graph or composition graph has a cycle."""

    code = "cycle"


class InvalidGeometry(IngestError):
    """Geometry that cannot be repaired (e.g. indices out of range)."""

    code = "invalid_geometry"


class MalformedFile(IngestError):
    """The file is not well-formed for its format (bad JSON, bad chunk, bad accessor...)."""

    code = "malformed"


class ParserCrashed(IngestError):
    """The parser child process died (signal, abort) instead of returning."""

    code = "parser_crashed"


class ParserTimeout(IngestError):
    """The parser child process exceeded its time limit and was killed."""

    code = "parser_timeout"


class ParserOutOfMemory(IngestError):
    """The parser child process ran out of its memory cap."""

    code = "parser_out_of_memory"


_BY_CODE = {cls.code: cls for cls in (
    IngestError, UnsupportedFormat, MagicMismatch, UnsafeReference, MissingReference,
    LimitExceeded, CycleError, InvalidGeometry, MalformedFile, ParserCrashed, ParserTimeout,
    ParserOutOfMemory)}


def rebuild(code: str, message: str) -> IngestError:
    """The error raised in the sandbox child, rebuilt in the caller (same class and message)."""
    cls = _BY_CODE.get(code, IngestError)
    err = IngestError.__new__(cls)
    IngestError.__init__(err, message)
    return err
