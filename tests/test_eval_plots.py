"""The shared figures render to valid PNG with the expected content."""

from __future__ import annotations

import numpy as np

from sigmaslam.eval import plots


def test_error_and_nees_figures_render_png():
    t = np.arange(50)
    fig = plots.plot_error_over_time({"ukf": np.sin(t) ** 2, "rspkf": np.cos(t) ** 2, "odometry": t / 10},
                                     spread={"ukf": (np.zeros(50), np.ones(50))})
    ax = fig.axes[0]
    assert [line.get_label() for line in ax.lines] == ["ukf", "rspkf", "odometry"]
    assert ax.lines[1].get_color() == plots.FILTER_COLORS["rspkf"]
    png = plots.figure_to_png(fig, dpi=40)
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000
    fig2 = plots.plot_nees({"ekf": np.full(50, 2.0)}, band=(1.5, 2.5), dof=2)
    assert fig2.axes[0].get_yscale() == "log"


def test_planar_map_with_ellipses(tmp_path):
    path = np.stack([np.linspace(0, 10, 20), np.zeros(20)], axis=1)
    lm = np.array([[1.0, 2.0], [5.0, -1.0]])
    covs = np.stack([np.diag([0.1, 0.2])] * 2)
    fig = plots.plot_planar_map({"truth": path, "ekf": path + 0.1}, true_landmarks=lm,
                                estimated_landmarks={"ekf": lm + 0.05}, landmark_covariances={"ekf": covs})
    assert len(fig.axes[0].collections) == 1
    out = tmp_path / "map.png"
    plots.save_figure(fig, out, dpi=40)
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert plots.color_for("mine", 1) != plots.color_for("mine", 0)
