"""Schemas the MCAP sink registers, read from the ``agisim_replay.schemas`` package data.

ROS 2 definitions live as ``schemas/<pkg>/msg/<Type>.msg``. ``ros2msg_text`` builds the complete
``ros2msg`` definition exactly as rosbag2 stores it (``rosbag2_cpp``'s
``LocalMessageDefinitionSource::get_full_text``, documented in rosbag2's
``docs/message_definition_encoding.md``):

* the top-level ``.msg`` file verbatim, then for each dependency not seen yet: ``"\\n"``, a line
  of 80 ``=``, a line ``MSG: <name>`` and that dependency's ``.msg`` file verbatim, recursively
  (depth first);
* a definition's dependencies are the non-primitive field types of its lines, spelled as the
  field type spells them (``std_msgs/Header``; an unqualified ``NavSatStatus`` of package
  ``sensor_msgs`` becomes ``sensor_msgs/NavSatStatus``) and visited in sorted (byte) order
  (rosbag2 keeps them in a ``std::set<std::string>``).

The ``MSG:`` names are therefore ``pkg/Type``, never ``pkg/msg/Type``: Foxglove's and
Lichtblick's parser (``@foxglove/rosmsg``) looks a field's type up by exactly that name.
Foxglove/agisim JSON schemas live as ``schemas/<ns>/<Name>.json``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from functools import cache
from importlib import resources

#: rosbag2's primitive type names (no ``wstring``: rosbag2 does not list it either).
PRIMITIVES = frozenset(
    ("bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
     "uint32", "int64", "uint64", "string")
)
SEPARATOR = "=" * 80
#: A field type at the start of a line (``geometry_msgs/Vector3`` in ``geometry_msgs/Vector3[] v``),
#: the pattern rosbag2 uses (MSG_FIELD_TYPE_REGEX).
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPE_NAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")


def _read(rel: str) -> str:
    node = resources.files("agisim_replay.schemas")
    for part in rel.split("/"):
        node = node.joinpath(part)
    return node.read_text(encoding="utf-8")


def split_type_name(name: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, Type)``; ValueError for anything else."""
    m = _TYPE_NAME.match(name)
    if m is None:
        raise ValueError(f"not a ROS message type name: {name!r}")
    return m.group(1), m.group(2)


def msg_text(full_name: str) -> str:
    """The .msg file of ``pkg/msg/Type`` (or ``pkg/Type``) from the package data, verbatim."""
    pkg, name = split_type_name(full_name)
    return _read(f"{pkg}/msg/{name}.msg")


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg ``text`` of ``package``, sorted, as rosbag2 names them."""
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        token = m.group(1)
        if token in PRIMITIVES:
            continue
        deps.add(token if "/" in token else f"{package}/{token}")
    return sorted(deps)


def complete_definition(root: str, read: Callable[[str], str]) -> str:
    """The ``ros2msg`` complete definition of ``root`` whose .msg files ``read(type_name)``
    returns (rosbag2's algorithm; see the module docstring)."""
    seen: set[str] = set()

    def append(name: str) -> str:
        text = read(name)
        out = [text]
        for dep in msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out.append(f"\n{SEPARATOR}\nMSG: {dep}\n")
                out.append(append(dep))
        return "".join(out)

    return append(root)


@cache
def ros2msg_text(full_name: str) -> str:
    """Complete ``ros2msg`` definition of ``full_name`` (e.g. ``sensor_msgs/msg/Imu``) from the
    package's .msg files, byte for byte what rosbag2 stores for them."""
    return complete_definition(full_name, msg_text)


@cache
def package_text(rel: str) -> str:
    """Text of a schema file in the package data, e.g. ``foxglove/LocationFix.json``."""
    return _read(rel)


json_schema_text = package_text
