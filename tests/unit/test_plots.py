"""Residual maps: cell means for many points (exact arithmetic on a constructed field)."""

import numpy as np
import pytest

from starcal.plots.residuals import MAX_ARROWS, cell_means, residual_map


def test_cell_means_average_each_cell():
    # Two points in each of two cells of a 4-column grid over a 400 x 200 detector (100 px
    # cells): each cell's mean is the average of its two residuals, its centre their centroid.
    xy = np.array([[10.0, 10.0], [30.0, 50.0], [350.0, 150.0], [390.0, 190.0]])
    res = np.array([[1.0, 0.0], [3.0, 2.0], [-1.0, -1.0], [-3.0, 1.0]])
    centres, means, per_cell = cell_means(xy, res, (400, 200), columns=4)
    np.testing.assert_allclose(centres, [[20.0, 30.0], [370.0, 170.0]])
    np.testing.assert_allclose(means, [[2.0, 1.0], [-2.0, 0.0]])
    assert per_cell == 2.0


def test_cell_means_keep_a_systematic_pattern_and_average_the_noise():
    # A radial pattern 0.05 px/100 px plus σ = 0.3 px noise over 100,000 points in 32 x 24
    # cells: ~130 points per cell, so each cell mean's noise is 0.3/√130 = 0.026 px per axis
    # and the pattern (linear) is exact at the cell's centroid; every one of the 1,536 means
    # lies within 0.15 px (5.7σ: a chance of 1e-5 that any does not) of it (seed fixed).
    rng = np.random.default_rng(3)
    w, h = 1024, 768
    xy = rng.uniform([0, 0], [w, h], size=(100_000, 2))
    pattern = lambda p: 5e-4 * (p - [w / 2, h / 2])  # noqa: E731
    res = pattern(xy) + rng.normal(0, 0.3, size=xy.shape)
    centres, means, per_cell = cell_means(xy, res, (w, h))
    assert per_cell == pytest.approx(100_000 / (32 * 24))
    assert np.abs(means - pattern(centres)).max() < 0.15


@pytest.mark.parametrize("n", [MAX_ARROWS - 1, 4 * MAX_ARROWS])
def test_residual_map_draws_few_or_many_points(tmp_path, n):
    rng = np.random.default_rng(4)
    xy = rng.uniform([0, 0], [640, 480], size=(n, 2))
    res = rng.normal(0, 0.1, size=(n, 2))
    flagged = np.zeros(n, bool)
    flagged[:3] = True
    out = tmp_path / "map.png"
    residual_map(out, xy, res, (640, 480), rms=0.14, flagged=flagged)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- issue 21.10: arrows inside the axes, titles whole and readable, legends off the arrows --

@pytest.fixture
def drawn(monkeypatch):
    """The figures the plots draw, kept open instead of written."""
    import starcal.plots.distortion as D
    import starcal.plots.residuals as R

    figs = []

    def keep(fig, path):
        fig.canvas.draw()
        figs.append(fig)

    monkeypatch.setattr(R, "save_figure", keep)
    monkeypatch.setattr(D, "save_figure", keep)
    monkeypatch.setattr(R.pyplot(), "close", lambda fig=None: None)
    return figs


def _tips_inside(ax):
    from matplotlib.quiver import Quiver

    q = next(c for c in ax.collections if isinstance(c, Quiver))
    tips = np.column_stack([q.X + q.U / q.scale, q.Y + q.V / q.scale])
    (x0, x1), (y1, y0) = ax.get_xlim(), ax.get_ylim()
    return bool(((tips[:, 0] >= x0) & (tips[:, 0] <= x1)
                 & (tips[:, 1] >= y0) & (tips[:, 1] <= y1)).all())


def _overlap(a, b):
    return not (a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0)


def test_residual_map_arrows_inside_and_legend_off_them(drawn, tmp_path):
    rng = np.random.default_rng(5)
    xy = rng.uniform([0, 0], [1024, 768], size=(200, 2))
    xy[0] = [1020, 5]  # an outlier at the corner, 8 px off: its arrow crossed the detector
    res = rng.normal(0, 0.1, size=(200, 2))
    res[0] = [8.0, -6.0]
    flagged = np.zeros(200, bool)
    flagged[0] = True
    residual_map(tmp_path / "m.png", xy, res, (1024, 768), rms=0.6, flagged=flagged)
    fig = drawn[-1]
    ax = fig.axes[0]
    assert _tips_inside(ax)
    r = fig.canvas.get_renderer()
    legend = ax.get_legend().get_window_extent(r)
    assert not _overlap(legend, ax.get_window_extent(r))  # below the axes, off the arrows
    title = ax.get_title(loc="left")
    assert "not flagged" in title and "shortened" in title


def test_distortion_field_arrows_inside_and_legend_off_them(drawn, tmp_path):
    from starcal.plots.distortion import distortion_field

    params = {"f": 5114.0, "u0": 511.0, "v0": 386.0, "q1": 3.4e-9, "q2": 1e-15,
              "p1": 2e-7, "p2": -1e-7}
    distortion_field(tmp_path / "d.png", params, (1024, 768))
    fig = drawn[-1]
    ax = fig.axes[0]
    assert _tips_inside(ax)
    r = fig.canvas.get_renderer()
    assert not _overlap(ax.get_legend().get_window_extent(r), ax.get_window_extent(r))


def test_per_image_titles_whole_and_readable(drawn, tmp_path):
    from starcal.plots.residuals import panel_title, residual_maps

    names = ["2019-07-29T204726_Alt40_Azi135_Try1", "2019-07-29T204726_Alt40_Azi135_Try2"]
    rng = np.random.default_rng(6)
    xy = rng.uniform([0, 0], [1024, 768], size=(40, 2))
    res = rng.normal(0, 0.1, size=(40, 2))
    residual_maps(tmp_path / "p.png", xy, res, np.repeat([0, 1], 20), names, (1024, 768))
    fig = drawn[-1]
    titles = [ax.title for ax in fig.axes[:2]]
    for t, name in zip(titles, names):
        assert t.get_text().replace("\n", "") == name  # the whole name, its start kept
        assert t.get_fontsize() >= 8
    r = fig.canvas.get_renderer()
    for ax in fig.axes[:2]:  # inside the figure: not cut
        box = ax.title.get_window_extent(r)
        assert box.x0 >= 0 and box.x1 <= fig.bbox.x1
    long = "x" * 100
    short = panel_title(long)
    assert short.count("\n") == 1 and "…" in short
