"""Channel names come from one place (synteleop/channels.py): no literal elsewhere, and a renamed channel reaches
every process over LCM."""

import argparse
import ast
import dataclasses
import os
import re
from pathlib import Path

import pytest
import yaml

from synteleop.channels import ENV_VAR, MESSAGE_TYPES, Channels, load_channels
from synteleop.config import ConfigError
from synteleop.tools.page_shot import Child, synteleop

from .conftest import BackgroundLcm, wait_until

ROOT = Path(__file__).resolve().parent.parent
SOURCE_DIRS = ("synteleop", "sim", "processes", "tools")
DEFINITION = ROOT / "synteleop" / "channels.py"
DEFAULT_NAMES = set(Channels().names().values())
NAME_RE = re.compile(r"\b(" + "|".join(sorted(map(re.escape, DEFAULT_NAMES), key=len, reverse=True)) + r")\b")


def _docstrings(tree: ast.AST) -> set[int]:
    nodes = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)
    return {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, nodes) and node.body and isinstance(node.body[0], ast.Expr)
    }


def channel_literals(path: Path) -> list[str]:
    """`path:line: text` of every string constant (docstrings aside) naming a default channel."""
    tree = ast.parse(path.read_text(), str(path))
    docs = _docstrings(tree)
    return [
        f"{os.path.relpath(path, ROOT)}:{node.lineno}: {node.value[:80]!r}"
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs
        if NAME_RE.search(node.value)
    ]


def yaml_strings(value):
    if isinstance(value, dict):
        for key, item in value.items():
            yield from yaml_strings(key)
            yield from yaml_strings(item)
    elif isinstance(value, list):
        for item in value:
            yield from yaml_strings(item)
    elif isinstance(value, str):
        yield value


def test_no_channel_literal_outside_the_one_definition():
    sources = [p for d in SOURCE_DIRS for p in sorted((ROOT / d).rglob("*.py")) if p != DEFINITION]
    assert len(sources) > 50
    found = [hit for path in sources for hit in channel_literals(path)]
    assert found == [], "channel names written outside synteleop/channels.py:\n" + "\n".join(found)
    yamls = [*sorted((ROOT / "processes").glob("*.yaml")), *sorted((ROOT / "sim").glob("*.yaml"))]
    in_yaml = [f"{p.name}: {s!r}" for p in yamls for s in yaml_strings(yaml.safe_load(p.read_text()))
               if NAME_RE.search(s)]  # fmt: skip
    assert in_yaml == []


def test_the_scan_sees_a_literal_and_not_a_docstring(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text('"""Docstring: ALLEGRO_COMMAND."""\nX = "ALLEGRO_COMMAND"\nY = f"on {X}: HAND_LANDMARKS"\n')
    assert [hit.split(": ", 1)[1] for hit in channel_literals(probe)] == ["'ALLEGRO_COMMAND'", "': HAND_LANDMARKS'"]


def test_every_channel_has_a_type_and_names_load_strictly(tmp_path):
    assert set(MESSAGE_TYPES) == {f.name for f in dataclasses.fields(Channels)}
    assert Channels().types()["ALLEGRO_COMMAND"] == "drake.lcmt_allegro_command"
    path = tmp_path / "channels.yaml"
    path.write_text("allegro_command: MY_ALLEGRO_COMMAND\n")
    assert load_channels(path) == Channels(allegro_command="MY_ALLEGRO_COMMAND")
    assert load_channels(None) == Channels()
    path.write_text("allegro_comand: X\n")
    with pytest.raises(ConfigError, match="allegro_comand"):
        load_channels(path)
    path.write_text("allegro_command: IIWA_COMMAND\n")
    with pytest.raises(ConfigError, match="one name for several channels"):
        load_channels(path)


def test_the_sim_refuses_a_scene_naming_other_channels(tmp_path):
    from synteleop.processes.sim import bus_channels

    path = tmp_path / "channels.yaml"
    path.write_text("allegro_command: MY_ALLEGRO_COMMAND\n")
    args = argparse.Namespace(config="scene.yaml", channels=str(path))
    renamed = Channels(allegro_command="MY_ALLEGRO_COMMAND")
    assert bus_channels(Channels(), args) == renamed
    assert bus_channels(renamed, args) == renamed
    with pytest.raises(ConfigError, match="scene.yaml: lcm.channels names other channels"):
        bus_channels(renamed, argparse.Namespace(config="scene.yaml", channels=None))


class BusChannels(BackgroundLcm):
    """Every channel name seen on the bus, and the newest heartbeat counters of each process."""

    def __init__(self, lcm_url: str, status_channel: str):
        from synteleop_lcm import process_status_t

        super().__init__(lcm_url)
        self.seen: set[str] = set()
        self.counters: dict[str, dict[str, int]] = {}
        self._lcm.subscribe(".*", lambda channel, _data: self.seen.add(channel))

        def on_status(_channel, data):
            msg = process_status_t.decode(data)
            self.counters[msg.process] = dict(zip(msg.counter_names, msg.counter_values, strict=True))

        self._lcm.subscribe(status_channel, on_status)
        self.start()


@pytest.mark.slow
def test_renamed_channels_reach_every_process(tmp_path, lcm_url, drake_models_dir, capsys):
    """Every channel renamed in one file (SYNTELEOP_CHANNELS; `synteleop mode` takes --channels): the
    tracker, retarget service, simulation and scripted arm publish and subscribe on the new names only."""
    from synteleop.cli import main

    renamed = Channels(**{field: f"TEST_{name}" for field, name in Channels().names().items()})
    path = tmp_path / "channels.yaml"
    path.write_text(yaml.safe_dump(renamed.names()))
    env = dict(os.environ, SYNTELEOP_DRAKE_MODELS=str(drake_models_dir), **{ENV_VAR: str(path)})
    bus = BusChannels(lcm_url, renamed.process_status)
    url = ["--lcm-url", lcm_url]
    children = []
    try:
        children.append(Child("sim", synteleop("sim", *url, "--meshcat", "off"), env))
        children.append(Child("retarget", synteleop("retarget", *url), env))
        # The arm sends commands only once it has the object's position from the simulation.
        children.append(Child("arm", synteleop("arm", *url, "--scripted", "--headless"), env))
        children.append(Child("tracker", synteleop("tracker", *url, "--synthetic", "power"), env))

        def sim(key: str) -> int:
            return bus.counters.get("sim", {}).get(key, 0)

        assert wait_until(lambda: sim("allegro_accepted") > 0 and sim("iiwa_accepted") > 0, 180), (
            bus.counters, sorted(bus.seen), [c.lines[-5:] for c in children])  # fmt: skip
        assert sim(f"{renamed.allegro_command}_received") > 0
        assert bus.counters["retarget"]["commands"] > 0
        code = main(["mode", *url, "--channels", str(path), "--k", "2", "--timeout", "20"])
        out = capsys.readouterr()
        assert code == 0, out.err
        assert f"{renamed.synergy_state}: k=2" in out.out
    finally:
        for child in reversed(children):
            child.stop()
        bus.close()
    assert set(renamed.names().values()) <= bus.seen, sorted(set(renamed.names().values()) - bus.seen)
    assert not bus.seen & DEFAULT_NAMES, sorted(bus.seen & DEFAULT_NAMES)
