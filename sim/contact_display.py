"""What a person sees of the hand's contacts on the simulation's Meshcat page (only when Meshcat is on).

- Contact forces: Drake's ContactVisualizer draws each point contact's force
  as a green arrow at the contact point (path /drake/contact_forces), at
  FORCE_NEWTONS_PER_METER: the 0.98 N weight of a 0.1 kg object is a 12 mm
  arrow, the 10-15 N per contact of the golden cube grasp's squeeze 12-19 cm;
  forces under FORCE_THRESHOLD_N are not drawn.
- Contact status (ContactStatusDisplay): Meshcat draws no text, so the status
  line is drawn as markers. Each digit touching an object gets a translucent
  green halo (a sphere of HALO_RADIUS_M) around its fingertip, the palm
  around the palm centre (paths /contact_status/<digit>). A vertical bar
  beside the hand (/contact_status/total_force, BAR_OFFSET_W from the palm
  centre) grows with the square root of the total normal force on the
  objects (BAR_METERS_AT_1_N: 4 cm at 1 N, 8 cm at 4 N, 20 cm at 25 N, at
  most BAR_MAX_M; a light pinch presses with about 1 N, the golden cube
  grasp squeezes with 22-34 N): green while sim.measures.grasped
  holds for an object, amber while digits touch but none is grasped, hidden
  when nothing touches. The contacts, digits and forces are sim.measures'.
  Cost: visibility and colour are sent when they change, poses only of the
  markers shown, at PUBLISH_PERIOD_S.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from synteleop.robot import HAND_FRAME, PALM_CENTER_H, fingertip_spheres_of

from . import measures

# Sim-time period of both displays [s] (a binary-exact 1/32 s, about the visualizer's 30 Hz).
PUBLISH_PERIOD_S = 1.0 / 32.0
# ContactVisualizer: arrow length scale [N/m], smallest force drawn [N], arrow radius [m].
FORCE_NEWTONS_PER_METER = 80.0
FORCE_THRESHOLD_N = 0.05
FORCE_ARROW_RADIUS_M = 0.0015
# Status markers: halo radius [m] (the Allegro fingertip is about 12 mm in radius).
HALO_RADIUS_M = 0.018
HALO_RGBA = (0.1, 0.9, 0.2, 0.45)
# Total-force bar: base offset from the palm centre in W [m], length at 1 N [m] (it grows as sqrt(force / 1 N)),
# max length [m], radius [m].
BAR_OFFSET_W = (0.0, 0.15, 0.0)
BAR_METERS_AT_1_N = 0.04
BAR_MAX_M = 0.3
BAR_RADIUS_M = 0.005
BAR_GRASPED_RGBA = (0.1, 0.8, 0.2, 0.9)
BAR_TOUCHING_RGBA = (1.0, 0.65, 0.0, 0.9)
STATUS_PATH = "/contact_status"


@dc.dataclass(frozen=True)
class ContactStatus:
    """The status shown: digits touching any object, total normal force on all objects [N], any object grasped."""

    digits: tuple[str, ...] = ()
    total_normal_force: float = 0.0
    grasped: bool = False


def contact_status(contacts: dict) -> ContactStatus:
    """The status of {object name: sim.measures.HandContacts}."""
    touching = {d for c in contacts.values() for d in c.digits}
    return ContactStatus(
        digits=tuple(d for d in measures.DIGIT_NAMES if d in touching),
        total_normal_force=float(sum(c.total_normal_force for c in contacts.values())),
        grasped=any(measures.grasped(c) for c in contacts.values()),
    )


def add_contact_display(builder, handles, meshcat):
    """Add Drake's ContactVisualizer and a ContactStatusDisplay for `handles` (sim.scene) on `meshcat`."""
    from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams

    params = ContactVisualizerParams(
        publish_period=PUBLISH_PERIOD_S,
        newtons_per_meter=FORCE_NEWTONS_PER_METER,
        force_threshold=FORCE_THRESHOLD_N,
        radius=FORCE_ARROW_RADIUS_M,
    )
    visualizer = ContactVisualizer.AddToBuilder(builder, handles.plant, meshcat, params)
    display = builder.AddSystem(
        ContactStatusDisplay(handles.plant, handles.scene_graph, handles.hand, handles.object_bodies, meshcat)
    )
    builder.Connect(handles.plant.get_contact_results_output_port(), display.GetInputPort("contact_results"))
    builder.Connect(handles.plant.get_body_poses_output_port(), display.GetInputPort("body_poses"))
    return visualizer, display


def ContactStatusDisplay(plant, scene_graph, hand_instance, bodies: dict, meshcat):
    """LeafSystem: contact results + body poses (W) -> the status markers on `meshcat` (see the module doc).

    Inputs `contact_results` (abstract ContactResults), `body_poses` (abstract,
    X_WB of every plant body). No outputs; publishes every PUBLISH_PERIOD_S s
    and at initialization. `last_status` is the ContactStatus drawn last.
    """
    from pydrake.geometry import Cylinder, Rgba, Sphere
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import EventStatus, LeafSystem

    # The point of each digit's halo: (body index, point in the body frame [m]).
    tips = fingertip_spheres_of(plant, scene_graph.model_inspector(), hand_instance)
    anchors = {d: (plant.GetBodyByName(s.link, hand_instance).index(), np.asarray(s.center)) for d, s in tips.items()}
    anchors["palm"] = (plant.GetBodyByName(HAND_FRAME, hand_instance).index(), np.asarray(PALM_CENTER_H))
    palm = anchors["palm"]
    links = measures.hand_link_names(plant, hand_instance)

    class Display(LeafSystem):
        def __init__(self):
            super().__init__()
            self._results = self.DeclareAbstractInputPort(
                "contact_results", plant.get_contact_results_output_port().Allocate()
            )
            self._poses = self.DeclareAbstractInputPort("body_poses", plant.get_body_poses_output_port().Allocate())
            self.DeclareInitializationPublishEvent(self._create)
            self.DeclarePeriodicPublishEvent(PUBLISH_PERIOD_S, 0.0, self._draw)
            self.last_status = ContactStatus()
            self._shown: set[str] = set()
            self._bar_rgba = None

        def _create(self, context):
            meshcat.Delete(STATUS_PATH)
            for digit in measures.DIGIT_NAMES:
                meshcat.SetObject(f"{STATUS_PATH}/{digit}", Sphere(HALO_RADIUS_M), Rgba(*HALO_RGBA))
                meshcat.SetProperty(f"{STATUS_PATH}/{digit}", "visible", False)
            meshcat.SetObject(f"{STATUS_PATH}/total_force", Cylinder(BAR_RADIUS_M, 1.0), Rgba(*BAR_TOUCHING_RGBA))
            meshcat.SetProperty(f"{STATUS_PATH}/total_force", "visible", False)
            self._shown, self._bar_rgba = set(), BAR_TOUCHING_RGBA
            return self._draw(context)

        def _draw(self, context):
            results = self._results.Eval(context)
            contacts = {n: measures.hand_contacts_in(plant, results, hand_instance, b, links)
                        for n, b in bodies.items()}  # fmt: skip
            status = contact_status(contacts)
            poses = self._poses.Eval(context)
            shown = set(status.digits) | ({"total_force"} if status.digits else set())
            for name in self._shown ^ shown:
                meshcat.SetProperty(f"{STATUS_PATH}/{name}", "visible", name in shown)
            for digit in status.digits:
                body, p = anchors[digit]
                meshcat.SetTransform(f"{STATUS_PATH}/{digit}", RigidTransform(poses[body] @ p))
            if status.digits:
                self._draw_bar(poses[palm[0]] @ palm[1], status)
            self._shown, self.last_status = shown, status
            return EventStatus.Succeeded()

        def _draw_bar(self, p_palm_W, status):
            length = min(BAR_METERS_AT_1_N * np.sqrt(max(status.total_normal_force, 0.0)), BAR_MAX_M)
            X = np.eye(4)
            X[2, 2] = max(length, 1e-4)
            X[:3, 3] = p_palm_W + np.asarray(BAR_OFFSET_W) + [0.0, 0.0, length / 2]
            meshcat.SetTransform(f"{STATUS_PATH}/total_force", np.asfortranarray(X))
            rgba = BAR_GRASPED_RGBA if status.grasped else BAR_TOUCHING_RGBA
            if rgba != self._bar_rgba:
                # A new object keeps the path's transform and visibility; its colour is converted like the first's.
                meshcat.SetObject(f"{STATUS_PATH}/total_force", Cylinder(BAR_RADIUS_M, 1.0), Rgba(*rgba))
                self._bar_rgba = rgba

    system = Display()
    system.set_name("contact_status_display")
    return system
