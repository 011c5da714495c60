"""The part that every reader of a folder of scans shares: its frames by id."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from gadet.datasets.errors import FrameNotFoundError

if TYPE_CHECKING:
    from gadet.datasets.frame import Frame


class FrameFolder:
    """Mixin of a reader whose frames are a folder's, one per id (the scan's file stem).

    It gives the reader its length, iteration in id order, and :meth:`_frame_id`, which takes a
    position (negative from the end) or an id and returns the id, or raises
    :class:`~gadet.datasets.errors.FrameNotFoundError` naming :attr:`frames_dir`. A reader calls
    :meth:`_set_frame_ids` once it knows its ids and defines ``__getitem__`` by id.

    Attributes
    ----------
    frame_ids : list of str
        The ids, in the order the reader yields them.
    frames_noun : str
        What the folder is to the errors ("drive", "sequence", "dataset").
    """

    frame_ids: list[str]
    frames_noun: ClassVar[str] = "folder"

    @property
    def frames_dir(self) -> Path:
        """The folder the errors name: ``self.folder`` unless a reader says otherwise."""
        return self.folder

    def _set_frame_ids(self, frame_ids: Iterable[str]) -> None:
        self.frame_ids = list(frame_ids)
        self._index = {fid: i for i, fid in enumerate(self.frame_ids)}

    def __len__(self) -> int:
        return len(self.frame_ids)

    def __iter__(self) -> Iterator[Frame]:
        for fid in self.frame_ids:
            yield self[fid]

    def _frame_id(self, key: int | str) -> str:
        if isinstance(key, (int, np.integer)):
            if not -len(self) <= key < len(self):
                raise FrameNotFoundError(
                    f"frame index {key} out of range for {len(self)} frames", path=self.frames_dir
                )
            return self.frame_ids[key]
        key = str(key)
        if key not in self._index:
            raise FrameNotFoundError(f"no frame {key!r} in this {self.frames_noun}",
                                     path=self.frames_dir)
        return key
