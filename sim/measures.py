"""The task's measures, defined once: hand-object contacts, grasped, lifted, slip.

Used by the trial loop (synteleop.tools.deterministic), the experiment, the live
simulation's summary and contact message, and the dataset export's success
label. Frames: W world (z up), H the Allegro `hand_root`. Metres, newtons.

- contacts: which hand links (and so which digits: index, middle, ring,
  thumb, palm) touch the object, and the normal force of each digit's
  contacts, from the plant's point-pair contact results;
- grasped: at least MIN_GRASP_DIGITS digits touch the object when the arm
  starts to rise (the palm counts as a digit);
- lifted: the object ends more than LIFT_MIN_RISE_M above its start and stays
  within HOLD_MAX_PALM_DISTANCE_M of the palm centre through the whole rise;
- slip: the object's displacement in the palm frame since a reference time.
"""

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from synteleop.robot import ALLEGRO_DIGIT_JOINTS, HAND_FRAME, PALM_CENTER_H

LIFT_MIN_RISE_M = 0.1
HOLD_MAX_PALM_DISTANCE_M = 0.1
MIN_GRASP_DIGITS = 2
DIGIT_NAMES = ("index", "middle", "ring", "thumb", "palm")
# Allegro links by digit (link_i is moved by joint_i: robot.ALLEGRO_DIGIT_JOINTS); the palm is hand_root.
DIGIT_OF_LINK = {
    **{f"link_{i}": name for name, joints in ALLEGRO_DIGIT_JOINTS.items() for i in joints},
    HAND_FRAME: "palm",
}


@dataclass(frozen=True)
class HandContacts:
    """Hand links touching one object at one instant; forces [N] are normal-force magnitudes."""

    links: tuple[str, ...] = ()
    digit_force: dict[str, float] = field(default_factory=dict)

    @cached_property
    def digits(self) -> tuple[str, ...]:
        """Digits touching, in DIGIT_NAMES order."""
        return tuple(d for d in DIGIT_NAMES if d in self.digit_force)

    @property
    def thumb(self) -> bool:
        return "thumb" in self.digit_force

    @property
    def finger(self) -> bool:
        return any(d in self.digit_force for d in ("index", "middle", "ring"))

    @property
    def total_normal_force(self) -> float:
        return float(sum(self.digit_force.values()))

    @property
    def force_per_digit(self) -> tuple[float, ...]:
        """Normal force of each digit in DIGIT_NAMES order [N]; 0 for a digit not touching."""
        return tuple(float(self.digit_force.get(d, 0.0)) for d in DIGIT_NAMES)


def hand_contacts(plant, context, hand_instance, object_body) -> HandContacts:
    """Contacts between the hand's model instance and `object_body` now (point-pair contact results)."""
    results = plant.get_contact_results_output_port().Eval(context)
    return hand_contacts_in(plant, results, hand_instance, object_body)


def hand_link_names(plant, hand_instance) -> dict[int, str]:
    """Body index (int) -> link name, for every body of the hand's model instance (a finalized plant's)."""
    return {int(i): plant.get_body(i).name() for i in plant.GetBodyIndices(hand_instance)}


def hand_contacts_in(plant, results, hand_instance, object_body, links: dict[int, str] | None = None) -> HandContacts:
    """Contacts between the hand's model instance and `object_body` in a ContactResults value (point pairs).

    `links`: hand_link_names(plant, hand_instance), looked up once by callers that ask every step.
    """
    links = hand_link_names(plant, hand_instance) if links is None else links
    target = int(object_body.index())
    touching: set[str] = set()
    force: dict[str, float] = {}
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        a, b = int(info.bodyA_index()), int(info.bodyB_index())
        name = links.get(b) if a == target else links.get(a) if b == target else None
        if name is None:
            continue
        touching.add(name)
        digit = DIGIT_OF_LINK.get(name, name)
        normal = abs(float(np.dot(info.contact_force(), info.point_pair().nhat_BA_W)))
        force[digit] = force.get(digit, 0.0) + normal
    return HandContacts(links=tuple(sorted(touching)), digit_force=force)


def grasped(contacts: HandContacts) -> bool:
    """The grasp verdict for the contacts at the start of the rise."""
    return len(contacts.digits) >= MIN_GRASP_DIGITS


def lifted(final_rise_m: float, palm_distance_during_rise_m) -> bool:
    """The lift verdict: final rise [m], and the object-to-palm-centre distances [m] sampled through the rise."""
    distances = np.asarray(palm_distance_during_rise_m, dtype=float)
    return bool(final_rise_m > LIFT_MIN_RISE_M and distances.size > 0 and (distances < HOLD_MAX_PALM_DISTANCE_M).all())


def palm_center_W(X_WH) -> np.ndarray:
    """The palm centre in W [m] for the hand pose X_WH (a RigidTransform)."""
    return X_WH @ np.asarray(PALM_CENTER_H)


def object_in_hand(X_WH, p_WO) -> np.ndarray:
    """The object's position in H [m]; its change over time is slip."""
    return X_WH.inverse() @ np.asarray(p_WO, dtype=float)
