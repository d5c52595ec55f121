"""The ros2msg schema text is what rosbag2 stores (rosbag2_cpp LocalMessageDefinitionSource).

rosbag2's rule (rosbag2_cpp/src/rosbag2_cpp/message_definitions/local_message_definition_source.cpp
and its test test_local_message_definition_source.cpp): the root .msg file verbatim; then, depth
first, for every dependency not yet written: "\\n", 80 '=', "\\nMSG: " + the dependency as the field
type spells it (pkg/Type, never pkg/msg/Type) + "\\n", and its .msg file verbatim. A definition's
dependencies are visited in sorted order (a std::set<std::string>).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from agisim_replay.adapters.sinks import mcap_topics
from agisim_replay.adapters.sinks.mcap_schemas import SEPARATOR, complete_definition, msg_text, ros2msg_text

rosbags_typesys = pytest.importorskip("rosbags.typesys")

SCHEMAS = Path(__file__).resolve().parents[3] / "schemas"


def test_rosbag2_own_test_vector():
    """rosbag2's unit test can_find_msg_deps, character for character."""
    files = {
        "rosbag2_test_msgdefs/ComplexMsg": "rosbag2_test_msgdefs/BasicMsg b\n",
        "rosbag2_test_msgdefs/BasicMsg": "float32 c\n",
    }
    got = complete_definition("rosbag2_test_msgdefs/ComplexMsg", lambda name: files[name.replace("/msg/", "/")])
    assert got == (
        "rosbag2_test_msgdefs/BasicMsg b\n"
        "\n"
        "================================================================================\n"
        "MSG: rosbag2_test_msgdefs/BasicMsg\n"
        "float32 c\n"
    )


def test_unqualified_types_sorted_and_deduplicated():
    """Same-package types are named pkg/Type; siblings come in sorted order; a type needed twice
    is written once, where it is first reached (depth first)."""
    files = {
        "p/Root": "# c\nZed z\nq/Alpha a\nq/Alpha[] more\nuint8 K = 3\nstring<=8 s\n",
        "p/Zed": "q/Alpha a\nint8 x\n",
        "q/Alpha": "float64[3] v\n",
    }
    got = complete_definition("p/Root", lambda name: files[name])
    assert got == (
        files["p/Root"]
        + f"\n{SEPARATOR}\nMSG: p/Zed\n" + files["p/Zed"]
        + f"\n{SEPARATOR}\nMSG: q/Alpha\n" + files["q/Alpha"]
    )
    # "p/Zed" < "q/Alpha": Zed first, and Alpha (reached inside Zed) is not repeated after it
    assert got.count("MSG: q/Alpha") == 1 and got.index("MSG: p/Zed") < got.index("MSG: q/Alpha")


def _registered_types() -> list[str]:
    info = type("Info", (), {"noise_omega_sd": [0.0] * 3, "noise_f_sd": [0.0] * 3, "extra_fields": {}, "geometry": None})()
    return sorted({t.schema_name for t in mcap_topics.ros2_topics(info) if t.schema_encoding == "ros2msg"})


def _deps_by_rosbags(name: str) -> list[str]:
    """Direct dependencies of ``name`` (pkg/msg/T) from rosbags' own .msg parser, as rosbag2
    spells them (pkg/T), sorted."""
    text = msg_text(name)
    (consts, fields), = rosbags_typesys.get_types_from_msg(text, name).values()
    deps = set()
    for _fname, (node, detail) in fields:
        if node in (3, 4):  # array / sequence of something
            node, detail = detail[0]
        if node == 2:  # a message type
            deps.add(detail.replace("/msg/", "/"))
    return sorted(deps)


@pytest.mark.parametrize("name", _registered_types())
def test_every_registered_type_is_rosbag2_text(name):
    """Each schema we register equals the rosbag2 text assembled from our .msg files, with the
    dependency graph taken from rosbags' (independent) .msg parser."""
    seen: set[str] = set()

    def expected(n: str) -> str:
        out = msg_text(n)
        for dep in _deps_by_rosbags(n):
            if dep not in seen:
                seen.add(dep)
                pkg, t = dep.split("/")
                out += f"\n{SEPARATOR}\nMSG: {dep}\n" + expected(f"{pkg}/msg/{t}")
        return out

    text = ros2msg_text(name)
    assert text == expected(name)
    assert "/msg/" not in "".join(line for line in text.splitlines() if line.startswith("MSG: "))
    # every block is a verbatim file of ours (nothing stripped or re-wrapped)
    for block in text.split(f"\n{SEPARATOR}\n")[1:]:
        head, _, body = block.partition("\n")
        pkg, t = head.removeprefix("MSG: ").split("/")
        assert body == (SCHEMAS / pkg / "msg" / f"{t}.msg").read_text()
