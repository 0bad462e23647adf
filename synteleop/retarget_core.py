"""The retargeting service's logic: one landmarks sample in, one Allegro command out.

Per sample (time t [s] from the source's capture clock):
landmarks -> 20 angles -> projection onto k synergies -> Allegro map ->
One Euro smoothing -> per-joint rate limit -> clamp to the joint limits.
When tracking is lost (or the landmarks are unusable) the last command is
held for `hold_s`, then eased to the open hand at `ease_rate_rad_s`; the rate
limit applies throughout, so no target ever jumps. A tracking sample whose
landmarks are unusable (NaN/inf, degenerate palm or bone) is handled as a lost
frame and counted in `landmarks_rejected`. Pause holds the last
command. Mode changes (k, projection, map) take effect at the next sample.
Deterministic: the same inputs give bit-identical outputs.

Files (map YAMLs, the vector retargeters' YAMLs, the Allegro model's chains)
are read through `RetargetFiles`, each once per process. The service preloads
them all (`RetargetFiles.preload`), so neither a sample nor a mode change
reads a file; the one exception is a TELEOP_MODE naming a map YAML that is
not one of the named maps or the configured one, read when it is requested.

Synergy space "allegro" (direct retargeter only) moves the projection after
the map: the 16 Allegro targets q are replaced by mean + V_k V_k^T (q - mean)
of an Allegro basis (synteleop/task_synergies.py), clamped to the joint
limits; the human angles are used unprojected.
"""

import contextlib
import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from synteleop.robot import ALLEGRO_JOINT_NAMES

from .allegro_map import (
    NAMED_MAPS,
    PER_SYNERGY_MAPS,
    SYNERGY_COUNTS,
    AllegroLimits,
    AllegroMap,
    load_map_rules,
    per_synergy_file,
)
from .filters import OneEuroFilter, rate_limit
from .hand_angles import InvalidLandmarksError, landmarks_to_angles
from .landmarks import image_to_metric
from .synergies import PROJECTION_MODES, SynergyBasis, SynergyProjector, default_basis_id
from .synthetic_hand import POSTURES

log = logging.getLogger("synteleop.retarget")

# "direct": the published angle-for-angle map; "vector" / "dexpilot": fingertip-vector
# optimisation (synteleop/vector_retarget.py), with its own YAML config.
RETARGETERS = ("direct", "vector", "dexpilot")
# Where the direct retargeter's k synergies act: on the 20 human angles, or on the 16 Allegro targets.
SYNERGY_SPACES = ("human", "allegro")


@dataclass
class RetargetConfig:
    """Settings of the retargeting service. Angles in radians, times in seconds."""

    # Synergies: 0 = all DOF, else the number of synergies of the basis.
    k: int = 0
    # "linear" (through the origin, published) or "centred" (mean + V L).
    projection: str = "linear"
    # Which MediaPipe landmarks to use: "world" [m] or "image" (normalised, scaled by the image size).
    landmarks: str = "world"
    # Synergy basis JSON; "" = the packaged West & Hogan basis.
    basis_file: str = ""
    # Allegro map YAML; "" = the published map.
    map_file: str = ""
    # Local drake_models folder for the joint limits; "" = $SYNTELEOP_DRAKE_MODELS.
    drake_models: str = ""
    # One Euro filter: cutoff at rest [Hz], speed coefficient [s/rad], derivative cutoff [Hz].
    filter_min_cutoff_hz: float = 5.0
    filter_beta: float = 0.5
    filter_d_cutoff_hz: float = 1.0
    # Largest change of any joint target [rad/s].
    max_rate_rad_s: float = 8.0
    # Tracking loss: hold the last command this long [s], then ease to open at this rate [rad/s].
    hold_s: float = 1.0
    ease_rate_rad_s: float = 0.5
    # Human posture (synthetic_hand.POSTURES) whose Allegro map is the open hand.
    open_posture: str = "open"
    # Retargeter: "direct" is the published angle-for-angle map; "vector", "dexpilot" optimise fingertip vectors.
    retargeter: str = "direct"
    # YAML of the vector/dexpilot retargeter; "" = the packaged config/retarget_<name>.yaml.
    vector_config_file: str = ""
    # Direct retargeter: "human" = k synergies of the human basis before the map; "allegro" = k synergies
    # of `allegro_basis` after the map (always about the basis' mean; `projection` is then unused).
    synergy_space: str = "human"
    # Allegro basis JSON (synteleop synergies fit-logs), required for synergy_space "allegro".
    allegro_basis: str = ""


@dataclass(frozen=True)
class LandmarksSample:
    """What the service needs of one HAND_LANDMARKS message."""

    t: float  # capture time [s]
    tracking: bool
    world: np.ndarray  # (21, 3) [m]
    image: np.ndarray  # (21, 3) normalised
    width: int
    height: int
    handedness: str  # "right", "left" or "" (unknown: treated as right)


@dataclass(frozen=True)
class StepOutput:
    command: np.ndarray  # (16,) Allegro joint targets [rad], joint_0..joint_15
    angles: np.ndarray | None  # (20,) human angles [rad], None when none were measured
    coefficients: np.ndarray | None  # (k,) synergy coefficients
    residual: float  # projection residual [rad] (NaN without angles)
    state: str  # "tracking", "holding", "easing", "paused"


class RetargetFiles:
    """What the core reads from files, each read once: map rules by name or path, the vector / dexpilot
    configs, and the Allegro chains from the Drake model."""

    def __init__(self, config: RetargetConfig):
        self.config = config
        self._maps: dict = {}
        self._vector_configs: dict = {}
        self._chains = None

    def preload(self) -> "RetargetFiles":
        """Read every file a mode change can ask for (named maps, the configured map, both vector configs,
        the chains), so that none is read later."""
        per_synergy = [per_synergy_file(NAMED_MAPS[name], k) for name in PER_SYNERGY_MAPS for k in SYNERGY_COUNTS]
        for name in (None, *NAMED_MAPS, *per_synergy, self.config.map_file or None):
            self.map_rules(name)
        for name in RETARGETERS[1:]:
            self.vector_config(name)
        self.chains()
        return self

    def map_rules(self, map_file: str | None) -> dict:
        if map_file not in self._maps:
            self._maps[map_file] = load_map_rules(map_file)
        return self._maps[map_file]

    def vector_config(self, name: str):
        from .vector_retarget import load_retarget_config

        if name not in self._vector_configs:
            self._vector_configs[name] = load_retarget_config(self.config.vector_config_file or None, name)
        return self._vector_configs[name]

    def chains(self):
        from .vector_retarget import read_allegro_chains

        if self._chains is None:
            self._chains = read_allegro_chains(self.config.drake_models or None)
        return self._chains


class RetargetCore:
    """Stateful (filter, last command, loss timer) but deterministic retargeting step."""

    def __init__(
        self, config: RetargetConfig, basis: SynergyBasis, limits: AllegroLimits, files: RetargetFiles | None = None
    ):
        self.config = config
        self.files = files if files is not None else RetargetFiles(config)
        self.basis = basis
        self.limits = limits
        if config.projection not in PROJECTION_MODES:
            raise ValueError(f"projection must be one of {PROJECTION_MODES}")
        if config.landmarks not in ("world", "image"):
            raise ValueError("landmarks must be 'world' or 'image'")
        if config.open_posture not in POSTURES:
            raise ValueError(f"open_posture must be one of {sorted(POSTURES)}")
        self.allegro_basis = load_allegro_space(config)
        self._vector = None
        self.projector = SynergyProjector(self.basis, 0)
        self.set_map(config.map_file or None)
        self.set_projection(config.k, config.projection)
        self.set_retargeter(config.retargeter)
        self.filter = OneEuroFilter(config.filter_min_cutoff_hz, config.filter_beta, config.filter_d_cutoff_hz)
        self.paused = False
        self.last_command = self.open_command.copy()
        self._last_t: float | None = None
        self._lost_since: float | None = None
        # Tracking samples whose landmarks were unusable (held / eased like a lost frame) [-].
        self.landmarks_rejected = 0

    # Mode changes -------------------------------------------------------------------------
    @property
    def basis_id(self) -> str:
        """Id of the basis whose coefficients `step` reports: the vector retargeter's Allegro basis ("" at
        k = 0, where it reports none), else the Allegro-space basis or the human basis."""
        if self._vector is not None:
            return self._vector.basis.basis_id if self._vector.basis is not None else ""
        return (self.allegro_basis or self.basis).basis_id

    @contextlib.contextmanager
    def atomically(self):
        """Mode changes made inside take effect together or not at all: on an exception the core's
        attributes (projector, map, retargeter, pause, ...) are restored and the exception re-raised."""
        saved = dict(self.__dict__)
        try:
            yield self
        except BaseException:
            self.__dict__.clear()
            self.__dict__.update(saved)
            raise

    def set_projection(self, k: int, mode: str) -> None:
        """k synergies: of the human basis for "direct" (of the Allegro basis in synergy space "allegro",
        about its mean whatever `mode`), of the vector retargeter's Allegro basis for the vector ones."""
        if self.allegro_basis is not None:
            if mode not in PROJECTION_MODES:
                raise ValueError(f"mode must be one of {PROJECTION_MODES}, got {mode!r}")
            self.projector = SynergyProjector(self.allegro_basis, int(k), "centred")
        else:
            self.projector = SynergyProjector(self.basis, int(k), mode)
        self._apply_map()
        if self._vector is not None:
            self._build_vector(self.config.retargeter)

    def set_map(self, map_file: str | None) -> None:
        """Use the map `map_file` (a path or a NAMED_MAPS name; None = the published map), in its version
        refitted for the projection where there is one (`map_file_in_use`)."""
        self._map_request = map_file
        # The map in use, as a request names it ("published", "calibrated", "sequenced" or a path).
        self.map_variant = str(map_file) if map_file else "published"
        self._apply_map()

    @property
    def map_file_in_use(self) -> str | None:
        """The requested map, or its version refitted for k synergies (allegro_map.PER_SYNERGY_MAPS) when the
        human angles are projected linearly onto k in SYNERGY_COUNTS synergies of the packaged basis."""
        request, p = self._map_request, self.projector
        refitted = (request in PER_SYNERGY_MAPS and p.k in SYNERGY_COUNTS and p.mode == "linear"
                    and self.allegro_basis is None and self.basis.basis_id == default_basis_id())  # fmt: skip
        return per_synergy_file(NAMED_MAPS[request], p.k) if refitted else request

    def _apply_map(self) -> None:
        """The map in use and the open hand's command. A map refitted for k synergies was fitted on the
        projected angles, so the open hand goes through the projection first, as every sample does."""
        in_use = self.map_file_in_use
        self.allegro_map = AllegroMap(self.files.map_rules(in_use), self.limits)
        open_hand = POSTURES[self.config.open_posture]
        self.open_command = self.allegro_map(self.projector.reconstruct(open_hand) if in_use != self._map_request
                                             else open_hand)  # fmt: skip

    def set_retargeter(self, name: str) -> None:
        if name not in RETARGETERS:
            raise ValueError(f"retargeter {name!r} is not available; use one of {RETARGETERS}")
        if name != "direct" and self.allegro_basis is not None:
            raise ValueError(f"synergy space 'allegro' is for the direct retargeter; {name!r} has its own basis")
        self.config = dataclasses.replace(self.config, retargeter=name)
        if name == "direct":
            self._vector = None
        else:
            self._build_vector(name)

    def _build_vector(self, name: str) -> None:
        from .vector_retarget import VectorRetargeter

        vc = dataclasses.replace(self.files.vector_config(name), synergies=self.projector.k)
        self._vector = VectorRetargeter(vc, self.limits.lower, self.limits.upper, chains=self.files.chains())

    # The step -------------------------------------------------------------------------------
    def step(self, sample: LandmarksSample) -> StepOutput:
        t = sample.t
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t if self._last_t is None else max(self._last_t, t)
        max_step = self.config.max_rate_rad_s * dt

        angles = self._angles(sample) if sample.tracking else None
        if self.paused:
            return StepOutput(self.last_command.copy(), angles, None, float("nan"), "paused")
        if angles is None:
            self.landmarks_rejected += sample.tracking
            return self._lost(t, dt)

        if self._vector is not None:
            try:
                target = self._vector(sample.world, sample.handedness or "right")
            except InvalidLandmarksError:
                self.landmarks_rejected += 1
                return self._lost(t, dt)
            projected = angles
        elif self.allegro_basis is not None:
            projected = angles
            mapped = self.allegro_map(angles)
            target = np.clip(self.projector.reconstruct(mapped), self.limits.lower, self.limits.upper)
        else:
            projected = self.projector.reconstruct(angles)
            target = self.allegro_map(projected)
        # Tracking is back only once a target was computed: landmarks the vector retargeter rejects keep
        # the loss timer running (they used to restart it every frame, so the hand was held forever).
        if self._lost_since is not None:
            self._lost_since = None
            self.filter.reset(self.last_command, t)
        smoothed = self.filter(target, t)
        command = rate_limit(self.last_command, smoothed, max_step) if dt > 0 else self.last_command
        command = np.clip(command, self.limits.lower, self.limits.upper)
        self.last_command = command
        if self._vector is not None:
            c = self._vector.coefficients
            coefficients = np.zeros(0) if c is None else np.asarray(c, dtype=float)
            residual = 0.0
        elif self.allegro_basis is not None:
            coefficients = self.projector.coefficients(mapped)
            residual = float(np.linalg.norm(mapped - target))
        else:
            coefficients = self.projector.coefficients(angles)
            residual = float(np.linalg.norm(angles - projected))
        return StepOutput(command.copy(), angles, coefficients, residual, "tracking")

    def _lost(self, t: float, dt: float) -> StepOutput:
        """Tracking lost (or unusable landmarks): hold, then ease to the open hand."""
        if self._lost_since is None:
            self._lost_since = t
            if self._vector is not None:
                self._vector.reset()
        if t - self._lost_since < self.config.hold_s:
            return StepOutput(self.last_command.copy(), None, None, float("nan"), "holding")
        ease = min(self.config.ease_rate_rad_s, self.config.max_rate_rad_s) * dt
        self.last_command = rate_limit(self.last_command, self.open_command, ease)
        self.filter.reset()
        return StepOutput(self.last_command.copy(), None, None, float("nan"), "easing")

    def _angles(self, sample: LandmarksSample) -> np.ndarray | None:
        if self.config.landmarks == "image":
            if sample.width <= 0 or sample.height <= 0:
                return None
            points = image_to_metric(sample.image, sample.width, sample.height)
        else:
            points = sample.world
        try:
            return landmarks_to_angles(points, sample.handedness or "right")
        except InvalidLandmarksError:
            return None


def load_allegro_space(config: RetargetConfig) -> SynergyBasis | None:
    """The Allegro basis of synergy space "allegro" (checked: 16 joints, >= k synergies), else None."""
    if config.synergy_space not in SYNERGY_SPACES:
        raise ValueError(f"synergy_space must be one of {SYNERGY_SPACES}, got {config.synergy_space!r}")
    if config.synergy_space == "human":
        return None
    if config.retargeter != "direct":
        raise ValueError(f"synergy space 'allegro' is for the direct retargeter, not {config.retargeter!r}")
    if not config.allegro_basis:
        raise ValueError("synergy space 'allegro' needs allegro_basis (a basis JSON)")
    try:
        basis = SynergyBasis.load(config.allegro_basis)
    except KeyError as exc:
        raise ValueError(f"{config.allegro_basis}: not a synergy basis (no {exc})") from None
    if basis.joint_names != ALLEGRO_JOINT_NAMES:
        raise ValueError(f"{config.allegro_basis}: joints {basis.joint_names[:3]}..., need joint_0..joint_15")
    if basis.V.shape[1] < config.k:
        raise ValueError(f"{config.allegro_basis}: {basis.V.shape[1]} synergies, k = {config.k}")
    return basis
