"""The committed Python bindings in lcmtypes/synteleop_lcm are exactly what lcm-gen makes."""

import filecmp

from synteleop.tools.lcmgen import LCMTYPES_DIR, PACKAGE, generate_python, our_lcm_files

from .conftest import require_program


def test_generated_bindings_are_in_sync(tmp_path):
    assert our_lcm_files(), "no .lcm files found"
    fresh = generate_python(tmp_path)
    committed = LCMTYPES_DIR / PACKAGE
    fresh_files = sorted(p.name for p in fresh.glob("*.py"))
    assert fresh_files == sorted(p.name for p in committed.glob("*.py")), "run python -m synteleop.tools.lcmgen"
    for name in fresh_files:
        assert filecmp.cmp(fresh / name, committed / name, shallow=False), f"{name} is stale; regenerate"


def test_every_type_has_utime_first():
    for path in our_lcm_files():
        body = path.read_text().split("{", 1)[1]
        first_field = next(
            line.strip() for line in body.splitlines() if line.strip() and not line.strip().startswith("//")
        )
        assert first_field == "int64_t utime;", f"{path.name}: first field is {first_field!r}"


def test_drake_mirrors_have_the_fingerprints_of_the_drake_wheel(tmp_path):
    import importlib.util

    import drake

    from synteleop.tools.lcmgen import drake_mirror_files

    files = drake_mirror_files()
    assert {p.stem for p in files} == {
        "lcmt_iiwa_command",
        "lcmt_iiwa_status",
        "lcmt_allegro_command",
        "lcmt_allegro_status",
    }
    generate_python(tmp_path, files, package="drake")
    for path in files:
        spec = importlib.util.spec_from_file_location(f"mirror_{path.stem}", tmp_path / "drake" / f"{path.stem}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        mirror = getattr(module, path.stem)
        assert mirror._get_packed_fingerprint() == getattr(drake, path.stem)._get_packed_fingerprint(), path.stem


def test_java_jar_for_lcm_spy_holds_every_type(tmp_path):
    import zipfile

    from synteleop.tools.lcmgen import build_jar

    require_program("javac", "default-jdk-headless")
    jar = build_jar(tmp_path / "types.jar")
    names = set(zipfile.ZipFile(jar).namelist())
    expected = ["drake/lcmt_iiwa_command.class", "drake/lcmt_allegro_status.class"] + [
        f"synteleop_lcm/{t}.class" for t in ("contact_summary_t", "hand_landmarks_t", "object_state_t", "teleop_mode_t")
    ]
    for cls in expected:
        assert cls in names, cls


def test_hand_pose_t_keeps_its_fingerprint():
    """HAND_POSE's layout is pinned: logs recorded with it stay readable. A changed .lcm must change this on purpose."""
    from synteleop_lcm import hand_pose_t

    assert hand_pose_t._get_packed_fingerprint() == bytes.fromhex("f7ed4fe1ad0cf7ec")
    msg = hand_pose_t()
    msg.valid, msg.reject_reason, msg.p_CH = True, "", [0.01, -0.02, 0.6]
    msg.R_CH = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    back = hand_pose_t.decode(msg.encode())
    assert back.valid and list(back.p_CH) == [0.01, -0.02, 0.6] and [list(r) for r in back.R_CH] == msg.R_CH
