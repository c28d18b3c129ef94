"""Figures: images of the right size that are not blank, drawn from the engine's own arrays.

The plotted series are compared with the rollout arrays sliced here (trace rows, the event
buffer), not with anything the figure module computed; the Figure 1 acceptance properties
(||xt|| below r1 for good, W^T|e| <= ||xt|| outside the r-ball and above it inside) are checked
on the data the axes hold.
"""

from __future__ import annotations

import json

import matplotlib.image
import numpy as np
import pytest

from etverify import figures
from etverify.cli import main
from etverify.engine import simulate
from etverify.problem import load_problem
from etverify.sweep import load_sweep

EXPECTED_SHAPE = (round(figures.FIGSIZE[1] * figures.DPI), round(figures.FIGSIZE[0] * figures.DPI))


@pytest.fixture(scope="module")
def problem():
    return load_problem("spring")


@pytest.fixture(scope="module")
def rollouts(problem):
    # The paper's 10 s, so that (a) and (c) include the entry into the r-ball; same config as
    # paper_figure_1 uses, so the CLI test below reuses the compiled loop.
    return figures.simulate_figure1(problem, 10.0)


@pytest.fixture(scope="module")
def constant_rollout(problem):
    # The config builtin_figures uses, so the CLI test reuses the compiled loop.
    return figures.simulate_case1_constant(problem, 10.0)


def _line(ax, gid):
    found = [line for line in ax.get_lines() if line.get_gid() == gid]
    assert len(found) == 1, gid
    return found[0]


def _events(ax):
    found = [c for c in ax.collections if c.get_gid() == "events"]
    assert len(found) == 1
    return np.array([seg[0][0] for seg in found[0].get_segments()])


def _assert_image(path):
    assert path.is_file() and path.stat().st_size > 10_000
    img = matplotlib.image.imread(path)
    assert img.shape[:2] == EXPECTED_SHAPE
    rgb = img[..., :3].reshape(-1, 3)
    assert len(np.unique(rgb, axis=0)) > 20  # not one colour (lines, text, legend)
    # Some pixels of each drawn colour family: the blue ||xt|| line and the orange W^T|e|.
    assert np.any((rgb[:, 2] > 0.5) & (rgb[:, 0] < 0.25))  # dark blue
    assert np.any((rgb[:, 0] > 0.8) & (rgb[:, 1] > 0.35) & (rgb[:, 2] < 0.2))  # orange


def test_figure1_lines_are_the_rollout_traces(problem, rollouts):
    figs = figures.figure1_panels(problem, rollouts)
    scale = problem.trigger_weight_scale
    for key, case in (("case1", "case1"), ("case2", "case2"), ("case1_zoom", "case1")):
        ro = rollouts[case]
        n = int(ro.trace_count[0])
        assert n < ro.trace_t.shape[1]  # the whole run fits in the trace
        ax = figs[key].axes[0]
        xt = _line(ax, "xt")
        np.testing.assert_array_equal(xt.get_xdata(), ro.trace_t[0, :n])
        np.testing.assert_array_equal(xt.get_ydata(), ro.trace_xt[0, :n])
        we = _line(ax, "we")
        np.testing.assert_array_equal(we.get_xdata(), ro.trace_t[0, :n])
        np.testing.assert_allclose(we.get_ydata(), scale * ro.trace_lhs[0, :n], rtol=1e-15)
        assert _line(ax, "r").get_ydata()[0] == problem.r
        assert _line(ax, "r1").get_ydata()[0] == problem.r1
        # Event ticks = the engine's event buffer (a separate output from the trace).
        k = int(ro.n_events[0])
        np.testing.assert_allclose(_events(ax), ro.event_times[0, :k], rtol=0, atol=1e-12)
        assert ax.get_yscale() == "log"
        assert ax.get_xlabel() and ax.get_ylabel() and ax.get_title()
        assert figs[key].legends and len(figs[key].legends[0].get_texts()) >= 5
    zoom = figs["case1_zoom"].axes[0]
    assert zoom.get_xlim()[0] > 1.0  # the zoom starts after the transient
    assert zoom.get_ylim()[1] < 1.0


def test_figure1_shows_what_the_paper_describes(problem, rollouts):
    ax = figures.figure1_panels(problem, rollouts)["case1"].axes[0]
    t = _line(ax, "xt").get_xdata()
    xt = _line(ax, "xt").get_ydata()
    we = _line(ax, "we").get_ydata()
    r, r1 = problem.r, problem.r1
    below = np.flatnonzero(xt < r1)
    assert below.size and np.all(xt[below[0]:] < r1)  # falls below r1 and stays there
    assert t[below[0]] < 6.0
    # W^T|e| <= ||xt|| while ||xt|| > r (equality at the located events, up to event_tol).
    # Points on the sphere ||xt|| = r are left out: when xt leaves the ball with the trigger
    # already true, the event fires at the crossing with W^T|e| > ||xt|| just before it.
    outside = (xt > r * (1 + 1e-6)) & np.isfinite(we)
    assert outside.sum() > 1000
    assert np.max(we[outside] - xt[outside]) <= 1e-6 * np.max(xt)
    inside = (xt < r) & np.isfinite(we)
    assert np.max(we[inside] / xt[inside]) > 2.0  # inside the ball it exceeds ||xt||


def test_case1_policy_figure_draws_both_rollouts(problem, rollouts, constant_rollout):
    fig = figures.case1_policy_figure(problem, rollouts["case1"], constant_rollout)
    ax = fig.axes[0]
    for name, ro in (("adaptive", rollouts["case1"]), ("constant", constant_rollout)):
        k = int(ro.n_events[0])
        line = _line(ax, name)
        # gaps = differences of the engine's event buffer; x = ||xt|| on the event rows
        np.testing.assert_allclose(line.get_ydata(), np.diff(ro.event_times[0, :k]),
                                   atol=1e-12, rtol=0)
        n = int(ro.trace_count[0])
        rows = ro.trace_event[0, :n] > 0
        np.testing.assert_array_equal(line.get_xdata(), ro.trace_xt[0, :n][rows][:-1])
    # the paper's point: constant L updates far more often than adaptive L
    assert constant_rollout.n_events[0] > 10 * rollouts["case1"].n_events[0]


@pytest.mark.slow
def test_figures_command_writes_images(tmp_path, capsys, constant_rollout):
    assert main(["figures", "--out", str(tmp_path), "--quiet"]) == 0
    printed = capsys.readouterr().out.split()
    for stem in figures.FIGURE1_STEMS.values():
        png, pdf = tmp_path / f"{stem}.png", tmp_path / f"{stem}.pdf"
        assert str(png) in printed and str(pdf) in printed
        _assert_image(png)
        assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 5_000
    extra = tmp_path / f"{figures.EXTRA_STEMS['case1_gap_vs_xt']}.png"
    img = matplotlib.image.imread(extra)
    assert img.shape[:2] == EXPECTED_SHAPE and len(np.unique(img[..., :3].reshape(-1, 3),
                                                             axis=0)) > 20
    assert not list(tmp_path.glob(".*.tmp"))  # nothing half-written left behind


def test_figures_command_bad_sweep_folder(tmp_path, capsys):
    assert main(["figures", "--sweep", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sweep" in err[0]


# ----------------------------------------------------------------------------------------------
# Sweep plots, fed with engine output written in the sweep folder format (docs/sweep_format.md)

SWEEP_HORIZON = 2.0


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory, problem):
    """A small sweep folder written from real rollouts (4 trajectories, 2 s, both L policies).

    Only the columns the figures read are written. ``T_theorem`` is a stand-in (a fixed
    fraction of the observed minimum): the plot's job is to draw whatever bound it is given.
    """
    x0 = np.array([[5.0, -1.0], [2.0, 0.5], [1.2, 0.0], [3.0, 2.0]])
    phase = np.array([0.0, 1.0, 2.0, 3.0])
    # The settings the sweep command re-simulates with (it re-runs these same 4 trajectories,
    # so the compiled loops are shared).
    ad = simulate(problem, "case1", x0, phase, figures.traced_config(SWEEP_HORIZON, "adaptive"))
    co = simulate(problem, "case1", x0, phase, figures.traced_config(SWEEP_HORIZON, "constant"))
    table = {
        "index": np.arange(4), "x0_1": x0[:, 0], "x0_2": x0[:, 1], "phase": phase,
        "xt_at_t0": ad.xt_at_t0, "n_events": ad.n_events, "min_inter_event": ad.min_inter_event,
        "T_theorem": ad.min_inter_event * 1e-4, "t_first_entry": ad.t_first_entry,
        "rate_hz": ad.n_events / ad.t_end, "rate_constant_hz": co.n_events / co.t_end,
    }
    gaps = np.concatenate([np.diff(ad.event_times[b, :ad.n_events[b]]) for b in range(4)])
    gaps_c = np.concatenate([np.diff(co.event_times[b, :co.n_events[b]]) for b in range(4)])
    edges = np.geomspace(1e-4, 1.0, 41)
    d = tmp_path_factory.mktemp("sweep")
    np.savez(d / "trajectories.npz", **table)
    np.savez(d / "inter_event.npz", edges=edges, counts=np.histogram(gaps, edges)[0],
             counts_constant=np.histogram(gaps_c, edges)[0],
             T_min=np.min(table["T_theorem"]))
    summary = {"format": "etverify-sweep/1", "config": {"horizon": SWEEP_HORIZON},
               "problem": {"name": "spring", "reference": "case1", "r": problem.r,
                           "r1": problem.r1, "sigma": problem.sigma, "n": 2},
               "n_trajectories": 4, "periodic_baseline": None}
    (d / "summary.json").write_text(json.dumps(summary))
    return d, table, gaps, ad


def test_sweep_plots_draw_the_sweep_arrays(sweep_dir):
    d, table, gaps, _ad = sweep_dir
    data = load_sweep(d)
    fig = figures.plot_T_vs_min_gap(data.trajectories["T_theorem"],
                                    data.trajectories["min_inter_event"])
    pts = _line(fig.axes[0], "points")
    np.testing.assert_array_equal(pts.get_xdata(), table["T_theorem"])
    np.testing.assert_array_equal(pts.get_ydata(), table["min_inter_event"])
    ident = _line(fig.axes[0], "identity")
    np.testing.assert_array_equal(ident.get_xdata(), ident.get_ydata())
    assert fig.axes[0].get_xscale() == fig.axes[0].get_yscale() == "log"

    obs = float(np.min(table["min_inter_event"]))
    fig = figures.plot_inter_event_distribution(data.inter_event["edges"],
                                                data.inter_event["counts"], 1e-6, obs)
    assert _line(fig.axes[0], "observed_min").get_xdata()[0] == obs == np.min(gaps)
    assert _line(fig.axes[0], "T_theorem").get_xdata()[0] == 1e-6
    hist = [p for p in fig.axes[0].patches if p.get_gid() == "adaptive"]
    assert len(hist) == 1 and fig.axes[0].get_xlim()[0] < 1e-6

    fig = figures.plot_entry_time(table["xt_at_t0"], table["t_first_entry"], SWEEP_HORIZON,
                                  0.0154)
    entered = np.isfinite(table["t_first_entry"])
    never = _line(fig.axes[0], "never")  # 2 s is too short for the far starts to enter
    assert never.get_xdata().size == int((~entered).sum()) > 0
    np.testing.assert_array_equal(never.get_xdata(), table["xt_at_t0"][~entered])


def test_gap_vs_xt_uses_the_event_points_of_the_trace(problem, rollouts):
    tr = figures.trace_from_rollout(rollouts["case1"], 0, problem.trigger_weight_scale)
    xt_at, gap = figures.gaps_from_trace(tr)
    ro = rollouts["case1"]
    k = int(ro.n_events[0])
    np.testing.assert_allclose(gap, np.diff(ro.event_times[0, :k]), atol=1e-12, rtol=0)
    n = int(ro.trace_count[0])
    ev_rows = ro.trace_event[0, :n] > 0
    np.testing.assert_array_equal(xt_at, ro.trace_xt[0, :n][ev_rows][:-1])
    fig = figures.plot_gap_vs_xt({"adaptive": (xt_at, gap)}, problem.r)
    line = _line(fig.axes[0], "adaptive")
    np.testing.assert_array_equal(line.get_xdata(), xt_at)
    np.testing.assert_array_equal(line.get_ydata(), gap)


def test_periodic_vs_event_marks_the_periodic_count(sweep_dir):
    _, table, _, ad = sweep_dir
    T_s = 0.01
    updates = SWEEP_HORIZON / T_s + 1  # the sweep's updates_per_trajectory (sweep_format.md)
    fig = figures.plot_periodic_vs_event(table["n_events"], updates, T_s, SWEEP_HORIZON)
    assert _line(fig.axes[0], "periodic").get_xdata()[0] == updates
    hist = next(p for p in fig.axes[0].patches if p.get_gid() == "events")
    values, edges = hist.get_data().values, hist.get_data().edges
    assert values.sum() == len(ad.n_events)
    # each trajectory's count falls in the bin drawn for it
    for n in ad.n_events:
        k = np.searchsorted(edges, n, side="right") - 1
        assert values[k] >= 1


@pytest.mark.slow
def test_figures_sweep_command(sweep_dir, tmp_path):
    d, *_ = sweep_dir
    assert main(["figures", "--sweep", str(d), "--out", str(tmp_path), "--quiet"]) == 0
    for key in ("inter_event", "T_vs_min", "rates", "entry", "gap_vs_xt", "periodic"):
        stem = figures.SWEEP_STEMS[key]
        img = matplotlib.image.imread(tmp_path / f"{stem}.png")
        assert img.shape[:2] == EXPECTED_SHAPE
        assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 20
        assert (tmp_path / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
