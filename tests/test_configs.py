"""Every shipped YAML loads, every config dataclass loads every field from YAML, unknown keys are named.

The config dataclasses are loaded by the one strict loader,
`synteleop.config.load_config` (pydrake's `yaml_load_typed`). It reads the field
types at run time, so a module that turns them into strings (`from __future__
import annotations`) makes its config crash at load; the tests below catch that
for every schema, including ones added later (they are discovered by name).
"""

import dataclasses
import importlib
import math
import pkgutil
import typing
from pathlib import Path

import numpy as np
import pytest
import yaml

from synteleop.config import ConfigError, load_config

REPO = Path(__file__).resolve().parent.parent
NOT_SHIPPED = {".git", ".ci", "out", "build", "mutants"}
# Virtual environments: .venv, .venv-3.12 (another Python), .venv-bench, ...
VENV_PREFIX = ".venv"
# procman.yaml is a format of its own with its own line-numbered loader (tested below and in
# test_procman.py): its Config is the loaded result, not a YAML schema. lcmgen has no config.
NOT_SCHEMA_MODULES = ("synteleop.tools.procman", "synteleop.tools.lcmgen")
# The packages of pyproject.toml's package-dir (the top-level folders are sub-packages of synteleop).
PACKAGES = ("synteleop", "synteleop.sim", "synteleop.processes", "synteleop.tools")


def _schemas() -> dict[str, type]:
    """Every dataclass named *Config defined in a synteleop module, by qualified name."""
    found = {}
    for package in PACKAGES:
        path = importlib.import_module(package).__path__
        for info in pkgutil.iter_modules(path, package + "."):
            if info.name in NOT_SCHEMA_MODULES or info.ispkg:
                continue
            module = importlib.import_module(info.name)
            for name, obj in vars(module).items():
                if name.endswith("Config") and dataclasses.is_dataclass(obj) and obj.__module__ == info.name:
                    found[f"{info.name}.{name}"] = obj
    return found


SCHEMAS = _schemas()
from synteleop.map_calibration import GRASPS, GraspPair  # noqa: E402 (after the discovery that imports it)

# Values the generic rule below would make invalid for a schema's own validate().
CHOICES = {
    ("VectorRetargetConfig", "method"): "dexpilot",
    ("TrajectoryConfig", "approach"): "side",
    ("TrajectoryConfig", "object_size"): [0.06, 0.07, 0.2],
    ("VisualFeedbackConfig", "start_phase"): "approach",
    ("VisualFeedbackConfig", "thumb_pace"): "even",
    ("VisualFeedbackConfig", "amplitude_from"): "open",
    ("WristConfig", "R_WC"): [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    ("WristConfig", "orientation"): "follow",
    ("ArmConfig", "wrist_ik_rows"): "position",
    ("SequencedThumb", "source"): "thumb_cmc_rotation",
    ("SequencedThumb", "tuck"): {"joint_13": 1.0},
    ("SequencedThumb", "opposed"): {"joint_12": 0.9},
    ("CalibrationConfig", "grasps"): {
        g: GraspPair(human_prototype={"index_mcp": 0.5}, allegro={"joint_1": 0.5}) for g in GRASPS
    },
}


def test_the_known_schemas_are_discovered():
    names = {qualified.rsplit(".", 1)[1] for qualified in SCHEMAS}
    expected = {"SimConfig", "RetargetConfig", "TrackerConfig", "ArmConfig", "TrajectoryConfig"}
    expected |= {"VectorRetargetConfig", "TrialConfig", "PlantConfig", "LcmConfig", "AllegroMapConfig"}
    assert expected <= names, names


def _other(kind, default):
    """A value of type `kind` that differs from `default` (nested dataclasses: every field differs)."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if dataclasses.is_dataclass(kind):
        return _non_default(kind)
    if kind is bool:
        return not default
    if kind is int:
        return default + 1
    if kind is float:
        return default + 0.25 if math.isfinite(default) else -1.5
    if kind is str:
        return default + "_changed" if default else "changed.yaml"
    if origin is list:
        return [_other(args[0], v) for v in default] if default else [_other(args[0], _zero(args[0]))]
    if origin is dict:
        item = args[1]
        return {k: _other(item, v) for k, v in default.items()} if default else {"joint_1": _other(item, _zero(item))}
    if type(None) in args:  # X | None
        (inner,) = [a for a in args if a is not type(None)]
        return None if default is not None else _other(inner, _zero(inner))
    raise AssertionError(f"no rule for a field of type {kind!r}: extend tests/test_configs.py")


def _zero(kind):
    return kind() if isinstance(kind, type) else _other(kind, None)


def _non_default(schema: type):
    defaults = schema()
    values = {}
    for f in dataclasses.fields(schema):
        key = (schema.__name__, f.name)
        values[f.name] = CHOICES[key] if key in CHOICES else _other(f.type, getattr(defaults, f.name))
    return schema(**values)


def _differs_everywhere(a, b) -> bool:
    """True when every leaf field of dataclass `a` differs from `b`'s (nested dataclasses field by field)."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x):
            if not _differs_everywhere(x, y):
                return False
        elif x == y:
            return False
    return True


@pytest.mark.parametrize("qualified", sorted(SCHEMAS))
def test_every_field_of_every_config_loads_from_yaml(qualified):
    schema = SCHEMAS[qualified]
    for f in dataclasses.fields(schema):
        assert not isinstance(f.type, str), (
            f"{qualified}.{f.name} has a string annotation {f.type!r}: remove `from __future__ import annotations`"
        )
    wanted = _non_default(schema)
    assert _differs_everywhere(wanted, schema())
    text = yaml.safe_dump(dataclasses.asdict(wanted), sort_keys=False)
    assert load_config(schema, text=text) == wanted


@pytest.mark.parametrize("qualified", sorted(SCHEMAS))
def test_unknown_keys_fail_naming_the_key(qualified, tmp_path):
    schema = SCHEMAS[qualified]
    path = tmp_path / "bad.yaml"
    first = dataclasses.fields(schema)[0].name
    path.write_text(f"{first}_typo: 1\n")
    with pytest.raises(ConfigError, match=rf"bad\.yaml: {schema.__name__}: .*'{first}_typo'"):
        load_config(schema, path)


def test_wrong_types_and_missing_files_are_config_errors(tmp_path):
    from synteleop.retarget_core import RetargetConfig

    with pytest.raises(ConfigError, match=r"RetargetConfig: .*'k'"):
        load_config(RetargetConfig, text="k: [1, 2]")
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(RetargetConfig, tmp_path / "absent.yaml")
    assert load_config(RetargetConfig, text="k: 2").k == 2
    assert load_config(RetargetConfig, None) == RetargetConfig()


def test_a_schema_validate_runs_after_loading():
    from synteleop.vector_retarget import VectorRetargetConfig

    with pytest.raises(ConfigError, match="method must be one of"):
        load_config(VectorRetargetConfig, text="method: nearest")


def _shipped_yaml() -> list[Path]:
    relative = (p.relative_to(REPO) for p in REPO.rglob("*.yaml"))
    return sorted(
        p for p in relative if not NOT_SHIPPED & set(p.parts) and not any(x.startswith(VENV_PREFIX) for x in p.parts)
    )


def _load_shipped(relative: Path):
    """Load one shipped YAML with the loader its folder and name say; an unknown kind fails the test."""
    from synteleop.allegro_map import AllegroLimits, AllegroMap, load_map_rules
    from synteleop.map_calibration import CalibrationConfig
    from synteleop.object_sets import ObjectSets
    from synteleop.sim.config import load_sim_config
    from synteleop.tools import procman
    from synteleop.vector_retarget import VectorRetargetConfig
    from synteleop.visual_operator import VisualFeedbackConfig

    path, parts = REPO / relative, relative.parts
    if parts == ("processes", "procman.yaml"):
        return procman.load(path)
    if parts[0] == "sim":
        return load_sim_config(path)
    if parts[:2] == ("synteleop", "config") and path.name.startswith("allegro_map"):
        return AllegroMap(load_map_rules(path), AllegroLimits(np.full(16, -10.0), np.full(16, 10.0)))
    if parts[:2] == ("synteleop", "config") and path.name.startswith("retarget_"):
        return load_config(VectorRetargetConfig, path)
    if parts == ("synteleop", "config", "map_calibration.yaml"):
        return load_config(CalibrationConfig, path)
    if parts == ("synteleop", "config", "operator_visual.yaml"):
        return load_config(VisualFeedbackConfig, path)
    if parts == ("synteleop", "config", "object_sets.yaml"):
        return load_config(ObjectSets, path)
    raise AssertionError(f"{relative}: no loader registered for this shipped YAML (add it to tests/test_configs.py)")


def test_the_glob_finds_every_kind_of_shipped_yaml():
    names = {str(p) for p in _shipped_yaml()}
    assert {"processes/procman.yaml", "sim/scene.yaml", "synteleop/config/allegro_map.yaml"} <= names, names
    assert {"synteleop/config/retarget_vector.yaml", "synteleop/config/retarget_dexpilot.yaml"} <= names, names


@pytest.mark.parametrize("relative", _shipped_yaml(), ids=str)
def test_every_shipped_yaml_loads(relative):
    assert _load_shipped(relative) is not None


def test_a_process_config_file_sets_its_fields(tmp_path):
    """What crashed before: `synteleop retarget --config FILE` with a field set (issue 13)."""
    from synteleop.processes.arm import ArmConfig
    from synteleop.processes.tracker import TrackerConfig
    from synteleop.retarget_core import RetargetConfig

    path = tmp_path / "process.yaml"
    path.write_text("k: 2\nprojection: centred\nhold_s: 0.5\n")
    assert load_config(RetargetConfig, path) == RetargetConfig(k=2, projection="centred", hold_s=0.5)
    path.write_text("model_complexity: 0\nfps: 15.0\n")
    assert load_config(TrackerConfig, path) == TrackerConfig(model_complexity=0, fps=15.0)
    path.write_text("period: 0.02\ntrajectory: {lift_height: 0.3}\n")
    loaded = load_config(ArmConfig, path)
    assert loaded.period == 0.02 and loaded.trajectory.lift_height == 0.3
    assert loaded.trajectory.rise_s == ArmConfig().trajectory.rise_s


def test_the_cli_reports_a_bad_config_in_one_line(tmp_path, capsys):
    from synteleop import cli

    path = tmp_path / "retarget.yaml"
    path.write_text("k: 2\nsmoothing: 3\n")
    assert cli.main(["retarget", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"synteleop retarget: {path}: RetargetConfig: The fields ['smoothing'] were unknown to the schema"
