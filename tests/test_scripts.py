"""Script helpers that users call directly (rollout summaries)."""

from manip_env import rollout


def test_wilson_interval_brackets_the_rate():
    lo, hi = rollout.wilson_interval(192, 200)
    assert lo < 192 / 200 < hi and 0.9 < lo and hi < 0.99
    assert rollout.wilson_interval(0, 0) == (0.0, 1.0)


def test_plot_summary_writes_a_png(tmp_path):
    eps = [{"final_distance": d, "planning_time_s": {"waypoints": 0.05, "motions": 0.1}} for d in (0.004, 0.01, 0.08)]
    summary = {"env": "manip_env/PandaPush-v0", "success_rate": 2 / 3, "episodes_detail": eps}
    out = tmp_path / "plot.png"
    rollout.plot_summary(summary, out, 0.05)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
