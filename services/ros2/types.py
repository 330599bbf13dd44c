"""ROS 2 message types without a ROS install: rosbags' Jazzy typestore plus the rig's own `.msg`
files (services/ros2/interfaces/, the same files a colcon workspace builds), CDR, RIHS01 type hashes
and the message definitions MCAP's `ros2msg` schemas carry."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

INTERFACES = Path(__file__).resolve().parent / "interfaces"

POSE = "geometry_msgs/msg/PoseStamped"
POINT = "geometry_msgs/msg/PointStamped"
TF = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
MARKERS = "visualization_msgs/msg/MarkerArray"
OPERATING_STATE = "crtk_msgs/msg/OperatingState"
CONTROLLER_STATE = "micron_msgs/msg/ControllerState"
LASER_EVENT = "micron_msgs/msg/LaserEvent"
BURN_SCORE = "micron_msgs/msg/BurnScore"
SESSION_STATE = "micron_msgs/msg/SessionState"


def own_msg_files() -> dict[str, Path]:
    """ROS type name -> its shipped .msg file."""
    return {f"{p.parent.parent.name}/msg/{p.stem}": p for p in sorted(INTERFACES.glob("*/msg/*.msg"))}


@lru_cache(maxsize=1)
def store():
    """The Jazzy typestore with the rig's and CRTK's messages registered."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    add = {}
    for name, path in own_msg_files().items():
        add.update(get_types_from_msg(path.read_text(), name))
    ts.register(add)
    return ts


def cls(name: str):
    return store().types[name]


def serialize(msg, name: str) -> bytes:
    return bytes(store().serialize_cdr(msg, name))


def deserialize(data: bytes, name: str):
    return store().deserialize_cdr(data, name)


@lru_cache(maxsize=None)
def msgdef(name: str) -> str:
    """The concatenated definition (`ros2msg` schema text) of `name` and every type it uses."""
    return store().generate_msgdef(name, ros_version=2)[0]


@lru_cache(maxsize=None)
def type_hash(name: str) -> str:
    """RIHS01_<sha256 hex>: what rmw_zenoh puts in keys and liveliness tokens."""
    return store().hash_rihs01(name)


def dds_name(name: str) -> str:
    """`pkg/msg/Type` as the DDS-mangled name rmw_zenoh keys use: `pkg::msg::dds_::Type_`."""
    pkg, kind, typ = name.split("/")
    return f"{pkg}::{kind}::dds_::{typ}_"


# ---------------------------------------------------------------- builders (metres, as ROS expects)

def time(ns: int):
    return cls("builtin_interfaces/msg/Time")(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def header(ns: int, frame_id: str):
    return cls("std_msgs/msg/Header")(stamp=time(ns), frame_id=frame_id)


def point(p_m) -> object:
    p = np.asarray(p_m, float)
    return cls("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def vector3(p_m) -> object:
    p = np.asarray(p_m, float)
    return cls("geometry_msgs/msg/Vector3")(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def quaternion(q_xyzw) -> object:
    q = np.asarray(q_xyzw, float)
    return cls("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def pose(p_m, q_xyzw):
    return cls("geometry_msgs/msg/Pose")(position=point(p_m), orientation=quaternion(q_xyzw))


def pose_stamped(ns: int, frame_id: str, p_m, q_xyzw):
    return cls(POSE)(header=header(ns, frame_id), pose=pose(p_m, q_xyzw))


def point_stamped(ns: int, frame_id: str, p_m):
    return cls(POINT)(header=header(ns, frame_id), point=point(p_m))


def transform_stamped(ns: int, parent: str, child: str, p_m, q_xyzw):
    T = cls("geometry_msgs/msg/Transform")(translation=vector3(p_m), rotation=quaternion(q_xyzw))
    return cls("geometry_msgs/msg/TransformStamped")(header=header(ns, parent), child_frame_id=child, transform=T)


def tf_message(transforms: list):
    return cls(TF)(transforms=transforms)


def color(r: float, g: float, b: float, a: float = 1.0):
    return cls("std_msgs/msg/ColorRGBA")(r=float(r), g=float(g), b=float(b), a=float(a))


def duration(ns: int = 0):
    return cls("builtin_interfaces/msg/Duration")(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def marker(ns_stamp: int, frame_id: str, ns: str, mid: int, mtype: int, *, p_m=(0, 0, 0), q_xyzw=(0, 0, 0, 1),
           scale_m=(1, 1, 1), rgba=(1, 1, 1, 1), points_m=(), colors=(), action: int = 0, text: str = ""):
    M = cls("visualization_msgs/msg/Marker")
    return M(header=header(ns_stamp, frame_id), ns=ns, id=int(mid), type=int(mtype), action=int(action),
             pose=pose(p_m, q_xyzw), scale=vector3(scale_m), color=color(*rgba), lifetime=duration(0),
             frame_locked=False, points=[point(p) for p in points_m], colors=list(colors),
             texture_resource="", texture=cls(IMAGE)(header=header(0, ""), format="", data=np.zeros(0, np.uint8)),
             uv_coordinates=[], text=text, mesh_resource="",
             mesh_file=cls("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
             mesh_use_embedded_materials=False)
