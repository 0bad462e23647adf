"""Tests of procman.yaml loading and the `synteleop up` supervisor.

Fake processes are small `python -c` children; every process a test starts is
stopped by the test (Supervisor.close, then SIGKILL by PID) even when it fails.

No wall-clock figure is asserted: tests wait on events (a line of output, a PID
change, an exit) with generous timeouts, and check the supervisor's decisions
(the back-off delays it scheduled, exit codes) and causal lower bounds (a
respawn never comes before its delay). How fast a respawn is belongs to
`synteleop bench`. A supervisor that never acts fails through the timeouts,
or pytest-timeout.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import lcm
import psutil
import pytest

from synteleop import cli
from synteleop.sim.config import DEFAULT_CONFIG_PATH
from synteleop.tools import procman, up

from .conftest import wait_until

PY = sys.executable


def py(code: str) -> list[str]:
    return [PY, "-c", textwrap.dedent(code)]


def launch(name: str, code: str, cwd: Path, **kw) -> procman.Launch:
    return procman.Launch(name=name, argv=tuple(py(code)), env=(), cwd=str(cwd), **kw)


def write(tmp_path: Path, text: str, name: str = "procman.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def kill_pids(pids) -> None:
    for pid in pids:
        try:
            psutil.Process(pid).kill()
        except psutil.Error:
            pass


@pytest.fixture
def make_sup():
    """Supervisor factory; closes every supervisor and SIGKILLs every PID it started."""
    made: list[procman.Supervisor] = []

    def factory(launches, **kw) -> procman.Supervisor:
        kw.setdefault("out", io.StringIO())
        sup = procman.Supervisor({x.name: x for x in launches}, **kw)
        made.append(sup)
        return sup

    yield factory
    for sup in made:
        sup.close()
        kill_pids(pid for _, _, pid in sup.history)


def events():
    interrupt, hurry = threading.Event(), threading.Event()
    return interrupt, hurry


# ---------------------------------------------------------------- loading

GOOD_COMMAND = '{name: a, exec: ["x"]}'


@pytest.mark.parametrize(
    "text, message",
    [
        ("comands: []", "unknown key 'comands' (did you mean 'commands'?)"),
        ("commands:\n  - {name: a, exce: [x]}", "commands[0] 'a': unknown key 'exce' (did you mean 'exec'?)"),
        (
            f"groups:\n  - name: g\n    commands: [{GOOD_COMMAND}]\n    inclde: []",
            "groups[0] 'g': unknown key 'inclde'",
        ),
        (
            f"commands: [{GOOD_COMMAND}]\nscripts:\n  - name: s\n    steps: [{{wait: a, timeut: 3}}]",
            "script 's' steps[0]: unknown key 'timeut'",
        ),
        ('commands:\n  - {name: a, exec: "python -m x"}', "exec must be a list of argv items, not a string"),
        ("commands:\n  - {name: a, exec: []}", "exec must not be empty"),
        ("commands:\n  - {name: a, exec: [x], host: robot2}", "deputies on other hosts are not supported"),
        ("commands:\n  - {name: a, exec: [x], stop_signal: SIGFOO}", "stop_signal 'SIGFOO' is not a signal name"),
        ("commands:\n  - {name: a, exec: [x], auto_respawn: maybe}", "auto_respawn must be true, false or on_failure"),
        ("commands:\n  - {name: a, exec: [x], headless: hide}", "headless must be 'run' or 'skip'"),
        ("commands:\n  - {name: a, exec: [x], stop_time_allowed: -1}", ">= 0 seconds"),
        ("commands:\n  - {name: a, exec: [x], required: 1}", "'required' must be bool"),
        (f"commands: [{GOOD_COMMAND}, {GOOD_COMMAND}]", "name 'a' is used twice"),
        ("commands:\n  - name: a\n    name: b\n    exec: [x]", "duplicate key 'name'"),
        (f"commands: [{GOOD_COMMAND}]\ngroups: [{{name: g, include: [b]}}]", "no command or group named 'b'"),
        (f"commands: [{GOOD_COMMAND}]\nscripts: [{{name: s, steps: [{{start: a, stop: a}}]}}]", "exactly one of"),
        ("groups: [{name: g, include: [h]}, {name: h, include: [g]}]", "group cycle"),
    ],
)
def test_strict_loading_names_the_problem(text, message):
    with pytest.raises(procman.ConfigError) as error:
        procman.load_text(text, "p.yaml")
    assert message in str(error.value)
    assert str(error.value).startswith("p.yaml")


def test_unknown_key_error_has_the_line():
    text = "commands:\n  - name: a\n    exec: [x]\n  - name: b\n    exec: [y]\n    respawn: true\n"
    with pytest.raises(procman.ConfigError, match=r"^p.yaml:4: commands\[1\] 'b': unknown key 'respawn'"):
        procman.load_text(text, "p.yaml")


def test_localhost_and_defaults():
    config = procman.load_text("commands:\n  - {name: a, exec: [x, 1, 2.5], host: localhost}")
    c = config.commands["a"]
    assert c.exec == ("x", "1", "2.5")
    assert (c.auto_respawn, c.stop_signal, c.stop_time_allowed, c.required, c.headless) == (
        False,
        signal.SIGINT,
        7.0,
        True,
        "run",
    )


def test_nested_groups_start_in_order():
    config = procman.load_text(
        """
        commands: [{name: log, exec: [x]}]
        groups:
          - name: outer
            include: [log]
            commands: [{name: a, exec: [x]}]
            groups:
              - name: inner
                commands: [{name: b, exec: [x]}, {name: c, exec: [x]}]
          - name: both
            include: [inner, outer]
        """
    )
    assert config.expand(["outer"]) == ["log", "a", "b", "c"]
    assert config.expand(["both"]) == ["b", "c", "log", "a"]
    assert config.groups["inner"].parent == "outer"


# ---------------------------------------------------------------- variables

VARS = """
variables:
  URL: "udpm://239.255.76.67:7667?ttl=0"
  DIR: out
  FILE: ${DIR}/run.lcmlog
commands:
  - name: a
    exec: ["${PYTHON}", "--url=${URL}", "${FILE}"]
    env: {WHERE: "${DIR}"}
"""


def test_variables_file_environment_and_set():
    config = procman.load_text(VARS, "/r/p.yaml")
    a = procman.resolve(config, {}, {})["a"]
    assert a.argv == (PY, "--url=udpm://239.255.76.67:7667?ttl=0", "out/run.lcmlog")
    assert dict(a.env) == {"WHERE": "out"}
    assert a.cwd == "/r"
    a = procman.resolve(config, {}, {"DIR": "env", "PYTHON": "python3"})["a"]
    assert a.argv[0] == PY  # the environment never replaces the built-ins
    assert a.argv[2] == "env/run.lcmlog"
    a = procman.resolve(config, {"DIR": "set; rm -rf /", "PYTHON": "/x/py"}, {"DIR": "env"})["a"]
    assert a.argv == ("/x/py", "--url=udpm://239.255.76.67:7667?ttl=0", "set; rm -rf //run.lcmlog")


def test_top_level_cwd_is_the_default_working_directory(tmp_path, monkeypatch):
    text = "cwd: ${WORK_DIR}\ncommands:\n  - {name: a, exec: [x], create_dirs: [logs]}\n  - {name: b, exec: [x], cwd: sub}\n"
    config = procman.load_text(text, "/r/p.yaml")
    monkeypatch.chdir(tmp_path)
    launches = procman.resolve(config, {}, {"WORK_DIR": "/elsewhere"})  # a built-in: the environment never wins
    assert launches["a"].cwd == str(tmp_path) and launches["a"].create_dirs == (str(tmp_path / "logs"),)
    assert launches["b"].cwd == "/r/sub"  # a command's own cwd stays relative to the config's directory
    relative = procman.load_text(text.replace("${WORK_DIR}", "run"), "/r/p.yaml")
    assert procman.resolve(relative, {}, {})["a"].cwd == "/r/run"  # relative to the config's directory


def test_undefined_variable_and_unknown_set_are_named():
    config = procman.load_text('commands: [{name: a, exec: ["${NOPE}"]}]', "p.yaml")
    with pytest.raises(procman.ConfigError, match=r"command 'a': undefined variable \$\{NOPE\}"):
        procman.resolve(config, {}, {})
    assert procman.resolve(config, {}, {"NOPE": "x"})["a"].argv == ("x",)
    with pytest.raises(procman.ConfigError, match="has no variable 'URLL'"):
        procman.resolve(procman.load_text(VARS), {"URLL": "x"}, {})
    with pytest.raises(procman.ConfigError, match="expected NAME=VALUE"):
        procman.parse_assignments(["URL"])
    assert procman.parse_assignments(["A=b=c", "B="]) == {"A": "b=c", "B": ""}


def test_dry_run_and_list(tmp_path, capsys):
    path = write(tmp_path, VARS + "    cwd: sub\ngroups: [{name: g, include: [a]}]\n")
    assert cli.main(["up", "--config", str(path), "--dry-run", "g", "--set", "DIR=my dir", "--headless"]) == 0
    out = capsys.readouterr().out
    assert f"a  {PY} '--url=udpm://239.255.76.67:7667?ttl=0' 'my dir/run.lcmlog'" in out
    assert f"cwd {tmp_path / 'sub'}" in out
    assert "env WHERE='my dir'" in out and "env SYNTELEOP_HEADLESS=1" in out
    assert cli.main(["up", "--config", str(path), "--list"]) == 0
    out = capsys.readouterr().out
    assert "g: a" in out and "FILE = ${DIR}/run.lcmlog" in out
    assert cli.main(["up", "--config", str(path), "--dry-run", "nope"]) == 2
    assert "no command or group named 'nope'" in capsys.readouterr().err


def test_missing_program_is_an_error(tmp_path, capsys):
    path = write(tmp_path, "commands: [{name: a, exec: [no-such-program-xyz]}]")
    assert cli.main(["up", "--config", str(path)]) == 2
    assert "program not found for a (no-such-program-xyz)" in capsys.readouterr().err


# ---------------------------------------------------------------- supervisor


def test_ordered_start_prefixed_output_and_log_dir(tmp_path, make_sup):
    out = io.StringIO()
    names = ["first", "second", "third"]
    launches = [launch(n, f"print('hello from {n}')\nprint('bye')", tmp_path) for n in names]
    sup = make_sup(launches, out=out, log_dir=tmp_path / "logs")
    interrupt, hurry = events()
    assert procman.run_names(sup, names, interrupt, hurry) == 0
    assert [name for _, name, _ in sup.history] == names
    sup.close()
    lines = out.getvalue().splitlines()
    for n in names:
        assert f"[{n}]".ljust(9) + f"hello from {n}" in lines
        assert (tmp_path / "logs" / f"{n}.log").read_text() == f"hello from {n}\nbye\n"
    first = [line for line in lines if line.startswith("[first]")]
    assert first == ["[first]  hello from first", "[first]  bye"]


def test_start_delay_is_waited_before_the_start(tmp_path, make_sup):
    launches = [launch("a", "pass", tmp_path), launch("b", "pass", tmp_path, start_delay=0.3)]
    sup = make_sup(launches)
    sup.start(["a", "b"])
    (ta, _, _), (tb, _, _) = sup.history
    assert tb - ta >= 0.3


def test_respawn_after_sigkill(tmp_path, make_sup):
    out = io.StringIO()
    code = "import os, time\nprint('ready', os.getpid(), flush=True)\ntime.sleep(600)"
    sup = make_sup([launch("server", code, tmp_path, auto_respawn=True)], out=out)  # the default back-off
    sup.start(["server"])
    first = sup.pid("server")
    assert wait_until(lambda: f"ready {first}" in out.getvalue())
    os.kill(first, signal.SIGKILL)
    assert wait_until(lambda: sup.pid("server") not in (None, first))
    second = sup.pid("server")
    assert wait_until(lambda: f"ready {second}" in out.getvalue())
    assert gone(first)
    assert [(name, code) for _, name, code in sup.exits] == [("server", -signal.SIGKILL)]
    # One respawn, after the default back-off's first delay and not before it.
    initial = procman.Backoff().initial
    assert sup.respawns == [("server", initial)]
    (waited,) = respawn_delays(sup)
    assert waited >= initial


def respawn_delays(sup: procman.Supervisor) -> list[float]:
    """Seconds from each exit to the next start."""
    starts = [t for t, _, _ in sup.history]
    return [start - exit for (exit, _, _), start in zip(sup.exits, starts[1:], strict=False)]


def test_backoff_grows_and_is_capped(tmp_path, make_sup):
    backoff = procman.Backoff(initial=0.1, maximum=0.4, stable=5.0)
    sup = make_sup([launch("crash", "raise SystemExit(3)", tmp_path, auto_respawn=True)], backoff=backoff)
    sup.start(["crash"])
    assert wait_until(lambda: len(sup.history) >= 5)
    sup.stop(["crash"])
    scheduled = [delay for _, delay in sup.respawns[:4]]
    assert scheduled == [0.1, 0.2, 0.4, 0.4]
    # Each respawn waited at least its delay (the monitor's polling only adds to it).
    assert all(waited >= delay for waited, delay in zip(respawn_delays(sup), scheduled, strict=False))
    assert not sup.failures  # respawned exits are not failures


def test_crash_loop_is_given_up(tmp_path, make_sup):
    backoff = procman.Backoff(initial=0.01, maximum=0.02, stable=5.0, limit=3)
    sup = make_sup([launch("loop", "raise SystemExit(5)", tmp_path, auto_respawn=True)], backoff=backoff)
    interrupt, hurry = events()
    assert procman.run_names(sup, ["loop"], interrupt, hurry) == 1
    assert len(sup.history) == 4 and sup.failures == ["loop"]


def test_backoff_resets_after_a_stable_run(tmp_path, make_sup):
    backoff = procman.Backoff(initial=0.1, maximum=5.0, stable=0.2)
    code = "import time\ntime.sleep(0.3)\nraise SystemExit(1)"
    sup = make_sup([launch("flaky", code, tmp_path, auto_respawn=True)], backoff=backoff)
    sup.start(["flaky"])
    assert wait_until(lambda: len(sup.history) >= 4)
    sup.stop(["flaky"])
    # Every run lasts >= 0.3 s > stable, so every delay is back to `initial` (without the reset: 0.1, 0.2, 0.4).
    assert [delay for _, delay in sup.respawns[:3]] == [0.1, 0.1, 0.1]
    assert all(waited >= 0.1 for waited in respawn_delays(sup)[:3])


def test_on_failure_respawns_only_after_a_failure(tmp_path, make_sup):
    marker = tmp_path / "ran"
    code = f"import pathlib, sys\np = pathlib.Path({str(marker)!r})\nfirst = not p.exists()\np.touch()\n"
    code += "sys.exit(1 if first else 0)"
    sup = make_sup([launch("finite", code, tmp_path, auto_respawn="on_failure")], backoff=procman.Backoff(0.05))
    interrupt, hurry = events()
    assert procman.run_names(sup, ["finite"], interrupt, hurry) == 0
    assert len(sup.history) == 2 and sup.returncode("finite") == 0


def test_stop_escalates_to_sigkill_for_the_whole_group(tmp_path, make_sup):
    out = io.StringIO()
    code = """
        import signal, subprocess, sys, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        print("child", child.pid, flush=True)
        time.sleep(60)
    """
    sup = make_sup([launch("stubborn", code, tmp_path, stop_time_allowed=0.5)], out=out)
    sup.start(["stubborn"])
    assert wait_until(lambda: "child" in out.getvalue())
    leader = sup.pid("stubborn")
    grandchild = int(out.getvalue().split()[-1])
    try:
        t0 = time.monotonic()
        sup.stop(["stubborn"])
        took = time.monotonic() - t0
        assert took >= 0.5  # stop_time_allowed was given before the SIGKILL
        assert sup.returncode("stubborn") == -signal.SIGKILL
        assert gone(leader) and wait_until(lambda: gone(grandchild))
        assert not sup.failures
    finally:
        kill_pids([grandchild])


def test_group_members_die_with_their_leader(tmp_path, make_sup):
    out = io.StringIO()
    code = """
        import subprocess, sys
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        print("child", child.pid, flush=True)
    """
    sup = make_sup([launch("parent", code, tmp_path)], out=out)
    sup.start(["parent"])
    assert wait_until(lambda: "child" in out.getvalue())
    grandchild = int(out.getvalue().split()[-1])
    try:
        assert wait_until(lambda: gone(grandchild))
    finally:
        kill_pids([grandchild])


def test_required_failure_stops_everything_and_fails(tmp_path, make_sup):
    launches = [
        launch("server", "import time; time.sleep(600)", tmp_path),
        launch("broken", "import time; time.sleep(0.2); raise SystemExit(3)", tmp_path),
    ]
    sup = make_sup(launches)
    interrupt, hurry = events()
    assert procman.run_names(sup, ["server", "broken"], interrupt, hurry) == 1
    assert sup.failures == ["broken"] and sup.returncode("broken") == 3
    # The server was stopped by its stop signal (it would otherwise sleep for 10 minutes).
    assert sup.returncode("server") == -signal.SIGINT
    assert not sup.running("server") and gone(sup.history[0][2])


def test_optional_failure_is_not_fatal(tmp_path, make_sup):
    launches = [
        launch("ok", "import time; time.sleep(0.5)", tmp_path),
        launch("meh", "raise SystemExit(3)", tmp_path, required=False),
    ]
    sup = make_sup(launches)
    interrupt, hurry = events()
    assert procman.run_names(sup, ["ok", "meh"], interrupt, hurry) == 0
    assert sup.returncode("ok") == 0


def test_program_that_cannot_start_is_a_failure(tmp_path, make_sup):
    bad = procman.Launch(name="bad", argv=(str(tmp_path / "missing"),), env=(), cwd=str(tmp_path))
    sup = make_sup([bad])
    interrupt, hurry = events()
    assert procman.run_names(sup, ["bad"], interrupt, hurry) == 1
    assert sup.returncode("bad") == 127


SCRIPT = """
commands:
  - name: server
    exec: ["${PYTHON}", "-c", "import time; print('serving', flush=True); time.sleep(600)"]
  - name: job
    exec: ["${PYTHON}", "-c", "import sys, time; time.sleep(0.3); sys.exit(${CODE})"]
  - name: window
    exec: ["${PYTHON}", "-c", "import os; print('headless', os.environ.get('SYNTELEOP_HEADLESS'))"]
    headless: skip
  - name: probe
    exec: ["${PYTHON}", "-c", "import os; print('headless', os.environ.get('SYNTELEOP_HEADLESS'))"]
variables: {CODE: 0, WAIT: 5}
groups: [{name: all, include: [server, window, probe, job]}]
scripts:
  - name: run
    steps:
      - start: server
      - wait: server
        until: running
        timeout: 5
      - start: job
      - sleep: 0.05
      - wait: job
        until: exited
        timeout: 5
      - stop: server
  - name: stuck
    steps:
      - start: server
      - wait: server
        timeout: 0.3
"""


@pytest.mark.parametrize("script, code, expected", [("run", 0, 0), ("run", 2, 1), ("stuck", 0, 1)])
def test_script_start_wait_stop(tmp_path, make_sup, script, code, expected):
    config = procman.load_text(SCRIPT, tmp_path / "p.yaml")
    out = io.StringIO()
    launches = procman.resolve(config, {"CODE": str(code)}, {})
    sup = make_sup(launches.values(), out=out)
    interrupt, hurry = events()
    assert procman.run_script(sup, config, script, interrupt, hurry) == expected
    assert not sup.any_active()
    assert "[server]" in out.getvalue()
    # The server (10 minutes of sleep) was stopped: by the script's stop step, or after the timed-out wait.
    assert sup.returncode("server") == -signal.SIGINT
    if script == "run":
        assert sup.returncode("job") == code


def test_headless_skips_and_sets_the_variable(tmp_path, make_sup):
    config = procman.load_text(SCRIPT, tmp_path / "p.yaml")
    out = io.StringIO()
    sup = make_sup(procman.resolve(config, {}, {}, headless=True).values(), out=out)
    interrupt, hurry = events()
    assert procman.run_names(sup, ["window", "probe"], interrupt, hurry) == 0
    assert [name for _, name, _ in sup.history] == ["probe"]
    assert "[probe]  headless 1" in out.getvalue()


# ---------------------------------------------------------------- the command


def polite_and_stubborn(tmp_path, stop_time_allowed: float):
    """A procman config of two commands that each start a sleeping grandchild and write "PID CHILD_PID" to
    `<name>.pids`: `polite` ends on SIGINT after writing `polite.pids.flushed`, `stubborn` ignores SIGINT
    (so only SIGKILL, after stop_time_allowed [s], ends it)."""
    spawner = """
        import os, pathlib, signal, subprocess, sys, time
        if sys.argv[2] == "stubborn":
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        else:
            signal.signal(signal.SIGINT, lambda *_: (pathlib.Path(sys.argv[1] + ".flushed").write_text("1"), sys.exit(0)))
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        pathlib.Path(sys.argv[1]).write_text(f"{os.getpid()} {child.pid}")
        time.sleep(60)
    """
    (tmp_path / "spawner.py").write_text(textwrap.dedent(spawner))
    return write(
        tmp_path,
        f"""
        commands:
          - name: polite
            exec: ["${{PYTHON}}", "spawner.py", "polite.pids", "polite"]
          - name: stubborn
            exec: ["${{PYTHON}}", "spawner.py", "stubborn.pids", "stubborn"]
            stop_time_allowed: {stop_time_allowed:g}
        """,
    )


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_to_up_stops_all_children(tmp_path, sig):
    """`synteleop up` as a subprocess: a signal stops every child and grandchild; none is left."""
    path = polite_and_stubborn(tmp_path, stop_time_allowed=0.5)
    upper = subprocess.Popen(
        [PY, "-m", "synteleop.cli", "up", "--config", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    pids: list[int] = []
    try:
        files = [tmp_path / "polite.pids", tmp_path / "stubborn.pids"]
        assert wait_until(lambda: all(f.exists() and f.read_text() for f in files))
        pids = [int(p) for f in files for p in f.read_text().split()]
        assert all(psutil.pid_exists(p) for p in pids)
        upper.send_signal(sig)
        output, _ = upper.communicate(timeout=15)
        assert upper.returncode == 0, output
        assert wait_until(lambda: all(gone(p) for p in pids)), output
        assert "stubborn: still running after stop, sending SIGKILL" in output
        assert output.index("stubborn: stopping") < output.index("polite: stopping")  # reverse start order
    finally:
        upper.kill()
        upper.communicate(timeout=5)
        kill_pids(pids)


def test_script_through_the_command(tmp_path, capsys):
    path = write(tmp_path, SCRIPT)
    assert cli.main(["up", "--config", str(path), "--script", "run", "-q"]) == 0
    assert "[server] serving" in capsys.readouterr().out  # only the script's commands are in the width
    assert cli.main(["up", "--config", str(path), "--script", "run", "--set", "CODE=4", "-q"]) == 1
    assert cli.main(["up", "--config", str(path), "--script", "nope"]) == 2
    assert cli.main(["up", "--config", str(path), "--script", "run", "server"]) == 2


# ---------------------------------------------------------------- the shipped config

SHIPPED = procman.load(up.SHIPPED_CONFIG)


def test_shipped_config_has_the_product_processes():
    assert {"core", "teleop", "demo"} <= set(SHIPPED.groups)
    assert "demo" in SHIPPED.scripts
    assert SHIPPED.expand(["teleop"])[0] == "logger"
    assert SHIPPED.script_commands("demo") == ["logger", "sim", "retarget", "arm-scripted", "tracker-synthetic"]
    logger = SHIPPED.commands["logger"]
    assert logger.stop_signal == signal.SIGINT and logger.exec[0] == "${BIN_DIR}/lcm-logger"
    for c in SHIPPED.commands.values():
        assert c.host is None
        if c.exec[0] == "${PYTHON}":  # never let Drake download its models
            assert dict(c.env)["SYNTELEOP_DRAKE_MODELS"] == "${SYNTELEOP_DRAKE_MODELS}"


@pytest.mark.parametrize(
    "selection",
    [[name] for name in SHIPPED.groups] + [["--script", name] for name in SHIPPED.scripts],
    ids=lambda s: " ".join(s),
)
def test_shipped_config_resolves(selection, capsys):
    assert cli.main(["up", "--config", str(up.SHIPPED_CONFIG), "--dry-run", "--headless", *selection]) == 0
    out = capsys.readouterr().out
    assert "program not found" not in out
    assert "${" not in out


def test_shipped_logger_program_exists():
    launches = procman.resolve(SHIPPED, {}, {})
    assert up.find_program(launches["logger"]) == str(Path(PY).parent / "lcm-logger")
    assert launches["sim"].argv[:3] == (PY, "-m", "synteleop.cli")


def test_shipped_config_runs_in_the_working_directory_with_the_packaged_scene(tmp_path, monkeypatch):
    """Installed, the config sits in the package: outputs go where `up` runs, the scene comes from the package."""
    monkeypatch.chdir(tmp_path)
    launches = procman.resolve(SHIPPED, {}, {})
    assert {launch.cwd for launch in launches.values()} == {str(tmp_path)}
    sim = launches["sim"].argv
    scene = Path(sim[sim.index("--config") + 1])
    assert scene.is_file() and scene.samefile(DEFAULT_CONFIG_PATH)


def logged(path: Path) -> list[tuple[str, bytes]]:
    """(channel, data) of the events lcm-logger has written to path so far (a partly written last one left out)."""
    events = []
    try:
        for event in lcm.EventLog(str(path), "r"):
            events.append((event.channel, event.data))
    except (OSError, ValueError):
        pass
    return events


def wait_logged(lc: lcm.LCM, path: Path, channel: str) -> bool:
    """Publish `channel` until lcm-logger has written one: it is subscribed, and everything sent before is in."""
    return wait_until(lambda: lc.publish(channel, b"sync") or any(c == channel for c, _ in logged(path)))


def test_shipped_logger_records_and_flushes_on_stop(tmp_path, lcm_url, make_sup):
    """The real lcm-logger command of procman.yaml, on a per-test URL: what was published is in the log,
    which its stop signal closes cleanly (exit 0, every event readable)."""
    launches = procman.resolve(SHIPPED, {"LCM_URL": lcm_url, "LOG_DIR": str(tmp_path / "logs")}, {})
    out = io.StringIO()
    sup = make_sup([launches["logger"]], out=out)
    sup.start(["logger"])
    log = tmp_path / "logs" / "run.lcmlog.00"
    lc = lcm.LCM(lcm_url)
    assert wait_logged(lc, log, "PROCMAN_SYNC"), out.getvalue()
    for i in range(20):
        lc.publish("PROCMAN_TEST", bytes([i]))
    assert wait_logged(lc, log, "PROCMAN_END"), out.getvalue()
    sup.stop(["logger"])
    assert sup.returncode("logger") == 0, out.getvalue()
    events = list(lcm.EventLog(str(log), "r"))
    assert [e.data for e in events if e.channel == "PROCMAN_TEST"] == [bytes([i]) for i in range(20)]


def test_children_get_their_stop_signal_when_up_was_started_with_it_ignored(tmp_path):
    """A shell's background job (`synteleop up &`, CI runners) starts with SIGINT ignored, which exec keeps:
    the supervisor must not pass that on, or every stop would wait for SIGKILL (and lcm-logger would not flush)."""
    code = f"""
        import io, signal, sys, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        from synteleop.tools import procman
        child = "import time; print('ready', flush=True); time.sleep(600)"
        sleeper = procman.Launch(name="sleeper", argv=(sys.executable, "-c", child), env=(),
                                 cwd={str(tmp_path)!r}, stop_time_allowed=60.0)
        out = io.StringIO()
        sup = procman.Supervisor({{"sleeper": sleeper}}, out=out)
        sup.start(["sleeper"])
        deadline = time.monotonic() + 60
        while "ready" not in out.getvalue() and time.monotonic() < deadline:  # the child's interpreter is up
            time.sleep(0.02)
        sup.stop(["sleeper"])
        print("code", sup.returncode("sleeper"), flush=True)
        sup.close()
    """
    result = subprocess.run(py(code), capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    words = result.stdout.split()
    # Ended by its SIGINT; had SIGINT stayed ignored, only the SIGKILL after stop_time_allowed would end it.
    assert int(words[words.index("code") + 1]) == -signal.SIGINT, result.stdout


def test_sigkill_of_up_leaves_no_child_running(tmp_path):
    """`synteleop up` SIGKILLed mid-run: its watchdog stops every child and grandchild (the stubborn one,
    which ignores its stop signal, by SIGKILL after its stop_time_allowed); the logger-like child gets its
    stop signal first, so it can flush."""
    path = polite_and_stubborn(tmp_path, stop_time_allowed=1)
    upper = subprocess.Popen([PY, "-m", "synteleop.cli", "up", "--config", str(path)], cwd=tmp_path,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    pids: list[int] = []
    try:
        files = [tmp_path / "polite.pids", tmp_path / "stubborn.pids"]
        assert wait_until(lambda: all(f.exists() and f.read_text() for f in files), 60)
        pids = [int(p) for f in files for p in f.read_text().split()]
        assert all(psutil.pid_exists(p) for p in pids)
        upper.kill()
        upper.wait(timeout=10)
        assert wait_until(lambda: all(gone(p) for p in pids), 30), [p for p in pids if not gone(p)]
        assert (tmp_path / "polite.pids.flushed").exists(), "the polite child was not given its stop signal"
    finally:
        upper.kill()
        upper.wait(timeout=5)
        kill_pids(pids)
