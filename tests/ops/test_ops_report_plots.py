"""The run's plots on a folder with no telemetry yet (a demo stopped during start-up): files
are written and matplotlib says nothing on the terminal."""

import json
import warnings

from swarm_service.ops.report import write_plots


def test_plots_of_a_run_without_telemetry_raise_no_library_warning(tmp_path):
    (tmp_path / "agents").mkdir()
    (tmp_path / "agents" / "f1.jsonl").write_text(
        json.dumps({"t": 1.0, "type": "start", "role": "follower", "period_s": 0.05}) + "\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        paths = write_plots(tmp_path)
    assert [str(w.message) for w in caught] == []
    assert all(p.exists() for p in paths)
