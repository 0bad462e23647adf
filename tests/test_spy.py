"""`synteleop spy`: the types jar holds a class for every type on our channels, and lcm-spy decodes with it.

The lcm-spy window itself needs a display: `test_lcm_spy_under_xvfb` runs it
in Xvfb (Debian's xvfb, installed by .ci/run; skipped when absent, failed under CI=true), plays a
log with lcm-logplayer and checks what lcm-spy printed and what it drew (its
framebuffer, saved as lcm_spy.png beside the test's temporary files).
"""

from __future__ import annotations

import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from synteleop.tools import spy

from .conftest import require_program


@pytest.fixture(scope="module")
def types_jar(tmp_path_factory) -> Path:
    """The jar built through the command line (`synteleop spy --check`) into a temporary folder."""
    require_program("javac", "default-jdk-headless")
    require_program("jar", "default-jdk-headless")
    jar = tmp_path_factory.mktemp("spy") / "types.jar"
    out = subprocess.run(
        [sys.executable, "-m", "synteleop.cli", "spy", "--check", "--jar", str(jar)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    classes = spy.expected_classes()
    assert f"check ok: all {len(classes)} classes present" in out.stdout
    assert "built now" in out.stdout
    return jar


def _python_types():
    from drake import lcmt_allegro_command, lcmt_allegro_status, lcmt_iiwa_command, lcmt_iiwa_status

    import synteleop_lcm

    ours = [
        getattr(synteleop_lcm, name.split(".")[1]) for name in spy.expected_classes() if name.startswith("synteleop")
    ]
    return [*ours, lcmt_allegro_command, lcmt_allegro_status, lcmt_iiwa_command, lcmt_iiwa_status]


def test_every_type_on_our_channels_has_a_class(types_jar):
    classes = spy.expected_classes()
    # Every .lcm file, ours and the Drake mirrors; each Python type has its Java class.
    assert len(classes) == len(spy.lcm_files())
    assert {f"{t.__module__.split('.')[0]}.{t.__name__}" for t in _python_types()} == set(classes)
    assert spy.missing_classes(types_jar, classes) == []
    assert spy.javap_check(types_jar, classes) == []


def test_every_pipeline_channel_has_its_type_among_the_classes():
    channels = spy.channel_classes()
    assert channels["CONTACT_SUMMARY"] == "synteleop_lcm.contact_summary_t"
    assert channels["IIWA_STATUS"] == "drake.lcmt_iiwa_status"
    assert set(channels.values()) <= set(spy.expected_classes())


def test_jar_is_cached_and_rebuilt_when_a_type_changes(types_jar, tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "synteleop.cli", "spy", "--check", "--jar", str(types_jar)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0 and "up to date" in out.stdout, out.stdout + out.stderr
    # Staleness: a .lcm file newer than the jar means rebuild.
    lcm_file = tmp_path / "probe_t.lcm"
    lcm_file.write_text("package probe;\nstruct probe_t { int64_t utime; }\n")
    jar_time = types_jar.stat().st_mtime
    os.utime(lcm_file, (jar_time - 10, jar_time - 10))
    assert not spy.jar_is_stale(types_jar, [lcm_file])
    os.utime(lcm_file, (jar_time + 10, jar_time + 10))
    assert spy.jar_is_stale(types_jar, [lcm_file])
    assert spy.jar_is_stale(tmp_path / "absent.jar", [lcm_file])
    assert spy.expected_classes([lcm_file]) == ["probe.probe_t"]


def test_spy_command_puts_both_jars_on_the_classpath(types_jar):
    argv, env = spy.spy_command("udpm://239.255.76.67:7667?ttl=0", types_jar)
    assert argv[1] == "--lcm-url=udpm://239.255.76.67:7667?ttl=0"
    parts = env["CLASSPATH"].split(os.pathsep)
    assert parts[:2] == [str(spy.lcmgen.lcm_jar()), str(types_jar)]
    assert Path(argv[0]).name == "lcm-spy"


def _write_log(path: Path) -> dict[str, int]:
    """A log with one channel per type family (the real channel names), 100 messages each."""
    import lcm
    from drake import lcmt_allegro_command, lcmt_iiwa_status

    from synteleop.sim.lcm_interface import contact_summary_message
    from synteleop.sim.measures import HandContacts
    from synteleop_lcm import hand_landmarks_t, process_status_t

    log = lcm.EventLog(str(path), "w", overwrite=True)
    counts: dict[str, int] = {}
    for i in range(100):
        t = 10_000 * i
        status = process_status_t()
        status.utime, status.process, status.state = t, "sim", "running"
        status.num_counters, status.counter_names, status.counter_values = 1, ["commands"], [i]
        landmarks = hand_landmarks_t()
        landmarks.utime = t
        landmarks.image_landmarks = [[0.5, 0.5, 0.0]] * 21
        landmarks.world_landmarks = [[0.0, 0.01 * k, 0.0] for k in range(21)]
        command = lcmt_allegro_command()
        command.utime, command.num_joints, command.joint_position = t, 16, [0.1] * 16
        iiwa = lcmt_iiwa_status()
        iiwa.utime, iiwa.num_joints = t, 7
        for field in ("measured", "commanded", "ipo"):
            setattr(iiwa, f"joint_position_{field}", [0.2] * 7)
        for field in ("joint_velocity_estimated", "joint_torque_measured", "joint_torque_commanded"):
            setattr(iiwa, field, [0.0] * 7)
        iiwa.joint_torque_external = [0.0] * 7
        contacts = contact_summary_message(t, {"cube": HandContacts(("link_15",), {"thumb": 0.01 * i})})
        for channel, msg in (
            ("SYNTELEOP_STATUS", status),
            ("HAND_LANDMARKS", landmarks),
            ("ALLEGRO_COMMAND", command),
            ("IIWA_STATUS", iiwa),
            ("CONTACT_SUMMARY", contacts),
        ):
            log.write_event(t, channel, msg.encode())
            counts[channel] = counts.get(channel, 0) + 1
    log.close()
    return counts


DECODE_JAVA = """
import lcm.logging.Log;
import java.util.HashMap;
import java.util.TreeMap;

// What lcm-spy does: find the class whose LCM_FINGERPRINT starts the message, construct it from the bytes.
public class DecodeLog {
  public static void main(String[] args) throws Exception {
    HashMap<Long, Class<?>> byFingerprint = new HashMap<>();
    for (int i = 1; i < args.length; i++) {
      Class<?> c = Class.forName(args[i]);
      byFingerprint.put(c.getField("LCM_FINGERPRINT").getLong(null), c);
    }
    TreeMap<String, Integer> decoded = new TreeMap<>();
    Log log = new Log(args[0], "r");
    try {
      while (true) {
        Log.Event e = log.readNext();
        long fp = java.nio.ByteBuffer.wrap(e.data, 0, 8).getLong();
        Class<?> c = byFingerprint.get(fp);
        if (c != null) c.getConstructor(byte[].class).newInstance((Object) e.data);
        decoded.merge(e.channel + "=" + (c == null ? "UNDECODABLE" : c.getSimpleName()), 1, Integer::sum);
      }
    } catch (java.io.EOFException end) {
    }
    System.out.println("DECODED " + decoded);
  }
}
"""


def test_java_classes_decode_a_log_of_our_messages(types_jar, tmp_path):
    """The jar's classes decode bytes our Python processes wrote (lcm-spy's own lookup by fingerprint)."""
    java = shutil.which("java")
    log_path = tmp_path / "spy.lcmlog"
    counts = _write_log(log_path)
    source = tmp_path / "DecodeLog.java"
    source.write_text(DECODE_JAVA)
    out = subprocess.run(
        [java, "-cp", f"{spy.lcmgen.lcm_jar()}{os.pathsep}{types_jar}", str(source), str(log_path),
         *spy.expected_classes()],
        capture_output=True,
        text=True,
        timeout=120,
    )  # fmt: skip
    line = next((x for x in out.stdout.splitlines() if x.startswith("DECODED")), None)
    assert line is not None, out.stdout + out.stderr
    assert "UNDECODABLE" not in line
    for channel, n in counts.items():
        assert f"{channel}=" in line, line
        assert sum(int(v) for k, v in (kv.split("=")[0::2] for kv in line[9:-1].split(", ")) if k == channel) == n
    # ALLEGRO_COMMAND and IIWA_COMMAND share one fingerprint (the same fields): either class decodes it.
    assert "ALLEGRO_COMMAND=lcmt_allegro_command" in line or "ALLEGRO_COMMAND=lcmt_iiwa_command" in line


def _read_xwd(path: Path) -> np.ndarray:
    """The Xvfb framebuffer file (XWD, 32 bits per pixel) as an H x W x 3 array."""
    data = path.read_bytes()
    header_size, _version, _format, _depth, width, height = struct.unpack(">6I", data[:24])
    bits_per_pixel, bytes_per_line = struct.unpack(">2I", data[44:52])
    ncolors = struct.unpack(">I", data[76:80])[0]
    assert bits_per_pixel == 32
    offset = header_size + 12 * ncolors
    pixels = np.frombuffer(data, np.uint8, count=height * bytes_per_line, offset=offset)
    return pixels.reshape(height, bytes_per_line)[:, : width * 4].reshape(height, width, 4)[:, :, :3]


def _distinct_fingerprints() -> int:
    return len({t._get_packed_fingerprint() for t in _python_types()})


def test_lcm_spy_under_xvfb(types_jar, tmp_path, lcm_url):
    import cv2

    xvfb_run = require_program("xvfb-run", "xvfb")
    fbdir = tmp_path / "fb"
    fbdir.mkdir()
    argv, env = spy.spy_command(lcm_url, types_jar)
    env["LCM_JVM_OPT"] = "-Xmx128m -Xms32m -Djava.util.prefs.userRoot=" + str(tmp_path / "prefs")
    stdout = (tmp_path / "lcm_spy.out").open("w")
    proc = subprocess.Popen(
        [xvfb_run, "-a", "-s", f"-screen 0 1024x768x24 -fbdir {fbdir}", *argv],
        stdout=stdout,
        stderr=subprocess.STDOUT,
        env=env,
        start_new_session=True,  # its own process group: xvfb-run, Xvfb and the JVM stop together
    )
    try:
        want = f"Found {_distinct_fingerprints()} LCM types"
        deadline = time.monotonic() + 60
        text = ""
        while "LCM: TTL set to zero" not in text or want not in text:
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"lcm-spy did not start (want {want!r}):\n{text[-3000:]}")
            time.sleep(0.2)
            text = (tmp_path / "lcm_spy.out").read_text()
        time.sleep(1.0)
        before = _read_xwd(fbdir / "Xvfb_screen0")
        log_path = tmp_path / "spy.lcmlog"
        _write_log(log_path)
        player = Path(sys.executable).parent / "lcm-logplayer"
        subprocess.run([str(player), f"--lcm-url={lcm_url}", str(log_path)], timeout=30, check=True)
        time.sleep(1.5)
        after = _read_xwd(fbdir / "Xvfb_screen0")
        cv2.imwrite(str(tmp_path / "lcm_spy.png"), after[:, :, ::-1])
        assert proc.poll() is None, "lcm-spy exited while the log played"
        # The window gained one table row per channel: dark text pixels appear.
        dark_before = int(np.count_nonzero(before.max(axis=2) < 80))
        dark_after = int(np.count_nonzero(after.max(axis=2) < 80))
        assert float(after.std()) > 10.0, "the lcm-spy window is blank"
        assert dark_after > dark_before + 200, (dark_before, dark_after)
        print(f"lcm-spy: {want}; dark pixels {dark_before} -> {dark_after} after the log; see {tmp_path}/lcm_spy.png")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        stdout.close()
