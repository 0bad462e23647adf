"""`synteleop export` writes what LeRobot's own writer writes: files, info.json, Parquet schemas, stats.

The reference, `tests/lerobot_reference/`, is the first frames of the two golden
logs as built by our exporter, written once by LeRobot's writer
(`LeRobotDataset.create` / `add_frame` / `save_episode` / `finalize`);
`make lerobot-reference` regenerates it (tools/lerobot_reference.py, in the
LeRobot venv of `make lerobot-check`). No LeRobot is needed here: the export of
the same logs is compared with it file by file, schema by schema. Values are not
compared (the reference has 3 frames an episode), but the rules that LeRobot
does not check itself are: no NaN, no null stats, an integer fps.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from synteleop.tools import export

HERE = Path(__file__).resolve().parent
REFERENCE = HERE / "lerobot_reference"
LOGS = [HERE / "golden" / "cube_grasp.lcmlog", HERE / "golden" / "postures.lcmlog"]
# Our columns of meta/episodes beside LeRobot's (the lift verdict and the synteleop metadata).
OUR_EPISODE_COLUMNS = ["success", "synteleop"]
# info.json values that depend on the number of frames.
TOTALS = ("total_frames",)


@pytest.fixture(scope="module")
def exported(drake_models_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "dataset"
    export.export_logs(LOGS, out, task="teleoperated grasp")
    return out


def _files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def _schema(path: Path) -> list[tuple[str, str]]:
    import pyarrow.parquet as pq

    return [(field.name, str(field.type)) for field in pq.read_schema(path)]


def _metadata(path: Path, key: bytes) -> dict:
    import pyarrow.parquet as pq

    return json.loads(pq.read_schema(path).metadata[key])


def test_same_files(exported):
    assert _files(exported) == _files(REFERENCE)


def test_info_json_matches(exported):
    ours = json.loads((exported / export.INFO_PATH).read_text())
    ref = json.loads((REFERENCE / export.INFO_PATH).read_text())
    assert sorted(ours) == sorted(ref)  # key order differs between LeRobot releases
    assert {k: v for k, v in ours.items() if k not in TOTALS} == {k: v for k, v in ref.items() if k not in TOTALS}
    assert ours["codebase_version"] == "v3.0" and type(ours["fps"]) is int


def test_data_parquet_schema_matches(exported):
    path = export.DATA_PATH.format(chunk_index=0, file_index=0)
    assert _schema(exported / path) == _schema(REFERENCE / path)
    # The Hugging Face features LeRobot's writer leaves in the schema metadata (its fingerprint aside).
    ref = _metadata(REFERENCE / path, b"huggingface")
    assert _metadata(exported / path, b"huggingface")["info"] == ref["info"]


def test_episodes_parquet_schema_matches(exported):
    path = export.EPISODES_PATH.format(chunk_index=0, file_index=0)
    ours, ref = _schema(exported / path), _schema(REFERENCE / path)
    assert ours[: len(ref)] == ref
    assert [name for name, _ in ours[len(ref) :]] == OUR_EPISODE_COLUMNS


def test_tasks_parquet_matches(exported):
    ours, ref = exported / export.TASKS_PATH, REFERENCE / export.TASKS_PATH
    assert _schema(ours) == _schema(ref)
    # pandas (LeRobot's reader) takes the task text as the index from this metadata.
    ours_meta, ref_meta = _metadata(ours, b"pandas"), _metadata(ref, b"pandas")
    for key in ("index_columns", "column_indexes", "columns"):
        assert ours_meta[key] == ref_meta[key], key


def test_stats_json_matches(exported):
    ours = json.loads((exported / export.STATS_PATH).read_text())
    ref = json.loads((REFERENCE / export.STATS_PATH).read_text())
    assert sorted(ours) == sorted(ref)
    for name, stats in ref.items():
        assert list(ours[name]) == list(stats), name
        for stat, value in stats.items():
            assert len(ours[name][stat]) == len(value), (name, stat)


def test_no_nan_and_no_null_stats(exported):
    import numpy as np

    dataset = export.load_dataset(exported)
    for index in range(dataset.info["total_episodes"]):
        for name, values in dataset.episode(index).items():
            if values.dtype.kind == "f":
                assert np.isfinite(values).all(), name
    stats = json.loads((exported / export.STATS_PATH).read_text())
    for name, entry in stats.items():
        for stat, value in entry.items():
            assert all(v is not None and math.isfinite(v) for v in value), (name, stat)


def test_width_one_feature_is_a_scalar_column(drake_models_dir, tmp_path, monkeypatch):
    """One synergy coefficient is stored as LeRobot stores its shape-[1] features (a plain column), not a list."""
    monkeypatch.setattr(export, "shared_shapes", lambda logs: (1, []))
    info = export.export_logs(LOGS[1:], tmp_path / "d")
    assert info["features"]["observation.synergy_coefficients"]["shape"] == [1]
    path = export.DATA_PATH.format(chunk_index=0, file_index=0)
    ours = dict(_schema(tmp_path / "d" / path))
    ref = dict(_schema(REFERENCE / path))
    assert (
        ours["observation.synergy_coefficients"] == "double"
        and ours["valid.observation.synergy_coefficients"] == ref["next.done"]
    )
    hf = _metadata(tmp_path / "d" / path, b"huggingface")["info"]["features"]
    ref_hf = _metadata(REFERENCE / path, b"huggingface")["info"]["features"]
    assert hf["observation.synergy_coefficients"] == dict(ref_hf["log_utime"], dtype="float64")
