"""`synteleop bench`: the output format and the ratios (never the speeds themselves)."""

import json

import pytest

from synteleop import cli
from synteleop.tools.bench import ratios


def test_ratios_against_targets_and_peer():
    results = {
        "core_us": {"projection_plus_map_k2": {"median": 10.0, "p99": 30.0}},
        "retarget_vs_dex": {
            "ours_vector": {"median_ms": 0.46, "p99_ms": 2.0},
            "ratio_vector": {"median_speedup": 12.0, "error_ratio": 0.99},
        },
        "latency_ms": {"camera": {"capture_to_applied": {"median": 50.0}}},
        "experiment_trials_per_min": {"jobs_2": 20.0, "jobs_2_system_allocator": 16.0},
        "sim_rtf": {"meshcat": {"realtime_factor": 1.5}},
    }
    r = ratios(results)
    assert r["projection_plus_map_vs_20us_target"] == pytest.approx(0.5)
    assert r["vector_median_vs_0.23ms_target"] == pytest.approx(2.0)
    assert r["vector_p99_vs_1ms_target"] == pytest.approx(2.0)
    assert r["dex_over_ours_vector_median"] == 12.0 and r["ours_over_dex_vector_tip_error"] == 0.99
    assert r["capture_to_applied_in_frames_at_30fps"] == pytest.approx(1.5)
    assert r["trials_per_min_jobs_2_vs_25_target"] == pytest.approx(0.8)
    assert r["mimalloc_over_system_allocator_throughput_jobs_2"] == pytest.approx(1.25)
    assert r["sim_meshcat_vs_realtime"] == 1.5
    assert "trials_per_min_jobs_1_vs_25_target" not in r  # absent rows give no ratio
    assert ratios({"retarget_vs_dex": {"dex": "skipped: not installed"}}) == {}


def test_bench_json_and_markdown(tmp_path, capsys):
    table = tmp_path / "bench.md"
    assert cli.main(["bench", "--rows", "filter_lag_frames", "--json", "--markdown", str(table)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"machine", "date", "input", "filter_lag_frames", "ratios"} <= set(out)
    lag = out["filter_lag_frames"]
    assert 0 <= lag["step_50pct_frames"] <= lag["step_90pct_frames"]
    lines = table.read_text().splitlines()
    assert lines[0].startswith(out["date"]) and "| filter_lag_frames | step_90pct_frames |" in table.read_text()
