"""KITTI label_2 reading and writing, on the real files in ../shared/data."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from gadet.datasets.errors import DataFormatError
from gadet.datasets.kitti.labels import (
    KittiObject,
    objects_to_arrays,
    parse_label_lines,
    read_label,
    write_label,
)

README_CLASS_COUNTS = {
    "Car": 28742, "DontCare": 11295, "Pedestrian": 4487, "Van": 2914, "Cyclist": 1627,
    "Truck": 1094, "Misc": 973, "Tram": 511, "Person_sitting": 222,
}


def test_first_frames_hold_the_classes_in_the_readme(kitti_training):
    assert [o.type for o in read_label(kitti_training / "label_2" / "000000.txt")] == ["Pedestrian"]
    types = Counter(o.type for o in read_label(kitti_training / "label_2" / "000001.txt"))
    assert types == {"Truck": 1, "Car": 1, "Cyclist": 1, "DontCare": 4}
    types = Counter(o.type for o in read_label(kitti_training / "label_2" / "000002.txt"))
    assert types == {"Misc": 1, "Car": 1}


def test_fields_of_one_line_by_hand(kitti_training):
    # 000001.txt line 1:
    # Truck 0.00 0 -1.57 599.41 156.40 629.75 189.25 2.85 2.63 12.34 0.47 1.49 69.44 -1.56
    truck = read_label(kitti_training / "label_2" / "000001.txt")[0]
    assert truck.type == "Truck" and truck.truncated == 0.0 and truck.occluded == 0
    assert truck.alpha == -1.57 and truck.rotation_y == -1.56 and truck.score is None
    np.testing.assert_array_equal(truck.bbox, [599.41, 156.40, 629.75, 189.25])
    np.testing.assert_array_equal(truck.dimensions, [2.85, 2.63, 12.34])
    np.testing.assert_array_equal(truck.location, [0.47, 1.49, 69.44])
    dont_care = read_label(kitti_training / "label_2" / "000001.txt")[3]
    assert dont_care.type == "DontCare" and dont_care.occluded == -1
    np.testing.assert_array_equal(dont_care.location, [-1000, -1000, -1000])


def test_all_nine_frames_parse_and_round_trip(tmp_path, kitti_training):
    for i in range(9):
        path = kitti_training / "label_2" / f"{i:06d}.txt"
        objects = read_label(path)
        assert len(objects) == len(path.read_text().strip().splitlines())
        write_label(tmp_path / "x.txt", objects)
        assert read_label(tmp_path / "x.txt") == objects


def test_devkit_decimals_reproduce_the_official_text(tmp_path, kitti_training):
    path = kitti_training / "label_2" / "000001.txt"
    objects = [o for o in read_label(path) if o.type != "DontCare"]
    write_label(tmp_path / "x.txt", objects, decimals=2)
    official = [line for line in path.read_text().splitlines() if not line.startswith("DontCare")]
    assert (tmp_path / "x.txt").read_text().splitlines() == official


def test_predictions_with_scores_write_16_columns_and_round_trip(tmp_path):
    objects = [
        KittiObject("Car", 0.0, 0, -1.234567891, np.array([1.5, 2.25, 300.125, 200.0]),
                    np.array([1.5, 1.6, 3.9]), np.array([1.0, 1.7, 20.12345678]), 0.1, 0.98765432),
        KittiObject("Pedestrian", 0.0, 3, 0.5, np.array([0.0, 0.0, 10.0, 20.0]),
                    np.array([1.7, 0.6, 0.8]), np.array([-3.0, 1.6, 8.0]), -3.1, 1e-7),
    ]
    write_label(tmp_path / "pred.txt", objects)
    lines = (tmp_path / "pred.txt").read_text().splitlines()
    assert [len(line.split()) for line in lines] == [16, 16]
    assert read_label(tmp_path / "pred.txt") == objects


def test_empty_label_file(tmp_path):
    (tmp_path / "e.txt").write_text("")
    assert read_label(tmp_path / "e.txt") == []
    arrays = objects_to_arrays([])
    assert arrays["bbox"].shape == (0, 4) and arrays["location"].shape == (0, 3)


def test_all_7481_labels_of_the_training_set(kitti_labels_calib):
    files = sorted((kitti_labels_calib / "label_2").glob("*.txt"))
    assert len(files) == 7481
    counts = Counter(o.type for f in files for o in read_label(f))
    assert sum(counts.values()) == 51865
    assert counts == README_CLASS_COUNTS


def test_odd_16th_integer_column_and_upper_case_classes(shared_data):
    sim = read_label(shared_data / "odd" / "simulated_kitti_format" / "label_2" / "004100.txt")
    assert sim[0].type == "Car" and sim[0].score == 117.0
    np.testing.assert_array_equal(sim[0].location, [36.92, 6.13, 2.75])
    argo = read_label(shared_data / "odd" / "argoverse_in_kitti_format" / "label_2" / "000000.txt")
    assert argo[0].type == "PEDESTRIAN" and argo[0].score is None
    assert "ON_ROAD_OBSTACLE" in {o.type for o in argo}


def test_objects_to_arrays_stacks_fields(kitti_training):
    objects = read_label(kitti_training / "label_2" / "000001.txt")
    arrays = objects_to_arrays(objects)
    assert arrays["dimensions"].shape == (7, 3)
    np.testing.assert_array_equal(arrays["dimensions"][0], [2.85, 2.63, 12.34])
    assert np.isnan(arrays["score"]).all()


LINE = "Car 0.00 0 1.85 387.63 181.54 423.81 203.12 1.67 1.87 3.69 -16.53 2.39 58.49 1.57"


def test_fourteen_columns_name_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text(LINE + "\n" + LINE.rsplit(" ", 1)[0] + "\n")
    with pytest.raises(DataFormatError, match=r"bad\.txt:2: expected 15 or 16 columns.*got 14"):
        read_label(path)


def test_non_numeric_field_names_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("\n" + LINE.replace("58.49", "5B.49") + "\n")
    with pytest.raises(ValueError, match=r"bad\.txt:2: .*'5B\.49'") as info:
        read_label(path)
    assert info.value.line == 2 and info.value.path == str(path)


def test_non_finite_and_non_integer_occlusion_are_refused():
    with pytest.raises(DataFormatError, match="<mem>:1: expected finite"):
        parse_label_lines(LINE.replace("58.49", "nan"), source="<mem>")
    with pytest.raises(DataFormatError, match="integer occlusion"):
        parse_label_lines(LINE.replace(" 0 1.85", " 0.5 1.85"), source="<mem>")


def test_writer_refuses_multi_word_class(tmp_path):
    obj = parse_label_lines(LINE)[0]
    bad = KittiObject("Big Car", obj.truncated, obj.occluded, obj.alpha, obj.bbox,
                      obj.dimensions, obj.location, obj.rotation_y)
    with pytest.raises(ValueError, match="one word"):
        write_label(tmp_path / "x.txt", [bad])


def test_data_format_error_formats_and_pickles():
    import pickle

    e = DataFormatError("bad thing", path="a/b.txt", line=3)
    assert str(e) == "a/b.txt:3: bad thing" and isinstance(e, ValueError)
    assert str(DataFormatError("bad", path="a.bin")) == "a.bin: bad"
    assert str(DataFormatError("bad")) == "bad"
    back = pickle.loads(pickle.dumps(e))
    assert (str(back), back.path, back.line) == (str(e), "a/b.txt", 3)
