"""`synteleop up`: start the processes of procman.yaml, supervise them, stop them.

    synteleop up [NAME...] [--script NAME] [--headless] [--set VAR=VALUE]...
                 [--list] [--dry-run] [--log-dir DIR] [--config FILE]

NAME is a group or command (default: the config's `default:`). Child output
is printed to stdout prefixed with `[name]`; the manager's own messages go to
stderr. Ctrl-C or SIGTERM stops everything in reverse start order; a second
one SIGKILLs what is left. Exit status: 0, 1 if a required process failed or
a script step failed, 2 for a config error, 130 for an interrupted script.
The schema and behaviour are described in `synteleop.tools.procman`.
"""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import shutil
import signal
import sys
import threading
from importlib import resources
from pathlib import Path

from synteleop.tools import procman

SHIPPED_CONFIG = Path(str(resources.files("synteleop.processes").joinpath("procman.yaml")))


def default_config() -> Path:
    """./procman.yaml when there is one, else the one shipped in the package."""
    local = Path("procman.yaml")
    return local if local.is_file() else SHIPPED_CONFIG


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="*", metavar="NAME", help="groups or commands to start (default: `default:`)")
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="procman file (default: ./procman.yaml or the packaged one)",
    )
    parser.add_argument("--script", metavar="NAME", help="run a script of start/stop/wait steps, then stop everything")
    parser.add_argument("--headless", action="store_true", help="SYNTELEOP_HEADLESS=1; skip `headless: skip` commands")
    parser.add_argument(
        "--set", action="append", default=[], metavar="VAR=VALUE", help="override a variable (repeatable)"
    )
    parser.add_argument("--list", action="store_true", help="print variables, commands, groups and scripts")
    parser.add_argument("--dry-run", action="store_true", help="print the argv of each command that would start")
    parser.add_argument("--log-dir", type=Path, metavar="DIR", help="also write each command's output to DIR/NAME.log")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors from the manager")


def find_program(launch: procman.Launch) -> str | None:
    """Absolute path of argv[0] as the child would find it, or None."""
    program = launch.argv[0]
    if os.sep in program:
        path = Path(launch.cwd, program)
        return str(path) if path.is_file() and os.access(path, os.X_OK) else None
    return shutil.which(program, path=launch.child_env().get("PATH"))


def print_list(config: procman.Config) -> None:
    print(f"config: {config.path}")
    print("variables:")
    for name, value in config.variables.items():
        print(f"  {name} = {value}")
    print(f"  (built-in: {', '.join(procman.BUILTIN_VARIABLES)})")
    print("commands:")
    for c in config.commands.values():
        flags = [f"stop {c.stop_signal.name} then SIGKILL after {c.stop_time_allowed:g} s"]
        respawn = {True: "auto_respawn", "on_failure": "auto_respawn on_failure"}.get(c.auto_respawn)
        flags += [respawn] * bool(respawn) + ["not required"] * (not c.required)
        flags += ["headless: skip"] * (c.headless == "skip")
        where = f" [group {c.group}]" if c.group else ""
        print(f"  {c.name}{where}: {'; '.join(flags)}")
    print("groups:")

    def show(name: str, depth: int) -> None:
        g = config.groups[name]
        print(f"{'  ' * depth}{name}: {' '.join(config.expand([name]))}")
        for child in g.groups:
            show(child, depth + 1)

    for g in config.groups.values():
        if g.parent is None:
            show(g.name, 1)
    print("scripts:")
    for s in config.scripts.values():
        print(f"  {s.name}: {'; '.join(step.describe() for step in s.steps)}")
    if config.default:
        print(f"default: {' '.join(config.default)}")


def print_dry_run(config: procman.Config, launches: dict[str, procman.Launch], names: list[str]) -> None:
    base = str(config.path.parent.absolute())
    width = max((len(n) for n in names), default=0)
    for name in names:
        launch = launches[name]
        if launch.skip:
            print(f"{name.ljust(width)}  (skipped under --headless)")
            continue
        found = "" if find_program(launch) else "  # program not found"
        print(f"{name.ljust(width)}  {shlex.join(launch.argv)}{found}")
        pad = " " * width
        if launch.cwd != base:
            print(f"{pad}  cwd {launch.cwd}")
        for key, value in launch.env:
            print(f"{pad}  env {key}={shlex.quote(value)}")


def select(config: procman.Config, args: argparse.Namespace) -> list[str]:
    """Command names that this run may start, in start order."""
    if args.script:
        if args.names:
            raise procman.ConfigError("give either NAMEs or --script, not both")
        if args.script not in config.scripts:
            known = ", ".join(config.scripts) or "none"
            raise procman.ConfigError(f"{config.path}: no script named {args.script!r} (scripts: {known})")
        return config.script_commands(args.script)
    return config.expand(args.names or config.default or list(config.commands))


class _Signals:
    """SIGINT/SIGTERM handlers for the run: the first sets `interrupt`, the next `hurry`."""

    def __init__(self) -> None:
        self.interrupt = threading.Event()
        self.hurry = threading.Event()
        self._old: dict[int, object] = {}

    def _handle(self, signum: int, frame: object) -> None:
        if self.interrupt.is_set():
            procman.log.warning("%s again: SIGKILL to everything still running", signal.Signals(signum).name)
            self.hurry.set()
        else:
            procman.log.warning("%s: stopping everything", signal.Signals(signum).name)
            self.interrupt.set()

    def __enter__(self) -> _Signals:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def run(args: argparse.Namespace) -> int:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s.%(msecs)03d [up] %(message)s", "%H:%M:%S"))
    procman.log.addHandler(handler)
    procman.log.setLevel(logging.WARNING if args.quiet else logging.INFO)
    procman.log.propagate = False
    try:
        return _run(args)
    except procman.ConfigError as e:
        print(f"synteleop up: error: {e}", file=sys.stderr)
        return 2
    finally:
        procman.log.removeHandler(handler)


def _run(args: argparse.Namespace) -> int:
    config = procman.load(args.config or default_config())
    overrides = procman.parse_assignments(args.set)
    if args.list:
        print_list(config)
        return 0
    launches = procman.resolve(config, overrides, os.environ, args.headless)
    names = select(config, args)
    if args.dry_run:
        if args.script:
            steps = config.scripts[args.script].steps
            print(f"script {args.script}: {'; '.join(s.describe() for s in steps)}")
        print_dry_run(config, launches, names)
        return 0
    missing = [n for n in names if not launches[n].skip and find_program(launches[n]) is None]
    if missing:
        details = ", ".join(f"{n} ({launches[n].argv[0]})" for n in missing)
        raise procman.ConfigError(f"program not found for {details}")
    sup = procman.Supervisor({n: launches[n] for n in names}, log_dir=args.log_dir)
    try:
        with _Signals() as signals:
            if args.script:
                return procman.run_script(sup, config, args.script, signals.interrupt, signals.hurry)
            return procman.run_names(sup, names, signals.interrupt, signals.hurry)
    finally:
        sup.close()
