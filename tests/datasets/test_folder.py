"""The frames-by-id lookup that the KITTI object, KITTI raw and SemanticKITTI readers share."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gadet.datasets.errors import FrameNotFoundError
from gadet.datasets.folder import FrameFolder
from gadet.datasets.kitti.object import KittiObjectDataset
from gadet.datasets.kitti.raw import KittiRawDrive
from gadet.datasets.semantickitti import SemanticKittiSequence


class _Scans(FrameFolder):
    frames_noun = "scan folder"

    def __init__(self, folder: Path, ids: list[str]) -> None:
        self.folder = folder
        self._set_frame_ids(ids)

    def __getitem__(self, key):
        return f"frame {self._frame_id(key)}"


def test_positions_and_ids_give_the_same_frame():
    scans = _Scans(Path("/data/scans"), ["000007", "000002", "000005"])
    assert len(scans) == 3
    assert list(scans) == ["frame 000007", "frame 000002", "frame 000005"]  # the given order
    assert scans[0] == scans["000007"] == scans[np.int64(-3)]
    assert scans[-1] == scans[2] == scans["000005"]


@pytest.mark.parametrize("key, message", [
    (3, "frame index 3 out of range for 3 frames"),
    (-4, "frame index -4 out of range for 3 frames"),
    ("000001", "no frame '000001' in this scan folder"),
])
def test_a_missing_frame_names_the_folder(key, message):
    scans = _Scans(Path("/data/scans"), ["000007", "000002", "000005"])
    with pytest.raises(FrameNotFoundError, match=message) as err:
        scans[key]
    assert "/data/scans" in str(err.value)
    assert isinstance(err.value, KeyError) and isinstance(err.value, IndexError)


def test_each_reader_names_what_its_folder_is():
    assert KittiObjectDataset.frames_noun == "dataset"
    assert KittiRawDrive.frames_noun == "drive"
    assert SemanticKittiSequence.frames_noun == "sequence"


def test_the_kitti_object_reader_looks_frames_up_by_position_and_id(kitti_training):
    ds = KittiObjectDataset(kitti_training, crop_fov=False)
    assert ds.frame_ids == [f"{i:06d}" for i in range(9)]  # the 9 real frames, sorted
    assert ds[-1].frame_id == "000008" and ds["000003"].frame_id == "000003"
    with pytest.raises(FrameNotFoundError, match="no frame '000009' in this dataset") as err:
        ds["000009"]
    assert str(kitti_training) in str(err.value)
