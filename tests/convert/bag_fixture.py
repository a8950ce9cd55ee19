"""Small recordings written with rosbags: ROS 2 (sqlite3 and MCAP storage) and ROS 1."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from tests.convert.geometry import (
    R_VEH_CAM,
    H,
    K,
    T,
    W,
    quat_wxyz,
    random_image,
    random_points,
    rot,
    vehicle_pose_at,
)

MARKER = 0.777
LEFT_DISTORTION = (0.05, -0.01, 0.002, -0.001, 0.0)
T0_S = 1_700_000_000


@dataclass
class BagFixture:
    path: Path
    marker_t_us: int
    marker_uv: tuple[float, float]
    """Pixel of the left camera at ``marker_t_us`` where the marker point lies."""


class _Msgs:
    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # not in rosbags' noetic store
            from rosbags.typesys import get_types_from_msg

            self.store.register(get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            ))  # fmt: skip
        self.t = self.store.types

    def header(self, t_us: int, frame: str) -> Any:
        sec, nsec = t_us // 1_000_000, (t_us % 1_000_000) * 1000
        stamp = self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        if self.ros1:
            return self.t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def tf(self, t_us: int, parent: str, child: str, T_pc: np.ndarray) -> Any:
        q = quat_wxyz(T_pc[:3, :3])
        g = self.t
        return g["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_us, parent),
            child_frame_id=child,
            transform=g["geometry_msgs/msg/Transform"](
                translation=g["geometry_msgs/msg/Vector3"](*T_pc[:3, 3]),
                rotation=g["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
            ),
        )

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return self.store.serialize_ros1(msg, msgtype)
        return self.store.serialize_cdr(msg, msgtype)


MARKER_FIRED_S = -0.04
"""With ``point_times``: the marker is fired 40 ms before its cloud's stamp (24 cm of the
car's motion at its 6 m/s, and 0.3° of its turn), and measured in the LiDAR frame of that
moment."""


def write_bag(
    path: Path, kind: str = "ros2", seed: int = 0, point_times: bool = False
) -> BagFixture:
    """``kind``: ``ros2`` (sqlite3 folder), ``ros2-mcap`` (MCAP storage), ``ros1`` or
    ``ros1-mcap`` (an MCAP file of the ros1 profile, written with the mcap library).
    ``point_times``: the clouds carry Velodyne's ``time`` field (float32 seconds from the
    stamp), as a raw, unskewed sweep does."""
    rng = np.random.default_rng(seed)
    ros1 = kind in ("ros1", "ros1-mcap")
    m = _Msgs(ros1)
    g = m.t
    T_base_front = T(rot([0.4, -0.2, 0.3]) @ R_VEH_CAM, [1.6, 0.0, 1.4])
    T_base_mount = T(rot([0.0, 0.0, 50.0]), [1.4, 0.4, 1.3])
    T_mount_left = T(rot([0.2, 0.3, 5.0]) @ R_VEH_CAM, [0.1, 0.05, 0.1])
    T_base_lidar = T(rot([0.3, -0.4, -90.0]), [0.9, 0.0, 1.9])
    statics = [("base_link", "cam_front_optical", T_base_front),
               ("base_link", "mount", T_base_mount),
               ("mount", "cam_left_optical", T_mount_left),
               ("base_link", "lidar_link", T_base_lidar)]  # fmt: skip
    t0 = T0_S * 1_000_000
    marker_t = t0 + 500_000
    # The left camera's lens is distorted: the marker's pixel is where OpenCV's model puts
    # the normalised ray (x, y), written out here on its own.
    k1, k2, p1, p2, k3 = LEFT_DISTORTION
    x, y = -0.35, 0.2
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    marker_uv = (K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2])
    out: list[tuple[str, str, int, bytes]] = []

    def put(topic: str, msgtype: str, t_us: int, msg: Any) -> None:
        out.append((topic, msgtype, t_us, m.serialize(msg, msgtype)))

    tf_type = "tf2_msgs/msg/TFMessage"
    put("/tf_static", tf_type, t0,
        g[tf_type](transforms=[m.tf(t0, p, c, Tm) for p, c, Tm in statics]))  # fmt: skip
    for k in range(0, 1_200_001, 20_000):  # odometry at 50 Hz over 1.2 s
        T_o_b = vehicle_pose_at(k * 1e-6)
        q = quat_wxyz(T_o_b[:3, :3])
        pose = g["geometry_msgs/msg/Pose"](
            position=g["geometry_msgs/msg/Point"](*T_o_b[:3, 3]),
            orientation=g["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]),
        )
        twist = g["geometry_msgs/msg/Twist"](
            linear=g["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
            angular=g["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0),
        )
        odo = g["nav_msgs/msg/Odometry"](
            header=m.header(t0 + k, "odom"), child_frame_id="base_link",
            pose=g["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                           covariance=np.zeros(36)),
            twist=g["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                             covariance=np.zeros(36)),
        )  # fmt: skip
        put("/odom", "nav_msgs/msg/Odometry", t0 + k, odo)
        put("/tf", tf_type, t0 + k,
            g[tf_type](transforms=[m.tf(t0 + k, "odom", "base_link", T_o_b)]))  # fmt: skip
    for name, frame, compressed in (("cam_front", "cam_front_optical", False),
                                    ("cam_left", "cam_left_optical", True)):  # fmt: skip
        for k in range(0, 1_200_001, 100_000):
            t_us = t0 + k
            img = random_image(rng)
            if compressed:
                buf = io.BytesIO()
                Image.fromarray(img).save(buf, format="PNG")
                msg = g["sensor_msgs/msg/CompressedImage"](
                    header=m.header(t_us, frame), format="png",
                    data=np.frombuffer(buf.getvalue(), np.uint8),
                )  # fmt: skip
                put(f"/{name}/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t_us, msg)
            else:
                bgr = np.ascontiguousarray(img[..., ::-1])
                msg = g["sensor_msgs/msg/Image"](
                    header=m.header(t_us, frame), height=H, width=W, encoding="bgr8",
                    is_bigendian=0, step=W * 3, data=bgr.reshape(-1),
                )  # fmt: skip
                put(f"/{name}/image_raw", "sensor_msgs/msg/Image", t_us, msg)
        roi = g["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                    do_rectify=False)  # fmt: skip
        dist = list(LEFT_DISTORTION) if compressed else []
        fields = dict(height=H, width=W, distortion_model="plumb_bob", binning_x=0,
                      binning_y=0, roi=roi)  # fmt: skip
        mats = {"d": np.array(dist, float), "k": K.reshape(-1), "r": np.eye(3).reshape(-1),
                "p": np.hstack([K, np.zeros((3, 1))]).reshape(-1)}  # fmt: skip
        if ros1:
            mats = {key.upper(): v for key, v in mats.items()}
        info = g["sensor_msgs/msg/CameraInfo"](header=m.header(t0, frame), **fields, **mats)
        put(f"/{name}/camera_info", "sensor_msgs/msg/CameraInfo", t0, info)
    pf = g["sensor_msgs/msg/PointField"]
    # x, y, z float32, a uint16 ring between them and the intensity (offsets matter).
    fields_pc = [pf(name="x", offset=0, datatype=7, count=1),
                 pf(name="y", offset=4, datatype=7, count=1),
                 pf(name="z", offset=8, datatype=7, count=1),
                 pf(name="ring", offset=12, datatype=4, count=1),
                 pf(name="intensity", offset=16, datatype=7, count=1)]  # fmt: skip
    names, formats, offsets, step = ["x", "y", "z", "ring", "intensity"], \
        ["<f4", "<f4", "<f4", "<u2", "<f4"], [0, 4, 8, 12, 16], 20  # fmt: skip
    if point_times:
        fields_pc.append(pf(name="time", offset=20, datatype=7, count=1))
        names, formats, offsets, step = [*names, "time"], [*formats, "<f4"], [*offsets, 20], 24
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    for k in range(0, 1_200_001, 50_000):
        t_us = t0 + k
        pts = random_points(rng)
        fired = rng.uniform(-0.05, 0.05, len(pts)) if point_times else np.zeros(len(pts))
        if t_us == marker_t:
            # Where the marker lies at the camera's frame time, seen from where the LiDAR
            # was when it fired.
            T_o_b = vehicle_pose_at(k * 1e-6)
            p_world = T_o_b @ T_base_mount @ T_mount_left @ np.array([7 * x, 7 * y, 7.0, 1.0])
            dt = MARKER_FIRED_S if point_times else 0.0
            p_l = np.linalg.inv(vehicle_pose_at(k * 1e-6 + dt) @ T_base_lidar) @ p_world
            pts = np.vstack([pts, np.append(p_l[:3], MARKER).astype(np.float32)])
            fired = np.append(fired, dt)
        rec = np.zeros(len(pts), dtype=dtype)
        for i, c in enumerate(("x", "y", "z")):
            rec[c] = pts[:, i]
        rec["intensity"] = pts[:, 3]
        if point_times:
            rec["time"] = fired
        cloud = g["sensor_msgs/msg/PointCloud2"](
            header=m.header(t_us, "lidar_link"), height=1, width=len(pts), fields=fields_pc,
            is_bigendian=False, point_step=step, row_step=step * len(pts),
            data=np.frombuffer(rec.tobytes(), np.uint8), is_dense=True,
        )  # fmt: skip
        put("/lidar/points", "sensor_msgs/msg/PointCloud2", t_us, cloud)

    out.sort(key=lambda r: r[2])
    if kind == "ros1-mcap":
        from mcap.writer import Writer as McapWriter

        with path.open("wb") as fh:
            w = McapWriter(fh)
            w.start(profile="ros1", library="soac-tests")
            channels: dict[str, int] = {}
            for topic, msgtype, t_us, raw in out:
                if topic not in channels:
                    text, _ = m.store.generate_msgdef(msgtype)
                    sid = w.register_schema(msgtype.replace("/msg/", "/"), "ros1msg", text.encode())
                    channels[topic] = w.register_channel(topic, "ros1", sid)
                w.add_message(channels[topic], log_time=t_us * 1000, data=raw,
                              publish_time=t_us * 1000)  # fmt: skip
            w.finish()
    elif ros1:
        from rosbags.rosbag1 import Writer as Writer1

        with Writer1(path) as w:
            conns: dict[str, Any] = {}
            for topic, msgtype, t_us, raw in out:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, msgtype, typestore=m.store)
                w.write(conns[topic], t_us * 1000, raw)
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if kind == "ros2-mcap" else StoragePlugin.SQLITE3
        with Writer2(path, version=9, storage_plugin=plugin) as w:
            conns = {}
            for topic, msgtype, t_us, raw in out:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, msgtype, typestore=m.store)
                w.write(conns[topic], t_us * 1000, raw)
    return BagFixture(path, marker_t, marker_uv)
