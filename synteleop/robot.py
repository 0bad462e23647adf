"""The robot's description, defined once: joint names and orders, the hand's frames and points.

Frames: W world (z up, iiwa base at the origin); L7 the iiwa flange `iiwa_link_7`; H the Allegro
`hand_root` (palmar normal +x_H, thumb on the +y_H side, fingers along +z_H). Lengths in metres.
Points that the model defines (the fingertip spheres) are read from Drake's Allegro model, once per
models folder (`fingertip_spheres`); names and the palm centre are the model's conventions.
"""

import functools
from dataclasses import dataclass

import numpy as np

IIWA_JOINT_NAMES: tuple[str, ...] = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
ALLEGRO_JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(16))
# Each digit's joints (and links: joint_i moves link_i), as indices into ALLEGRO_JOINT_NAMES.
ALLEGRO_DIGIT_JOINTS: dict[str, range] = {
    "index": range(0, 4), "middle": range(4, 8), "ring": range(8, 12), "thumb": range(12, 16)
}  # fmt: skip
# The thumb's joints (rotation into opposition, abduction, MCP, IP).
ALLEGRO_THUMB_JOINTS: tuple[str, ...] = tuple(ALLEGRO_JOINT_NAMES[i] for i in ALLEGRO_DIGIT_JOINTS["thumb"])
# The order of every 23-vector of the robot (state, commands of the whole robot).
ROBOT_JOINT_NAMES: tuple[str, ...] = IIWA_JOINT_NAMES + ALLEGRO_JOINT_NAMES
ARM_FLANGE_FRAME = "iiwa_link_7"
HAND_FRAME = "hand_root"
# Centre of the palm's front (palmar) face in H [m].
PALM_CENTER_H = (0.011, 0.0, 0.0475)
# The distal link of each digit, which carries its fingertip sphere.
FINGERTIP_LINKS = {"index": "link_3", "middle": "link_7", "ring": "link_11", "thumb": "link_15"}


@dataclass(frozen=True)
class FingertipSphere:
    """A digit's fingertip collision sphere: its link, centre in the link frame [m] and radius [m]."""

    link: str
    center: tuple[float, float, float]
    radius: float


@functools.cache
def fingertip_spheres(models_dir: str = "") -> dict[str, FingertipSphere]:
    """Digit -> its fingertip sphere, read from the Allegro model's collision geometry (models_dir as
    synteleop.drake_models.make_parser takes it; "" = SYNTELEOP_DRAKE_MODELS)."""
    from pydrake.geometry import SceneGraph
    from pydrake.multibody.plant import MultibodyPlant

    from synteleop.drake_models import ALLEGRO_RIGHT_SDF, make_parser

    plant, scene_graph = MultibodyPlant(0.0), SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    (hand,) = make_parser(plant, models_dir or None).AddModels(url=ALLEGRO_RIGHT_SDF)
    plant.Finalize()
    return fingertip_spheres_of(plant, scene_graph.model_inspector(), hand)


def fingertip_spheres_of(plant, inspector, hand_instance) -> dict[str, FingertipSphere]:
    """Digit -> its fingertip sphere in a plant holding the Allegro model (`inspector`: its SceneGraph's)."""
    from pydrake.geometry import Sphere

    spheres = {}
    for digit, link in FINGERTIP_LINKS.items():
        found = [
            (inspector.GetPoseInFrame(g).translation(), inspector.GetShape(g).radius())
            for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(link, hand_instance))
            if isinstance(inspector.GetShape(g), Sphere)
        ]
        if len(found) != 1:
            raise ValueError(f"{link}: expected one fingertip collision sphere in the model, found {len(found)}")
        center, radius = found[0]
        spheres[digit] = FingertipSphere(link, tuple(float(v) for v in np.asarray(center)), float(radius))
    return spheres
