"""Reading a sweep's output folder back (``docs/sweep_format.md``): the one reader that the
figures and ``certify --sweep`` use."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from etverify.errors import InputError


class SweepData(NamedTuple):
    """A sweep folder's ``summary.json``, ``trajectories.npz`` columns and
    ``inter_event.npz`` (``docs/sweep_format.md``)."""

    summary: dict
    trajectories: dict  # column name -> 1-D array
    inter_event: dict | None  # edges, counts, counts_constant, T_min; None if absent


def load_sweep(sweep_dir: str | Path) -> SweepData:
    """Read ``summary.json``, ``trajectories.npz`` and (if present) ``inter_event.npz``."""
    d = Path(sweep_dir)
    summary_path, table_path = d / "summary.json", d / "trajectories.npz"
    for p in (summary_path, table_path):
        if not p.is_file():
            raise InputError("sweep", "a sweep output folder with summary.json and "
                             "trajectories.npz", str(d))
    def read(path: Path, how):
        try:
            return how(path)
        except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as exc:  # truncated
            raise InputError("sweep", "readable summary.json / .npz files",
                             f"{path}: {type(exc).__name__}: {exc}") from None

    summary = read(summary_path, lambda p: json.loads(p.read_text()))
    table = read(table_path, _read_npz)
    inter = read(d / "inter_event.npz", _read_npz) if (d / "inter_event.npz").is_file() else None
    return SweepData(summary, table, inter)


def _read_npz(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def initial_states(trajectories: dict) -> np.ndarray:
    """The ``(N, n)`` initial states of a sweep's trajectory table (columns ``x0_0``,
    ``x0_1``, ...)."""
    keys = sorted((k for k in trajectories if k.startswith("x0_")), key=lambda s: int(s[3:]))
    return np.stack([np.asarray(trajectories[k]) for k in keys], 1)


def sweep_region(config: dict) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """``(x0_lo, x0_hi, phase_lo, phase_hi, horizon)`` of a sweep's resolved config (the
    ``config`` of its summary): for a list of initial states, the box around them."""
    if config.get("x0_sampling") == "list" and config.get("x0_points"):
        pts = np.asarray(config["x0_points"], np.float64)
        lo, hi = pts.min(0), pts.max(0)
    else:
        lo, hi = (np.asarray(config[k], np.float64) for k in ("x0_lo", "x0_hi"))
    return (lo, hi, float(config["phase_lo"]), float(config["phase_hi"]),
            float(config["horizon"]))
