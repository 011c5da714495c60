#!/usr/bin/env python
"""Run a trained detector on a recorded drive: MCAP in, detections out as Foxglove layers.

Usage::

    gadet-predict --mcap IN.mcap --out OUT.mcap --ckpt_path MODEL.ckpt [--topic T] \\
        [--lidar-to-vehicle X Y Z ROLL PITCH YAW] [--label-dir DIR] [--device cpu] \\
        [--no-progress]
    gadet-predict --kitti-raw DATE/DATE_drive_NNNN_sync --out OUT.mcap --ckpt_path MODEL.ckpt
    gadet-predict --kitti-object KITTI/object/training --out OUT_DIR [--fov camera|full] \\
        [--no-pictures]

Without ``--ckpt_path`` the weights shipped with gadet-models are used
(:mod:`gadet.models.pretrained`: a Car detector trained on the synthetic world alone), at their
operating threshold (0.65, chosen on synthetic drives they were not trained on);
``--score-threshold T`` keeps the detections scoring at least T instead (``0`` keeps all, for an
AP curve; a checkpoint of your own keeps all by default).

``--kitti-object`` takes a KITTI object split folder (``velodyne/``, ``calib/``, and where present
``image_2/``, ``label_2/``) or its parent, and writes into the folder ``--out``: ``label_2/``
(KITTI lines with scores, ready for ``gadet-evaluate``), ``boxes_lidar/<id>.npy`` (lidar-frame
boxes, score, class) and ``bev/<id>.png`` pictures of the detections (and the labels, where there
are any); by default only the boxes in the camera's view (:mod:`gadet.models.kitti_predict`).

``--mcap`` reads ``foxglove.PointCloud`` (protobuf or JSON) or ROS 2
``sensor_msgs/msg/PointCloud2`` (:mod:`gadet.datasets.recordings`) and writes OUT.mcap: every
input message unchanged, plus ``/gadet/detections`` (``foxglove.SceneUpdate``), ``/gadet/ground``
(``foxglove.Grid``) and, where the input has no transform for the cloud's frame, a
``foxglove.FrameTransform`` on ``/tf_static``
(:mod:`gadet.datasets.shards.detections_mcap`). The lidar topic is the one with a point-cloud
schema, or ``--topic``. The lidar-to-vehicle pose (metres, radians) levels the cloud for the
model; without ``--lidar-to-vehicle`` it is the input's ``/tf_static`` transform to the cloud's
frame, else the identity.

``--kitti-raw`` takes a KITTI raw drive folder (``.../2011_09_26/2011_09_26_drive_0001_sync``):
its points, images and tracklet boxes are written as gadet's own MCAP (``/velodyne_points``,
``/boxes``, ...) and annotated the same way, into one file.

``--label-dir DIR`` also writes ``DIR/label_2/<frame>.txt`` (KITTI label lines with the score
as the 16th column, camera frame) and ``DIR/calib/<frame>.txt`` (the calibration used: the
drive's for KITTI raw, else the identity-like default of ``gadet-train predict``); frames are
``000000``, ``000001``, ... in the recording's order, or the drive's frame ids.

Exit status: 0 done; 2 bad input, with one line on standard error naming the file: no
point-cloud topic (listing the topics and schemas), an unknown point layout (listing the fields
found), a truncated or corrupt MCAP (with the last readable message's log time; no output is
left), a KITTI object folder without ``velodyne/`` or a frame of it that does not read (file and
line), a checkpoint that does not load, shipped weights missing from the installation.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from gadet.datasets.errors import DataFormatError
from gadet.datasets.recordings import pose_matrix

EXIT_STATUS = ("exit status: 0 done; 2 bad input (no point-cloud topic, an unknown point "
               "layout, a truncated or corrupt MCAP, a KITTI object folder without velodyne/ "
               "or a frame that does not read, a checkpoint that does not load or shipped "
               "weights that are missing), with one line on standard error naming the file")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gadet-predict", description=__doc__.split("\n")[0],
                                epilog=EXIT_STATUS)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--mcap", type=Path, help="the recorded drive (MCAP)")
    src.add_argument("--kitti-raw", type=Path, help="a KITTI raw drive folder")
    src.add_argument("--kitti-object", type=Path,
                     help="a KITTI object split folder (velodyne/, calib/, ...) or its parent")
    p.add_argument("--out", type=Path, required=True,
                   help="the annotated MCAP to write (--kitti-object: the folder to write into)")
    p.add_argument("--ckpt_path", "--ckpt-path", type=Path, dest="ckpt_path",
                   help="a checkpoint of gadet-train fit (default: the shipped weights)")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="drop detections scoring below it (default: the shipped weights' "
                   "operating threshold, 0 for --ckpt_path)")
    p.add_argument("--fov", choices=("camera", "full"), default="camera",
                   help="--kitti-object: keep the boxes in the camera's view (default) or all")
    p.add_argument("--no-pictures", action="store_true",
                   help="--kitti-object: no BEV pictures")
    p.add_argument("--topic", help="the lidar topic (default: the one point-cloud topic)")
    p.add_argument("--lidar-to-vehicle", nargs=6, type=float,
                   metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"),
                   help="the lidar's pose on the vehicle, metres and radians")
    p.add_argument("--label-dir", type=Path, help="also write KITTI label_2 files here")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


class _LabelWriter:
    """``on_frame`` callback of the annotation: one KITTI label (and calib) file per cloud."""

    def __init__(self, root: Path, classes, *, calib=None, frame_ids=None) -> None:
        self.root, self.classes, self.calib, self.frame_ids = root, classes, calib, frame_ids
        (root / "label_2").mkdir(parents=True, exist_ok=True)
        (root / "calib").mkdir(parents=True, exist_ok=True)

    def __call__(self, index: int, cloud, det) -> None:
        from gadet.datasets.kitti.calib import write_calib
        from gadet.datasets.kitti.labels import write_label
        from gadet.models.infer import kitti_objects

        frame = (self.frame_ids[index] if self.frame_ids and index < len(self.frame_ids)
                 else f"{index:06d}")
        objects, calib = kitti_objects(det, self.classes, self.calib)
        write_label(self.root / "label_2" / f"{frame}.txt", objects)
        write_calib(self.root / "calib" / f"{frame}.txt", calib)


def _kitti_raw_drive(folder: Path):
    from gadet.datasets.kitti.raw import KittiRawDrive

    folder = folder.resolve()
    if not (folder / "velodyne_points").is_dir():
        raise DataFormatError("not a KITTI raw drive folder (no velodyne_points/)", path=folder)
    return KittiRawDrive(folder.parent.parent, folder.parent.name, folder.name)


def score_threshold(args: argparse.Namespace) -> float:
    """``--score-threshold``, or the default of the checkpoint it runs
    (:func:`gadet.models.pretrained.default_score_threshold`)."""
    from gadet.models.pretrained import default_score_threshold

    if args.score_threshold is not None:
        return args.score_threshold
    return default_score_threshold(args.ckpt_path)


def run(args: argparse.Namespace):
    """Annotate the recording (an :class:`AnnotateResult`), or predict on a KITTI object folder
    (a :class:`~gadet.models.kitti_predict.KittiPrediction`)."""
    from gadet.datasets.shards.detections_mcap import annotate_recording
    from gadet.models.infer import CheckpointDetector
    from gadet.models.pretrained import pretrained_checkpoint

    if args.mcap is not None and not args.mcap.is_file():
        raise DataFormatError("no such MCAP file", path=args.mcap)
    ckpt = args.ckpt_path if args.ckpt_path is not None else pretrained_checkpoint()
    detector = CheckpointDetector(ckpt, device=args.device, score_threshold=score_threshold(args))
    if args.kitti_object is not None:
        from gadet.models.kitti_predict import predict_kitti_object

        return predict_kitti_object(detector, args.kitti_object, args.out, fov=args.fov,
                                    pictures=not args.no_pictures,
                                    progress=not args.no_progress)
    pose = None if args.lidar_to_vehicle is None else pose_matrix(*args.lidar_to_vehicle)
    frame_ids, calib, prefix = None, None, ""
    with tempfile.TemporaryDirectory(dir=args.out.parent if args.out.parent.is_dir() else None,
                                     prefix=".gadet-predict-") as tmp:
        src = args.mcap
        if args.kitti_raw is not None:
            from gadet.datasets.shards.mcap_writer import write_mcap

            drive = _kitti_raw_drive(args.kitti_raw)
            frame_ids = list(drive.frame_ids)
            calib = drive[0].calib if frame_ids else None
            prefix = f"kitti-raw/{drive.drive}/"
            src = Path(tmp) / "drive.mcap"
            write_mcap(src, drive)
        on_frame = None
        if args.label_dir is not None:
            on_frame = _LabelWriter(args.label_dir, detector.classes, calib=calib,
                                    frame_ids=frame_ids)

        def detect(points: np.ndarray, cloud):
            return detector(points, name=f"{prefix}{cloud.stamp_ns}")

        return annotate_recording(src, args.out, detect, topic=args.topic,
                                  T_vehicle_lidar=pose, on_frame=on_frame,
                                  progress=not args.no_progress)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        result = run(args)
    except (ValueError, OSError) as err:  # input errors name the file: no traceback
        print(f"gadet-predict: error: {err}", file=sys.stderr)
        return 2
    if args.kitti_object is not None:
        print(f"gadet-predict: wrote {result.out}/label_2, boxes_lidar"
              f"{'' if args.no_pictures else ', bev'} ({len(result.frame_ids)} frames, "
              f"{result.n_detections} detections scoring >= {score_threshold(args):g})",
              file=sys.stderr)
        return 0
    print(f"gadet-predict: wrote {result.path} ({result.n_clouds} clouds of {result.lidar.topic}"
          f", {result.n_messages} input messages; detections scoring >= "
          f"{score_threshold(args):g})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
