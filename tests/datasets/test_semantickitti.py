"""SemanticKITTI scans (the three real ones) and per-point labels (written here, as the real
scans come without labels)."""

from __future__ import annotations

import numpy as np
import pytest

from gadet.datasets.errors import DataFormatError, FrameNotFoundError
from gadet.datasets.semantickitti import (
    GROUND_CLASSES,
    SemanticKittiSequence,
    instance_id,
    is_ground_label,
    read_labels,
    read_scan,
    semantic_class,
)

N_POINTS = [124668, 124605, 124478]


def test_three_real_scans(shared_data):
    seq = SemanticKittiSequence(shared_data / "semantickitti", "00")
    assert seq.frame_ids == ["000000", "000001", "000002"] and len(seq) == 3
    for i, frame in enumerate(seq):
        assert frame.points.shape == (N_POINTS[i], 4) and frame.points.dtype == np.float32
        assert (frame.source, frame.drive, frame.frame_id, frame.fov) == (
            "semantickitti", "00", f"{i:06d}", "360")
        assert frame.boxes.shape == (0, 7) and frame.point_labels is None
        assert np.isnan(frame.timestamp_s)
        # The road lies at about z = -1.75 m; a few reflections lie near z = -11 m.
        near = frame.points[(np.abs(frame.points[:, 0]) < 15) & (np.abs(frame.points[:, 1]) < 4)]
        counts, edges = np.histogram(near[:, 2], bins=np.arange(-3, 1, 0.05))
        assert -1.85 <= edges[counts.argmax()] <= -1.65
        low = frame.points[:, 2] < -10
        assert 1 <= low.sum() <= 5 and frame.points[low, 2].min() > -12
    by_number = SemanticKittiSequence(shared_data / "semantickitti" / "sequences", 0)
    assert by_number[1].frame_id == "000001"


def test_label_bits():
    labels = np.array([(7 << 16) | 40, 72, (65535 << 16) | 10, 70], np.uint32)
    np.testing.assert_array_equal(semantic_class(labels), [40, 72, 10, 70])
    np.testing.assert_array_equal(instance_id(labels), [7, 0, 65535, 0])
    np.testing.assert_array_equal(is_ground_label(labels), [True, True, False, False])
    assert GROUND_CLASSES == (40, 44, 48, 49, 60, 72)


@pytest.fixture()
def labelled_sequence(tmp_path, shared_data):
    """Sequence 00 with the real scans (linked, not copied) and labels written here."""
    seq = tmp_path / "sequences" / "00"
    seq.mkdir(parents=True)
    (seq / "velodyne").symlink_to(shared_data / "semantickitti" / "sequences" / "00" / "velodyne")
    (seq / "labels").mkdir()
    points = read_scan(seq / "velodyne" / "000000.bin")
    labels = np.where(points[:, 2] < -1.5, 40, 10).astype(np.uint32) | (3 << 16)
    labels.tofile(seq / "labels" / "000000.label")
    (seq / "times.txt").write_text("0.000000e+00\n1.036594e-01\n2.072495e-01\n")
    return tmp_path, labels


def test_labels_where_present(labelled_sequence):
    root, labels = labelled_sequence
    seq = SemanticKittiSequence(root, "00")
    frame = seq[0]
    np.testing.assert_array_equal(frame.point_labels, labels)
    assert frame.point_labels.dtype == np.uint32
    assert is_ground_label(frame.point_labels).sum() == (frame.points[:, 2] < -1.5).sum()
    assert seq[1].point_labels is None
    assert seq[1].timestamp_s == pytest.approx(0.1036594)


def test_bad_labels(labelled_sequence):
    root, _ = labelled_sequence
    labels_dir = root / "sequences" / "00" / "labels"
    np.zeros(7, np.uint32).tofile(labels_dir / "000001.label")
    with pytest.raises(DataFormatError, match=r"000001\.label: 7 point labels for 124605 points"):
        SemanticKittiSequence(root, "00")[1]
    (labels_dir / "000002.label").write_bytes(bytes(10))
    with pytest.raises(DataFormatError, match=r"000002\.label: expected a multiple of 4 bytes"):
        read_labels(labels_dir / "000002.label")


def test_missing_frame_and_sequence(shared_data, tmp_path):
    seq = SemanticKittiSequence(shared_data / "semantickitti", "00")
    with pytest.raises(FrameNotFoundError, match="no frame '000003'"):
        seq["000003"]
    with pytest.raises(ValueError, match="out of range"):
        seq[3]
    with pytest.raises(DataFormatError, match="velodyne/"):
        SemanticKittiSequence(shared_data / "semantickitti", "01")
    with pytest.raises(ValueError, match="sequence number"):
        SemanticKittiSequence(tmp_path, "x1")
