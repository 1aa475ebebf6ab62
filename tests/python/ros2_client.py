"""Subscribes to Ocellus's ROS 2 output with rclpy (PyPI standalone ROS 2 wheels) and
prints what it got as JSON lines (tests/outputs_ros2.rs compares them with the tracks
topic).

  ros2_client.py SECONDS BODY [BODY...]

Topics: /<body>/pose (geometry_msgs/PoseStamped), /markers (sensor_msgs/PointCloud2) and
/poses (motion_capture_tracking_interfaces/NamedPoseArray, crazyswarm2's). That last type
has no Python package: the subscription is raw, under a type-support record cloned from an
installed message and renamed (so Fast DDS matches the topic's type name), and the CDR
bytes are decoded by rosbags from the .msg definitions. QoS as crazyswarm2 subscribes:
best effort, keep-last 1, a 10 ms deadline (a publisher offering none would not match).
"""
import ctypes
import json
import struct
import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from sensor_msgs.msg import PointCloud2

NAMED_POSE_DEFS = {
    "motion_capture_tracking_interfaces/msg/NamedPose": "string name\ngeometry_msgs/Pose pose\n",
    "motion_capture_tracking_interfaces/msg/NamedPoseArray":
        "std_msgs/Header header\nNamedPose[] poses\n",
}

_api = ctypes.pythonapi
_api.PyCapsule_GetPointer.restype = ctypes.c_void_p
_api.PyCapsule_GetPointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
_api.PyCapsule_New.restype = ctypes.py_object
_api.PyCapsule_New.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_void_p]


class _TS(ctypes.Structure):  # rosidl_message_type_support_t
    _fields_ = [("typesupport_identifier", ctypes.c_char_p), ("data", ctypes.c_void_p),
                ("func", ctypes.c_void_p), ("get_type_hash_func", ctypes.c_void_p),
                ("get_type_description_func", ctypes.c_void_p),
                ("get_type_description_sources_func", ctypes.c_void_p)]


class _CB(ctypes.Structure):  # rosidl_typesupport_fastrtps message_type_support_callbacks_t
    _fields_ = [("message_namespace_", ctypes.c_char_p), ("message_name_", ctypes.c_char_p),
                ("cdr_serialize", ctypes.c_void_p), ("cdr_deserialize", ctypes.c_void_p),
                ("get_serialized_size", ctypes.c_void_p), ("max_serialized_size", ctypes.c_void_p),
                ("key_callbacks", ctypes.c_void_p)]


_HANDLE_FN = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_void_p, ctypes.c_char_p)
_keep = []


def alias_msg_type(ros_type, base=PointCloud2):
    """A class rclpy takes as the message type of `ros_type` ('pkg/msg/Name'), for raw
    subscriptions only: the Fast DDS type support of `base` under the other name."""
    pkg, _, name = ros_type.split("/")
    meta = type(base)
    if meta._TYPE_SUPPORT is None:
        meta.__import_type_support__()
    top = _TS.from_address(_api.PyCapsule_GetPointer(meta._TYPE_SUPPORT, None))
    h = _HANDLE_FN(top.func)(ctypes.addressof(top), b"rosidl_typesupport_fastrtps_c")
    if not h:
        raise RuntimeError("no rosidl_typesupport_fastrtps_c handle for the base type")
    src = _TS.from_address(h)
    cb = _CB.from_buffer_copy(_CB.from_address(src.data))
    sep = "__" if "__" in cb.message_namespace_.decode() else "::"
    ns_b, name_b = f"{pkg}{sep}msg".encode(), name.encode()
    cb.message_namespace_, cb.message_name_ = ns_b, name_b
    ts = _TS.from_buffer_copy(src)
    ts.data = ctypes.addressof(cb)
    cap = _api.PyCapsule_New(ctypes.addressof(ts), None, None)
    _keep.extend([cb, ts, ns_b, name_b, cap])
    dummy = object()
    m = type("Metaclass_" + name, (type,), {
        "_TYPE_SUPPORT": cap, "_CREATE_ROS_MESSAGE": dummy, "_CONVERT_FROM_PY": dummy,
        "_CONVERT_TO_PY": dummy, "_DESTROY_ROS_MESSAGE": dummy,
        "__import_type_support__": classmethod(lambda c: None)})
    return m(name, (), {"__module__": pkg + ".msg"})


def emit(obj):
    sys.stdout.write(json.dumps(obj) + "\n")


def main():
    seconds = float(sys.argv[1])
    bodies = sys.argv[2:]
    store = get_typestore(Stores.ROS2_KILTED)
    types = {}
    for name, text in NAMED_POSE_DEFS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    rclpy.init()
    node = rclpy.create_node("ocellus_check")
    qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST,
                     depth=1)
    qos.deadline = Duration(nanoseconds=10_000_000)

    def stamp(h):
        return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec

    def on_pose(body):
        def cb(m):
            p, q = m.pose.position, m.pose.orientation
            emit({"topic": "pose", "name": body, "stamp": stamp(m.header),
                  "frame_id": m.header.frame_id, "position": [p.x, p.y, p.z],
                  "orientation_wxyz": [q.w, q.x, q.y, q.z]})
        return cb

    def on_cloud(m):
        data = bytes(m.data)
        pts = [list(struct.unpack_from("<3f", data, i * m.point_step)) for i in range(m.width)]
        emit({"topic": "markers", "stamp": stamp(m.header), "frame_id": m.header.frame_id,
              "fields": [[f.name, f.offset, f.datatype, f.count] for f in m.fields],
              "points": pts})

    def on_poses(raw):
        msg = store.deserialize_cdr(raw, "motion_capture_tracking_interfaces/msg/NamedPoseArray")
        emit({"topic": "poses", "stamp": msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
              "poses": [[p.name, [p.pose.position.x, p.pose.position.y, p.pose.position.z],
                         [p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y,
                          p.pose.orientation.z]] for p in msg.poses]})

    for b in bodies:
        node.create_subscription(PoseStamped, f"/{b}/pose", on_pose(b), qos)
    node.create_subscription(PointCloud2, "/markers", on_cloud, qos)
    npa = alias_msg_type("motion_capture_tracking_interfaces/msg/NamedPoseArray")
    node.create_subscription(npa, "/poses", on_poses, qos, raw=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
