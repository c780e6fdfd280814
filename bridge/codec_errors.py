"""The codec's typed errors, shared by the wire formats (protobuf today, the pre-1.0 JSON for old recordings)."""
from __future__ import annotations

from harvest.core.header import InvalidMessage

__all__ = ["CodecError", "UnknownSchema", "UnsupportedVersion", "DECODE_ERRORS", "Bad", "join"]


class CodecError(ValueError):
    """A message could not be encoded or decoded; names the schema, the field path and the problem."""

    def __init__(self, schema: str, field: str, problem: str):
        self.schema = schema
        self.field = field
        self.problem = problem
        where = f"{schema}: {field}" if field else schema
        super().__init__(f"{where}: {problem}")


class UnknownSchema(CodecError, KeyError):
    """No codec is registered for this type or schema name."""

    def __str__(self) -> str:  # KeyError would otherwise quote the whole message
        return ValueError.__str__(self)


class UnsupportedVersion(CodecError):
    """The payload's schema major version is not the one this build reads (or it carries none)."""


# What ``decode`` may raise for a bad payload: the codec's own error, or the stage's validation error.
DECODE_ERRORS: tuple[type[Exception], ...] = (CodecError, InvalidMessage)


class Bad(Exception):
    """Internal: a problem at a field path, turned into CodecError with the schema name at the top."""

    def __init__(self, path: str, problem: str):
        self.path = path
        self.problem = problem


def join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name
