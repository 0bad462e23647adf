"""`synteleop spy`: lcm-spy with every type on our channels (ours and Drake's).

lcm-spy (Java, from the lcm wheel) decodes a channel when a class with the
message's fingerprint is on its CLASSPATH. The lcm wheel ships lcm.jar but no
classes for our types, nor for the Drake types on IIWA_* / ALLEGRO_*: this
command compiles all of them (`synteleop.tools.lcmgen.build_jar`, needs a JDK)
into one jar, cached at out/lcmtypes/synteleop_lcmtypes.jar and rebuilt when a
.lcm file is newer, then starts lcm-spy with lcm.jar and that jar on the
CLASSPATH. `--check` also checks that the type of every pipeline channel
(synteleop.channels.MESSAGE_TYPES, CONTACT_SUMMARY's contact_summary_t among
them) has its class in the jar.

    synteleop spy [--lcm-url URL]      # the lcm-spy window (needs a display)
    synteleop spy --check              # build the jar, check every type's class and every channel's type (headless)
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from synteleop.channels import Channels
from synteleop.lcm_url import DEFAULT_LCM_URL
from synteleop.processes.runtime import add_channels_argument, channels_of
from synteleop.tools import lcmgen

DEFAULT_JAR = Path(__file__).resolve().parent.parent / "out" / "lcmtypes" / "synteleop_lcmtypes.jar"


def lcm_files() -> list[Path]:
    """Every .lcm file compiled into the jar: ours and the mirrored Drake types."""
    return [*lcmgen.our_lcm_files(), *lcmgen.drake_mirror_files()]


def expected_classes(files: list[Path] | None = None) -> list[str]:
    """Class names `package.type` of every struct in the .lcm files (one per file, as lcm-gen names them)."""
    names = []
    for path in lcm_files() if files is None else files:
        text = re.sub(r"//[^\n]*|/\*.*?\*/", "", path.read_text(), flags=re.S)
        package = re.search(r"^\s*package\s+([\w.]+)\s*;", text, flags=re.M)
        prefix = f"{package.group(1)}." if package else ""
        names += [prefix + s for s in re.findall(r"\bstruct\s+(\w+)", text)]
    return sorted(names)


def channel_classes(channels: Channels | None = None) -> dict[str, str]:
    """Each pipeline channel -> the class `package.type` lcm-spy decodes it with (synteleop.channels)."""
    return (channels or Channels()).types()


def jar_is_stale(jar: Path, files: list[Path] | None = None) -> bool:
    """True when the jar is missing or older than any .lcm file."""
    if not jar.exists():
        return True
    built = jar.stat().st_mtime
    return any(f.stat().st_mtime > built for f in (lcm_files() if files is None else files))


def ensure_jar(jar: Path = DEFAULT_JAR, *, rebuild: bool = False) -> tuple[Path, bool]:
    """(the types jar, whether it was (re)built now)."""
    jar = Path(jar)
    if rebuild or jar_is_stale(jar):
        tmp = jar.with_name(jar.name + ".tmp")
        lcmgen.build_jar(tmp)
        os.replace(tmp, jar)  # never leave a half-written jar behind as "fresh"
        return jar, True
    return jar, False


def missing_classes(jar: Path, classes: list[str] | None = None) -> list[str]:
    """The expected classes with no .class entry in the jar."""
    with zipfile.ZipFile(jar) as z:
        entries = set(z.namelist())
    classes = expected_classes() if classes is None else classes
    return [c for c in classes if c.replace(".", "/") + ".class" not in entries]


def javap_check(jar: Path, classes: list[str]) -> list[str]:
    """Classes that javap does not show as LCM types (implementing lcm.lcm.LCMEncodable with a fingerprint)."""
    javap = shutil.which("javap")
    if javap is None:
        return []
    cp = f"{lcmgen.lcm_jar()}{os.pathsep}{jar}"
    out = subprocess.run([javap, "-cp", cp, "-constants", *classes], capture_output=True, text=True, timeout=120)
    bad = []
    for name in classes:
        block = re.search(rf"class {re.escape(name)} .*?\n}}", out.stdout, flags=re.S)
        if block is None or "lcm.lcm.LCMEncodable" not in block.group(0) or "LCM_FINGERPRINT" not in block.group(0):
            bad.append(name)
    return bad


def lcm_spy_executable() -> str:
    """The lcm wheel's lcm-spy shell script (it execs java, so its PID is the JVM's)."""
    import lcm

    real = Path(getattr(lcm, "LCM_BIN_DIR", "")) / "lcm-spy"
    if real.is_file():
        return str(real)
    beside = Path(sys.executable).parent / "lcm-spy"
    if beside.exists():
        return str(beside)
    found = shutil.which("lcm-spy")
    if found is None:
        raise FileNotFoundError("lcm-spy not found; install the project (`make install`)")
    return found


def spy_command(lcm_url: str, jar: Path, extra: list[str] | None = None) -> tuple[list[str], dict[str, str]]:
    """argv and environment of lcm-spy with lcm.jar and the types jar on the CLASSPATH."""
    env = dict(os.environ)
    parts = [str(lcmgen.lcm_jar()), str(jar)]
    if env.get("CLASSPATH"):
        parts.append(env["CLASSPATH"])
    env["CLASSPATH"] = os.pathsep.join(parts)
    return [lcm_spy_executable(), f"--lcm-url={lcm_url}", *(extra or [])], env


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--lcm-url",
        default=os.environ.get("LCM_DEFAULT_URL", DEFAULT_LCM_URL),
        help="LCM provider URL (default: host-local multicast, ttl=0)",
    )
    parser.add_argument("--check", action="store_true", help="only build the jar and check every type's class is in it")
    parser.add_argument("--jar", type=Path, default=DEFAULT_JAR, help=f"types jar (default {DEFAULT_JAR})")
    parser.add_argument("--rebuild", action="store_true", help="rebuild the jar even when it is up to date")
    add_channels_argument(parser)


def run(args: argparse.Namespace) -> int:
    try:
        jar, built = ensure_jar(args.jar, rebuild=args.rebuild)
    except (FileNotFoundError, subprocess.CalledProcessError) as exc:
        print(f"spy: cannot build the types jar: {exc}", file=sys.stderr)
        return 2
    classes = expected_classes()
    print(f"spy: types jar {jar} ({'built now' if built else 'up to date'}), {len(classes)} types", flush=True)
    if args.check:
        missing = missing_classes(jar, classes)
        not_lcm = javap_check(jar, [c for c in classes if c not in missing])
        for name in classes:
            status = "MISSING" if name in missing else "not an LCM type" if name in not_lcm else "ok"
            print(f"  {name}: {status}")
        channels = channel_classes(channels_of(args))
        unknown = {c: n for c, n in channels.items() if n not in classes}
        for channel, name in channels.items():
            print(f"  channel {channel}: {name} {'MISSING' if channel in unknown else 'ok'}")
        if missing or not_lcm or unknown:
            print(f"spy: check FAILED ({len(missing)} missing, {len(not_lcm)} not LCM types, {len(unknown)} channels "
                  "without a type)", file=sys.stderr)  # fmt: skip
            return 1
        print(f"spy: check ok: all {len(classes)} classes present, every channel's type among them")
        return 0
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        print(
            "spy: no display (DISPLAY unset); lcm-spy is a window: run it under xvfb-run or use --check",
            file=sys.stderr,
        )
    argv, env = spy_command(args.lcm_url, jar)
    try:
        return subprocess.call(argv, env=env)
    except KeyboardInterrupt:
        return 130
