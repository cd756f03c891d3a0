"""The module contract, checked on the source: who may import what, who knows the wire, what robots
see.

- Nothing outside ``protocol/`` imports msgpack or builds a ``swarm/...`` key string.
- Every module of every package imports only what ARCHITECTURE.md's package table lets its package
  import (the standard library aside): ``agent/`` neither zenoh nor typer nor the wire, and from
  ``world`` only the modules the table names (no ground truth); ``protocol/`` of ours only
  ``world.checks``; ``world/`` nothing of ours. Inside ``deploy/``, each part imports only the parts
  the second table lets it (one direction: no part imports one that imports it back).
- Robots never see ground truth: SensorFrame and Observation carry exactly the sensor fields, and
  the agent process decodes only frames, gossip and world control and never passes a true label.
"""

from __future__ import annotations

import ast
import dataclasses
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from deploy.runtime.wire_convert import observation_from_frame
from protocol import SensorFrame
from world.env import Observation

ROOT = Path(__file__).resolve().parents[1]
SENSOR_FIELDS = (
    "robot_id",
    "step",
    "time_s",
    "image",
    "odometry_v_mps",
    "odometry_eta_radps",
    "yaw_rad",
    "neighbours",
)


def sources(*packages: str) -> list[Path]:
    files = sorted(path for package in packages for path in (ROOT / package).rglob("*.py"))
    assert files, packages
    return files


def imported_modules(tree: ast.AST, with_names: bool = False) -> set[str]:
    """Absolute module names imported anywhere in ``tree`` (also inside functions); `with_names`:
    ``from a import b`` as ``a.b`` (b may be a submodule)."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if with_names:
                names.update(f"{node.module}.{alias.name}" for alias in node.names)
            else:
                names.add(node.module)
    return names


def docstring_nodes(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if (
            isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and node.body
        ):
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


def key_strings(tree: ast.AST) -> list[tuple[int, str]]:
    """String literals (plain or the start of an f-string) that begin like a key expression
    ``swarm/``."""
    skip = docstring_nodes(tree)
    found = []
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.JoinedStr)
            and node.values
            and isinstance(node.values[0], ast.Constant)
        ):
            skip.add(id(node.values[0]))
            text = node.values[0].value
        elif (
            isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip
        ):
            text = node.value
        else:
            continue
        if isinstance(text, str) and text.startswith("swarm/"):
            found.append((node.lineno, text))
    return found


def parse(path: Path) -> ast.AST:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


# ---- the scanners themselves find what they look for ---------------------------------------------
def test_scanners_find_imports_and_key_strings():
    tree = ast.parse(
        '"""Doc swarm/x."""\nimport msgpack\ndef f(i):\n    from zenoh import open\n'
        '    return f"swarm/{i}/frame", "swarm/all"\n'
    )
    assert imported_modules(tree) == {"msgpack", "zenoh"}
    assert imported_modules(tree, with_names=True) == {"msgpack", "zenoh.open"}
    assert [text for _, text in key_strings(tree)] == ["swarm/", "swarm/all"]


# ---- one place knows the wire --------------------------------------------------------------------
@pytest.mark.parametrize(
    "path", sources("agent", "world", "deploy"), ids=lambda p: str(p.relative_to(ROOT))
)
def test_only_protocol_knows_the_wire(path):
    tree = parse(path)
    assert not {m for m in imported_modules(tree) if m.split(".")[0] == "msgpack"}, (
        "imports msgpack"
    )
    assert key_strings(tree) == [], "builds key strings (use protocol.SwarmKeys)"


# ---- every package imports what ARCHITECTURE.md's table says ----------------------------------
ARCHITECTURE = ROOT / "ARCHITECTURE.md"
OURS = ("agent", "world", "protocol", "deploy")


def table_rows(first_cell: str) -> dict[str, set[str]]:
    """ARCHITECTURE.md table rows whose first cell matches `first_cell` (a regex with one group):
    that group -> the backticked names of the row's last cell."""
    rows = {}
    for line in ARCHITECTURE.read_text(encoding="utf-8").splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        match = re.fullmatch(first_cell, cells[0]) if len(cells) >= 2 else None
        if match:
            rows[match.group(1)] = set(re.findall(r"`([A-Za-z_][\w.]*)`", cells[-1]))
    return rows


def allowed(module: str, names: set[str]) -> bool:
    return any(module == name or module.startswith(name + ".") for name in names)


PACKAGE_TABLE = table_rows(r"`(\w+)/`")
DEPLOY_TABLE = table_rows(r"`(\w+)`")  # the second table: parts of deploy/


def deploy_part(path: Path) -> str:
    parts = path.relative_to(ROOT / "deploy").with_suffix("").parts
    return parts[0]


DEPLOY_SOURCES = [p for p in sources("deploy") if p != ROOT / "deploy" / "__init__.py"]


def test_architecture_tables_name_every_package_and_every_part_of_deploy():
    assert set(PACKAGE_TABLE) == set(OURS)
    parts = {deploy_part(path) for path in DEPLOY_SOURCES}
    assert parts == set(DEPLOY_TABLE), sorted(parts ^ set(DEPLOY_TABLE))
    assert allowed("world.checks", PACKAGE_TABLE["protocol"])
    assert not allowed("agent.fusion", PACKAGE_TABLE["protocol"])
    assert not allowed("world.env", PACKAGE_TABLE["agent"])


@pytest.mark.parametrize("path", sources(*OURS), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_module_imports_only_what_its_package_may(path):
    package = path.relative_to(ROOT).parts[0]
    may = PACKAGE_TABLE[package]
    for module in sorted(imported_modules(parse(path), with_names=True)):
        top = module.split(".")[0]
        if top in sys.stdlib_module_names or top in (package, "__future__"):
            continue
        assert allowed(module, may), f"{package}/ may not import {module} (ARCHITECTURE.md)"


@pytest.mark.parametrize("path", DEPLOY_SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_part_of_deploy_imports_only_the_parts_it_may(path):
    part = deploy_part(path)
    may = DEPLOY_TABLE[part]
    for module in sorted(imported_modules(parse(path), with_names=True)):
        names = module.split(".")
        if names[0] != "deploy" or names[1] == part:
            continue
        assert names[1] in may, f"deploy/{part} may not import {module} (ARCHITECTURE.md)"


def test_agent_imports_no_middleware_no_cli_no_wire():
    assert not {"zenoh", "typer", "rich", "msgpack", "protocol", "deploy"} & PACKAGE_TABLE["agent"]
    assert {m for m in PACKAGE_TABLE["agent"] if m.startswith("world")} == {
        "world.aot_kernels",  # how a kernel is compiled ahead of time: no state, no ground truth
        "world.checks",
        "world.city_map",
        "world.config",
        "world.geometry",
    }
    for path in sources("protocol"):
        if "zenoh" in {m.split(".")[0] for m in imported_modules(parse(path))}:
            assert path.name == "zenoh_config.py", "protocol/ imports zenoh for the config only"


# ---- robots never see ground truth ---------------------------------------------------------------
def test_sensor_frame_and_observation_carry_exactly_the_sensor_fields():
    observation = [f.name for f in dataclasses.fields(Observation)]
    frame = [f.name for f in dataclasses.fields(SensorFrame)]
    assert sorted(observation) == sorted(SENSOR_FIELDS)
    assert sorted(frame) == sorted(("swarm_id", *SENSOR_FIELDS))  # + the swarm it belongs to


def test_observation_from_frame_copies_every_sensor_field():
    frame = SensorFrame(
        swarm_id="s",
        step=3,
        time_s=1.5,
        robot_id=2,
        image=np.zeros((4, 5, 3), np.uint8),
        odometry_v_mps=0.5,
        odometry_eta_radps=-0.25,
        yaw_rad=1.0,
        neighbours=(0, 4),
    )
    observation = observation_from_frame(frame)
    for name in SENSOR_FIELDS:
        got, sent = getattr(observation, name), getattr(frame, name)
        assert np.array_equal(got, sent) if name == "image" else got == sent, name


def test_agent_process_decodes_only_sensor_gossip_and_control_and_passes_no_true_label():
    tree = parse(ROOT / "deploy" / "runtime" / "agent_process.py")
    decoded, finish_calls = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            assert node.attr not in {"ground_truth", "true_poses", "true_labels"}, node.attr
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id == "decode"
        ):
            decoded.add(ast.unparse(node.args[0]))
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "finish_step"
        ):
            finish_calls.append(node)
    assert decoded == {"SensorFrame", "GossipWire", "WorldControl"}
    # no oracle_label
    assert finish_calls and all(len(c.args) == 1 and not c.keywords for c in finish_calls)
