"""CONTACT_SUMMARY and the Meshcat contact display: a thumb-index pinch of a small ball, and nothing touching.

The scene: the hand in the default arm posture (0.2-0.3 m above the table),
index and thumb flexed towards each other, a 12 mm ball placed between their
fingertips so it overlaps both (point contact, SAP): after 10 ms both press
on it with about 0.4 N each, and no other digit touches it.
"""

import numpy as np
import pytest

from synteleop.sim import measures
from synteleop.sim.config import ObjectConfig, load_sim_config

INDEX_FLEXION = (0.9, 0.8, 0.6)  # joint_1..3 [rad]
THUMB = (1.3, 0.3, 0.6, 0.6)  # joint_12..15 [rad]
BALL = "ball"


@pytest.fixture
def config(drake_models_dir):
    config = load_sim_config()
    config.drake_models = str(drake_models_dir)
    # Out of reach on the table until placed between the fingertips.
    config.objects = [ObjectConfig(name=BALL, shape="sphere", size=0.012, mass=0.1, xyz=[0.3, 0.3, 0.0])]
    return config


def pinch(server) -> None:
    """Index and thumb flexed, the ball between their fingertips; the simulation re-initialized."""
    from pydrake.math import RigidTransform

    from synteleop.robot import fingertip_spheres

    plant, context = server.plant, server.plant_context
    for i, q in enumerate(INDEX_FLEXION):
        plant.GetJointByName(f"joint_{1 + i}").set_angle(context, q)
    for i, q in enumerate(THUMB):
        plant.GetJointByName(f"joint_{12 + i}").set_angle(context, q)
    spheres = fingertip_spheres()
    tips = [server.frame_pose(spheres[d].link) @ np.array(spheres[d].center) for d in ("index", "thumb")]
    plant.SetFreeBodyPose(context, server.handles.object_bodies[BALL], RigidTransform((tips[0] + tips[1]) / 2))
    server.simulator.Initialize()


def summary_now(server):
    """The contact_summary port's message, through encode/decode (what the bus carries)."""
    from synteleop_lcm import contact_summary_t

    return contact_summary_t.decode(server.diagram.GetOutputPort("contact_summary").Eval(server.context).encode())


def test_pinch_summary_has_the_thumb_and_index_and_their_forces(config):
    from synteleop.sim.server import build_simulation

    server = build_simulation(config)
    pinch(server)
    server.advance_to(0.01)
    msg = summary_now(server)
    expected = measures.hand_contacts(
        server.plant, server.plant_context, server.handles.hand, server.handles.object_bodies[BALL]
    )
    assert msg.utime == 10_000
    assert list(msg.digit_names) == list(measures.DIGIT_NAMES)
    assert msg.num_objects == 1 and list(msg.object) == [BALL]
    assert list(msg.num_digits) == [2] and list(msg.digits) == ["index thumb"]
    assert list(msg.touching[0]) == [True, False, False, True, False]
    force = dict(zip(measures.DIGIT_NAMES, msg.normal_force[0], strict=True))
    assert force["index"] > 0.1 and force["thumb"] > 0.1, force
    assert force["middle"] == force["ring"] == force["palm"] == 0.0
    # The numbers are sim.measures' own (one definition), bit for bit.
    assert tuple(msg.normal_force[0]) == expected.force_per_digit
    assert msg.total_normal_force[0] == expected.total_normal_force == pytest.approx(force["index"] + force["thumb"])
    assert list(msg.grasped) == [True]


def test_hand_link_names_are_the_digits_links_and_the_palm(config):
    """The lookup the senders keep (body index -> link name) covers the hand's bodies, and only them."""
    from pydrake.multibody.tree import BodyIndex

    from synteleop.sim.server import build_simulation

    server = build_simulation(config)
    links = measures.hand_link_names(server.plant, server.handles.hand)
    assert set(links.values()) == set(measures.DIGIT_OF_LINK)
    ball = int(server.handles.object_bodies[BALL].index())
    assert ball not in links
    assert all(server.plant.get_body(BodyIndex(i)).name() == name for i, name in links.items())


def test_summary_is_all_zero_when_nothing_touches(config):
    from synteleop.sim.server import build_simulation

    server = build_simulation(config)
    server.advance_to(0.05)
    msg = summary_now(server)
    assert msg.num_objects == 1 and list(msg.object) == [BALL]
    assert list(msg.num_digits) == [0] and list(msg.digits) == [""]
    assert list(msg.touching[0]) == [False] * 5
    assert list(msg.normal_force[0]) == [0.0] * 5
    assert list(msg.total_normal_force) == [0.0] and list(msg.grasped) == [False]


def test_summary_arrives_on_the_configured_channel(config):
    """In-process bus (memq://): the channel name and the period come from LcmConfig."""
    from pydrake.lcm import DrakeLcm

    from synteleop.sim.server import build_simulation
    from synteleop_lcm import contact_summary_t

    config.lcm.channels.contact_summary = "TEST_CONTACTS"
    config.lcm.contact_summary_period = 0.02
    lcm = DrakeLcm("memq://")
    received = {"TEST_CONTACTS": [], "CONTACT_SUMMARY": []}
    for channel, messages in received.items():
        lcm.Subscribe(channel, lambda data, m=messages: m.append(contact_summary_t.decode(data)))
    server = build_simulation(config, lcm=lcm)
    pinch(server)
    server.advance_to(0.1)
    lcm.HandleSubscriptions(0)
    assert received["CONTACT_SUMMARY"] == []
    on_new = received["TEST_CONTACTS"]
    # Every 0.02 s from 0 to 0.1 s (t = 0 once more: pinch() re-initializes).
    assert sorted({m.utime for m in on_new}) == [0, 20_000, 40_000, 60_000, 80_000, 100_000]
    assert list(on_new[-1].digits) == ["index thumb"] and list(on_new[-1].grasped) == [True]


def test_contact_status_merges_objects_but_grasps_per_object():
    from synteleop.sim.contact_display import ContactStatus, contact_status

    a = measures.HandContacts(links=("link_15",), digit_force={"thumb": 1.0})
    b = measures.HandContacts(links=("hand_root", "link_3"), digit_force={"index": 0.5, "palm": 0.25})
    assert contact_status({"a": a, "b": b}) == ContactStatus(("index", "thumb", "palm"), 1.75, True)
    c = measures.HandContacts(links=("link_3",), digit_force={"index": 0.5})
    # Two digits touch, but on two objects: neither is grasped.
    assert contact_status({"a": a, "c": c}) == ContactStatus(("index", "thumb"), 1.5, False)
    assert contact_status({}) == ContactStatus()
    assert b.force_per_digit == (0.5, 0.0, 0.0, 0.0, 0.25)


def _systems(server) -> dict[str, object]:
    return {s.get_name(): s for s in server.diagram.GetSystems()}


def test_contact_display_only_with_meshcat(config):
    from pydrake.geometry import Meshcat
    from pydrake.multibody.meshcat import ContactVisualizer

    from synteleop.sim.contact_display import STATUS_PATH
    from synteleop.sim.server import build_simulation

    plain = build_simulation(config)
    assert not any(isinstance(s, ContactVisualizer) for s in plain.diagram.GetSystems())
    assert "contact_status_display" not in _systems(plain)

    meshcat = Meshcat()
    server = build_simulation(config, meshcat=meshcat)
    assert sum(isinstance(s, ContactVisualizer) for s in server.diagram.GetSystems()) == 1
    display = _systems(server)["contact_status_display"]
    pinch(server)
    server.advance_to(0.1)
    status = display.last_status
    msg = summary_now(server)
    assert status.digits == ("index", "thumb") and status.grasped
    # Drawn at 1/32 s: its last sample (t = 3/32 s) is close to the summary's at 0.1 s.
    assert status.total_normal_force == pytest.approx(msg.total_normal_force[0], rel=0.2)
    for path in (f"{STATUS_PATH}/index", f"{STATUS_PATH}/thumb", f"{STATUS_PATH}/total_force", "/drake/contact_forces"):
        assert meshcat.HasPath(path), path


# The six markers once they are all in the page's scene tree and the force bar's length has been applied (a
# JSON string), else null. The bar's transform can reach the page after the objects (once in a fresh-clone CI
# run under load the tree was read in between, with the bar still at its unit length).
STATUS_TREE = """(() => {
  if (typeof viewer === 'undefined') return null;
  const node = viewer.scene_tree.find(['contact_status']);
  const out = {};
  for (const [name, child] of Object.entries(node.children)) {
    let rgb = null;
    child.object.traverse(o => { if (o.material && rgb === null) rgb = [o.material.color.r, o.material.color.g, o.material.color.b]; });
    out[name] = {visible: child.object.visible, rgb, scale_z: child.object.matrix.elements[10]};
  }
  return Object.keys(out).length === 6 && out.total_force.scale_z !== 1 ? JSON.stringify(out) : null;
})()"""


def test_contact_status_shows_in_the_browser(config, browser, tmp_path):
    """What a person sees: the page's scene tree has the index and thumb halos shown, the others hidden, and a
    green total-force bar as long as sqrt(force / 1 N) * 4 cm."""
    import base64
    import json

    from pydrake.geometry import Meshcat, MeshcatParams

    from synteleop.sim.contact_display import BAR_METERS_AT_1_N
    from synteleop.sim.server import build_simulation

    params = MeshcatParams()
    params.host = "localhost"
    meshcat = Meshcat(params)
    server = build_simulation(config, meshcat=meshcat)
    pinch(server)
    server.advance_to(0.1)
    force = _systems(server)["contact_status_display"].last_status.total_normal_force
    browser.call("Page.enable")
    browser.call("Page.navigate", url=meshcat.web_url())
    tree = json.loads(browser.wait_for(STATUS_TREE, timeout=45, what="the contact status markers in the page"))
    shown = {name for name, node in tree.items() if node["visible"]}
    assert shown == {"index", "thumb", "total_force"}, tree
    bar = tree["total_force"]
    assert bar["scale_z"] == pytest.approx(BAR_METERS_AT_1_N * np.sqrt(force), rel=1e-6)
    r, g, b = bar["rgb"]
    assert g > 2 * r and g > 2 * b, f"the bar of a grasp is not green: {bar}"
    shot = base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])
    (tmp_path / "contact_status.png").write_bytes(shot)
