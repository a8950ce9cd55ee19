"""ROS 1 bags, ROS 2 bags (sqlite3 or MCAP storage) and MCAP files → drive log.

Reads with ``rosbags`` (``AnyReader``: ROS 1 ``.bag``, ROS 2 folders, bare ROS 2 ``.mcap``);
an MCAP file of another profile (``ros1msg`` schemas, or JSON messages) is read with the
``mcap`` library. Uses ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) and
``CompressedImage`` (JPEG, PNG), the first ``CameraInfo`` of each camera (K, size and the
first five ``plumb_bob`` / ``rational_polynomial`` coefficients as the spec's ``opencv``
distortion), ``PointCloud2`` (fields by name, offset and datatype, either endianness,
``x, y, z`` and ``intensity`` when present, and a per-point time field when there is one:
see :func:`point_times`), ``/tf_static`` for the extrinsics and
``nav_msgs/Odometry`` or ``/tf`` for the trajectory. Times are ``header.stamp``.

Conventions resolved: camera frames are the images' ``header.frame_id`` (ROS optical frames
are OpenCV's x right, y down, z forward); ``T_ref_s`` chains ``/tf_static`` through the
frames' common ancestor; the trajectory is ``T_world_base(t) · T_base_ref`` where ``base``
is the odometry's ``child_frame_id`` (or ``--base-frame`` with ``/tf``). Messages of other
topics are skipped. A cloud with per-point times is deskewed to its stamp along the
trajectory (``soac.convert.deskew``); ``deskew=False`` keeps every cloud as recorded, as does
a cloud without such a field (drivers that compensate motion themselves write none).
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from PIL import Image

from soac.convert.common import (
    CameraSpec,
    ConvertError,
    Dropped,
    LidarSpec,
    ensure_empty,
    make_manifest,
    quat_wxyz_to_R,
    sensor_id,
    trajectory,
    transform,
)
from soac.convert.deskew import deskew_sweep
from soac.geometry.trajectory import Trajectory
from soac.log.writer import LogWriter

_PC2_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@dataclass
class Message:
    topic: str
    msgtype: str
    msg: Any


def _stamp_us(msg: Any) -> int:
    st = msg.header.stamp
    sec = getattr(st, "sec", getattr(st, "secs", 0))
    nsec = getattr(st, "nanosec", getattr(st, "nsecs", 0))
    return int(sec) * 1_000_000 + int(nsec) // 1000


def _ns(obj: Any) -> Any:
    if isinstance(obj, dict):
        return SimpleNamespace(**{k: _ns(v) for k, v in obj.items()})
    if isinstance(obj, list):
        return [_ns(v) for v in obj]
    return obj


def _read_rosbags(path: Path) -> Iterator[Message]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if path.suffix == ".bag" else Stores.ROS2_HUMBLE)
    with AnyReader([path], default_typestore=store) as reader:
        for conn, _, raw in reader.messages():
            yield Message(conn.topic, conn.msgtype, reader.deserialize(raw, conn.msgtype))


def _read_mcap_other(path: Path) -> Iterator[Message]:
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    registered: set[str] = set()
    with path.open("rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if channel.message_encoding == "json":
                yield Message(channel.topic, schema.name if schema else "",
                              _ns(json.loads(message.data)))  # fmt: skip
            elif schema is not None and schema.encoding == "ros1msg":
                name = schema.name if "/msg/" in schema.name else schema.name.replace("/", "/msg/")
                if name not in registered:
                    store.register(get_types_from_msg(schema.data.decode(), name))
                    registered.add(name)
                yield Message(channel.topic, name, store.deserialize_ros1(message.data, name))
            else:
                raise ConvertError(
                    f"{path}: channel {channel.topic} uses {channel.message_encoding} "
                    "messages, which this converter cannot decode"
                )


def read_messages(path: Path) -> Iterator[Message]:
    """Every message of the recording, in time order, deserialised."""
    try:
        import rosbags  # noqa: F401
    except ImportError as exc:
        raise ConvertError("bag files need rosbags: pip install 'soac-service[bags]'") from exc
    if path.suffix == ".mcap" and path.is_file():
        from mcap.reader import make_reader

        with path.open("rb") as fh:
            profile = make_reader(fh).get_header().profile
        if profile != "ros2":
            yield from _read_mcap_other(path)
            return
    try:
        yield from _read_rosbags(path)
    except ConvertError:
        raise
    except Exception as exc:  # rosbags raises its own error types per format
        raise ConvertError(f"{path}: cannot read as a ROS 1 / ROS 2 bag ({exc})") from exc


def decode_image(msgtype: str, msg: Any, where: str) -> np.ndarray:
    if msgtype.endswith("CompressedImage"):
        with Image.open(io.BytesIO(bytes(msg.data))) as im:
            return np.asarray(im.convert("RGB"))
    enc = msg.encoding.lower()
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}.get(enc)
    if channels is None:
        raise ConvertError(f"{where}: image encoding {msg.encoding!r} is not supported")
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    rows = data.reshape(msg.height, msg.step)[:, : msg.width * channels]
    img = rows.reshape(msg.height, msg.width, channels)
    if enc.startswith("bgr"):
        img = img[..., [2, 1, 0]]
    elif enc.startswith("rgba"):
        img = img[..., :3]
    elif enc == "mono8":
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img)


def decode_points(msg: Any, where: str) -> np.ndarray:
    """``(N, 4)`` x, y, z, intensity (0 where the cloud has none) of a PointCloud2."""
    order = ">" if msg.is_bigendian else "<"
    fields = {f.name: f for f in msg.fields}
    missing = [c for c in ("x", "y", "z") if c not in fields]
    if missing:
        raise ConvertError(f"{where}: PointCloud2 has no field(s) {', '.join(missing)}")
    names, formats, offsets = [], [], []
    for name in ("x", "y", "z", "intensity"):
        f = fields.get(name)
        if f is None:
            continue
        if f.datatype not in _PC2_TYPES:
            raise ConvertError(f"{where}: field {name} has unknown datatype {f.datatype}")
        names.append(name)
        formats.append(order + _PC2_TYPES[f.datatype])
        offsets.append(f.offset)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                      "itemsize": msg.point_step})  # fmt: skip
    n = msg.width * msg.height
    arr = np.frombuffer(_rows(msg), dtype=dtype, count=n)
    out = np.zeros((n, 4), dtype=np.float32)
    for i, name in enumerate(("x", "y", "z", "intensity")):
        if name in names:
            out[:, i] = arr[name].astype(np.float32)
    return out[np.isfinite(out[:, :3]).all(axis=1)]


TIME_FIELDS = ("time", "t", "timestamp", "time_stamp", "offset_time")
"""Per-point time fields of common drivers, tried in this order: Velodyne (``time``, float
seconds from the stamp), Ouster (``t``, uint32 ns from the scan's start, which the driver
stamps), Hesai (``timestamp``, float64 Unix seconds), Livox (``offset_time``, uint32 ns)."""
ABSOLUTE_AFTER_S = 1e8
"""Times above this many seconds are absolute (Unix) stamps, not offsets from the stamp."""


def point_times(msg: Any, stamp_us: int, where: str) -> np.ndarray | None:
    """Each kept point's firing time relative to the cloud's stamp, seconds; ``None`` when
    the cloud has no per-point time field. Floating-point fields are seconds, integer ones
    nanoseconds; values past ``ABSOLUTE_AFTER_S`` are absolute and have the stamp taken off.
    The points are those :func:`decode_points` keeps (finite x, y, z), in its order."""
    fields = {f.name: f for f in msg.fields}
    name = next((n for n in TIME_FIELDS if n in fields), None)
    if name is None:
        return None
    f = fields[name]
    if f.datatype not in _PC2_TYPES:
        raise ConvertError(f"{where}: field {name} has unknown datatype {f.datatype}")
    order = ">" if msg.is_bigendian else "<"
    xyz = [fields[c] for c in ("x", "y", "z")]
    dtype = np.dtype({
        "names": ["x", "y", "z", "time"],
        "formats": [order + _PC2_TYPES[g.datatype] for g in xyz] + [order + _PC2_TYPES[f.datatype]],
        "offsets": [g.offset for g in xyz] + [f.offset],
        "itemsize": msg.point_step,
    })  # fmt: skip
    arr = np.frombuffer(_rows(msg), dtype=dtype, count=msg.width * msg.height)
    finite = np.isfinite(np.stack([arr[c].astype(np.float64) for c in "xyz"], axis=1)).all(axis=1)
    raw = arr["time"][finite].astype(np.float64)
    seconds = raw if _PC2_TYPES[f.datatype].startswith("f") else raw * 1e-9
    if seconds.size and float(np.median(seconds)) > ABSOLUTE_AFTER_S:
        seconds = seconds - stamp_us * 1e-6
    if seconds.size and float(np.max(np.abs(seconds))) > 1.0:
        raise ConvertError(
            f"{where}: per-point field {name!r} spans {float(np.ptp(seconds)):.3g} s around the "
            "stamp, not one sweep; convert with deskew off (--no-deskew)"
        )
    return seconds


def _rows(msg: Any) -> bytes:
    buf = bytes(msg.data)
    if msg.height > 1 and msg.row_step != msg.width * msg.point_step:
        buf = b"".join(buf[r * msg.row_step : r * msg.row_step + msg.width * msg.point_step]
                       for r in range(msg.height))  # fmt: skip
    return buf


def _tf_matrix(tr: Any) -> np.ndarray:
    t, q = tr.translation, tr.rotation
    return transform(quat_wxyz_to_R([q.w, q.x, q.y, q.z]), [t.x, t.y, t.z])


class FrameTree:
    """Static transforms (parent → child) and the chain between any two frames."""

    def __init__(self) -> None:
        self.parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        self.parent[child.lstrip("/")] = (parent.lstrip("/"), T_parent_child)

    def to_root(self, frame: str) -> tuple[str, np.ndarray]:
        T = np.eye(4)
        frame = frame.lstrip("/")
        seen = set()
        while frame in self.parent:
            if frame in seen:
                raise ConvertError(f"/tf_static has a cycle through {frame}")
            seen.add(frame)
            p, T_pc = self.parent[frame]
            T = T_pc @ T
            frame = p
        return frame, T

    def between(self, a: str, b: str) -> np.ndarray:
        """``T_a_b``."""
        ra, T_ra = self.to_root(a)
        rb, T_rb = self.to_root(b)
        if ra != rb:
            raise ConvertError(f"/tf_static does not connect frames {a!r} and {b!r}")
        return np.linalg.inv(T_ra) @ T_rb


def _camera_info_topic(image_topic: str) -> str:
    base = image_topic.rsplit("/", 1)[0]
    if image_topic.endswith("/compressed"):
        base = base.rsplit("/", 1)[0]
    return f"{base}/camera_info"


def convert_bag(
    path: Path,
    out: Path,
    reference_camera: str,
    cameras: tuple[str, ...] = (),
    lidars: tuple[str, ...] = (),
    odometry: str | None = None,
    base_frame: str | None = None,
    world_frame: str | None = None,
    name: str | None = None,
    deskew: bool = True,
) -> tuple[Path, Dropped]:
    """``reference_camera`` and ``cameras`` are image topics; ``lidars`` PointCloud2 topics;
    the trajectory comes from ``odometry`` (a nav_msgs/Odometry topic) or, without it, from
    ``/tf`` transforms ``world_frame`` → ``base_frame``."""
    path, out = Path(path), Path(out)
    ensure_empty(out)
    cams = (reference_camera, *[c for c in cameras if c != reference_camera])
    info_topics = {_camera_info_topic(c): c for c in cams}
    tree = FrameTree()
    infos: dict[str, Any] = {}
    cam_frame: dict[str, str] = {}
    lidar_frame: dict[str, str] = {}
    images: dict[str, list[tuple[int, str, Any]]] = {c: [] for c in cams}
    clouds: dict[str, list[tuple[int, Any]]] = {t: [] for t in lidars}
    odo: list[tuple[int, np.ndarray]] = []
    odo_child = base_frame
    dynamic: list[tuple[int, str, str, np.ndarray]] = []
    for m in read_messages(path):
        if m.topic in ("/tf_static", "tf_static"):
            for tr in m.msg.transforms:
                tree.add(tr.header.frame_id, tr.child_frame_id, _tf_matrix(tr.transform))
        elif m.topic in images:
            images[m.topic].append((_stamp_us(m.msg), m.msgtype, m.msg))
            cam_frame.setdefault(m.topic, m.msg.header.frame_id)
        elif m.topic in info_topics:
            infos.setdefault(info_topics[m.topic], m.msg)
        elif m.topic in clouds:
            clouds[m.topic].append((_stamp_us(m.msg), m.msg))
            lidar_frame.setdefault(m.topic, m.msg.header.frame_id)
        elif odometry is not None and m.topic == odometry:
            p = m.msg.pose.pose
            T = transform(quat_wxyz_to_R([p.orientation.w, p.orientation.x, p.orientation.y,
                                          p.orientation.z]),
                          [p.position.x, p.position.y, p.position.z])  # fmt: skip
            odo.append((_stamp_us(m.msg), T))
            odo_child = odo_child or m.msg.child_frame_id
        elif odometry is None and m.topic in ("/tf", "tf"):
            for tr in m.msg.transforms:
                parent, child = tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")
                dynamic.append((_stamp_us(tr), parent, child, _tf_matrix(tr.transform)))
    for topic in cams:
        if not images[topic]:
            raise ConvertError(f"{path}: no images on {topic}")
        if topic not in infos:
            raise ConvertError(f"{path}: no CameraInfo on {_camera_info_topic(topic)}")
    for topic in lidars:
        if not clouds[topic]:
            raise ConvertError(f"{path}: no PointCloud2 on {topic}")

    ref_frame = cam_frame[reference_camera]
    specs = []
    for topic in cams:
        info = infos[topic]
        K = np.asarray(getattr(info, "k", getattr(info, "K", None)), dtype=np.float64)
        D = [float(v) for v in np.asarray(getattr(info, "d", getattr(info, "D", []))).ravel()]
        model = getattr(info, "distortion_model", "")
        if D and model not in ("plumb_bob", "rational_polynomial", ""):
            raise ConvertError(f"{topic}: distortion model {model!r} is not the OpenCV model")
        dist = [float(v) for v in (D + [0.0] * 5)[:5]] if D else None
        specs.append(CameraSpec(
            sensor_id(topic.strip("/").split("/")[0] if "/" in topic.strip("/") else topic),
            int(info.width), int(info.height), K.reshape(3, 3),
            tree.between(ref_frame, cam_frame[topic]), dist,
        ))  # fmt: skip
    lspecs = [
        LidarSpec(sensor_id(t.strip("/").split("/")[0]), tree.between(ref_frame, lidar_frame[t]))
        for t in lidars
    ]
    ids = [s.id for s in specs] + [s.id for s in lspecs]
    if len(set(ids)) != len(ids):
        raise ConvertError(f"topics give clashing sensor ids {ids}: rename the namespaces")

    if odometry is not None:
        if not odo:
            raise ConvertError(f"{path}: no Odometry on {odometry}")
        T_base_ref = tree.between(odo_child or "", ref_frame)
        traj_t = [t for t, _ in odo]
        traj_T = [T @ T_base_ref for _, T in odo]
    else:
        if not (world_frame and base_frame):
            raise ConvertError("without --odometry, give --world-frame and --base-frame for /tf")
        hits = [(t, T) for t, p, c, T in dynamic if p == world_frame and c == base_frame]
        if not hits:
            raise ConvertError(f"{path}: no /tf from {world_frame} to {base_frame}")
        T_base_ref = tree.between(base_frame, ref_frame)
        traj_t = [t for t, _ in hits]
        traj_T = [T @ T_base_ref for _, T in hits]

    manifest = make_manifest(name or path.stem, None, specs[0].id, specs, lspecs)
    writer = LogWriter(out, manifest)
    samples = trajectory(traj_t, traj_T)
    writer.set_trajectory(samples)
    dropped = Dropped()
    for topic, spec in zip(cams, specs, strict=True):
        last = None
        for t_us, msgtype, msg in sorted(images[topic], key=lambda r: r[0]):
            if t_us == last:
                dropped.add(spec.id, "same stamp twice")
                continue
            img = decode_image(msgtype, msg, topic)
            if img.shape[:2] != (spec.height, spec.width):
                dropped.add(spec.id, "size differs from CameraInfo")
                continue
            writer.add_camera_frame(spec.id, t_us, img)
            last = t_us
    traj = Trajectory(samples.t_us, samples.translations, samples.quats_wxyz)
    for topic, spec in zip(lidars, lspecs, strict=True):
        last = None
        timed = 0
        for t_us, msg in sorted(clouds[topic], key=lambda r: r[0]):
            if t_us == last:
                dropped.add(spec.id, "same stamp twice")
                continue
            points = decode_points(msg, topic)
            dt = point_times(msg, t_us, topic) if deskew else None
            if dt is not None:
                points = deskew_sweep(points, dt, traj, float(traj.time_s(t_us)), spec.T_ref_s)
                timed += 1
            writer.add_lidar_frame(spec.id, t_us, points)
            last = t_us
        if not deskew:
            dropped.note(f"{spec.id}: clouds kept as recorded (--no-deskew)")
        elif timed:
            dropped.note(f"{spec.id}: {timed} clouds deskewed to their stamps by per-point time")
        else:
            dropped.note(f"{spec.id}: no per-point time field; clouds kept as recorded")
    return writer.close(), dropped
