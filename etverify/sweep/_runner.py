"""Chunked runs of a sweep and their saved state: resume, the progress bar, the code hash.

Each stage (the batch, a baseline's sample) is simulated chunk by chunk; each chunk's reduced
results (:func:`reduce_rollout`) are saved under ``OUT/chunks/``, so an interrupted sweep
resumes from the chunks done and ends bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import io
import json
import sys
import threading
import time
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from etverify.fileio import atomic_write_bytes
from etverify.sweep._cluster import Session
from etverify.sweep._manifest import Manifest

# Histogram of inter-event times: log-spaced edges from 1e-10 s to 100 s (gaps outside land in
# the first / last bin).
HIST_EDGES = np.geomspace(1e-10, 1e2, 121)
# Fields of the per-chunk stage files that are per-trajectory 1-D arrays.
_SCALAR_FIELDS = ("n_events", "min_inter_event", "min_inter_event_index", "t_first_entry",
                  "t_first_entry_r1", "events_before_entry", "xt_final", "xt_max_after_entry",
                  "xt_at_t0", "decrease_margin_max", "overflow", "diverged", "truncated",
                  "t_end", "n_steps", "n_iterations", "n_probes", "jumps",
                  "decrease_margin_max_exit")


# ================================================================================ progress


class Progress:
    """A one-line progress bar on stderr: chunks done, trajectories/s, ETA. Silent unless
    enabled (the caller disables it when stderr is not a TTY or with ``--quiet``)."""

    def __init__(self, enabled: bool, stream=None):
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self._shown = False

    def update(self, stage: str, chunks_done: int, chunks_total: int, traj_done: int,
               traj_total: int, rate: float | None):
        if not self.enabled:
            return
        width = 24
        filled = int(width * chunks_done / max(chunks_total, 1))
        bar = "#" * filled + "." * (width - filled)
        eta = ("?" if not rate else f"{(traj_total - traj_done) / rate:.0f} s")
        rate_s = "?" if not rate else f"{rate:.0f}"
        self.stream.write(f"\r{stage:<10} [{bar}] {chunks_done}/{chunks_total} chunks  "
                          f"{rate_s} traj/s  ETA {eta}   ")
        self.stream.flush()
        self._shown = True

    def note(self, text: str):
        if self.enabled:
            self.done()
            self.stream.write(text + "\n")
            self.stream.flush()

    def say(self, text: str):
        """A line that is always written (the bar, if shown, ends first): what the user must
        know whatever ``--quiet`` says (a folder started over, chunks computed again)."""
        self.done()
        self.stream.write(text + "\n")
        self.stream.flush()

    def done(self):
        if self.enabled and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


# ============================================================================ chunked runs


class ChunkLimitReached(Exception):
    """Raised when ``max_chunks`` new chunks have been computed (a sweep stopped on purpose)."""


class SweepStopped(Exception):
    """Raised in a stage's thread at its next chunk once the sweep was told to stop (another
    stage failed, the user interrupted it, a peer process was lost)."""


@dataclass
class Runner:
    """Runs stages chunk by chunk, saving each chunk under ``chunk_dir`` (resume state).

    ``show``: the stages that draw the progress bar (None: all); ``poll``: called after each
    chunk (raises to stop the batch); ``session``: in a multi-process sweep, the
    :class:`~etverify.sweep._cluster.Session` from which :meth:`share` claims chunks;
    ``manifest``: the records a saved chunk is checked against (None: its arrays only);
    ``stop``: once set, every stage raises :class:`SweepStopped` at its next chunk;
    ``rejected``: per stage, the saved chunks that failed their check (reported once)."""

    chunk_dir: Path
    chunk: int
    progress: Progress
    max_chunks: int | None = None
    new_chunks: int = 0
    show: set | None = None
    poll: Callable | None = None
    session: Session | None = None
    manifest: Manifest | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    rejected: dict = field(default_factory=dict)

    def _bounds(self, N, c):
        return c * self.chunk, min(N, (c + 1) * self.chunk)

    def _compute(self, stage, c, path, problem, reference, config, x0s, phases, lo,
                 hi) -> dict:
        from etverify.engine import simulate

        rollout = simulate(problem, reference, x0s[lo:hi], phases[lo:hi], config,
                           chunk=self.chunk, signal_index=np.arange(lo, hi))
        piece = reduce_rollout(rollout)
        data = npz_bytes(piece)
        atomic_write_bytes(path, data)  # the chunk first, its record after it
        if self.manifest is not None:
            self.manifest.record(path.name, stage, c, (lo, hi), data)
        self.new_chunks += 1
        return piece

    def _saved(self, stage, c, path, lo, hi) -> dict | None:
        """The saved chunk ``c`` of ``stage`` if it passes its checks (its manifest record:
        index, rows, fingerprint, content hash; then every array, of ``hi - lo`` rows); a chunk
        that fails is counted in ``rejected`` and computed again."""
        if self.stop.is_set():
            raise SweepStopped(stage)
        try:
            data = path.read_bytes()
        except OSError:  # absent, or unreadable: computed (again)
            return None
        ok = self.manifest is None or self.manifest.matches(path.name, stage, c, (lo, hi), data)
        piece = _load_npz(data) if ok else None
        if piece is None or not _complete(piece, hi - lo):
            self.rejected[stage] = self.rejected.get(stage, 0) + 1
            if self.manifest is not None:
                self.manifest.forget(path.name)
            return None
        return piece

    def _say_rejected(self, stage: str) -> None:
        n = self.rejected.pop(stage, 0)
        if n:
            self.progress.say(f"sweep: {n} saved chunk{'s' if n > 1 else ''} of stage {stage} "
                              "failed the check (content hash, index, configuration or "
                              "arrays); computed again")

    def run(self, stage: str, problem, reference, config, x0s, phases) -> dict:
        """Simulate ``(x0s, phases)`` in chunks; returns the concatenated reduced results."""
        N = len(x0s)
        n_chunks = max(1, -(-N // self.chunk))
        pieces = []
        t_start = time.perf_counter()
        computed = 0
        shown = self.show is None or stage in self.show
        for c in range(n_chunks):
            path = self.chunk_dir / f"{stage}_{c:05d}.npz"
            lo, hi = self._bounds(N, c)
            piece = self._saved(stage, c, path, lo, hi)
            if piece is None:
                if self.max_chunks is not None and self.new_chunks >= self.max_chunks:
                    self.progress.done()
                    raise ChunkLimitReached(stage)
                piece = self._compute(stage, c, path, problem, reference, config, x0s, phases,
                                      lo, hi)
                computed += hi - lo
            pieces.append(piece)
            if self.poll is not None:
                self.poll()
            elapsed = time.perf_counter() - t_start
            if shown:
                self.progress.update(stage, c + 1, n_chunks, hi, N,
                                     computed / elapsed if computed and elapsed > 0 else None)
        if shown:
            self.progress.done()
        self._say_rejected(stage)
        out = {}
        for key in pieces[0]:
            if key == "hist":
                out[key] = np.sum([p[key] for p in pieces], axis=0)
            else:
                out[key] = np.concatenate([p[key] for p in pieces])
        return out

    def share(self, stage: str, problem, reference, config, x0s, phases) -> int:
        """Multi-process sweeps: claim chunks of ``stage`` one at a time from the session's
        claim files (a process that is busy elsewhere claims fewer) and compute those not saved
        yet. Returns the number of chunks this process computed."""
        N = len(x0s)
        n_chunks = max(1, -(-N // self.chunk))
        done = 0
        while (c := self.session.claim(stage, n_chunks)) is not None:
            path = self.chunk_dir / f"{stage}_{c:05d}.npz"
            lo, hi = self._bounds(N, c)
            if self._saved(stage, c, path, lo, hi) is None:
                self._compute(stage, c, path, problem, reference, config, x0s, phases, lo, hi)
                done += 1
            if self.poll is not None:
                self.poll()
        self._say_rejected(stage)
        return done


def reduce_rollout(rollout) -> dict:
    """The per-trajectory scalars of a :class:`~etverify.engine.Rollout` (the event-time buffer
    reduced to the time of the smallest gap, each trajectory's median gap and a histogram of
    all gaps)."""
    out = {k: np.asarray(getattr(rollout, k)) for k in _SCALAR_FIELDS}
    times = np.asarray(rollout.event_times)
    idx = np.asarray(rollout.min_inter_event_index)
    rows = np.arange(len(idx))
    ok = (idx >= 0) & (idx < times.shape[1])
    out["min_inter_event_time"] = np.where(ok, times[rows, np.clip(idx, 0, times.shape[1] - 1)],
                                           np.nan)
    gaps = np.diff(times, axis=1)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # (a row of NaN: fewer than 2 events)
        out["median_inter_event"] = np.nanmedian(gaps, axis=1) if gaps.shape[1] else \
            np.full(len(idx), np.nan)
    gaps = gaps[np.isfinite(gaps)]
    gaps = np.clip(gaps, HIST_EDGES[0], HIST_EDGES[-1])
    out["hist"] = np.histogram(gaps, bins=HIST_EDGES)[0].astype(np.int64)
    out["x_final"] = np.asarray(rollout.x_final)
    return out


def npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _load_npz(data: bytes) -> dict | None:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None  # a damaged chunk file (e.g. a run killed while the disk was full) is redone


# The arrays of a chunk (reduce_rollout's keys) besides the per-trajectory 1-D fields.
_CHUNK_FIELDS = frozenset(_SCALAR_FIELDS) | {"min_inter_event_time", "median_inter_event",
                                              "hist", "x_final"}


def _complete(piece: dict, rows: int) -> bool:
    """Every array of a chunk is there, with ``rows`` rows (the histogram: its bins)."""
    if set(piece) != _CHUNK_FIELDS:
        return False
    if piece["hist"].shape != (len(HIST_EDGES) - 1,):
        return False
    return all(piece[k].ndim >= 1 and piece[k].shape[0] == rows for k in piece if k != "hist")


def read_json(path: Path | None):
    if path is None or not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# ============================================================================== code hashes

# Sources whose change invalidates saved chunks (the engine, the closed loop and its triggering
# rules, the problem definitions and the sweep itself) and the saved T grid (the bound modules
# and the sweep's bound stage): resuming never mixes results of two versions. Entries are
# subpackages (every .py file under them) or single files, relative to the package's folder.
ENGINE_SOURCES = ("engine", "loop", "problem", "sweep", "statistics.py", "verdicts.py")
BOUND_SOURCES = ("bounds", "loop", "problem", "sweep/_verify.py")


def _source_files(root: Path, name: str) -> list[Path]:
    path = root / name
    if path.is_dir():
        return sorted(path.rglob("*.py"))
    if path.is_file():
        return [path]
    raise FileNotFoundError(f"code_hash: no source {path}")


def code_hash(names, extra_files=()) -> str:
    """A hash of the package sources ``names`` (subpackages or files) and of ``extra_files``
    (e.g. a user's problem file); a missing source is an error, never hashed as absent."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    files = [p for name in names for p in _source_files(root, name)]
    for path in files:
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    for extra in extra_files:
        path = Path(extra).resolve()
        h.update(str(path).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]
