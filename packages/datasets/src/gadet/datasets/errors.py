"""The error every reader raises on malformed input.

A :class:`DataFormatError` is a :class:`ValueError` that carries the file (and line, where there
is one) the bad input came from, and formats itself as ``path:line: message`` the way compilers
do, so that an editor can jump to it.
"""

from __future__ import annotations

from os import PathLike


class DataFormatError(ValueError):
    """Malformed input read from a file.

    Parameters
    ----------
    message : str
        What was expected and what came.
    path : str or PathLike, optional
        The file the input came from.
    line : int, optional
        The 1-based line number within ``path``.
    """

    def __init__(
        self, message: str, *, path: str | PathLike | None = None, line: int | None = None
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        super().__init__(self._format())

    def _format(self) -> str:
        if self.path is None:
            return self.message
        if self.line is None:
            return f"{self.path}: {self.message}"
        return f"{self.path}:{self.line}: {self.message}"

    def __str__(self) -> str:
        return self._format()

    def __reduce__(self):
        # Keep the keyword-only arguments through pickling (multiprocessing workers).
        return (_rebuild, (type(self), self.message, self.path, self.line))


def _rebuild(cls, message, path, line):
    return cls(message, path=path, line=line)


class FrameNotFoundError(DataFormatError, KeyError, IndexError):
    """A frame id or index that the dataset does not hold.

    It is a :class:`ValueError` like every input error here, and also a :class:`KeyError` /
    :class:`IndexError` so that ``dict``-style and sequence-style callers can catch it as usual.
    """

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return self._format()


__all__ = ["DataFormatError", "FrameNotFoundError"]
