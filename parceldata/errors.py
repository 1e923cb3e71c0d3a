"""The project's own error types.

Every failure caused by a user's input is raised as a :class:`ParcelDataError` (or a subclass)
whose message names the file and the field and says what to do. The CLI prints these without a
traceback (unless ``--debug``) and exits non-zero; anything else escaping is a bug.
"""

from __future__ import annotations

from os import PathLike


class ParcelDataError(Exception):
    """An error in the user's input or environment, with a message meant for people."""

    def __init__(self, message: str, *, file: str | PathLike | None = None, field: str | None = None,
                 hint: str | None = None) -> None:
        self.file = None if file is None else str(file)
        self.field = field
        self.hint = hint
        self.reason = message
        super().__init__(self._format())

    def _format(self) -> str:
        where = []
        if self.file:
            where.append(self.file)
        if self.field:
            where.append(f"field '{self.field}'")
        text = (": ".join([", ".join(where), self.reason]) if where else self.reason)
        if self.hint:
            text += f" ({self.hint})"
        return text


class FormatError(ParcelDataError):
    """A file does not follow the ParcelData format (datasets/README.md)."""


class ConfigError(ParcelDataError):
    """A configuration is malformed: unknown or missing keys, wrong types, out-of-range values."""


class AnnotationError(ParcelDataError):
    """An annotation file from another tool (Labelme, VOC, COCO, masks) could not be imported."""
