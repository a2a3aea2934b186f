"""Our own .proto files against the golden vectors encoded with the official league schemas.

Each vector decodes with our schema to exactly the fields of its .json (set fields equal at every
level, float32 values exact, enums by number, nothing unknown), and what we build from the .json
serialises to bytes that decode back to the same values. The generated modules are what
grpcio-tools makes of the .proto files today.
"""

from __future__ import annotations

import json
import struct

import pytest
from google.protobuf import json_format, unknown_fields
from google.protobuf.descriptor import FieldDescriptor
from support import REFERENCE

from core.proto import (
    PROTO_DIR,
    compile_protos,
    ssl_gc_referee_pb2,
    ssl_sim_control_pb2,
    ssl_sim_robot_control_pb2,
    ssl_vision_wrapper_pb2,
)

VECTORS = REFERENCE / "vectors"
TYPES = {
    "vision_detection": ssl_vision_wrapper_pb2.SSL_WrapperPacket,
    "vision_geometry": ssl_vision_wrapper_pb2.SSL_WrapperPacket,
    "referee_stop": ssl_gc_referee_pb2.Referee,
    "referee_halt": ssl_gc_referee_pb2.Referee,
    "sim_robot_control": ssl_sim_robot_control_pb2.RobotControl,
    "sim_control_teleport": ssl_sim_control_pb2.SimulatorCommand,
}


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def compare(msg, fields: dict, spec: dict, path: str = "", any_path: str = "") -> None:
    """Assert ``msg`` holds exactly ``fields`` (see the module docstring)."""
    assert len(unknown_fields.UnknownFieldSet(msg)) == 0, f"unknown fields at {path or '$'}"
    present = {fd.name: value for fd, value in msg.ListFields()}
    assert set(present) == set(fields), f"{path or '$'}: set fields {sorted(present)} != " \
                                        f"{sorted(fields)}"
    for name, value in present.items():
        fd = msg.DESCRIPTOR.fields_by_name[name]
        expect = fields[name]
        p, ap = f"{path}.{name}".lstrip("."), f"{any_path}.{name}".lstrip(".")
        if fd.is_repeated:
            assert len(value) == len(expect), p
            for i, (v, e) in enumerate(zip(value, expect, strict=True)):
                check_value(fd, v, e, spec, f"{p}[{i}]", f"{ap}[]")
        else:
            check_value(fd, value, expect, spec, p, ap)


def check_value(fd, value, expect, spec: dict, path: str, any_path: str) -> None:
    if fd.type == FieldDescriptor.TYPE_MESSAGE:
        compare(value, expect, spec, path, any_path)
    elif fd.type == FieldDescriptor.TYPE_ENUM:
        assert value == spec["enums"][path]["number"], path
    elif fd.type == FieldDescriptor.TYPE_FLOAT:
        assert any_path in spec["float32_fields"], f"{path} is float here, not in the vector"
        assert value == f32(expect), f"{path}: {value} != float32({expect})"
    elif fd.type == FieldDescriptor.TYPE_DOUBLE:
        assert any_path not in spec["float32_fields"], path
        assert value == expect, path
    else:
        assert value == expect, f"{path}: {value!r} != {expect!r}"


@pytest.mark.parametrize("name", sorted(TYPES))
def test_vector_decodes_to_its_json(name):
    spec = json.loads((VECTORS / f"{name}.json").read_text())
    data = (VECTORS / f"{name}.bin").read_bytes()
    assert len(data) == spec["encoded"]["size_bytes"]
    msg = TYPES[name]()
    msg.ParseFromString(data)
    assert msg.IsInitialized()
    compare(msg, spec["fields"], spec)


@pytest.mark.parametrize("name", sorted(TYPES))
def test_what_we_encode_from_the_json_decodes_to_it(name):
    spec = json.loads((VECTORS / f"{name}.json").read_text())
    data = json_format.ParseDict(spec["fields"], TYPES[name]()).SerializeToString()
    back = TYPES[name]()
    back.ParseFromString(data)
    compare(back, spec["fields"], spec)
    # protobuf does not promise equal bytes; with the pinned runtime they are, which proves the
    # field numbers, wire types, packing and presence of every field at once
    assert data == (VECTORS / f"{name}.bin").read_bytes()


def test_presence_survives_for_fields_set_to_their_default():
    """proto2 presence: fields set to 0 / false are on the wire and decode as set."""
    msg = ssl_sim_control_pb2.SimulatorCommand()
    msg.ParseFromString((VECTORS / "sim_control_teleport.bin").read_bytes())
    ball = msg.control.teleport_ball
    assert all(ball.HasField(f) for f in ("z", "vx", "vy", "vz"))
    assert not ball.HasField("teleport_safely")
    geometry = ssl_vision_wrapper_pb2.SSL_WrapperPacket()
    geometry.ParseFromString((VECTORS / "vision_geometry.bin").read_bytes())
    assert not geometry.HasField("source") and not geometry.HasField("detection")


def test_packages_keep_same_named_types_apart():
    """The simulation protocol's Team lives in its own package, as the GC's would."""
    from core.proto import ssl_sim_common_pb2

    assert ssl_sim_common_pb2.Team.DESCRIPTOR.full_name == "ssl_sim.Team"
    assert ssl_gc_referee_pb2.Referee.DESCRIPTOR.full_name == "ssl_gc.Referee"
    assert ssl_vision_wrapper_pb2.SSL_WrapperPacket.DESCRIPTOR.full_name == \
        "ssl_vision.SSL_WrapperPacket"


def test_regenerating_gives_the_checked_in_modules(tmp_path):
    compile_protos(tmp_path)
    generated = sorted((tmp_path / "core" / "proto").glob("*_pb2.py*"))
    checked_in = sorted(PROTO_DIR.glob("*_pb2.py*"))
    assert [p.name for p in generated] == [p.name for p in checked_in]
    assert len(checked_in) == 2 * len(list(PROTO_DIR.glob("*.proto")))
    for new, old in zip(generated, checked_in, strict=True):
        assert new.read_bytes() == old.read_bytes(), f"{old.name} is stale: run make proto"


def test_the_comparison_sees_a_difference():
    """The checker itself must fail on a wrong vector, or the tests above could never fail."""
    halt = json.loads((VECTORS / "referee_halt.json").read_text())
    msg = ssl_gc_referee_pb2.Referee()
    msg.ParseFromString((VECTORS / "referee_stop.bin").read_bytes())
    with pytest.raises(AssertionError):
        compare(msg, halt["fields"], halt)
    geometry = json.loads((VECTORS / "vision_geometry.json").read_text())
    geometry["fields"]["geometry"]["calib"][0]["focal_length"] = 773.7094   # off by one float32
    wrapper = ssl_vision_wrapper_pb2.SSL_WrapperPacket()
    wrapper.ParseFromString((VECTORS / "vision_geometry.bin").read_bytes())
    with pytest.raises(AssertionError):
        compare(wrapper, geometry["fields"], geometry)
