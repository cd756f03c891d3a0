"""Read the Foxglove view of a recording and check its messages against the schemas' required
fields.

Protobuf messages are decoded with the FileDescriptorSet stored in the MCAP schema record (as
Foxglove does), so a message that does not parse with its own schema fails here. ``check_message``
then checks what Foxglove needs of each schema to draw it (frames, unit quaternions, sizes that
match the data).
"""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

ROBOT_FRAME = re.compile(r"robot_[0-9]+")


def protobuf_class(schema_name: str, schema_data: bytes):
    files = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def read_view(path) -> tuple[dict, dict]:
    """({topic: schema name}, {topic: [(log_time_ns, decoded message)]}) of every non-swarm
    channel."""
    schema_of: dict[str, str] = {}
    messages: dict[str, list] = defaultdict(list)
    classes: dict[int, object] = {}
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            if schema.name.startswith("swarm."):
                if schema.name == "swarm.PositionErrors":
                    schema_of[channel.topic] = schema.name
                    messages[channel.topic].append((message.log_time, json.loads(message.data)))
                continue
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf", (
                channel.topic
            )
            if schema.id not in classes:
                classes[schema.id] = protobuf_class(schema.name, schema.data)
            schema_of[channel.topic] = schema.name
            messages[channel.topic].append(
                (message.log_time, classes[schema.id].FromString(message.data))
            )
    return schema_of, dict(messages)


def _unit_quaternion(q) -> bool:
    return math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-9)


def _colour_ok(c) -> bool:
    return all(0.0 <= v <= 1.0 for v in (c.r, c.g, c.b, c.a)) and c.a > 0.0


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def check_scene_update(msg) -> None:
    for entity in msg.entities:
        assert entity.id and (entity.frame_id == "map" or ROBOT_FRAME.fullmatch(entity.frame_id)), (
            entity.id
        )
        primitives = (
            len(entity.lines)
            + len(entity.triangles)
            + len(entity.texts)
            + len(entity.arrows)
            + len(entity.cubes)
        )
        assert primitives > 0, f"entity {entity.id} draws nothing"
        for line in entity.lines:
            assert len(line.points) >= 2 and line.thickness > 0 and _colour_ok(line.color), (
                entity.id
            )
            if line.type == 2:  # LINE_LIST: pairs of points
                assert len(line.points) % 2 == 0, entity.id
            assert all(_finite(p.x, p.y, p.z) for p in line.points), entity.id
        for triangles in entity.triangles:
            assert len(triangles.points) >= 3 and len(triangles.points) % 3 == 0, entity.id
            assert _colour_ok(triangles.color) and all(
                _finite(p.x, p.y, p.z) for p in triangles.points
            )
        for text in entity.texts:
            assert text.text and text.font_size > 0 and _colour_ok(text.color), entity.id
        for arrow in entity.arrows:
            assert (
                arrow.shaft_length > 0
                and arrow.head_length > 0
                and _unit_quaternion(arrow.pose.orientation)
            )
        for cube in entity.cubes:
            assert min(cube.size.x, cube.size.y, cube.size.z) > 0 and _colour_ok(cube.color)


def check_message(schema_name: str, msg) -> None:
    """Assert what Foxglove needs of one message of ``schema_name`` to show it."""
    if schema_name == "foxglove.SceneUpdate":
        check_scene_update(msg)
    elif schema_name == "foxglove.FrameTransforms":
        assert msg.transforms
        for tf in msg.transforms:
            assert tf.parent_frame_id == "map" and ROBOT_FRAME.fullmatch(tf.child_frame_id), tf
            assert _unit_quaternion(tf.rotation) and _finite(
                tf.translation.x, tf.translation.y, tf.translation.z
            )
    elif schema_name == "foxglove.PoseInFrame":
        assert msg.frame_id == "map" and _unit_quaternion(msg.pose.orientation)
        assert _finite(msg.pose.position.x, msg.pose.position.y, msg.pose.position.z)
    elif schema_name == "foxglove.PointCloud":
        assert (
            msg.frame_id == "map" and msg.point_stride > 0 and len(msg.data) % msg.point_stride == 0
        )
        names = {f.name: f for f in msg.fields}
        assert {"x", "y", "z"} <= set(names)
        for field in msg.fields:
            assert field.type == 7 and field.offset + 4 <= msg.point_stride  # FLOAT32
        assert len(msg.data) > 0
    elif schema_name == "foxglove.RawImage":
        assert ROBOT_FRAME.fullmatch(msg.frame_id) and msg.encoding == "rgb8"
        assert msg.width > 0 and msg.height > 0 and msg.step == 3 * msg.width
        assert len(msg.data) == msg.step * msg.height
    elif schema_name == "foxglove.Log":
        assert 1 <= msg.level <= 5 and msg.message and msg.name
    elif schema_name == "swarm.PositionErrors":
        assert set(msg) == {"step", "time_s", "errors_m"}
        assert all(e is None or e >= 0 for e in msg["errors_m"])
    else:
        raise AssertionError(f"unexpected schema {schema_name}")
    if hasattr(msg, "timestamp") and schema_name not in ("foxglove.SceneUpdate",):
        assert msg.HasField("timestamp"), schema_name


def quaternion_yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def cloud_points(msg) -> np.ndarray:
    """(N, len(fields)) float32 values of a PointCloud whose fields are all FLOAT32."""
    return np.frombuffer(msg.data, dtype="<f4").reshape(-1, msg.point_stride // 4)
