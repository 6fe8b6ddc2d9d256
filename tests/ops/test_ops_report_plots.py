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


def _logs():
    logs = {}
    for k, aid in enumerate(("f1", "f2")):
        recs = [{"type": "start", "role": "follower", "period_s": 0.05}]
        recs += [{"type": "gain", "t_s": float(i), "accepted": i != 2,
                  "diag_P": [100.0 + i + k, 7.0, 0.0 if i == 0 else 30.0, 37.0]}
                 for i in range(1, 6)]
        recs += [{"type": "telemetry", "t_s": 0.1 * i, "exec_ms": 1.0 + (i % 7) * 0.3}
                 for i in range(200)]
        logs[aid] = recs
    return logs


def test_learned_p_is_a_titled_log_plot_of_relative_errors_legible_without_colour():
    import matplotlib.pyplot as plt

    from swarm_service.ops.report import learned_p_figure

    fig = learned_p_figure(_logs(), [227.77, 7.41, 36.88, 37.49])
    ax = fig.axes[0]
    try:
        assert ax.get_yscale() == "log"
        assert "relative error" in ax.get_ylabel() and ax.get_title()
        lines = ax.get_lines()
        assert len(lines) == 8  # 2 followers x 4 entries, rejected updates left out
        assert all(len(ln.get_xdata()) == 4 for ln in lines)
        f1 = [ln for ln in lines if ln.get_label().startswith("f1 ")]
        assert len({(ln.get_marker(), ln.get_linestyle()) for ln in f1}) == 4
        assert len({ln.get_color() for ln in f1}) == 1
        y = lines[2].get_ydata()  # f1 p33 starts at 30 (7 below P*): relative, not absolute
        assert abs(y[0] - abs(30.0 - 36.88) / 36.88) < 1e-9
    finally:
        plt.close(fig)


def test_the_tick_histogram_is_scaled_to_the_data_and_points_at_a_far_deadline():
    import matplotlib.pyplot as plt

    from swarm_service.ops.report import tick_times_figure

    logs = _logs()
    fig = tick_times_figure(logs, {aid: recs[0] for aid, recs in logs.items()})
    ax = fig.axes[0]
    try:
        assert ax.get_xlim()[1] < 5.0  # ticks take 1-3 ms: not squeezed left of 50 ms
        notes = [t.get_text() for t in ax.texts]
        assert any("deadline 50 ms" in n for n in notes), notes
        assert ax.get_title() and ax.get_ylabel() == "ticks"
    finally:
        plt.close(fig)
