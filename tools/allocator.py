"""The C allocator of the processes that simulate: mimalloc (the cmeel-mimalloc wheel), preloaded.

Drake's discrete step and the message code allocate and free many small blocks every step, and glibc's
heap slows down over a worker's many trials: with mimalloc the default sweep took 44 % less CPU (README,
"The sweep's wall time"). The
allocator changes no result: the same trials give the same bits (tests/test_executors.py compares the
rows and logs of a pool and of Ray, both on mimalloc, with jobs=1's, which runs in the driver on glibc's).

Preloading needs the library in the process from its start (LD_PRELOAD), so it is given to processes
as they are started: the experiment's local worker pool and Ray's workers (tools/executors.py). The live
simulation gains nothing measurable and keeps the system allocator. SYNTELEOP_ALLOCATOR=system keeps
glibc's allocator everywhere.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

# SYNTELEOP_ALLOCATOR: "mimalloc" (the default) or "system" (glibc's).
ALLOCATOR_ENV = "SYNTELEOP_ALLOCATOR"
ALLOCATORS = ("mimalloc", "system")
MIMALLOC_DIST, MIMALLOC_LIB = "cmeel-mimalloc", "libmimalloc.so"


def allocator_problem() -> str:
    """Why SYNTELEOP_ALLOCATOR cannot be used ("" when it can)."""
    allocator = os.environ.get(ALLOCATOR_ENV, "mimalloc")
    if allocator not in ALLOCATORS:
        return f"{ALLOCATOR_ENV}={allocator!r}: use one of {list(ALLOCATORS)}"
    return ""


def worker_preload() -> str:
    """The shared library a sweep's workers preload: mimalloc's path, or "" for the system allocator
    (SYNTELEOP_ALLOCATOR=system, or the cmeel-mimalloc wheel not installed: a warning, and the sweep runs)."""
    if os.environ.get(ALLOCATOR_ENV, "mimalloc") == "system":
        return ""
    path = mimalloc_path()
    if not path:
        log.warning("%s is not installed: the workers use the system allocator (slower)", MIMALLOC_DIST)
    return path


def mimalloc_path() -> str:
    """The installed cmeel-mimalloc wheel's libmimalloc.so ("" when the wheel is not installed)."""
    from importlib import metadata

    try:
        files = metadata.distribution(MIMALLOC_DIST).files or []
    except metadata.PackageNotFoundError:
        return ""
    found = [f.locate() for f in files if f.name == MIMALLOC_LIB]
    return str(found[0]) if found and found[0].exists() else ""


def preload_env(library: str) -> dict[str, str]:
    """The environment that preloads `library` before whatever LD_PRELOAD has now ({} for "")."""
    return {"LD_PRELOAD": " ".join(p for p in (library, os.environ.get("LD_PRELOAD")) if p)} if library else {}


@contextlib.contextmanager
def environment(values: dict[str, str]):
    """Within: os.environ has `values` (for the processes started inside); afterwards, those keys as they were."""
    before = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@functools.cache
def loaded_allocator() -> str:
    """The C allocator of this process: "mimalloc" when libmimalloc is mapped into it, else "system" (fixed at
    the process's start, so read once)."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return "system"
    return "mimalloc" if "libmimalloc" in maps else "system"
