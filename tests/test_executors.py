"""tools/executors.py and `synteleop experiment --executor local|ray [--address ADDR]`."""

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from synteleop import cli
from synteleop.tools.allocator import loaded_allocator, mimalloc_path
from synteleop.tools.executors import run_tasks

from .conftest import require, wait_until

SWEEP = ["--operator", "top_grasp", "--objects", "cube_mu0.8", "--conditions", "all,2", "--trials", "2", "--seed", "3"]
TWO_TRIALS = ["--operator", "top_grasp", "--objects", "cube_mu0.8", "--conditions", "2", "--trials", "2", "--seed", "3"]
# How a trial ran, not what it gave: its timings and its worker's C allocator (the pool's and Ray's workers preload
# mimalloc, jobs=1 runs in the driver with glibc's, and their rows and logs must be the same bits).
RUN_KEYS = ("wall_time_s", "cpu_time_s", "allocator")


def _square(x: int) -> int:
    return x * x


def test_local_tasks_in_any_order_and_bad_options():
    assert sorted(run_tasks(_square, range(5), jobs=1)) == [0, 1, 4, 9, 16]
    assert sorted(run_tasks(_square, range(5), jobs=2)) == [0, 1, 4, 9, 16]
    with pytest.raises(ValueError, match="unknown executor"):
        run_tasks(_square, [1], executor="dask")
    with pytest.raises(ValueError, match="--address is for --executor ray"):
        run_tasks(_square, [1], address="127.0.0.1:6379")


def _allocator(_item) -> str:
    return loaded_allocator()


def test_the_pool_workers_preload_mimalloc_unless_told_not_to(monkeypatch, tmp_path, capsys):
    assert mimalloc_path(), "the cmeel-mimalloc wheel is a dependency: make install"
    before = os.environ.get("LD_PRELOAD")
    assert run_tasks(_allocator, range(2), jobs=2) == ["mimalloc", "mimalloc"]
    assert os.environ.get("LD_PRELOAD") == before and loaded_allocator() == "system"  # the driver is as it was
    assert run_tasks(_allocator, range(2), jobs=1) == ["system", "system"]  # jobs=1 runs in this process
    monkeypatch.setenv("SYNTELEOP_ALLOCATOR", "system")
    assert run_tasks(_allocator, range(2), jobs=2) == ["system", "system"]
    monkeypatch.setenv("SYNTELEOP_ALLOCATOR", "jemalloc")
    with pytest.raises(ValueError, match="SYNTELEOP_ALLOCATOR='jemalloc': use one of"):
        run_tasks(_allocator, range(2), jobs=2)
    out = tmp_path / "never"
    assert cli.main(["experiment", *SWEEP, "--out", str(out)]) == 2
    assert "SYNTELEOP_ALLOCATOR='jemalloc'" in capsys.readouterr().err and not out.exists()


def test_executor_options_are_checked_before_any_trial(tmp_path, capsys):
    out = tmp_path / "never"
    assert cli.main(["experiment", *SWEEP, "--address", "auto", "--out", str(out)]) == 2
    assert "--address is for --executor ray" in capsys.readouterr().err
    assert cli.main(["experiment", "--operator", "camera", "--executor", "ray", "--out", str(out)]) == 2
    assert "--executor local" in capsys.readouterr().err
    _require_ray()  # the address is checked once Ray is known to be there
    assert cli.main(["experiment", *SWEEP, "--executor", "ray", "--address", "nowhere", "--out", str(out)]) == 2
    assert "expected HOST:PORT" in capsys.readouterr().err
    with socket.socket() as closed:  # a local port that nothing listens on
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]
    assert (
        cli.main(["experiment", *SWEEP, "--executor", "ray", "--address", f"127.0.0.1:{port}", "--out", str(out)]) == 2
    )
    assert "no Ray cluster answers there" in capsys.readouterr().err
    assert not out.exists()


def _sweep(out: Path, *extra: str, sweep=SWEEP, allocator="mimalloc") -> tuple[list[dict], dict[str, bytes]]:
    """Rows of a small sweep (RUN_KEYS dropped, the allocator checked first) and its logs' bytes by file name."""
    cmd = [sys.executable, "-m", "synteleop.cli", "experiment", *sweep, "--out", str(out), "--json", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert "experiment: 100%" in proc.stderr  # the progress bar ran to the end
    rows = json.loads((out / "results.json").read_text())["trials"]
    assert {row["allocator"] for row in rows} == {allocator}
    for row in rows:
        for key in RUN_KEYS:
            row.pop(key)
        assert Path(row["log"]).parent == out / "logs"  # written where the driver's --out says, on any executor
        row["log"] = Path(row["log"]).name
    logs = {p.name: p.read_bytes() for p in sorted((out / "logs").glob("*.lcmlog"))}
    return rows, logs


def _ray_processes() -> set[str]:
    """ "PID: command line" of Ray's daemons running on this machine (a test compares the set before and after, so
    a Ray of somebody else's is left out of it)."""
    found = set()
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if "raylet" in cmdline or "gcs_server" in cmdline:
                found.add(f"{proc.name}: {cmdline[:120]}")
    return found


def _require_ray() -> None:
    import importlib.util

    require(importlib.util.find_spec("ray") is not None, "Python package ray", "make install (the cluster extra)")


@pytest.mark.slow
def test_ray_gives_the_local_rows_and_logs(tmp_path, drake_models_dir):
    """The same seeds on a Ray of 2 CPUs started for the sweep give bit-identical rows and logs (this host), the
    logs written to the driver's --out; the Ray is gone afterwards."""
    _require_ray()
    before = _ray_processes()
    local_rows, local_logs = _sweep(tmp_path / "local", "--jobs", "2")
    ray_rows, ray_logs = _sweep(tmp_path / "ray", "--jobs", "2", "--executor", "ray")
    key = lambda r: (r["object"], r["condition"], r["trial"])  # noqa: E731
    assert sorted(ray_rows, key=key) == sorted(local_rows, key=key)
    assert len(local_logs) == 4 and ray_logs == local_logs
    assert {r["lifted"] for r in local_rows} == {True, False}  # all DOF lifts the cube, 2 synergies do not
    assert wait_until(lambda: _ray_processes() <= before, 20), _ray_processes() - before


def _ray_start(*args: str) -> subprocess.Popen:
    """`ray start ... --block` of 1 CPU in a session of its own, as a user starts a node."""
    ray = Path(sys.executable).with_name("ray")
    return subprocess.Popen([str(ray), "start", "--num-cpus", "1", "--block", "--disable-usage-stats", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # fmt: skip


def _ray_stop(node: subprocess.Popen) -> None:
    os.killpg(node.pid, signal.SIGINT)  # `ray start --block` stops its daemons on SIGINT (SIGTERM: after 30 s)
    try:
        node.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(node.pid, signal.SIGKILL)
        node.wait(timeout=10)


def _nodes_running(address: str, tasks: int) -> set[str]:
    """The ids of the nodes that ran `tasks` tasks of 1 CPU, each held for 2 s so that none waits for another,
    once the cluster lists `tasks` live nodes (a raylet is up a moment before the cluster schedules on it: in
    one fresh-clone CI run both tasks went to the head)."""
    import ray

    ray.init(address=address, logging_level="ERROR")
    try:
        alive = lambda: sum(1 for node in ray.nodes() if node["Alive"])  # noqa: E731
        assert wait_until(lambda: alive() >= tasks, 60), f"the cluster lists {alive()} live nodes, not {tasks}"

        @ray.remote(num_cpus=1)
        def node_id() -> str:
            import time

            time.sleep(2.0)
            return ray.get_runtime_context().get_node_id()

        return set(ray.get([node_id.remote() for _ in range(tasks)]))
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_ray_runs_on_an_existing_cluster_of_two_nodes(tmp_path, drake_models_dir):
    """`ray start --head` and `ray start --address` as a user does on two machines, here two nodes of 1 CPU each
    on this one (each its own raylet and object store), then `--executor ray --address`: the cluster runs tasks on
    both nodes, and two trials give the local executor's rows and logs; the nodes are stopped by their process
    groups afterwards, leaving no Ray daemon behind."""
    _require_ray()
    before = _ray_processes()
    raylets = lambda: sum("raylet" in p for p in _ray_processes() - before)  # noqa: E731
    port = 20000 + os.getpid() % 20000
    address = f"127.0.0.1:{port}"
    nodes = [_ray_start("--head", "--port", str(port), "--include-dashboard", "false")]
    try:
        assert wait_until(lambda: raylets() == 1, 60), "the head started no raylet"
        nodes.append(_ray_start("--address", address))
        assert wait_until(lambda: raylets() == 2, 60), "the second node started no raylet"
        assert len(_nodes_running(address, 2)) == 2
        ray_rows, ray_logs = _sweep(tmp_path / "cluster", "--executor", "ray", "--address", address, sweep=TWO_TRIALS)
    finally:
        for node in reversed(nodes):
            _ray_stop(node)
    local_rows, local_logs = _sweep(tmp_path / "local", "--jobs", "1", sweep=TWO_TRIALS, allocator="system")
    key = lambda r: (r["object"], r["condition"], r["trial"])  # noqa: E731
    assert sorted(ray_rows, key=key) == sorted(local_rows, key=key)
    assert len(ray_logs) == 2 and ray_logs == local_logs
    assert wait_until(lambda: _ray_processes() <= before, 20), _ray_processes() - before
