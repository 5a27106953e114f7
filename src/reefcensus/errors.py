"""Errors raised on bad input: each names the file, the line or field, and what was expected."""

from __future__ import annotations

from os import PathLike


class ReefcensusError(Exception):
    """Base class of every error reefcensus raises on purpose."""


class InputError(ReefcensusError, ValueError):
    """A file or setting that cannot be used as it is.

    The message always names the file, and where known the line (1-based) and the field,
    followed by what was found and what was expected.
    """

    def __init__(
        self,
        path: str | PathLike[str] | None,
        message: str,
        *,
        line: int | None = None,
        field: str | None = None,
        expected: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        self.expected = expected
        self.reason = message
        parts = [self.path] if self.path else []
        if line is not None:
            parts.append(f"line {line}")
        if field is not None:
            parts.append(f"field '{field}'" if self.path else f"'{field}'")
        text = f"{', '.join(parts)}: {message}" if parts else message
        if expected is not None:
            text += f" (expected {expected})"
        super().__init__(text)


class MissingDependencyError(ReefcensusError, ImportError):
    """An optional heavy dependency (an extra) is needed for this feature."""

    def __init__(self, package: str, extra: str, feature: str) -> None:
        super().__init__(
            f"{feature} needs the optional package '{package}'. "
            f"Install it with: pip install 'reefcensus[{extra}]'"
        )
