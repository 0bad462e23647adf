"""procman-style configuration and supervisor behind `synteleop up`.

`procman.yaml` describes what a libbot procman config describes: commands
(`exec`, `env`, `auto_respawn`, `stop_signal`, `stop_time_allowed`, `host`),
nested groups and scripts of start/stop/wait steps. This module holds the
config dataclasses, a strict loader and the supervisor that runs them.

Schema (every mapping is closed: an unknown key is an error naming the key,
the file, the line and where it sits):

    variables: {NAME: value}             # ${NAME} in exec/env/cwd/create_dirs
    cwd: DIR                             # working directory of commands without one (the config's directory)
    default: [NAME, ...]                 # what `up` starts with no NAME given
    commands: [COMMAND, ...]
    groups:   [{name, include: [NAME], commands: [COMMAND], groups: [GROUP]}]
    scripts:  [{name, steps: [STEP, ...]}]
    COMMAND:  name, exec (argv list), env, auto_respawn (false|true|on_failure), stop_signal
              (SIGINT), stop_time_allowed (7 s), host (localhost only),
              required (true), headless (run|skip), cwd, start_delay (0 s),
              create_dirs
    STEP:     {start: NAME} | {stop: NAME} | {sleep: SECONDS}
              | {wait: NAME, until: exited|running, timeout: SECONDS}

Design decisions:
- No process-management library is used. honcho (Procfile) has no respawn,
  per-command stop signal or scripts; circus and supervisor are daemons with
  their own config formats and control sockets (circus needs pyzmq). What is
  needed fits in subprocess + psutil: each child is started with
  `shell=False` and `start_new_session=True`, so it leads its own process
  group and a stop signal reaches everything it spawned. psutil snapshots the
  process tree at stop time so descendants that left the group die too.
- No orphans when `up` itself is killed (SIGKILL, a crash): a watchdog
  process (tools/guardian.py, in its own session) holds the read end of a
  pipe from `up` and learns each child's process group as it starts and is
  reaped. When the pipe ends without `up` saying `exit`, it sends every
  group still listed its stop signal and SIGKILL after its
  stop_time_allowed. A pipe needs no cooperation from the children (lcm-logger
  is not ours), unlike PR_SET_PDEATHSIG, which would also fire when the
  thread that started a child ends (respawns start from the monitor thread)
  and reaches the group's leader only.
- `exec` is an argv list; a string is rejected. `${NAME}` is plain string
  replacement inside argv items, so no text ever reaches a shell. Lookup
  order: `--set NAME=VALUE`, then the environment, then `variables:`, then
  the built-ins PYTHON (the interpreter running `up`), BIN_DIR (its
  directory, where the venv's console scripts live), CONFIG_DIR and WORK_DIR
  (the directory `up` was started in). The
  environment never overrides the built-ins (a stray PYTHON=python3 would
  pick an interpreter without the project). Values from `variables:` may
  refer to other variables; `--set` and environment values are used as
  given. An undefined variable, or a `--set` of a name the file does not
  know, is an error naming it.
- Names of commands and groups share one namespace, so a script step or
  `up NAME` addresses either. A group starts `include` (names defined
  elsewhere), then its own `commands`, then its nested `groups`, in order.
- Exit detection uses `waitid(WNOWAIT)`: the exited leader stays a zombie
  while the rest of its process group is SIGKILLed, so its PID (= group id)
  cannot be reused in between. A command's group lives as long as its leader.
- `auto_respawn: true` respawns after any exit (procman); `on_failure` only
  after a non-zero exit or a signal, so a finite process (the scripted arm)
  comes back when killed but stays done when it finishes.
- Respawn back-off: 0.5 s, doubling up to 8 s, back to 0.5 s after a run of
  at least 5 s; the monitor polls at 20 Hz, so a killed process is running
  again about 0.6 s later. After 10 respawns in a row of runs shorter than
  5 s (about a minute of crash loop) the command is given up, so a broken
  process fails `up` instead of looping silently.
- Stop: stop_signal to the process group, SIGKILL to group and snapshot after
  stop_time_allowed. Stopping several commands goes in reverse start order,
  one after the other (the logger, started first, records the shutdown).
  An exit caused by a stop is never a failure.
- A required command that exits non-zero without being respawned (or cannot
  be executed) is a failure: `up` stops everything and exits 1.
- Children get PYTHONUNBUFFERED=1 (unless their `env` says otherwise) so
  their prefixed lines appear when printed, and SYNTELEOP_HEADLESS=1 under
  `--headless`. Their stdout and stderr are merged into one pipe each.
"""

from __future__ import annotations

import difflib
import logging
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import psutil
import yaml

# procman.yaml has a format of its own (loaded below, messages with file, line and key); its errors are the
# project's ConfigError like every other config's.
from synteleop.config import ConfigError

log = logging.getLogger("synteleop.procman")

BUILTIN_VARIABLES = ("PYTHON", "BIN_DIR", "CONFIG_DIR", "WORK_DIR")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_VARIABLE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_PLACEHOLDER = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")
_LOCAL_HOSTS = {"", "localhost", "127.0.0.1", "::1"}


# ---------------------------------------------------------------- config


@dataclass(frozen=True)
class Command:
    """One process, as written in the config (before variable substitution)."""

    name: str
    exec: tuple[str, ...]  # argv; exec[0] is the program
    env: tuple[tuple[str, str], ...] = ()  # added to the environment of `up`
    auto_respawn: bool | str = False  # True: after any exit (procman); "on_failure": after a non-zero exit
    stop_signal: signal.Signals = signal.SIGINT
    stop_time_allowed: float = 7.0  # seconds between stop_signal and SIGKILL
    host: str | None = None  # procman deputy; only this machine is supported
    required: bool = True  # non-zero exit without respawn fails `up`
    headless: str = "run"  # under --headless: "run" or "skip"
    cwd: str | None = None  # relative to the config's directory
    start_delay: float = 0.0  # seconds waited before starting it in an ordered start
    create_dirs: tuple[str, ...] = ()  # made (with parents) before each start, relative to cwd
    group: str | None = None  # group that defines it
    line: int = 0


@dataclass(frozen=True)
class Group:
    """Named, ordered set of commands: include, then own commands, then nested groups."""

    name: str
    include: tuple[str, ...] = ()
    commands: tuple[str, ...] = ()
    groups: tuple[str, ...] = ()
    parent: str | None = None
    line: int = 0

    @property
    def members(self) -> tuple[str, ...]:
        return self.include + self.commands + self.groups


@dataclass(frozen=True)
class Step:
    """One script step: start/stop/wait a command or group, or sleep."""

    action: str  # "start", "stop", "wait" or "sleep"
    target: str | None = None
    until: str = "exited"  # for wait: "exited" or "running"
    timeout: float | None = None  # seconds, for wait; None waits forever
    seconds: float = 0.0  # for sleep
    line: int = 0

    def describe(self) -> str:
        if self.action == "sleep":
            return f"sleep {self.seconds:g} s"
        if self.action == "wait":
            limit = "" if self.timeout is None else f" (timeout {self.timeout:g} s)"
            return f"wait {self.target} {self.until}{limit}"
        return f"{self.action} {self.target}"


@dataclass(frozen=True)
class Script:
    name: str
    steps: tuple[Step, ...]
    line: int = 0


@dataclass
class Config:
    """A loaded procman.yaml; names of commands and groups share one namespace."""

    path: Path
    variables: dict[str, str] = field(default_factory=dict)
    commands: dict[str, Command] = field(default_factory=dict)
    groups: dict[str, Group] = field(default_factory=dict)
    scripts: dict[str, Script] = field(default_factory=dict)
    default: tuple[str, ...] = ()
    cwd: str | None = None  # of commands without one; relative to the config's directory

    def expand(self, names: Iterable[str]) -> list[str]:
        """Command names of `names` (commands or groups) in start order, each once."""
        out: list[str] = []

        def visit(name: str, stack: tuple[str, ...]) -> None:
            if name in stack:
                raise ConfigError(f"{self.path}: group cycle {' -> '.join((*stack, name))}")
            if name in self.commands:
                if name not in out:
                    out.append(name)
            elif name in self.groups:
                for member in self.groups[name].members:
                    visit(member, (*stack, name))
            else:
                known = sorted([*self.commands, *self.groups])
                raise ConfigError(f"{self.path}: no command or group named {name!r}{_suggest(name, known)}")

        for name in names:
            visit(name, ())
        return out

    def script_commands(self, script: str) -> list[str]:
        """Every command a script starts, in the order its steps name them."""
        targets = [s.target for s in self.scripts[script].steps if s.action == "start" and s.target]
        return self.expand(targets)


def _suggest(word: str, choices: Iterable[str]) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


class _Map(dict):
    line = 0


class _Seq(list):
    line = 0


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that keeps line numbers and rejects duplicate keys."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode) -> _Map:
    loader.flatten_mapping(node)
    result = _Map()
    result.line = node.start_mark.line + 1
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in result:
            raise ConfigError(f"line {key_node.start_mark.line + 1}: duplicate key {key!r}")
        result[key] = loader.construct_object(value_node, deep=True)
    return result


def _construct_sequence(loader: _StrictLoader, node: yaml.SequenceNode) -> _Seq:
    result = _Seq(loader.construct_object(child, deep=True) for child in node.value)
    result.line = node.start_mark.line + 1
    return result


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_SEQUENCE_TAG, _construct_sequence)

_COMMAND_KEYS = (
    "name",
    "exec",
    "env",
    "auto_respawn",
    "stop_signal",
    "stop_time_allowed",
    "host",
    "required",
    "headless",
    "cwd",
    "start_delay",
    "create_dirs",
)


class _Reader:
    """Typed access to one YAML mapping, with errors that say where."""

    def __init__(self, path: Path, data: Any, where: str, allowed: Iterable[str], parent_line: int = 0):
        self.path = path
        self.where = where
        self.line = getattr(data, "line", parent_line)
        if not isinstance(data, dict):
            self.fail(f"expected a mapping, got {type(data).__name__}")
        self.data = data
        if isinstance(data.get("name"), str):
            self.where = f"{where} {data['name']!r}"
        allowed = tuple(allowed)
        for key in data:
            if key not in allowed:
                self.fail(f"unknown key {key!r}{_suggest(str(key), allowed)}; allowed: {', '.join(allowed)}")

    def fail(self, message: str) -> None:
        raise ConfigError(f"{self.path}:{self.line}: {self.where}: {message}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = None, required: bool = False) -> Any:
        if key not in self.data:
            if required:
                self.fail(f"missing key {key!r}")
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        bad_bool = isinstance(value, bool) and bool not in kinds
        if not isinstance(value, kinds) or bad_bool:
            names = " or ".join(k.__name__ for k in kinds)
            self.fail(f"{key!r} must be {names}, got {value!r}")
        return value

    def seconds(self, key: str, default: float | None) -> float | None:
        value = self.get(key, (int, float), default)
        if value is not None and value < 0:
            self.fail(f"{key!r} must be >= 0 seconds, got {value!r}")
        return None if value is None else float(value)

    def name(self) -> str:
        name = self.get("name", str, required=True)
        if not _NAME.match(name):
            self.fail(f"name {name!r} must match {_NAME.pattern}")
        return name

    def strings(self, key: str, what: str) -> tuple[str, ...]:
        value = self.get(key, list, [])
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (str, int, float)):
                self.fail(f"{key}[{i}] must be a {what}, got {item!r}")
            out.append(str(item))
        return tuple(out)


def _parse_signal(reader: _Reader, value: str) -> signal.Signals:
    name = value.upper() if value.upper().startswith("SIG") else "SIG" + value.upper()
    if name not in signal.Signals.__members__:
        reader.fail(f"stop_signal {value!r} is not a signal name (e.g. SIGINT, SIGTERM)")
    return signal.Signals[name]


def _parse_respawn(reader: _Reader) -> bool | str:
    value = reader.get("auto_respawn", (bool, str), False)
    if isinstance(value, str) and value != "on_failure":
        reader.fail(f"auto_respawn must be true, false or on_failure, got {value!r}")
    return value


def _parse_command(path: Path, data: Any, where: str, group: str | None) -> Command:
    r = _Reader(path, data, where, _COMMAND_KEYS)
    name = r.name()
    exec_value = r.get("exec", (list, str), required=True)
    if isinstance(exec_value, str):
        try:
            hint = f"; write it as {shlex.split(exec_value)!r}"
        except ValueError:
            hint = ""
        r.fail(f"exec must be a list of argv items, not a string ({exec_value!r}){hint} (no shell is used)")
    argv = r.strings("exec", "string")
    if not argv:
        r.fail("exec must not be empty")
    env = r.get("env", dict, {})
    for key, value in env.items():
        if not isinstance(key, str) or not _VARIABLE_NAME.match(key):
            r.fail(f"env key {key!r} is not an environment variable name")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            r.fail(f"env {key} must be a string or number, got {value!r}")
    host = r.get("host", str, None)
    if host is not None and host not in _LOCAL_HOSTS and host != socket.gethostname():
        r.fail(f"host {host!r}: deputies on other hosts are not supported (use localhost or leave host out)")
    headless = r.get("headless", str, "run")
    if headless not in ("run", "skip"):
        r.fail(f"headless must be 'run' or 'skip', got {headless!r}")
    return Command(
        name=name,
        exec=argv,
        env=tuple((k, str(v)) for k, v in env.items()),
        auto_respawn=_parse_respawn(r),
        stop_signal=_parse_signal(r, r.get("stop_signal", str, "SIGINT")),
        stop_time_allowed=r.seconds("stop_time_allowed", 7.0),
        host=host,
        required=r.get("required", bool, True),
        headless=headless,
        cwd=r.get("cwd", str, None),
        start_delay=r.seconds("start_delay", 0.0),
        create_dirs=r.strings("create_dirs", "path"),
        group=group,
        line=r.line,
    )


def _parse_step(path: Path, data: Any, where: str, line: int) -> Step:
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:{line}: {where}: expected a mapping like {{start: NAME}}, got {data!r}")
    actions = [key for key in ("start", "stop", "wait", "sleep") if key in data]
    if len(actions) != 1:
        keys = ", ".join(map(repr, data))
        raise ConfigError(
            f"{path}:{getattr(data, 'line', line)}: {where}: a step has exactly one of start, stop, wait, sleep "
            f"(got {keys}){_suggest(str(next(iter(data), '')), ('start', 'stop', 'wait', 'sleep'))}"
        )
    action = actions[0]
    allowed = {"start": ("start",), "stop": ("stop",), "sleep": ("sleep",), "wait": ("wait", "until", "timeout")}
    r = _Reader(path, data, where, allowed[action], line)
    if action == "sleep":
        return Step("sleep", seconds=r.seconds("sleep", 0.0), line=r.line)
    target = r.get(action, str, required=True)
    until = r.get("until", str, "exited")
    if until not in ("exited", "running"):
        r.fail(f"until must be 'exited' or 'running', got {until!r}")
    return Step(action, target=target, until=until, timeout=r.seconds("timeout", None), line=r.line)


def load_text(text: str, path: str | Path = "procman.yaml") -> Config:
    """Parse procman YAML text strictly; `path` is used in messages and as the base of relative cwd."""
    path = Path(path)
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass
    except ConfigError as e:
        raise ConfigError(f"{path}:{str(e).removeprefix('line ')}") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        data = _Map()
    top = _Reader(path, data, "top level", ("variables", "default", "cwd", "commands", "groups", "scripts"))
    config = Config(path=path, cwd=top.get("cwd", str, None))

    variables = top.get("variables", dict, {})
    for key, value in variables.items():
        if not isinstance(key, str) or not _VARIABLE_NAME.match(key):
            top.fail(f"variable name {key!r} must match {_VARIABLE_NAME.pattern}")
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            top.fail(f"variable {key} must be a string or number, got {value!r}")
        config.variables[key] = str(value)

    def add_name(name: str, line: int) -> None:
        if name in config.commands or name in config.groups:
            raise ConfigError(f"{path}:{line}: name {name!r} is used twice (commands and groups share names)")

    def add_command(item: Any, where: str, group: str | None, line: int) -> str:
        command = _parse_command(path, item, where, group)
        add_name(command.name, command.line or line)
        config.commands[command.name] = command
        return command.name

    def add_group(item: Any, where: str, parent: str | None, line: int) -> str:
        r = _Reader(path, item, where, ("name", "include", "commands", "groups"), line)
        name = r.name()
        add_name(name, r.line)
        config.groups[name] = Group(name, line=r.line)  # reserve the name before the members
        where = f"group {name!r}"
        include = r.strings("include", "command or group name")
        commands = tuple(
            add_command(c, f"{where} commands[{i}]", name, r.line) for i, c in enumerate(r.get("commands", list, []))
        )
        groups = tuple(
            add_group(g, f"{where} groups[{i}]", name, r.line) for i, g in enumerate(r.get("groups", list, []))
        )
        config.groups[name] = Group(name, include, commands, groups, parent, r.line)
        return name

    for i, item in enumerate(top.get("commands", list, [])):
        add_command(item, f"commands[{i}]", None, top.line)
    for i, item in enumerate(top.get("groups", list, [])):
        add_group(item, f"groups[{i}]", None, top.line)
    for i, item in enumerate(top.get("scripts", list, [])):
        r = _Reader(path, item, f"scripts[{i}]", ("name", "steps"), top.line)
        name = r.name()
        if name in config.scripts:
            r.fail(f"script name {name!r} is used twice")
        steps = r.get("steps", list, required=True)
        config.scripts[name] = Script(
            name,
            tuple(_parse_step(path, s, f"script {name!r} steps[{j}]", r.line) for j, s in enumerate(steps)),
            r.line,
        )
    config.default = top.strings("default", "command or group name")

    for group in config.groups.values():
        for member in group.include:
            _check_name(config, member, f"{path}:{group.line}: group {group.name!r} include")
    for script in config.scripts.values():
        for step in script.steps:
            if step.target is not None:
                _check_name(config, step.target, f"{path}:{step.line}: script {script.name!r} {step.action}")
    for name in config.default:
        _check_name(config, name, f"{path}: default")
    config.expand(config.groups)  # group cycles
    return config


def _check_name(config: Config, name: str, where: str) -> None:
    if name not in config.commands and name not in config.groups:
        known = [*config.commands, *config.groups]
        raise ConfigError(f"{where}: no command or group named {name!r}{_suggest(name, known)}")


def load(path: str | Path) -> Config:
    """Load a procman.yaml file strictly (see the module docstring for the schema)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read {path}: {e.strerror}") from None
    return load_text(text, path)


# ---------------------------------------------------------------- resolution


@dataclass(frozen=True)
class Launch:
    """A command ready to run: variables substituted, paths absolute."""

    name: str
    argv: tuple[str, ...]
    env: tuple[tuple[str, str], ...]  # what is added to the environment of `up`
    cwd: str
    auto_respawn: bool | str = False  # True, False or "on_failure"
    stop_signal: signal.Signals = signal.SIGINT
    stop_time_allowed: float = 7.0  # seconds
    required: bool = True
    skip: bool = False  # headless: skip under --headless
    start_delay: float = 0.0  # seconds
    create_dirs: tuple[str, ...] = ()

    def child_env(self, base: Mapping[str, str] | None = None) -> dict[str, str]:
        env = dict(os.environ if base is None else base)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env.update(self.env)
        return env


def parse_assignments(items: Iterable[str]) -> dict[str, str]:
    """`NAME=VALUE` strings (from --set) as a mapping; a malformed one is a ConfigError."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not _VARIABLE_NAME.match(name):
            raise ConfigError(f"--set {item!r}: expected NAME=VALUE")
        out[name] = value
    return out


def resolve(
    config: Config,
    overrides: Mapping[str, str] | None = None,
    environ: Mapping[str, str] | None = None,
    headless: bool = False,
) -> dict[str, Launch]:
    """Every command of `config` with ${NAME} substituted (see the module docstring for the lookup order)."""
    overrides = dict(overrides or {})
    environ = os.environ if environ is None else environ
    for name in overrides:
        if name not in config.variables and name not in BUILTIN_VARIABLES:
            known = [*config.variables, *BUILTIN_VARIABLES]
            raise ConfigError(f"--set {name}: {config.path} has no variable {name!r}{_suggest(name, known)}")
    builtins = {
        "PYTHON": sys.executable,
        "BIN_DIR": os.path.dirname(sys.executable),
        "CONFIG_DIR": str(config.path.parent.absolute()),
        "WORK_DIR": os.getcwd(),
    }
    cache: dict[str, str] = {}

    def value(name: str, where: str, stack: tuple[str, ...]) -> str:
        if name in stack:
            raise ConfigError(f"{config.path}: variable cycle {' -> '.join((*stack, name))}")
        if name in cache:
            return cache[name]
        if name in overrides:
            result = overrides[name]
        elif name not in builtins and name in environ:
            result = environ[name]
        elif name in config.variables:
            result = substitute(config.variables[name], f"variable {name}", (*stack, name))
        elif name in builtins:
            result = builtins[name]
        else:
            raise ConfigError(
                f"{where}: undefined variable ${{{name}}} (define it under variables:, "
                f"with --set {name}=VALUE or in the environment)"
            )
        cache[name] = result
        return result

    def substitute(text: str, where: str, stack: tuple[str, ...] = ()) -> str:
        return _PLACEHOLDER.sub(lambda m: value(m.group(1), where, stack), text)

    base = config.path.parent.absolute()
    default_cwd = base / substitute(config.cwd, f"{config.path}: cwd") if config.cwd else base
    launches = {}
    for c in config.commands.values():
        where = f"{config.path}:{c.line}: command {c.name!r}"
        env = [(k, substitute(v, where)) for k, v in c.env]
        if headless:
            env.append(("SYNTELEOP_HEADLESS", "1"))
        cwd = base / substitute(c.cwd, where) if c.cwd else default_cwd
        launches[c.name] = Launch(
            name=c.name,
            argv=tuple(substitute(a, where) for a in c.exec),
            env=tuple(env),
            cwd=str(cwd),
            auto_respawn=c.auto_respawn,
            stop_signal=c.stop_signal,
            stop_time_allowed=c.stop_time_allowed,
            required=c.required,
            skip=headless and c.headless == "skip",
            start_delay=c.start_delay,
            create_dirs=tuple(str(cwd / substitute(d, where)) for d in c.create_dirs),
        )
    return launches


# ---------------------------------------------------------------- supervisor


@dataclass(frozen=True)
class Backoff:
    """Respawn delays: `initial` seconds doubling up to `maximum`; reset after a run of `stable` seconds.

    After `limit` respawns in a row of runs shorter than `stable`, the command
    is given up (its exit then counts like one without respawn).
    """

    initial: float = 0.5
    maximum: float = 8.0
    stable: float = 5.0
    limit: int | None = 10


@dataclass
class _Proc:
    launch: Launch
    popen: subprocess.Popen | None = None
    wanted: bool = False  # should be running: drives respawn
    respawn_at: float | None = None  # monotonic seconds
    delay: float = 0.0  # next respawn delay, seconds
    started_at: float = 0.0
    stop_deadline: float | None = None  # monotonic seconds; set while stopping
    killed: bool = False  # SIGKILL sent after stop_deadline
    tree: list[psutil.Process] = field(default_factory=list)  # descendants snapshot at stop
    returncode: int | None = None  # of the last run
    reader: threading.Thread | None = None
    quick: int = 0  # respawns in a row after runs shorter than backoff.stable


def _ignore_handler(signum, frame) -> None:
    """Stands in for SIG_IGN in this process; unlike SIG_IGN it is not inherited by children."""


def _unignore_stop_signals(signals: Iterable[signal.Signals]) -> None:
    """Let the children receive their stop signals even when this process was started with them ignored.

    A shell starts background jobs (`synteleop up &`, nohup scripts, CI runners) with SIGINT and SIGQUIT
    ignored, and an ignored signal stays ignored across exec: children would then sit out the
    stop_signal (lcm-logger would not flush) until SIGKILL. A handler, unlike SIG_IGN, is reset to
    the default by exec; this one ignores the signal here, so this process behaves as before.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in signals:
        if signal.getsignal(sig) == signal.SIG_IGN:
            signal.signal(sig, _ignore_handler)


class _Guardian:
    """The watchdog process (tools/guardian.py) that stops the children if this process dies without stopping them.

    Each child's start and reaping is written to its stdin pipe; `close` tells it to end quietly. Should the
    watchdog itself be gone, supervision goes on without it (logged once).
    """

    def __init__(self) -> None:
        read_end, write_end = os.pipe()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "synteleop.tools.guardian"],
                stdin=read_end,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
                close_fds=True,
            )
        finally:
            os.close(read_end)
        self._pipe: IO[str] | None = os.fdopen(write_end, "w", buffering=1)

    def _write(self, line: str) -> None:
        if self._pipe is None:
            return
        try:
            self._pipe.write(line + "\n")
        except (BrokenPipeError, ValueError):
            log.warning("the watchdog (pid %d) is gone: children would outlive a killed `up`", self.proc.pid)
            self._pipe = None

    def started(self, pgid: int, stop_signal: signal.Signals, grace_s: float) -> None:
        self._write(f"+ {pgid} {int(stop_signal)} {grace_s:g}")

    def reaped(self, pgid: int) -> None:
        self._write(f"- {pgid}")

    def close(self) -> None:
        self._write("exit")
        if self._pipe is not None:
            self._pipe.close()
            self._pipe = None
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class Supervisor:
    """Starts, watches, respawns and stops the processes of resolved `Launch`es.

    A monitor thread polls children every `poll` seconds; the caller's thread
    starts and stops them. Child output goes to `out`, each line prefixed
    with `[name]`, and to `log_dir/NAME.log` when `log_dir` is given.
    """

    def __init__(
        self,
        launches: Mapping[str, Launch],
        out: IO[str] | None = None,
        log_dir: str | Path | None = None,
        backoff: Backoff = Backoff(),  # noqa: B008 (frozen)
        poll: float = 0.05,
    ):
        self.backoff = backoff
        self.poll = poll
        _unignore_stop_signals({launch.stop_signal for launch in launches.values()})
        self.out = sys.stdout if out is None else out
        self.log_dir = Path(log_dir) if log_dir else None
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs = {name: _Proc(launch, delay=backoff.initial) for name, launch in launches.items()}
        self.failures: list[str] = []  # names of required commands that failed
        self.history: list[tuple[float, str, int]] = []  # (monotonic seconds, name, pid) of every start
        self.exits: list[tuple[float, str, int]] = []  # (monotonic seconds, name, exit code) of every exit seen
        self.respawns: list[tuple[str, float]] = []  # (name, back-off delay in seconds) of every respawn scheduled
        self.start_order: list[str] = []
        self._width = max((len(n) for n in self.procs), default=0) + 3  # "[name] "
        self._lock = threading.Condition()
        self._out_lock = threading.Lock()
        self._closed = False
        self._guardian = _Guardian()
        self._monitor = threading.Thread(target=self._watch, name="procman-monitor", daemon=True)
        self._monitor.start()

    # ---- queries

    def pid(self, name: str) -> int | None:
        with self._lock:
            popen = self.procs[name].popen
            return popen.pid if popen else None

    def returncode(self, name: str) -> int | None:
        with self._lock:
            return self.procs[name].returncode

    def running(self, name: str) -> bool:
        with self._lock:
            return self.procs[name].popen is not None

    def active(self, name: str) -> bool:
        """Running, being stopped, or waiting to be respawned."""
        with self._lock:
            p = self.procs[name]
            return p.popen is not None or p.wanted

    def any_active(self) -> bool:
        return any(self.active(name) for name in self.procs)

    def wait_for(self, condition: Callable[[], bool], timeout: float | None, interrupt: threading.Event) -> bool:
        """Wait until condition() (True), timeout seconds pass or interrupt is set (False)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._lock:
            while not condition():
                if interrupt.is_set():
                    return False
                left = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
                if left <= 0:
                    return False
                self._lock.wait(left)
        return True

    # ---- actions

    def start(self, names: Iterable[str], interrupt: threading.Event | None = None) -> None:
        """Start commands in order, honouring each one's start_delay; already running ones are left alone."""
        interrupt = interrupt or threading.Event()
        for name in names:
            p = self.procs[name]
            if p.launch.skip:
                log.info("%s: skipped (headless)", name)
                continue
            if self.active(name):
                continue
            if p.launch.start_delay and interrupt.wait(p.launch.start_delay):
                return
            with self._lock:
                p.wanted = True
                p.delay = self.backoff.initial
                p.quick = 0
                if name in self.start_order:
                    self.start_order.remove(name)
                self.start_order.append(name)
                self._spawn(p)

    def stop(self, names: Iterable[str], hurry: threading.Event | None = None) -> None:
        """Stop commands in reverse order, each with stop_signal then SIGKILL after stop_time_allowed.

        Setting `hurry` (a second Ctrl-C) SIGKILLs what is still running at once.
        """
        hurry = hurry or threading.Event()
        for name in reversed(list(names)):
            p = self.procs[name]
            with self._lock:
                p.wanted = False
                p.respawn_at = None
                if p.popen is None:
                    continue
                allowed = 0.0 if hurry.is_set() else p.launch.stop_time_allowed
                p.stop_deadline = time.monotonic() + allowed
                p.tree = _descendants(p.popen.pid)
                log.info("%s: stopping (%s, SIGKILL after %g s)", name, p.launch.stop_signal.name, allowed)
                self._signal(p, p.launch.stop_signal)
                while p.popen is not None:
                    if hurry.is_set() and p.stop_deadline > time.monotonic():
                        p.stop_deadline = time.monotonic()
                    self._lock.wait(0.1)

    def stop_all(self, hurry: threading.Event | None = None) -> None:
        """Stop everything, in reverse start order."""
        order = [n for n in self.start_order if n in self.procs]
        order += [n for n in self.procs if n not in order]
        self.stop(order, hurry)

    def close(self) -> None:
        """SIGKILL anything still running and end the monitor."""
        hurry = threading.Event()
        hurry.set()
        self.stop_all(hurry)
        with self._lock:
            self._closed = True
            self._lock.notify_all()
        self._monitor.join(timeout=2)
        self._guardian.close()
        for p in self.procs.values():
            if p.reader:
                p.reader.join(timeout=2)

    # ---- internals (called with self._lock held)

    def _spawn(self, p: _Proc) -> None:
        launch = p.launch
        p.respawn_at = None
        p.returncode = None
        try:
            for d in launch.create_dirs:
                os.makedirs(d, exist_ok=True)
            popen = subprocess.Popen(
                list(launch.argv),
                cwd=launch.cwd,
                env=launch.child_env(),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                shell=False,
                start_new_session=True,
                close_fds=True,
            )
        except OSError as e:
            p.wanted = False
            p.returncode = 127
            log.error("%s: cannot start %s: %s", launch.name, shlex.join(launch.argv), e)
            if launch.required:
                self.failures.append(launch.name)
            self._lock.notify_all()
            return
        p.popen = popen
        self._guardian.started(popen.pid, launch.stop_signal, launch.stop_time_allowed)
        p.started_at = time.monotonic()
        self.history.append((p.started_at, launch.name, popen.pid))
        log.info("%s: started (pid %d): %s", launch.name, popen.pid, shlex.join(launch.argv))
        p.reader = threading.Thread(target=self._pump, args=(launch.name, popen.stdout), daemon=True)
        p.reader.start()
        self._lock.notify_all()

    def _signal(self, p: _Proc, sig: signal.Signals) -> None:
        """Send sig to the process group of p (its leader not yet reaped) and to the stop-time snapshot."""
        assert p.popen is not None
        try:
            os.killpg(p.popen.pid, sig)
        except ProcessLookupError:
            pass
        for child in p.tree:
            try:
                child.send_signal(sig)
            except psutil.Error:
                pass

    def _watch(self) -> None:
        with self._lock:
            while not self._closed:
                now = time.monotonic()
                for p in self.procs.values():
                    try:
                        self._check(p, now)
                    except Exception:  # keep supervising the others
                        log.exception("%s: supervisor error", p.launch.name)
                self._lock.wait(self.poll)

    def _check(self, p: _Proc, now: float) -> None:
        if p.popen is not None and _exited(p.popen.pid):
            self._on_exit(p, now)
        elif p.popen is not None and p.stop_deadline is not None and not p.killed and now >= p.stop_deadline:
            log.warning("%s: still running after stop, sending SIGKILL", p.launch.name)
            p.tree = _descendants(p.popen.pid) + p.tree
            self._signal(p, signal.SIGKILL)
            p.killed = True
        if p.popen is None and p.wanted and p.respawn_at is not None and now >= p.respawn_at:
            self._spawn(p)

    def _on_exit(self, p: _Proc, now: float) -> None:
        assert p.popen is not None
        name = p.launch.name
        self._signal(p, signal.SIGKILL)  # the rest of its group; the zombie leader keeps the group id
        code = p.popen.wait()
        self._guardian.reaped(p.popen.pid)
        self.exits.append((now, name, code))
        p.popen = None
        p.tree = []
        p.returncode = code
        ran = now - p.started_at
        if p.stop_deadline is not None:
            p.stop_deadline = None
            p.killed = False
            log.info("%s: stopped (%s)", name, _describe(code))
        elif p.wanted and self._respawns(p, code, ran):
            log.warning("%s: %s after %.1f s; respawn in %g s", name, _describe(code), ran, p.delay)
            p.respawn_at = now + p.delay
            self.respawns.append((name, p.delay))
            p.delay = min(p.delay * 2, self.backoff.maximum)
        else:
            p.wanted = False
            if p.launch.auto_respawn and p.quick > (self.backoff.limit or 0):
                log.error("%s: %d quick respawns in a row, giving up", name, p.quick - 1)
            if code == 0:
                log.info("%s: exited 0 after %.1f s", name, ran)
            elif p.launch.required:
                log.error("%s: %s after %.1f s (required)", name, _describe(code), ran)
                self.failures.append(name)
            else:
                log.warning("%s: %s after %.1f s (not required)", name, _describe(code), ran)
        self._lock.notify_all()

    def _respawns(self, p: _Proc, code: int, ran: float) -> bool:
        """Whether an unrequested exit is followed by a respawn (updates the back-off state)."""
        if not (p.launch.auto_respawn is True or (p.launch.auto_respawn and code != 0)):
            return False
        if ran >= self.backoff.stable:
            p.delay = self.backoff.initial
            p.quick = 0
        p.quick += 1
        return self.backoff.limit is None or p.quick <= self.backoff.limit

    def _pump(self, name: str, pipe: IO[bytes]) -> None:
        prefix = f"[{name}]".ljust(self._width)
        logfile = open(self.log_dir / f"{name}.log", "a") if self.log_dir else None
        try:
            for raw in iter(pipe.readline, b""):
                text = raw.decode("utf-8", "replace").rstrip("\r\n")
                with self._out_lock:
                    self.out.write(f"{prefix}{text}\n")
                    self.out.flush()
                if logfile:
                    logfile.write(text + "\n")
                    logfile.flush()
        except (OSError, ValueError):
            pass
        finally:
            pipe.close()
            if logfile:
                logfile.close()


def _exited(pid: int) -> bool:
    """Whether child pid has exited, without reaping it (the zombie keeps pid and group id reserved)."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        return True


def _descendants(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.Error:
        return []


def _describe(code: int | None) -> str:
    if code is None:
        return "did not run"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


# ---------------------------------------------------------------- runs


def run_names(sup: Supervisor, names: list[str], interrupt: threading.Event, hurry: threading.Event) -> int:
    """Start `names` in order and supervise until interrupted, a required failure, or nothing is left.

    Returns 1 if a required command failed, else 0.
    """
    try:
        sup.start(names, interrupt)
        sup.wait_for(lambda: bool(sup.failures) or not sup.any_active(), None, interrupt)
    finally:
        sup.stop_all(hurry)
    if sup.failures:
        log.error("failed: %s", ", ".join(sup.failures))
        return 1
    return 0


def run_script(sup: Supervisor, config: Config, script: str, interrupt: threading.Event, hurry: threading.Event) -> int:
    """Run a script's steps in order, then stop everything.

    Returns 0 iff every step completed, every `wait ... until: exited` saw exit
    code 0 and no required command failed; 130 if interrupted; else 1.
    """
    ok = True
    try:
        for step in config.scripts[script].steps:
            if interrupt.is_set() or sup.failures:
                break
            log.info("script %s: %s", script, step.describe())
            if step.action == "sleep":
                interrupt.wait(step.seconds)
                continue
            names = [n for n in config.expand([step.target]) if n in sup.procs]
            if step.action == "start":
                sup.start(names, interrupt)
            elif step.action == "stop":
                sup.stop(names, hurry)
            elif step.until == "running":
                wanted = [n for n in names if not sup.procs[n].launch.skip]
                if not sup.wait_for(lambda w=wanted: all(sup.running(n) for n in w), step.timeout, interrupt):
                    ok = False
                    if not interrupt.is_set():
                        log.error("script %s: timed out: %s", script, step.describe())
                    break
            else:
                done = sup.wait_for(
                    lambda n=names: bool(sup.failures) or not any(sup.active(m) for m in n),
                    step.timeout,
                    interrupt,
                )
                if not done:
                    ok = False
                    if not interrupt.is_set():
                        log.error("script %s: timed out: %s", script, step.describe())
                    break
                codes = {n: sup.procs[n].returncode for n in names if not sup.procs[n].launch.skip}
                codes.update({n: None for n in config.expand([step.target]) if n not in sup.procs})
                bad = {n: c for n, c in codes.items() if c != 0}
                if bad:
                    ok = False
                    log.error("script %s: %s", script, ", ".join(f"{n} {_describe(c)}" for n, c in bad.items()))
                    break
    finally:
        sup.stop_all(hurry)
    if interrupt.is_set():
        log.warning("script %s: interrupted", script)
        return 130
    if sup.failures:
        log.error("failed: %s", ", ".join(sup.failures))
        return 1
    return 0 if ok else 1
