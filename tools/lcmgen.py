"""Generate the Python bindings of our LCM types with lcm-gen.

The `.lcm` files live in `lcmtypes/` (one type per file, package
`synteleop_lcm`). The generated Python package `lcmtypes/synteleop_lcm/` is
committed; tests/test_lcmtypes.py regenerates it into a temporary folder and
fails if it differs, so the two never drift. Regenerate with:

    .venv/bin/python -m synteleop.tools.lcmgen

`lcmtypes/drake/` mirrors the Drake types on our channels (lcmt_iiwa_*,
lcmt_allegro_*): Python uses the classes in the drake wheel, but lcm-spy needs
Java classes, which the wheel does not ship. `build_jar` compiles every type,
ours and the mirrors, into one jar for lcm-spy's CLASSPATH (built on demand,
never committed).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

LCMTYPES_DIR = Path(__file__).resolve().parent.parent / "lcmtypes"
PACKAGE = "synteleop_lcm"


def lcm_gen_executable() -> str:
    """lcm-gen from the lcm wheel in this environment (falls back to PATH)."""
    beside = Path(sys.executable).parent / "lcm-gen"
    if beside.exists():
        return str(beside)
    found = shutil.which("lcm-gen")
    if not found:
        raise FileNotFoundError("lcm-gen not found; install the project (`make install`)")
    return found


def lcmtypes_dir() -> Path:
    """lcmtypes/ of the checkout; raises FileNotFoundError where the package is installed without it."""
    if not LCMTYPES_DIR.is_dir():
        raise FileNotFoundError(f"no {LCMTYPES_DIR}: the .lcm sources are in a checkout's lcmtypes/, not installed")
    return LCMTYPES_DIR


def our_lcm_files() -> list[Path]:
    """The .lcm files of our own package (Drake's mirrored types are under lcmtypes/drake/)."""
    return sorted(lcmtypes_dir().glob("*.lcm"))


def drake_mirror_files() -> list[Path]:
    return sorted((lcmtypes_dir() / "drake").glob("*.lcm"))


def lcm_jar() -> Path:
    """lcm.jar shipped in the lcm wheel."""
    import lcm

    for base in (Path(lcm.__file__).resolve().parent.parent, Path(sys.prefix) / "lib"):
        for candidate in base.glob("**/share/java/lcm.jar"):
            return candidate
        if (base / "share" / "java" / "lcm.jar").exists():
            return base / "share" / "java" / "lcm.jar"
    raise FileNotFoundError("lcm.jar not found in the lcm wheel")


def build_jar(jar_path: Path) -> Path:
    """Compile Java classes of every type on our channels into jar_path (needs javac and jar)."""
    for tool in ("javac", "jar"):
        if shutil.which(tool) is None:
            raise FileNotFoundError(f"{tool} not found: install a JDK (Debian: default-jdk-headless)")
    jar_path = Path(jar_path)
    jar_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        src, classes = Path(tmp) / "src", Path(tmp) / "classes"
        src.mkdir()
        classes.mkdir()
        files = [*our_lcm_files(), *drake_mirror_files()]
        subprocess.run([lcm_gen_executable(), "--java", "--jpath", str(src), *map(str, files)], check=True)
        sources = [str(p) for p in src.rglob("*.java")]
        subprocess.run(["javac", "-nowarn", "-cp", str(lcm_jar()), "-d", str(classes), *sources], check=True)
        subprocess.run(["jar", "cf", str(jar_path), "-C", str(classes), "."], check=True)
    return jar_path


def generate_python(out_dir: Path, files: list[Path] | None = None, package: str = PACKAGE) -> Path:
    """Run lcm-gen --python for our types (or `files`) into out_dir; returns the package folder."""
    files = our_lcm_files() if files is None else files
    out_dir.mkdir(parents=True, exist_ok=True)
    if files:
        subprocess.run(
            [lcm_gen_executable(), "--python", "--ppath", str(out_dir), *map(str, files)],
            check=True,
        )
    return out_dir / package


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        generated = generate_python(Path(tmp))
        target = LCMTYPES_DIR / PACKAGE
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(generated, target)
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
