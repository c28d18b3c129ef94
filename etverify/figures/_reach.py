"""The reach set's figure: ``||xt||`` against time (log axis) with the certified tube, ``r``,
``r1``, the certified ultimate bound and settling time, and simulated trajectories over it
(``etverify reach``, ``etverify figures --reach DIR``)."""

from __future__ import annotations

import math

import numpy as np

from etverify.figures._canvas import _COLORS, new_figure


def reach_figure(res, problem, reference, rollout=None, *, shown: int = 256):
    """One panel. ``res``: a :class:`~etverify.reach.ReachResult` or the dict of
    ``reach.json``; ``rollout``: the engine's traced trajectories (up to ``shown`` drawn)."""
    doc = res if isinstance(res, dict) else None
    if doc is not None:
        tube = doc["tube"]
        t_lo = np.asarray(tube["t_lo"], float)
        t_hi = np.asarray(tube["t_hi"], float)
        norm_hi = np.asarray(tube["xt_norm_hi"], float)
        bound = doc["ultimate_bound"]["bound"]
        t_entry = doc["settling_time"]["T_entry"]
        policy = doc["L_policy"]
    else:
        t_lo, t_hi, norm_hi = res.tube.t_lo, res.tube.t_hi, res.tube.xt_norm_hi
        bound = res.ultimate.bound if res.ultimate.proven else None
        t_entry = res.tube.t_entry if math.isfinite(res.tube.t_entry) else None
        policy = res.policy
    r, r1 = float(problem.r), float(problem.r1)
    fig = new_figure((9.0, 5.0))
    ax = fig.add_subplot()
    if rollout is not None and rollout.trace_t is not None:
        for i in range(min(shown, len(rollout.trace_count))):
            c = int(rollout.trace_count[i])
            ax.plot(rollout.trace_t[i, :c], np.maximum(rollout.trace_xt[i, :c], 1e-12),
                    color=_COLORS["xt"], lw=0.4, alpha=0.25, rasterized=True,
                    label="simulated $\\|\\tilde x(t)\\|$" if i == 0 else None)
    xs = np.stack([t_lo, t_hi], 1).ravel()
    ys = np.repeat(norm_hi, 2)
    ax.fill_between(xs, 1e-12, ys, color=_COLORS["we"], alpha=0.15, lw=0,
                    label="certified tube (upper bound of $\\|\\tilde x\\|$)")
    ax.plot(xs, ys, color=_COLORS["we"], lw=0.9)
    ax.axhline(r1, color=_COLORS["r1"], lw=1.2, ls="-.", label=f"$r_1$ = {r1:.3g}")
    ax.axhline(r, color=_COLORS["r"], lw=1.2, ls="--", label=f"$r$ = {r:.3g}")
    if bound is not None:
        ax.axhline(bound, color="black", lw=1.2, ls="-",
                   label=f"certified ultimate bound = {bound:.4g}")
    if t_entry is not None and t_entry <= float(t_hi[-1]):
        ax.axvline(t_entry, color="black", lw=0.9, ls=":",
                   label=f"certified settling time $T_{{entry}}$ = {t_entry:.3g} s")
    ax.set_yscale("log")
    ax.set_xlim(0.0, float(t_hi[-1]))
    top = max(float(np.nanmax(norm_hi)), r1) * 2.0
    ax.set_ylim(r / 20.0, top)
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel("$\\|\\tilde x(t)\\|$, log scale")
    title = f"reach set {problem.name}/{reference.name} (L {policy})"
    if t_entry is None:
        title += ": settling time not proven"
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    return fig


def reach_folder_figure(folder, out_dir=None, problem=None, reference=None,
                        simulate: int = 256):
    """Redraw ``folder/reach.json``'s figure (``etverify figures --reach DIR``): the problem
    and reference named in it (a built-in one, or the ones given), ``simulate`` trajectories
    of its region simulated again; written to ``out_dir`` (default ``folder``) as
    ``reach.png``. Returns the paths written."""
    import json
    from pathlib import Path

    from etverify.certify import Region
    from etverify.errors import InputError
    from etverify.figures._canvas import figure_bytes
    from etverify.fileio import atomic_write_bytes
    from etverify.reach import simulate_region

    path = Path(folder) / "reach.json"
    try:
        doc = json.loads(path.read_text())
        reg = doc["region"]
    except (OSError, ValueError, KeyError):
        raise InputError("reach", "a folder written by etverify reach (reach.json)",
                         str(folder)) from None
    if problem is None:
        from etverify.problem import load_problem

        problem = load_problem(doc["problem"])
    if reference is None:
        reference = problem.reference(doc["reference"])
    region = Region(np.asarray(reg["x0_lo"], float), np.asarray(reg["x0_hi"], float),
                    float(reg["phase_lo"]), float(reg["phase_hi"]),
                    float(reg["horizon"])).validated(problem.n)
    ro = simulate_region(problem, reference, region, simulate, policy=doc["L_policy"]) \
        if simulate else None
    png = figure_bytes(reach_figure(doc, problem, reference, ro), "png")
    out = Path(out_dir) if out_dir is not None else Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    return [atomic_write_bytes(out / "reach.png", png)]
