"""The chunk manifest of a sweep folder: which saved chunks belong to this sweep, and are intact.

``OUT/chunks/manifest.json`` holds the sweep's fingerprint (config, sample, engine code, problem
file), its config and one record per saved chunk file::

    "chunks": {"main_00003.npz": {"stage": "main", "index": 3, "rows": [12, 16],
                                  "sha256": "...", "fingerprint": "..."}, ...}

A chunk is written first, its record after it, so a record names only a complete file. A saved
chunk is reused only when its record is there, names the same stage, index, rows and
fingerprint, and the SHA-256 of the file's bytes equals the record's: a chunk copied from
another index, an altered field or a file of another run fails and is recomputed (the arrays
are checked too when the chunk is read). In a multi-process sweep each process other than 0
records its chunks in ``manifest.<id>.json`` (no two processes write one file); process 0 reads
those beside its own and merges them into ``manifest.json`` when a run opens the folder.
"""

from __future__ import annotations

import hashlib
import threading
from pathlib import Path

from etverify.fileio import atomic_write_json

MANIFEST = "manifest.json"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class Manifest:
    """The chunk records of this sweep (``fingerprint``) in the folder ``chunk_dir``, written
    by this process to its own manifest file (``manifest.json`` for process 0)."""

    def __init__(self, chunk_dir: Path, fingerprint: str, header: dict, process_id: int = 0):
        self.chunk_dir = Path(chunk_dir)
        self.fingerprint = fingerprint
        self.header = dict(header, fingerprint=fingerprint)
        self.path = self.chunk_dir / (MANIFEST if process_id == 0
                                      else f"manifest.{process_id}.json")
        self.records: dict[str, dict] = {}  # every process's, as last read
        self._own: dict[str, dict] = {}  # this process's file's
        self._lock = threading.Lock()  # the batch and the baselines record from two threads

    def parts(self) -> list[Path]:
        """Every manifest file in the folder: process 0's and the other processes' parts."""
        return [self.chunk_dir / MANIFEST] + sorted(self.chunk_dir.glob("manifest.*.json"))

    def refresh(self) -> None:
        """Read the records of every manifest file of this fingerprint (another process may
        have written chunks since)."""
        from etverify.sweep._runner import read_json

        found = {}
        for path in self.parts():
            data = read_json(path)
            if isinstance(data, dict) and data.get("fingerprint") == self.fingerprint and \
                    isinstance(data.get("chunks"), dict):
                found.update(data["chunks"])
        with self._lock:
            self.records = {**found, **self._own}

    def adopt(self) -> None:
        """Process 0 (or the only process): take every part's records into ``manifest.json``
        and delete the parts (their processes have ended: a run opens the folder)."""
        self.refresh()
        with self._lock:
            self._own = dict(self.records)
            self._write()
        for path in self.parts()[1:]:
            path.unlink(missing_ok=True)

    def write_header(self) -> None:
        with self._lock:
            self._write()

    def _write(self) -> None:
        atomic_write_json(self.path, {**self.header, "chunks": self._own})

    def record(self, name: str, stage: str, index: int, rows: tuple, data: bytes) -> None:
        """The record of the chunk file ``name`` just written with ``data``."""
        rec = {"stage": stage, "index": int(index), "rows": [int(rows[0]), int(rows[1])],
               "sha256": sha256(data), "fingerprint": self.fingerprint}
        with self._lock:
            self._own[name] = rec
            self.records[name] = rec
            self._write()

    def matches(self, name: str, stage: str, index: int, rows: tuple, data: bytes) -> bool:
        """Whether ``data`` (the bytes of the chunk file ``name``) is the chunk its record
        names; a chunk without a record is looked up again in every process's part."""
        if name not in self.records:
            self.refresh()
        rec = self.records.get(name)
        return (isinstance(rec, dict) and rec.get("fingerprint") == self.fingerprint
                and rec.get("stage") == stage and rec.get("index") == int(index)
                and rec.get("rows") == [int(rows[0]), int(rows[1])]
                and rec.get("sha256") == sha256(data))

    def forget(self, name: str) -> None:
        """Drop the record of a chunk that failed its check (it is computed again)."""
        with self._lock:
            self.records.pop(name, None)
            if self._own.pop(name, None) is not None:
                self._write()
