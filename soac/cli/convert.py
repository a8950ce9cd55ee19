"""``soac convert``: KITTI-360, nuScenes, PandaSet and ROS / MCAP recordings to drive logs."""

from __future__ import annotations

import argparse
from pathlib import Path

from soac.cli.common import CommandError, console
from soac.convert.common import ConvertError, Dropped


def _csv(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("convert", help="turn a data set or a recording into a drive log")
    src = p.add_subparsers(dest="source", required=True, metavar="SOURCE")

    k = src.add_parser("kitti360", help="a KITTI-360 sequence (perspective cameras, Velodyne)")
    k.add_argument("root", type=Path, help="KITTI-360 root (calibration/, data_2d_raw/, ...)")
    k.add_argument("out", type=Path)
    k.add_argument("--sequence", required=True, help="e.g. 2013_05_28_drive_0009_sync")
    k.add_argument("--frames", required=True, help="FIRST:LAST frame indices, e.g. 980:1058")
    k.add_argument("--step", type=int, default=1, help="keep every STEP-th frame")
    k.add_argument("--cameras", type=_csv, default=("image_00", "image_01"))
    k.add_argument("--no-lidar", action="store_true")
    k.add_argument("--no-deskew", action="store_true",
                   help="keep the Velodyne sweeps raw (not motion-compensated)")  # fmt: skip
    k.set_defaults(func=cmd_kitti360)

    n = src.add_parser("nuscenes", help="a nuScenes scene, from its JSON tables")
    n.add_argument("dataroot", type=Path)
    n.add_argument("out", type=Path)
    n.add_argument("--version", default="v1.0-mini")
    n.add_argument("--scene", required=True, help="e.g. scene-0061")
    n.add_argument("--cameras", type=_csv, default=("CAM_FRONT", "CAM_FRONT_LEFT",
                                                     "CAM_FRONT_RIGHT"))  # fmt: skip
    n.add_argument("--lidar", default="LIDAR_TOP", help="LiDAR channel ('' for none)")
    n.add_argument("--trajectory", choices=("ego", "lidar-odometry"), default="ego")
    n.set_defaults(func=cmd_nuscenes)

    s = src.add_parser("pandaset", help="a PandaSet sequence folder")
    s.add_argument("seq_dir", type=Path)
    s.add_argument("out", type=Path)
    s.add_argument("--cameras", type=_csv, default=("front_camera", "front_left_camera",
                                                     "front_right_camera"))  # fmt: skip
    s.add_argument("--trust-pickles", action="store_true",
                   help="read the .pkl.gz scans (unpickling runs code from the files)")  # fmt: skip
    s.add_argument("--no-lidar", action="store_true")
    s.add_argument("--lidar-device", type=int, choices=(0, 1), default=0,
                   help="0: Pandar64 (360°), 1: PandarGT (forward)")  # fmt: skip
    s.set_defaults(func=cmd_pandaset)

    b = src.add_parser("bag", help="a ROS 1 bag, a ROS 2 bag folder or an MCAP file")
    b.add_argument("path", type=Path)
    b.add_argument("out", type=Path)
    b.add_argument("--reference-camera", required=True, help="image topic of the reference")
    b.add_argument("--camera", action="append", default=[], help="another image topic")
    b.add_argument("--lidar", action="append", default=[], help="a PointCloud2 topic")
    b.add_argument("--odometry", help="nav_msgs/Odometry topic of the trajectory")
    b.add_argument("--world-frame", help="with /tf instead of --odometry: the fixed frame")
    b.add_argument("--base-frame", help="with /tf: the moving frame (e.g. base_link)")
    b.add_argument("--name", help="drive-log name (default: the file name)")
    b.add_argument(
        "--no-deskew",
        action="store_true",
        help="keep clouds as recorded (default: deskew those with per-point times)",
    )
    b.set_defaults(func=cmd_bag)


def _done(out: Path, dropped: Dropped) -> int:
    console.print(f"drive log written to {out}", markup=False)
    for line in dropped.lines():
        console.print(f"  {line}", markup=False)
    return 0


def cmd_kitti360(args: argparse.Namespace) -> int:
    from soac.convert.kitti360 import convert_kitti360, parse_frames

    try:
        out, dropped = convert_kitti360(
            args.root, args.sequence, args.out, parse_frames(args.frames), args.step,
            args.cameras, not args.no_lidar, deskew=not args.no_deskew,
        )  # fmt: skip
    except ConvertError as exc:
        raise CommandError(str(exc)) from exc
    return _done(out, dropped)


def cmd_nuscenes(args: argparse.Namespace) -> int:
    from soac.convert.nuscenes import convert_nuscenes

    try:
        out, dropped = convert_nuscenes(
            args.dataroot, args.scene, args.out, args.version, args.cameras,
            args.lidar or None, args.trajectory,
        )  # fmt: skip
    except ConvertError as exc:
        raise CommandError(str(exc)) from exc
    return _done(out, dropped)


def cmd_pandaset(args: argparse.Namespace) -> int:
    from soac.convert.pandaset import convert_pandaset

    try:
        out, dropped = convert_pandaset(
            args.seq_dir, args.out, args.cameras, not args.no_lidar, args.trust_pickles,
            args.lidar_device,
        )  # fmt: skip
    except ConvertError as exc:
        raise CommandError(str(exc)) from exc
    except ImportError as exc:
        raise CommandError(f"PandaSet scans need pandas: pip install pandas ({exc})") from exc
    return _done(out, dropped)


def cmd_bag(args: argparse.Namespace) -> int:
    from soac.convert.bag import convert_bag

    try:
        out, dropped = convert_bag(
            args.path, args.out, args.reference_camera, tuple(args.camera), tuple(args.lidar),
            args.odometry, args.base_frame, args.world_frame, args.name,
            deskew=not args.no_deskew,
        )  # fmt: skip
    except ConvertError as exc:
        raise CommandError(str(exc)) from exc
    return _done(out, dropped)
