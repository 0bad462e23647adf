"""`synteleop experiment`: the published grasp-and-lift protocol, run through the whole pipeline.

    synteleop experiment [--objects KEYS] [--object SPEC ...] [--object-set NAME ...] [--conditions all,1,2,3,4] [--trials N]
                         [--seed S] [--jobs J] [--out DIR]
                         [--operator human|top_grasp|power_grasp|pinch_grasp] [--approach top|side|auto]
                         [--feedback visual|none] [--map coupled|sequenced|calibrated|published|FILE] [--control-row] [--json]

Defaults are the best combination of the ablation (README): the closed-loop
operator (`--feedback visual`), the coupled map (the sequenced map with a
thumb that reads its channel as 2 synergies rebuild it; at k = 1..4 synergies
its refit for k synergies, synteleop.retarget_core.RetargetCore.map_file_in_use),
the top approach. The published protocol is `--feedback none --map published
--approach top`.

Objects: sphere (r 0.04 m) and cube (0.055 m) with mu 0.2 and 0.8, the YCB
mustard bottle (its model's friction), placed as in `sim-check` plus a seeded
uniform offset of up to `--offset` m in x and y. `--object SPEC` (repeatable,
after the --objects keys; see synteleop/object_spec.py) adds one of those keys,
any drake_models YCB model (`ycb:003_cracker_box[,mu=M]`) or a primitive in SI
units (`sphere:r=R,mu=M,mass=KG`, `box:x=X,y=Y,z=Z,mu=M,mass=KG`,
`cylinder:r=R,h=H,mu=M,mass=KG`); a bad spec is a one-line error, exit 2,
before any trial. Such an object rests in its model orientation with its
bounding box centred where the presets stand and is grasped by one rule from
that box, with the sphere preset's clearance for a sphere and the cube
preset's for the rest (sim/objects.py grasp_center_in_hand); results are keyed by the spec
as given. `--object-set NAME` adds a named set of specs (synteleop/object_sets.py: the README's
untuned objects). Conditions: all DOF, 1..4
synergies (default basis, linear projection). Each trial is the whole
pipeline in simulation time (synteleop.tools.deterministic.run_trial): the
operator's landmarks go through the retargeting service's code into the
simulation, the arm follows the published trajectory (start high above the
object, descend, hold, rise), and every message is written to an LCM log.

Operators: `human` plays one real reach-and-grasp movement of the West & Hogan
data (subject and movement drawn per trial, the same draw for every condition
of that trial: a paired design), with MediaPipe-like landmark noise fitted on
the real video; `top_grasp`, `power_grasp`, `pinch_grasp` are scripted
baselines; `camera` guides a live person through the same trials (a prompt in
the terminal and on the arm's Meshcat page, Enter to start each trial), runs
`synteleop up --script trial` per trial (real tracker on the camera, the
trial's k, scene, grasp point, hand turn and approach, the experiment's map and
retargeter, lcm-logger), then measures the grasp, the lift and the
height trace from the trial's log (OBJECT_STATE, CONTACT_SUMMARY, IIWA_STATUS:
synteleop.tools.trial_log, the same definitions as the simulated trials).
`--control-row` adds the published controller (inverse dynamics,
kp 20, kd 5, ki 1) with all DOF. `--approach` is the arm's approach
(synteleop.sim.arm_plan): top (palm down, the default), side (palm beside the
object, thumb up) or auto (side for objects whose visible bounding box is
taller than 1.2x its narrowest horizontal extent, else top); each row
records the approach flown ("auto:side" when auto chose side).

Measures (synteleop.sim.measures): grasp success = at least two digits (the
palm counts) touch the object when the arm starts to rise; lift success = the object ends > 0.1 m above its start and
stays within 0.1 m of the palm during the whole rise. Outputs in --out:
results.csv / results.json (one row per trial), summary.md (rates with Wilson
95 % intervals), heatmap.png, reconstruction.png, traces.png, logs/*.lcmlog.
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from synteleop.lcm_url import private_lcm_url
from synteleop.object_sets import load_object_sets, set_specs
from synteleop.object_spec import PRESETS, ObjectSpecError, parse_object_spec, ycb_names

from .allocator import loaded_allocator
from .executors import EXECUTORS, options_problem

# The published protocol's five objects: key -> (sim/objects.py object_preset, mu).
OBJECTS = PRESETS
CONDITIONS = {"all": 0, "1": 1, "2": 2, "3": 3, "4": 4}
CONTROL = "all_published_controller"


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    object_key: str
    condition: str
    index: int
    seed: int
    operator: str
    controller: str
    time_step: float
    offset_m: float
    out_dir: str
    record: bool
    retargeter: str = "direct"
    map_file: str = ""
    amplitude: float = 1.0
    feedback: str = "none"
    operator_config: str = ""
    approach: str = "top"
    synergy_space: str = "human"
    allegro_basis: str = ""


# The direct map by operator: the human operator plays glove postures, for which the coupled map (the
# calibrated fingers, a two-stage thumb that follows the whole hand's closing) lifts the most (README, the
# ablation); the scripted grasps (top_grasp, ...) were designed as Allegro postures through the published map.
COUPLED_MAP_OPERATORS = ("human",)


def default_map(operator: str) -> str:
    """The --map an operator gets when none is given."""
    return "coupled" if operator in COUPLED_MAP_OPERATORS else "published"


# Result rows keep every TRACE_STRIDE-th sample of a trial's height trace (10 Hz of the 100 Hz status).
TRACE_STRIDE = 10


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95 % interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def trial_rng(seed: int, object_key: str, index: int) -> np.random.Generator:
    """The same draws (offset, movement, noise) for every condition of one trial; the object's
    stream is ObjectSpec.seed_index (a preset's position in OBJECTS, else 5 + crc32 of the spec)."""
    return np.random.default_rng([seed, parse_object_spec(object_key).seed_index, index])


def object_setup(object_key: str):
    """The object's scene config and grasp point (`.object`, `.center_in_hand`): the preset's
    GraspSpec for the five keys, else sim/objects.py's generic rule."""
    from synteleop.sim.objects import object_grasp

    return object_grasp(parse_object_spec(object_key), _base_sim_config().drake_models)


def run_one(spec: TrialSpec) -> dict:
    """Run one trial in this process; returns its result row (with the height trace)."""
    from synteleop.tools.deterministic import run_trial

    rng = trial_rng(spec.seed, spec.object_key, spec.index)
    preset, offset, config, trajectory = _trial_scene(spec, rng)
    close_at = trajectory.wait_s + trajectory.descend_s + trajectory.approach_s + 0.2
    noise_seed = int(rng.integers(2**31))
    operator, movement_id = _trial_operator(spec, rng, close_at, noise_seed, preset.object)
    trial = _trial_config(spec, trajectory, close_at, preset, noise_seed)
    log_path = (
        Path(spec.out_dir) / "logs" / f"{spec.object_key}_{spec.condition}_{spec.index:03d}.lcmlog"
        if spec.record
        else None
    )
    start, cpu_start = time.perf_counter(), time.process_time()
    try:
        server = _simulation(spec, config, preset.object, offset)
        result = run_trial(config, trial, log_path=log_path, operator=operator, server=server, log_status=True)
        error = ""
    except Exception as exc:  # noqa: BLE001 - a failed trial is a result, not a crash of the sweep
        result = {"grasped": False, "lifted": False, "lift_height_m": float("nan"), "max_object_speed": float("nan"),
                  "sim_time_s": 0.0, "landmarks_rejected": 0, "trace": {"t": [], "height": []}}  # fmt: skip
        error = f"{type(exc).__name__}: {exc}"
    run = {"wall_time_s": time.perf_counter() - start, "cpu_time_s": time.process_time() - cpu_start,
           "allocator": loaded_allocator(), "log": str(log_path) if log_path else "", "error": error}  # fmt: skip
    return _row(spec, result, movement_id, trajectory, offset, run)


def _trial_scene(spec: TrialSpec, rng: np.random.Generator):
    """(preset, xy offset [m], SimConfig, TrajectoryConfig) of the trial; draws the offset from rng."""
    from synteleop.sim.arm_plan import protocol_trajectory

    preset = object_setup(spec.object_key)
    offset = rng.uniform(-spec.offset_m, spec.offset_m, 2)
    obj = dataclasses.replace(
        preset.object, xyz=[preset.object.xyz[0] + offset[0], preset.object.xyz[1] + offset[1], preset.object.xyz[2]]
    )
    config = _base_sim_config()
    config.plant = dataclasses.replace(config.plant, time_step=spec.time_step)
    config.controller = dataclasses.replace(config.controller, type=spec.controller)
    config.objects = [obj]
    return preset, offset, config, object_trajectory(protocol_trajectory(), preset, spec.approach, config)


def _trial_operator(spec: TrialSpec, rng: np.random.Generator, close_at: float, noise_seed: int, obj):
    """(SyntheticOperator, movement id or None); a human operator draws its subject and movement from rng (the
    closed-loop one among the subject's movements that suit `obj`'s size and oppose the thumb: rules 7 and 8)."""
    from synteleop import shared
    from synteleop.human_grasps import default_jitter, movement_script
    from synteleop.synthetic_operator import SyntheticOperator, make_script

    if spec.operator != "human":
        return SyntheticOperator(make_script(spec.operator, close_at_s=close_at), noise_m=0.0, dropout=0.0,
                                 seed=noise_seed), None  # fmt: skip
    path = shared.west_hogan_file("X_R2G_bySubject.mat")
    if path is None:
        raise FileNotFoundError("the human operator needs X_R2G_bySubject.mat in the shared folder")
    movements = _movements(str(path))
    subject = int(rng.integers(movements.shape[0]))
    if spec.feedback == "visual":
        config = _operator_config(spec)
        choices = _chosen_movements(movements, subject, obj, config)
        movement = int(choices[int(rng.integers(len(choices)))])
        script = _visual_operator(movements, movements[subject, movement], config, spec)
    else:
        movement = int(rng.integers(movements.shape[1]))
        script = movement_script(
            movements[subject, movement], close_at_s=close_at, grasp_s=2.0, amplitude=spec.amplitude
        )
    operator = SyntheticOperator(script, noise_m=default_jitter(), dropout=0.0, seed=noise_seed)
    return operator, f"s{subject}m{movement}"


def _trial_config(spec: TrialSpec, trajectory, close_at: float, preset, noise_seed: int):
    """The deterministic trial's TrialConfig: the condition's retargeting, the arm path, the grasp point."""
    from synteleop.retarget_core import RetargetConfig
    from synteleop.tools.deterministic import TrialConfig

    retarget = RetargetConfig(
        k=CONDITIONS[spec.condition.split("_")[0]],
        retargeter=spec.retargeter,
        map_file=spec.map_file,
        synergy_space=spec.synergy_space,
        allegro_basis=spec.allegro_basis,
    )
    return TrialConfig(operator_script=spec.operator, close_at_s=close_at, trajectory=trajectory, retarget=retarget,
                       p_HG=list(preset.center_in_hand), seed=noise_seed)  # fmt: skip


def _row(spec: TrialSpec, result: dict, movement_id, trajectory, offset, run: dict) -> dict:
    """The result row of one trial; `run` holds its wall and CPU time [s] (the worker process's CPU time, which
    tells a slow or busy host from a slow trial), the worker's C allocator, log path and error."""
    return {
        "object": spec.object_key,
        "condition": spec.condition,
        "trial": spec.index,
        "operator": spec.operator,
        "movement": movement_id or "",
        "retargeter": spec.retargeter,
        "map": spec.map_file or "published",
        "amplitude": spec.amplitude,
        "feedback": spec.feedback if spec.operator == "human" else "none",
        "operator_amplitude": result.get("operator_amplitude"),
        "operator_thumb_amplitude": result.get("operator_thumb_amplitude"),
        "controller": spec.controller,
        "approach": _approach_label(spec.approach, trajectory),
        "offset_x_m": float(offset[0]),
        "offset_y_m": float(offset[1]),
        "grasped": bool(result["grasped"]),
        "lifted": bool(result["lifted"]),
        "lift_height_m": float(result["lift_height_m"]),
        "max_object_speed": float(result["max_object_speed"]),
        "sim_time_s": float(result["sim_time_s"]),
        "landmarks_rejected": int(result["landmarks_rejected"]),
        **run,
        "final_palm_distance_m": float(result.get("final_palm_distance_m", float("nan"))),
        "trace": row_trace(result["trace"]),
    }


def row_trace(trace: dict) -> dict:
    """A result row's height trace: every TRACE_STRIDE-th sample of a trial's (t [s], height [m])."""
    return {"t": trace["t"][::TRACE_STRIDE], "height": trace["height"][::TRACE_STRIDE]}


def object_trajectory(base, preset, approach: str, sim_config):
    """The arm path `base` (a TrajectoryConfig) flown to the object `preset` (object_setup's): its top-grasp
    turn (hand_yaw) and the approach, with the object's visible box for side and auto."""
    turned = dataclasses.replace(base, top_yaw=float(preset.hand_yaw))
    return _approach_trajectory(turned, approach, preset.object, sim_config)


def _approach_trajectory(trajectory, approach: str, obj, sim_config):
    """The trajectory with the approach and, for side/auto, the object's visible bounding box."""
    trajectory = dataclasses.replace(trajectory, approach=approach)
    if approach == "top":
        return trajectory
    from synteleop.sim.scene import visible_box

    return trajectory.with_object_box(*visible_box(obj, sim_config.drake_models))


def _approach_label(approach: str, trajectory) -> str:
    """The approach flown: top, side, or auto:top / auto:side (what auto chose)."""
    chosen = trajectory.chosen_approach()
    return f"auto:{chosen}" if approach == "auto" else chosen


def _operator_config(spec: TrialSpec):
    """The closed-loop operator's config: --operator-config, or the packaged one."""
    from synteleop.config import load_config, packaged
    from synteleop.visual_operator import VisualFeedbackConfig

    return load_config(VisualFeedbackConfig, spec.operator_config or packaged(OPERATOR_CONFIG))


def _chosen_movements(movements: np.ndarray, subject: int, obj, config) -> list[int]:
    """Rules 7 and 8 of the closed-loop operator (config: its VisualFeedbackConfig): the subject's movements
    that suit `obj`'s size (choose_by_size) and turn the thumb toward opposition (choose_opposed); rule 7's
    alone if none passes both, all if none passes rule 7."""
    every = list(range(movements.shape[1]))
    sized = _sized_movements(movements, subject, obj) if config.choose_by_size else every
    if not config.choose_opposed:
        return sized
    turns = _thumb_turns(movements)[subject]
    return [k for k in sized if turns[k] > config.opposed_rad] or sized


def _sized_movements(movements: np.ndarray, subject: int, obj) -> list[int]:
    """Rule 7: the subject's movements whose hand ends at least as open as `obj` is wide (all if none does)."""
    from synteleop.sim.objects import visible_width

    width = visible_width(obj, _base_sim_config().drake_models)
    fitting = [int(k) for k in np.flatnonzero(_apertures(movements)[subject] >= width)]
    return fitting or list(range(movements.shape[1]))


def _visual_operator(movements: np.ndarray, movement: np.ndarray, config, spec: TrialSpec):
    """The closed-loop operator (synteleop.visual_operator) playing one recorded movement, within the
    glove data's joint ranges over all subjects."""
    from synteleop.human_grasps import rezero
    from synteleop.visual_operator import VisualFeedbackOperator

    lower, upper = _ranges(movements)
    operator = VisualFeedbackOperator(rezero(movement), config, lower, upper)
    operator.amplitude = spec.amplitude
    return operator


OPERATOR_CONFIG = "operator_visual.yaml"
_DERIVED: dict = {}


def _derived(function, movements: np.ndarray):
    """function(movements), computed once per worker (the movements are _movements' cached array)."""
    key = (function.__name__, id(movements))
    if key not in _DERIVED:
        _DERIVED[key] = function(movements)
    return _DERIVED[key]


def _ranges(movements: np.ndarray):
    """(lower, upper) human joint ranges [rad] over all movements (human_grasps.human_ranges)."""
    from synteleop.human_grasps import human_ranges

    return _derived(human_ranges, movements)


def _apertures(movements: np.ndarray) -> np.ndarray:
    """(subjects, movements) final grip apertures [m] (human_grasps.final_apertures)."""
    from synteleop.human_grasps import final_apertures

    return _derived(final_apertures, movements)


def _thumb_turns(movements: np.ndarray) -> np.ndarray:
    """(subjects, movements) thumb turns toward opposition [rad] (human_grasps.thumb_turns)."""
    from synteleop.human_grasps import thumb_turns

    return _derived(thumb_turns, movements)


_SIMULATIONS: dict = {}
_SIM_CONFIG: list = []


def _base_sim_config():
    """A fresh copy of the default scene config, parsed once per worker."""
    import copy

    from synteleop.sim.config import load_sim_config

    if not _SIM_CONFIG:
        _SIM_CONFIG.append(load_sim_config())
    return copy.deepcopy(_SIM_CONFIG[0])


def _simulation(spec: TrialSpec, config, base_object, offset: np.ndarray):
    """This worker's simulation of the trial's scene (object preset, controller, step), reset and with
    the object moved by the trial's offset; built on first use. Reusing it saves the ~0.6 s build per
    trial and changes nothing (tests/test_experiment.py checks a reused run against a new build)."""
    from synteleop.sim.server import build_simulation

    key = (spec.object_key, spec.controller, spec.time_step)
    if key not in _SIMULATIONS:
        built = dataclasses.replace(config, objects=[base_object])
        _SIMULATIONS.clear()  # one scene per worker at a time: trials come grouped by scene
        _SIMULATIONS[key] = build_simulation(built, command_source="queue")
    server = _SIMULATIONS[key]
    server.reset({base_object.name: (float(offset[0]), float(offset[1]), 0.0)})
    return server


_MOVEMENTS: dict = {}


def _movements(path: str):
    if path not in _MOVEMENTS:
        from synteleop.human_grasps import load_movements

        _MOVEMENTS[path] = load_movements(path)
    return _MOVEMENTS[path]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--objects", help=f"comma-separated, from {list(OBJECTS)} (default: all five, unless --object is given)"
    )
    parser.add_argument(
        "--object", action="append", default=[], metavar="SPEC",
        help="repeatable: a key above, ycb:NAME[,mu=M] (a drake_models/ycb model), sphere:r=R,mu=M,mass=KG, "
             "box:x=X,y=Y,z=Z,mu=M,mass=KG or cylinder:r=R,h=H,mu=M,mass=KG (m, kg)",
    )  # fmt: skip
    parser.add_argument(
        "--object-set", action="append", default=[], metavar="NAME",
        help="repeatable: a named set of specs from synteleop/config/object_sets.yaml (the README's "
             "untuned objects; python -m synteleop.object_sets lists them), added after the --object specs",
    )  # fmt: skip
    parser.add_argument("--conditions", default="all,1,2,3,4", help="comma-separated: all (all DOF), 1, 2, 3, 4")
    parser.add_argument("--trials", type=int, default=10, help="trials per object and condition")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--jobs", type=int, default=min(2, os.cpu_count() or 1),
        help="parallel processes (local; with 2 or more they preload mimalloc as their C allocator, as Ray's workers "
        "do; SYNTELEOP_ALLOCATOR=system keeps glibc's), or the CPUs of the Ray cluster started for the sweep "
        "(--executor ray)",
    )  # fmt: skip
    parser.add_argument(
        "--executor", default="local", choices=EXECUTORS,
        help="local: this machine's processes; ray: one Ray task per trial, on a Ray started here or, with "
             "--address, an existing cluster (pip install 'synergy-teleop[cluster]')",
    )  # fmt: skip
    parser.add_argument("--address", help="--executor ray: an existing cluster's address (HOST:PORT, or auto)")
    parser.add_argument("--out", default="out/experiment")
    parser.add_argument(
        "--operator", default="human", choices=["human", "top_grasp", "power_grasp", "pinch_grasp", "camera"]
    )
    parser.add_argument("--control-row", action="store_true", help="add the published controller with all DOF")
    parser.add_argument(
        "--approach", default="top", choices=["top", "side", "auto"],
        help="arm approach: top (palm down, the default), side (palm beside the object, thumb up), "
        "auto (side for objects taller than 1.2x their narrowest width, else top)",
    )  # fmt: skip
    parser.add_argument(
        "--retargeter", default="direct", choices=["direct", "vector", "dexpilot"],
        help="direct: the published map (k = human synergies); vector/dexpilot: optimisation (k = Allegro synergies)",
    )  # fmt: skip
    parser.add_argument(
        "--amplitude",
        type=float,
        default=1.0,
        help="human operator: scale of each recorded movement's excursion (1: as recorded)",
    )
    parser.add_argument(
        "--feedback", default="visual", choices=["visual", "none"],
        help="human operator: visual (default) = a person watching the operator page closes the loop (contacts, "
             "forces, slip, arm phase) and plays a recorded movement that ends at least as open as the object is "
             "wide and turns the thumb toward opposition (synteleop/visual_operator.py); none = a recorded movement "
             "drawn at random, played open loop",
    )  # fmt: skip
    parser.add_argument(
        "--operator-config", help=f"--feedback visual: the operator's parameters (default config/{OPERATOR_CONFIG})"
    )
    parser.add_argument(
        "--map", default=None,
        help="direct retargeter: coupled (config/allegro_map_coupled.yaml: the calibrated fingers and a "
             "thumb that tucks, then turns in, as the whole hand closes; the default for the human operator), "
             "sequenced (the same thumb driven by the CMC abduction alone; for both, with 1-4 synergies, their "
             "refit for them, allegro_map_<name>_k<K>.yaml), calibrated "
             "(config/allegro_map_calibrated.yaml, fitted to the glove postures), published "
             "(config/allegro_map.yaml, the published protocol's, and the default for the scripted grasps, "
             "which were designed through it), or a map YAML",
    )  # fmt: skip
    parser.add_argument(
        "--synergy-space", default="human", metavar="human|allegro",
        help="direct retargeter: k synergies of the 20 human angles (human, default) or of the 16 Allegro "
             "targets after the map (allegro, the --basis of synteleop synergies fit-logs)",
    )  # fmt: skip
    parser.add_argument("--basis", help="--synergy-space allegro: the Allegro basis JSON")
    parser.add_argument(
        "--time-step", type=float, default=0.002, help="plant step [s] (2 ms: all sim-check objects lift)"
    )
    parser.add_argument("--offset", type=float, default=0.01, help="largest random object offset in x and y [m]")
    parser.add_argument("--no-logs", action="store_true", help="do not record an LCM log per trial")
    parser.add_argument(
        "--json", action="store_true", help="last line: JSON with lift_rate, grasp_rate, wall_time_s, cpu_time_s"
    )
    parser.add_argument("--camera", default="0", help="--operator camera: camera index (or a video file, for tests)")
    parser.add_argument(
        "--no-wait", action="store_true", help="--operator camera: do not wait for Enter between trials"
    )
    parser.add_argument(
        "--fit-jitter", metavar="VIDEO_OR_NPZ", help="fit the landmark noise model and write it, then exit"
    )


def run(args: argparse.Namespace) -> int:
    if args.fit_jitter:
        return _fit_jitter(args.fit_jitter)
    given = args.object or args.object_set
    keys = [o.strip() for o in (args.objects or ("" if given else ",".join(OBJECTS))).split(",") if o.strip()]
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    bad = [o for o in keys if o not in OBJECTS] + [c for c in conditions if c not in CONDITIONS]
    if bad:
        print(f"synteleop experiment: unknown objects/conditions {bad} (other objects: --object SPEC)", file=sys.stderr)
        return 2
    executor_error = check_executor(args.executor, args.address, args.operator)
    if executor_error:
        print(f"synteleop experiment: {executor_error}", file=sys.stderr)
        return 2
    try:
        sets = load_object_sets() if args.object_set else {}
        objects = resolve_objects(keys, args.object + [s for name in args.object_set for s in set_specs(name, sets)])
        basis_file = check_synergy_space(args.synergy_space, args.basis, args.retargeter, conditions)
    except (ObjectSpecError, RuntimeError, ValueError, FileNotFoundError) as exc:
        print(f"synteleop experiment: {exc}", file=sys.stderr)
        return 2
    args.map = args.map or default_map(args.operator)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.operator == "camera":
        return _run_camera(args, objects, conditions, out, basis_file)
    specs = [TrialSpec(o, c, i, args.seed, args.operator, "pd", args.time_step, args.offset, str(out), not args.no_logs,
                       args.retargeter, args.map or "", args.amplitude, args.feedback, args.operator_config or "",
                       args.approach, args.synergy_space, basis_file)
             for o in objects for c in conditions for i in range(args.trials)]  # fmt: skip
    if args.control_row:
        specs += [TrialSpec(o, CONTROL, i, args.seed, args.operator, "inverse_dynamics", args.time_step, args.offset,
                            str(out), not args.no_logs, args.retargeter, args.map or "", args.amplitude, args.feedback,
                            args.operator_config or "", args.approach, args.synergy_space, basis_file)
                  for o in objects for i in range(args.trials)]  # fmt: skip
    start = time.perf_counter()
    rows = _run_all(specs, args.jobs, args.executor, args.address)
    wall = time.perf_counter() - start
    rows.sort(key=lambda r: (_object_order(r["object"], objects), r["condition"], r["trial"]))
    summary = summarise(rows, objects, conditions + ([CONTROL] if args.control_row else []))
    summary["wall_time_s"] = wall
    summary["cpu_time_s"] = sum(r["cpu_time_s"] for r in rows)
    summary["trials"] = len(rows)
    summary["allocators"] = dict(sorted(collections.Counter(r["allocator"] for r in rows).items()))
    summary["landmarks_rejected"] = sum(r["landmarks_rejected"] for r in rows)
    summary["command"] = "synteleop experiment " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else [])
    write_outputs(out, rows, summary, objects)
    print_table(summary, objects)
    print(f"{len(rows)} trials in {wall:.0f} s ({len(rows) / wall * 60:.1f} trials/min, {args.jobs} jobs; "
          f"{_cpu_note(summary['cpu_time_s'], len(rows), summary['allocators'])}); results in {out}")  # fmt: skip
    print(f"landmarks frames rejected (NaN/inf or degenerate hand, held as lost): {summary['landmarks_rejected']}")
    failed = [r for r in rows if r["error"]]
    if failed:
        kinds = sorted({r["error"] for r in failed})
        print(f"synteleop experiment: {len(failed)} of {len(rows)} trials raised and are left out of the rates: "
              + "; ".join(kinds[:3]), file=sys.stderr)  # fmt: skip
    if args.json:
        print(json.dumps({"lift_rate": summary["lift_rate"], "grasp_rate": summary["grasp_rate"], "wall_time_s": wall,
                          "cpu_time_s": summary["cpu_time_s"], "errors": len(failed),
                          "landmarks_rejected": summary["landmarks_rejected"]}))  # fmt: skip
    return 1 if failed else 0


def _cpu_note(cpu_s: float, trials: int, allocators: dict[str, int]) -> str:
    """The sweep's CPU time in words, with the workers' allocators (name -> trials): the same trials cost more of it
    on a slower or busier host, and more with the system allocator (tools/allocator.py)."""
    if not trials:
        return "no trial ran"
    return f"CPU {cpu_s:.0f} s in the trials, {cpu_s / trials:.2f} s a trial, {'/'.join(allocators)} allocator"


def check_executor(executor: str, address: str | None, operator: str) -> str:
    """Why the executor options cannot run ("" when they can), before any trial."""
    if operator == "camera" and executor != "local":
        return "camera trials run here, with the person at the camera (--executor local)"
    return options_problem(executor, address)


def check_synergy_space(space: str, basis: str | None, retargeter: str, conditions: list[str]) -> str:
    """The Allegro basis file (absolute path; "" for the human space), checked before any trial:
    space human|allegro, a readable 16-joint basis with enough synergies, the direct retargeter."""
    from synteleop.retarget_core import RetargetConfig, load_allegro_space

    if space == "human":
        if basis:
            raise ValueError("--basis is for --synergy-space allegro")
        return ""
    k = max(CONDITIONS[c] for c in conditions)
    if space == "allegro" and not basis:
        raise ValueError("--synergy-space allegro needs --basis FILE (synteleop synergies fit-logs --out FILE)")
    path = str(Path(basis).resolve()) if basis else ""
    if path and not Path(path).is_file():
        raise FileNotFoundError(f"--basis: no such file: {basis}")
    load_allegro_space(RetargetConfig(k=k, retargeter=retargeter, synergy_space=space, allegro_basis=path))
    return path


def resolve_objects(keys: list[str], specs: list[str]) -> list[str]:
    """The --objects keys then the --object specs, as given and without repeats; every spec is
    parsed (ycb names checked against the drake_models folder) so a bad one fails before any trial."""
    objects = list(dict.fromkeys(keys + list(specs)))
    available = _ycb_available() if any(o.partition(":")[0].strip() == "ycb" for o in objects) else None
    for o in objects:
        parse_object_spec(o, available)
    return objects


def _ycb_available() -> list[str]:
    """The model names in drake_models/ycb (the configured local folder, else Drake's own copy)."""
    from synteleop.drake_models import DrakeModelsError, resolve_models_dir

    try:
        path = resolve_models_dir(_base_sim_config().drake_models)
    except DrakeModelsError as exc:
        raise RuntimeError(str(exc)) from None
    if path is None:
        from pydrake.multibody.parsing import PackageMap

        path = Path(PackageMap().GetPath("drake_models"))
    return ycb_names(path)


def _object_order(key: str, objects: list[str]) -> tuple[int, int]:
    """Row order: the presets in OBJECTS order (as before --object), then the others as given."""
    return (list(OBJECTS).index(key), 0) if key in OBJECTS else (len(OBJECTS), objects.index(key))


def _run_all(specs, jobs: int, executor: str = "local", address: str | None = None) -> list[dict]:
    """Every trial on the executor (tools/executors.py), with one progress bar. Under Ray a trial writes its
    log in the worker's own temporary folder and sends it back with its row; it is written here, to the path
    the local executor writes it to, so both give the same rows and files."""
    from .executors import run_tasks

    if executor == "local":
        return run_tasks(run_one, specs, jobs=jobs, desc="experiment", unit="trial")
    rows = []
    for row, log_bytes in run_tasks(run_one_portable, specs, jobs=jobs, executor=executor, address=address,
                                    desc="experiment", unit="trial"):  # fmt: skip
        if row["log"]:
            path = Path(row["log"])
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(log_bytes)
        rows.append(row)
    return rows


def run_one_portable(spec: TrialSpec) -> tuple[dict, bytes]:
    """run_one on a machine that need not share the driver's files: (its row with the driver's log path,
    the log's bytes; b"" without a log)."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="synteleop-trial-") as tmp:
        row = run_one(dataclasses.replace(spec, out_dir=tmp))
        log_bytes = Path(row["log"]).read_bytes() if row["log"] and Path(row["log"]).exists() else b""
    if row["log"]:
        row["log"] = str(Path(spec.out_dir) / "logs" / Path(row["log"]).name)
    return row, log_bytes


def summarise(rows: list[dict], objects: list[str], conditions: list[str]) -> dict:
    lift, grasp, table = {}, {}, []
    for o in objects:
        lift[o], grasp[o] = {}, {}
        for c in conditions:
            cell = [r for r in rows if r["object"] == o and r["condition"] == c]
            # A trial that raised is not a failed grasp: it is reported and left out of the rates.
            sel = [r for r in cell if not r.get("error")]
            if not sel:
                continue
            n, nl = len(sel), sum(r["lifted"] for r in sel)
            # A live (camera) trial whose log has no contact summary has grasp None: not counted.
            ng = sum(bool(r["grasped"]) for r in sel)
            lift[o][c], grasp[o][c] = nl / n, (ng / n if all(r["grasped"] is not None for r in sel) else None)
            table.append({"object": o, "condition": c, "n": n, "grasped": ng, "lifted": nl,
                          "grasp_measured": grasp[o][c] is not None,
                          "grasp_ci": wilson(ng, n), "lift_ci": wilson(nl, n),
                          "errors": len(cell) - n})  # fmt: skip
    return {"lift_rate": lift, "grasp_rate": grasp, "table": table, "conditions": conditions}


def print_table(summary: dict, objects: list[str]) -> None:
    conds = summary["conditions"]
    width = max([14] + [len(o) + 1 for o in objects])  # a spec is printed whole
    print("lift success rate [Wilson 95% CI] (grasp success rate)")
    print(f"{'object':{width}s}" + "".join(f"{c:>26s}" for c in conds))
    for o in objects:
        cells = []
        for c in conds:
            row = next((t for t in summary["table"] if t["object"] == o and t["condition"] == c), None)
            if row is None:
                cells.append(f"{'-':>26s}")
                continue
            lo, hi = row["lift_ci"]
            cells.append(
                f"{row['lifted'] / row['n']:>6.0%} [{lo:.2f},{hi:.2f}] ({row['grasped'] / row['n']:.0%})".rjust(26)
            )
        print(f"{o:{width}s}" + "".join(cells))


def write_outputs(out: Path, rows: list[dict], summary: dict, objects: list[str]) -> None:
    fields = [k for k in rows[0] if k != "trace"] if rows else []
    with (out / "results.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r[k] for k in fields})
    (out / "results.json").write_text(
        json.dumps({"summary": summary, "trials": [{k: r[k] for k in fields} for r in rows]}, indent=1)
    )
    lines = [
        "| object | condition | n | grasp rate [95% CI] | lift rate [95% CI] |",
        "| --- | --- | ---: | --- | --- |",
    ]
    for t in summary["table"]:
        grasp = (f"{t['grasped'] / t['n']:.0%} [{t['grasp_ci'][0]:.2f}, {t['grasp_ci'][1]:.2f}]"
                 if t.get("grasp_measured", True) else "not measured")  # fmt: skip
        lines.append(f"| {t['object']} | {t['condition']} | {t['n']} | {grasp} | {t['lifted'] / t['n']:.0%} "
                     f"[{t['lift_ci'][0]:.2f}, {t['lift_ci'][1]:.2f}] |")  # fmt: skip
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    _plots(out, rows, summary, objects)


def _setup_label(rows: list[dict]) -> str:
    """Operator, retargeter, map and amplitude of the trials (what the plots compare)."""
    first = rows[0] if rows else {}
    label = f"operator {first.get('operator', '?')}, feedback {first.get('feedback', 'none')}, retargeter {first.get('retargeter', '?')}"
    if first.get("retargeter") == "direct":
        label += f", map {Path(str(first.get('map', 'published'))).stem}"
    if first.get("amplitude", 1.0) != 1.0:
        label += f", amplitude {first['amplitude']:g}"
    return label


def _plots(out: Path, rows: list[dict], summary: dict, objects: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = summary["conditions"]
    for measure in ("lift_rate", "grasp_rate"):
        cells = [[summary[measure][o].get(c) for c in conds] for o in objects]
        grid = np.array([[np.nan if v is None else v for v in row] for row in cells], dtype=float)
        fig, ax = plt.subplots(figsize=(1.3 * len(conds) + 3.5, 0.6 * len(objects) + 1.8))
        im = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(conds)), [c.replace("_", "\n") for c in conds])
        ax.set_yticks(range(len(objects)), objects)
        ax.set_xlabel("condition: all DOF, or k synergies")
        for i in range(len(objects)):
            for j in range(len(conds)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.0%}", ha="center", va="center", color="w" if grid[i, j] < 0.6 else "k")
        ax.set_title(f"{measure.replace('_', ' ')}, {len(rows)} trials\n{_setup_label(rows)}", fontsize=10)
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        fig.savefig(out / ("heatmap.png" if measure == "lift_rate" else "heatmap_grasp.png"), dpi=100)
        plt.close(fig)
    fig, axes = plt.subplots(1, len(objects), figsize=(4 * len(objects), 3.5), squeeze=False)
    for ax, o in zip(axes[0], objects, strict=True):
        for c in conds:
            sel = [r for r in rows if r["object"] == o and r["condition"] == c][:3]
            for k, r in enumerate(sel):
                ax.plot(r["trace"]["t"], r["trace"]["height"], lw=1, alpha=0.8, label=c if k == 0 else None)
        ax.set_title(o)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("object height change [m]")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "traces.png", dpi=100)
    plt.close(fig)
    _reconstruction_plot(out)


def _reconstruction_plot(out: Path) -> None:
    """Synergy reconstruction RMSE vs k of the human operator's movements (default basis)."""
    import matplotlib.pyplot as plt

    from synteleop import shared
    from synteleop.human_grasps import rezero
    from synteleop.synergies import default_basis, reconstruction_rmse

    path = shared.west_hogan_file("X_R2G_bySubject.mat")
    if path is None:
        return
    moves = _movements(str(path))
    angles = np.concatenate([rezero(m) for m in moves.reshape(-1, *moves.shape[2:])])
    basis = default_basis()
    ks = list(range(0, 9))
    fig, ax = plt.subplots(figsize=(6, 4))
    for mode in ("linear", "centred"):
        err = reconstruction_rmse(basis, angles, ks, mode)
        ax.plot(ks, [np.degrees(err[k]) for k in ks], "o-", label=mode)
    ax.set_xlabel("synergies k (0 = all DOF)")
    ax.set_ylabel("RMSE [deg]")
    ax.set_title("operator angles (West & Hogan movements, re-zeroed)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "reconstruction.png", dpi=100)
    plt.close(fig)


def _run_camera(args, objects: list[str], conditions: list[str], out: Path, basis_file: str) -> int:
    """Guide a live operator through the trials: one `synteleop up --script trial` per trial, its arm
    flying the trial's grasp (camera_trajectory) and its retargeting the experiment's (camera_retarget_config)."""
    import subprocess

    import yaml

    trials = [(o, c, i) for i in range(args.trials) for o in objects for c in conditions]
    rows = []
    url = private_lcm_url(f"camera-trials:{os.getpid()}")
    (out / "trials").mkdir(parents=True, exist_ok=True)
    retarget = out / "trials" / "retarget.yaml"
    retarget.write_text(
        yaml.safe_dump(camera_retarget_config(args.retargeter, args.map, args.synergy_space, basis_file))
    )
    for n, (o, c, i) in enumerate(trials, start=1):
        name = f"{o}_{c}_{i:03d}"
        offset = trial_rng(args.seed, o, i).uniform(-args.offset, args.offset, 2)
        scene, arm, trajectory = _camera_trial_files(out / "trials", name, object_setup(o), offset, args.approach)
        label = "all DOF" if c == "all" else f"{c} synerg{'y' if c == '1' else 'ies'}"
        prompt = f"Trial {n}/{len(trials)}: {o}, {label}. Close your hand on it when the arm stops above it."
        print(
            f"\n{prompt}\nHold your open hand in front of the camera; keep it closed while the arm rises.", flush=True
        )
        if not args.no_wait:
            input("Press Enter to start the trial... ")
        summary_file = out / "trials" / f"{name}.json"
        for stale in (out / "logs").glob(f"{name}.lcmlog*"):
            stale.unlink()  # lcm-logger -i would write NAME.01 beside an old NAME.00: one log per trial
        argv = [sys.executable, "-m", "synteleop.cli", "up", "--script", "trial", "-q",
                "--set", f"LCM_URL={url}", "--set", f"SIM_CONFIG={scene.resolve()}",
                "--set", f"K={CONDITIONS[c]}", "--set", f"CAMERA={args.camera}", "--set", f"PROMPT={prompt}",
                "--set", f"LOG_DIR={(out / 'logs').resolve()}", "--set", f"LOG_FILE={(out / 'logs' / name).resolve()}.lcmlog",
                "--set", f"SIM_SUMMARY={summary_file.resolve()}", "--set", "MESHCAT=on",
                "--set", f"ARM_CONFIG={arm.resolve()}", "--set", f"RETARGET_CONFIG={retarget.resolve()}"]  # fmt: skip
        start = time.perf_counter()
        code = subprocess.call(argv)
        sim = json.loads(summary_file.read_text()) if summary_file.exists() else {}
        row = {"object": o, "condition": c, "trial": i, "operator": "camera", "movement": "",
               "retargeter": args.retargeter, "map": args.map, "controller": "pd",
               "approach": _approach_label(args.approach, trajectory),
               "offset_x_m": float(offset[0]), "offset_y_m": float(offset[1]), "max_object_speed": float("nan"),
               "sim_time_s": float(sim.get("sim_time_s", 0.0)), "wall_time_s": time.perf_counter() - start,
               "log": str(out / "logs" / name) + ".lcmlog*", "error": "" if code == 0 else f"synteleop up exited {code}"}  # fmt: skip
        row.update(camera_verdict(out / "logs" / f"{name}.lcmlog", scene, sim, trajectory.rise_start))
        rows.append(row)
        write_outputs(out, rows, summarise(rows, objects, conditions), objects)  # nothing lost if a later trial fails
        grasp = {True: "grasped", False: "not grasped", None: "grasp not measured"}[rows[-1]["grasped"]]
        print(
            f"-> {'LIFTED' if rows[-1]['lifted'] else 'not lifted'} (rose {rows[-1]['lift_height_m']:.3f} m; {grasp})"
        )
    summary = summarise(rows, objects, conditions)
    write_outputs(out, rows, summary, objects)
    print_table(summary, objects)
    return 0


def _camera_trial_files(folder: Path, name: str, preset, offset, approach: str):
    """(scene YAML, arm config YAML, TrajectoryConfig) of one live trial, written to `folder`: the object
    moved by the trial's xy `offset` [m], and the arm flying camera_trajectory to the preset's grasp point."""
    import yaml

    obj = dataclasses.asdict(preset.object)
    obj["xyz"] = [float(obj["xyz"][0] + offset[0]), float(obj["xyz"][1] + offset[1]), float(obj["xyz"][2])]
    scene = folder / f"{name}.yaml"
    scene.write_text(yaml.safe_dump({"objects": [obj]}))
    trajectory = camera_trajectory(preset, approach)
    arm = folder / f"{name}_arm.yaml"
    arm.write_text(yaml.safe_dump({"p_HG": [float(v) for v in preset.center_in_hand],
                                   "trajectory": dataclasses.asdict(trajectory)}))  # fmt: skip
    return scene, arm, trajectory


def camera_trajectory(preset, approach: str):
    """The arm path of a live trial of the object `preset` (object_setup's): object_trajectory, as the
    simulated trials fly it, at the arm commander's own, slower pace (the default TrajectoryConfig: time
    for a person to watch and close). The trial's arm config is this path and p_HG = center_in_hand."""
    from synteleop.sim.arm_plan import TrajectoryConfig

    return object_trajectory(TrajectoryConfig(), preset, approach, _base_sim_config())


def camera_retarget_config(retargeter: str, map_name: str, synergy_space: str, basis_file: str) -> dict:
    """The retargeting service's config (retarget_core.RetargetConfig, as YAML data) for live trials: the
    experiment's --retargeter, --map, --synergy-space and --basis (k comes per trial from --k)."""
    basis = str(Path(basis_file).resolve()) if basis_file else ""
    return {
        "retargeter": retargeter,
        "map_file": map_name or "",
        "synergy_space": synergy_space,
        "allegro_basis": basis,
    }


def camera_verdict(log_stem: Path, scene: Path, sim_summary: dict, rise_start_s: float) -> dict:
    """A live trial's grasped, lifted, lift height and height trace, measured from its log with the
    experiment's definitions (tools.trial_log; the rise starts at rise_start_s [s] after the arm starts, the
    trial arm's trajectory); the simulation's end-of-run summary (lift only, from the final palm distance)
    when the log cannot give them, with the reason in `verdict`."""
    from synteleop.sim.config import load_sim_config

    from .trial_log import TrialLogError, log_files, measure

    files = log_files(log_stem)
    try:
        if not files:
            raise TrialLogError(f"no log {log_stem} or {log_stem}.NN")
        measured = measure(files, load_sim_config(str(scene)), rise_start_s)
        keys = ("grasped", "lifted", "lift_height_m", "final_palm_distance_m")
        return {**{k: measured[k] for k in keys}, "trace": row_trace(measured["trace"]), "verdict": "log"}
    except Exception as exc:  # noqa: BLE001 - a log that cannot be measured must not end a live session
        found = next(iter(sim_summary.get("objects", {}).values()), {})
        reason = str(exc) if isinstance(exc, TrialLogError | OSError) else f"{type(exc).__name__}: {exc}"
        return {"grasped": None, "lifted": bool(found.get("lifted", False)),
                "lift_height_m": float(found.get("rise_m", float("nan"))),
                "final_palm_distance_m": float(found.get("palm_distance_m", float("nan"))),
                "trace": {"t": [], "height": []}, "verdict": f"simulation summary ({reason})"}  # fmt: skip


def _fit_jitter(source: str) -> int:
    from synteleop.data import data_path
    from synteleop.human_grasps import JITTER_FILE, fit_jitter
    from synteleop.tracking import TrackResult, track_video

    track = TrackResult.load(source) if source.endswith(".npz") else track_video(source)
    sigma = fit_jitter(track.world)
    path = data_path(JITTER_FILE)
    path.write_text(json.dumps({
        "sigma_m": np.round(sigma, 7).tolist(),
        "model": "iid Gaussian per landmark and axis; sigma = 1.4826 MAD(second difference) / sqrt(6)",
        "source": "MediaPipe Hands 0.10.21 (model_complexity 1) world landmarks of the real hand video "
                  "(dex-retargeting example data, 621 frames); detection in every frame, so dropout 0",
        "command": "synteleop experiment --fit-jitter ../shared/media/human_hand_video.mp4 (or its saved landmarks .npz)",
        "median_sigma_mm": float(np.median(sigma) * 1e3),
        "frames": int(track.detected.sum()),
    }, indent=1) + "\n")  # fmt: skip
    print(f"median sigma {np.median(sigma) * 1e3:.3f} mm over {track.detected.sum()} frames; wrote {path}")
    return 0
