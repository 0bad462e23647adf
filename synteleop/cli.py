"""The `synteleop` command: one entry point, one sub-command per job.

Sub-commands are registered lazily (module path + function name) so that
`synteleop --help` stays fast and a sub-command only imports what it needs.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from synteleop.config import ConfigError

# name -> (module, help). Each module defines add_arguments(parser) and run(args) -> int.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("synteleop.tools.demo", "run the main job on the embedded default input"),
    "angles": (
        "synteleop.tools.angles_tool",
        "landmarks -> joint angles -> synergies -> Allegro targets on a video or saved landmarks",
    ),
    "synergies": ("synteleop.tools.synergies_tool", "fit and inspect synergy bases"),
    "roundtrip": ("synteleop.tools.roundtrip_tool", "accuracy of landmarks -> angles on the synthetic hand"),
    "tracker": ("synteleop.processes.tracker", "hand tracker process: camera/video/synthetic -> hand landmarks"),
    "retarget": ("synteleop.processes.retarget", "retargeting process: hand landmarks -> Allegro command"),
    "arm": ("synteleop.processes.arm", "arm commander process: sliders/scripted/wrist -> IK -> iiwa command"),
    "mode": (
        "synteleop.tools.mode",
        "switch the retargeting service's k, projection, retargeter, map or pause; print what it applied",
    ),
    "sim": ("synteleop.processes.sim", "Drake simulation server process (LCM)"),
    "page-shot": ("synteleop.tools.page_shot", "screenshot of the arm's operator page in headless Chromium"),
    "experiment": ("synteleop.tools.experiment", "the grasp-and-lift experiment: objects x synergy conditions"),
    "bench": ("synteleop.tools.bench", "speed benchmarks (printed, never asserted)"),
    "calibrate-map": ("synteleop.tools.calibrate_map", "fit the calibrated human-to-Allegro map (--map calibrated)"),
    "sim-check": ("synteleop.tools.sim_check", "scripted grasp-and-lift check of the Drake simulation"),
    "finger-contacts": ("synteleop.tools.finger_contacts", "finger-finger contact in the sim over the real video"),
    "up": ("synteleop.tools.up", "start the processes of procman.yaml"),
    "spy": ("synteleop.tools.spy", "lcm-spy with every type on our channels"),
    "replay": ("synteleop.tools.replay", "replay an LCM log through a stage or the whole pipeline"),
    "log": ("synteleop.tools.logtool", "inspect LCM logs: info, plot"),
    "export": ("synteleop.tools.export", "export logs as a demonstration dataset"),
    "wrist": ("synteleop.tools.wrist_tool", "the wrist's 6-DoF pose in the camera frame from one camera (solvePnP)"),
    "calibrate-camera": (
        "synteleop.tools.calibrate_camera",
        "checkerboard calibration of a camera from a video -> intrinsics YAML",
    ),
}


def build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = argparse.ArgumentParser(prog="synteleop", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    modules: dict[str, object] = {}
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        # Import only the sub-command that is being run (help lists all of them).
        if name == wanted:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            modules[name] = module
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, modules = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(modules[args.command].run(args) or 0)
    except ConfigError as exc:
        print(f"synteleop {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
