"""Sweeps under faults: killed, interrupted, corrupted, full disks, lost peers, huge sizes.

Each fault is produced (a chunk file swapped or altered, a write that fails with ENOSPC or
EACCES, a process killed with SIGKILL or interrupted with SIGINT, a peer that never joins or
whose heartbeat stops) and the behaviour the docs promise is asserted against an
uninterrupted run of the same sweep: one line naming the cause, the documented exit status,
the saved chunks intact, a rerun that resumes bit-identical, and a folder whose final files
always belong to one run (``summary.json`` is written last).
"""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from etverify.cli import main
from etverify.errors import InputError
from etverify.sweep import ChunkLimitReached, SweepConfig, load_config, run_sweep
from etverify.sweep._runner import npz_bytes
from tests.helpers import sweep_toml

VOLATILE = ("wall_time_s", "peak_rss_mb", "created", "stage_seconds")
FINALS = ("summary.json", "trajectories.npz", "trajectories.csv", "inter_event.npz",
          "report.md")
EXIT_PEER_LOST, EXIT_WRITE_FAILED, EXIT_INTERRUPTED = 4, 5, 130

# the sweep's checks only: no baselines, no theorem bound (each would compile more)
CHECKS_ONLY = """
[baselines]
constant_L_sample = 0
periodic_sample = 0
certified_L_sample = 0

[bounds]
theorem_T = false
"""


def _toml(n: int, seed: int) -> str:
    return sweep_toml(3.0, n=n, seed=seed, horizon=0.5, chunk=2, tables=CHECKS_ONLY)


def config(tmp_path: Path, name: str = "out", n: int = 8, seed: int = 3) -> SweepConfig:
    path = tmp_path / f"{name}.toml"
    path.write_text(_toml(n, seed))
    return load_config(path, {"out": str(tmp_path / name)})


def toml(tmp_path: Path, n: int = 8, seed: int = 3) -> Path:
    path = tmp_path / f"sweep_{n}_{seed}.toml"
    path.write_text(_toml(n, seed))
    return path


def stable(summary: dict) -> dict:
    s = {k: v for k, v in summary.items() if k not in VOLATILE}
    s["config"] = {k: v for k, v in s["config"].items() if k != "out"}
    return s


def table(out: Path) -> dict:
    with np.load(out / "trajectories.npz") as z:
        return {k: z[k] for k in z.files}


def same_results(out: Path, ref: Path) -> bool:
    """The two folders' final files hold the same results, bit for bit (NaN equal to NaN)."""
    a, b = table(out), table(ref)
    if list(a) != list(b) or not all(np.array_equal(a[k], b[k], equal_nan=True) for k in a):
        return False
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (out, ref))
    return stable(sa) == stable(sb)


def chunk_state(out: Path) -> dict:
    """Every saved chunk's bytes and modification time (a rerun must not touch intact ones)."""
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted((out / "chunks").glob("main_*.npz"))}


def run_quiet(cfg: SweepConfig, **kwargs):
    stream = io.StringIO()
    result = run_sweep(cfg, stream=stream, **kwargs)
    return result, stream.getvalue()


def cli(capsys, *argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    """An uninterrupted run of the 8-trajectory sweep (4 chunks) the faults are compared to."""
    tmp = tmp_path_factory.mktemp("reference")
    result = run_sweep(config(tmp, "ref"))
    assert result.complete
    return result.out


# ============================================================================ chunk contents


def _rewrite_chunk(path: Path, edit) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    path.write_bytes(npz_bytes(arrays))


def _record_hash(out: Path, name: str) -> None:
    """Make the manifest's record of ``name`` agree with the file as it is now (as a tool
    rewriting both would): only the check of the arrays is left to catch it."""
    import hashlib

    path = out / "chunks" / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["chunks"][name]["sha256"] = hashlib.sha256(
        (out / "chunks" / name).read_bytes()).hexdigest()
    path.write_text(json.dumps(manifest))


def test_manifest_records_each_chunks_hash_index_and_fingerprint(tmp_path, reference_run):
    import hashlib

    manifest = json.loads((reference_run / "chunks" / "manifest.json").read_text())
    chunks = sorted((reference_run / "chunks").glob("main_*.npz"))
    assert sorted(manifest["chunks"]) == [p.name for p in chunks] and len(chunks) == 4
    for c, p in enumerate(chunks):
        rec = manifest["chunks"][p.name]
        assert rec["stage"] == "main" and rec["index"] == c and rec["rows"] == [2 * c, 2 * c + 2]
        assert rec["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
        assert rec["fingerprint"] == manifest["fingerprint"]


@pytest.mark.parametrize("fault", ["swapped", "altered", "missing_array", "truncated"])
def test_a_bad_chunk_is_detected_and_recomputed(tmp_path, reference_run, fault):
    """A well-formed chunk copied from another index, an altered field, a chunk missing an
    array (its record rewritten to match) and a truncated file: each is computed again, the
    run says how many, and the results are those of the uninterrupted run."""
    out = tmp_path / "out"
    shutil.copytree(reference_run, out)
    chunks = out / "chunks"
    if fault == "swapped":
        shutil.copy(chunks / "main_00003.npz", chunks / "main_00000.npz")
    elif fault == "altered":
        _rewrite_chunk(chunks / "main_00001.npz",
                       lambda a: a.update(n_events=a["n_events"] + 1))
    elif fault == "missing_array":
        _rewrite_chunk(chunks / "main_00002.npz", lambda a: a.pop("xt_final"))
        _record_hash(out, "main_00002.npz")
    else:
        data = (chunks / "main_00001.npz").read_bytes()
        (chunks / "main_00001.npz").write_bytes(data[: len(data) // 2])
    result, said = run_quiet(config(tmp_path, "out"))
    assert "1 saved chunk of stage main failed the check" in said, said
    assert result.complete and same_results(out, reference_run)


def test_intact_chunks_are_reused_untouched(tmp_path, reference_run):
    out = tmp_path / "out"
    shutil.copytree(reference_run, out)
    before = chunk_state(out)
    _, said = run_quiet(config(tmp_path, "out"))
    assert "failed the check" not in said
    assert chunk_state(out) == before and same_results(out, reference_run)


# ======================================================================= one run per folder


def _finals(out: Path) -> list[str]:
    return [name for name in FINALS if (out / name).exists()]


def test_a_config_change_never_leaves_mixed_finals(tmp_path, reference_run):
    """Another seed into a finished folder: the restart is said (stderr is no terminal here),
    the old finals go before any chunk is computed, so a run stopped half-way leaves none of
    them, and a finished one leaves only its own."""
    out = tmp_path / "out"
    shutil.copytree(reference_run, out)
    other = config(tmp_path, "out", seed=4)
    stream = io.StringIO()
    with pytest.raises(ChunkLimitReached):
        run_sweep(other, stream=stream, max_chunks=1)
    assert "holds chunks of another configuration; starting over" in stream.getvalue()
    assert _finals(out) == []  # stopped after one chunk: no final file of the seed-3 run
    result, said = run_quiet(other)
    assert "another configuration" not in said  # the same config now: a resume
    assert _finals(out) == list(FINALS)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["seed"] == 4 and result.summary["config"]["seed"] == 4
    assert len(table(out)["index"]) == 8 and not same_results(out, reference_run)


def test_a_failed_write_of_the_csv_leaves_no_summary_and_no_old_files(tmp_path,
                                                                       reference_run,
                                                                       monkeypatch):
    """The disk fills while the CSV is written: the new trajectories.npz may be there, but no
    summary.json (the commit marker) and no file of the earlier run; a rerun completes."""
    import etverify.sweep._report as report
    from etverify.fileio import WriteFailed

    out = tmp_path / "out"
    shutil.copytree(reference_run, out)

    def full(path, lines):
        raise WriteFailed(path, OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))

    monkeypatch.setattr(report, "atomic_write_lines", full)
    with pytest.raises(WriteFailed, match="trajectories.csv: No space left on device"):
        run_quiet(config(tmp_path, "out", seed=4))
    assert _finals(out) == ["trajectories.npz"]  # the new run's, and nothing else
    monkeypatch.undo()
    run_quiet(config(tmp_path, "out", seed=4))
    assert json.loads((out / "summary.json").read_text())["config"]["seed"] == 4
    assert _finals(out) == list(FINALS)


def test_summary_json_is_written_last(tmp_path, reference_run, monkeypatch):
    import etverify.sweep._report as report

    out = tmp_path / "out"
    shutil.copytree(reference_run, out)
    order = []
    for name in ("atomic_write_bytes", "atomic_write_lines", "atomic_write_text",
                 "atomic_write_json"):
        real = getattr(report, name)
        monkeypatch.setattr(report, name, lambda path, data, _real=real: (
            order.append(Path(path).name), _real(path, data))[1])
    run_quiet(config(tmp_path, "out"))
    assert order[-1] == "summary.json" and set(FINALS) <= set(order)


# ====================================================================== disks and folders


def _full_disk(monkeypatch, free_bytes: int, only: str | None = None):
    """Make every atomic write fail with ENOSPC once ``free_bytes`` have been written (files
    whose name contains ``only``, if given): a disk that fills up."""
    import etverify.fileio as fileio

    real = os.fdopen
    left = {"bytes": free_bytes}

    class Full(io.RawIOBase):
        def __init__(self, handle):
            self.handle = handle

        def write(self, data):
            if left["bytes"] < len(data):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            left["bytes"] -= len(data)
            return self.handle.write(data)

        def writelines(self, lines):
            for line in lines:
                self.write(line)

        def close(self):
            self.handle.close()

    def fdopen(fd, mode="r", *args, **kwargs):
        handle = real(fd, mode, *args, **kwargs)
        name = os.readlink(f"/proc/self/fd/{fd}") if os.path.exists("/proc/self/fd") else ""
        return Full(handle) if only is None or only in name else handle

    monkeypatch.setattr(fileio.os, "fdopen", fdopen)


def test_disk_full_while_saving_chunks_one_line_and_the_saved_chunks_resume(
        tmp_path, reference_run, monkeypatch, capsys):
    path = toml(tmp_path)
    out = tmp_path / "out"
    code, _, _ = cli(capsys, "sweep", path, "--out", out, "--quiet", "--max-chunks", 2)
    assert code == 3
    saved = chunk_state(out)
    _full_disk(monkeypatch, free_bytes=0, only=".main_")  # the next chunk cannot be saved
    code, _, err = cli(capsys, "sweep", path, "--out", out, "--quiet")
    line = one_line(err)
    assert code == EXIT_WRITE_FAILED and "No space left on device" in line
    assert str(out / "chunks" / "main_00002.npz") in line  # the file meant, not a temp file
    assert chunk_state(out) == saved and not list((out / "chunks").glob(".*.tmp"))
    monkeypatch.undo()
    code, _, err = cli(capsys, "sweep", path, "--out", out, "--quiet")
    assert code == 0 and "failed the check" not in err
    assert {k: v for k, v in chunk_state(out).items() if k in saved} == saved
    assert same_results(out, reference_run)


def test_a_chunks_folder_without_write_permission_one_line(tmp_path, monkeypatch, capsys):
    """EACCES when a chunk is saved (the folder's permission changed during the run; as
    root, chmod does not stop writes, so the error is produced by the writer)."""
    import etverify.fileio as fileio

    real = fileio.tempfile.mkstemp

    def denied(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).name == "chunks" and "main_" in kwargs.get("prefix"):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(fileio.tempfile, "mkstemp", denied)
    out = tmp_path / "out"
    code, _, err = cli(capsys, "sweep", toml(tmp_path, n=2), "--out", out, "--quiet")
    line = one_line(err)
    assert code == EXIT_WRITE_FAILED and "Permission denied" in line
    assert str(out / "chunks" / "main_00000.npz") in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a folder without permission")
def test_an_unwritable_chunks_folder_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "chunks").mkdir(parents=True)
    (out / "chunks").chmod(0o500)
    try:
        code, _, err = cli(capsys, "sweep", toml(tmp_path, n=2), "--out", out, "--quiet")
    finally:
        (out / "chunks").chmod(0o700)
    assert code == 2 and str(out / "chunks") in one_line(err)


def test_an_empty_out_is_refused(tmp_path, monkeypatch, capsys):
    path = toml(tmp_path, n=2)
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    code, _, err = cli(capsys, "sweep", path, "--out", "")
    assert code == 2 and "out" in one_line(err) and list(work.iterdir()) == []


# ============================================================================= huge sizes


def test_a_sweep_too_large_for_memory_is_refused_before_allocating(tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = cli(capsys, "sweep", toml(tmp_path, n=2), "--out", out, "--n", 10**9)
    line = one_line(err)
    assert code == 2 and "sweep.n" in line and "at most" in line and not out.exists()


def test_simulate_with_a_huge_event_buffer_is_refused(capsys, monkeypatch):
    import etverify._memory as memory

    code, _, err = cli(capsys, "simulate", "--max-events", 10**9)
    line = one_line(err)
    assert code == 2 and "max_events" in line and "int32" in line
    # within the loop counter's range but beyond the machine: 1e6 events x 8 bytes x 3 copies
    # for one trajectory are 24 MB; with 16 MB of memory the limit is 16 MB / 24 bytes
    monkeypatch.setattr(memory, "physical_memory_bytes", lambda: 16 * 2**20)
    code, _, err = cli(capsys, "simulate", "--max-events", 10**6)
    line = one_line(err)
    assert code == 2 and "max_events" in line and f"at most {16 * 2**20 // 24}" in line


# ================================================================================ figures


def test_figures_of_a_folder_with_a_truncated_table_one_line(tmp_path, reference_run, capsys):
    out = tmp_path / "out"
    shutil.copytree(reference_run, out)
    data = (out / "trajectories.npz").read_bytes()
    (out / "trajectories.npz").write_bytes(data[: len(data) // 3])
    code, _, err = cli(capsys, "figures", "--sweep", out, "--no-resimulate", "--quiet")
    line = one_line(err)
    assert code == 2 and "BadZipFile" in line and str(out / "trajectories.npz") in line


# ======================================================================= peers (in-process)


def test_a_missing_peer_is_lost_within_the_peer_timeout(tmp_path):
    from etverify.sweep import Cluster, PeerLost

    for me, missing in ((0, 1), (1, 0)):
        t0 = time.monotonic()
        with pytest.raises(PeerLost, match=f"process {missing} of 2 lost") as info:
            Cluster(me, 2, peer_timeout_s=0.5).session(tmp_path / f"alone{me}")
        assert info.value.process == missing
        assert time.monotonic() - t0 < 10  # (0.5 s and polling; a hang would be minutes)


def test_a_dead_peer_is_lost_at_the_barrier_a_slow_one_is_waited_for(tmp_path):
    """Heartbeats, not a deadline: a peer that keeps beating is waited for beyond the peer
    timeout; one whose heartbeat stops is lost about the timeout after its last beat."""
    from concurrent.futures import ThreadPoolExecutor

    from etverify.sweep import Cluster, PeerLost

    timeout = 0.6
    with ThreadPoolExecutor(2) as pool:
        sessions = list(pool.map(lambda p: Cluster(p, 2, peer_timeout_s=timeout).session(
            tmp_path / "cluster"), range(2)))
        late = pool.submit(lambda: (time.sleep(3 * timeout), sessions[1].barrier("slow")))
        sessions[0].barrier("slow")  # 3 timeouts late, alive: no PeerLost
        late.result()
        sessions[1].close()  # process 1 dies: its heartbeat stops, it never arrives
        t0 = time.monotonic()
        with pytest.raises(PeerLost, match="process 1 of 2 lost"):
            sessions[0].barrier("end")
        assert time.monotonic() - t0 < 10 * timeout + 5
    sessions[0].close()


def test_a_bad_coordinator_address_is_one_line(tmp_path, capsys):
    from etverify.sweep import connect_cluster

    for address in ("notahost", "host:", "localhost:0", "localhost:http"):
        with pytest.raises(InputError, match="coordinator"):
            connect_cluster(address, 2, 0)
    code, _, err = cli(capsys, "sweep", toml(tmp_path, n=2), "--out", tmp_path / "o",
                       "--coordinator", "notahost", "--num-processes", 2, "--process-id", 0)
    assert code == 2 and "coordinator" in one_line(err)
    code, _, err = cli(capsys, "sweep", toml(tmp_path, n=2), "--out", tmp_path / "o",
                       "--num-processes", 2, "--process-id", 0, "--peer-timeout", 0)
    assert code == 2 and "peer-timeout" in one_line(err)


# ======================================================================= processes (slow)


def _env() -> dict:
    return dict(os.environ, JAX_PLATFORMS="cpu",
                PYTHONPATH=str(Path(__file__).resolve().parents[1]))


def _start(cfg: Path, out: Path, *flags, log: Path) -> subprocess.Popen:
    with open(log, "w") as err:
        return subprocess.Popen([sys.executable, "-m", "etverify.cli", "sweep", str(cfg),
                                 "--out", str(out), "--quiet", *map(str, flags)],
                                stdout=subprocess.DEVNULL, stderr=err, env=_env())


def _wait_for(cond, proc: subprocess.Popen, what: str, limit: float = 300.0):
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"ended (rc {proc.returncode}) before {what}")
        if time.monotonic() - t0 > limit:
            proc.kill()
            raise AssertionError(f"no {what} within {limit} s")
        time.sleep(0.02)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGKILL", "SIGINT"])
def test_killed_or_interrupted_mid_sweep_then_resumed_bit_identical(tmp_path, how):
    """A 16-trajectory sweep stopped after its third chunk: SIGINT ends it at once with
    exit 130 and one line; either way a rerun keeps the saved chunks and ends bit-identical
    to an uninterrupted run."""
    cfg = toml(tmp_path, n=16)
    out = tmp_path / "out"
    proc = _start(cfg, out, log=tmp_path / "err")
    _wait_for(lambda: len(list((out / "chunks").glob("main_*.npz"))) >= 3, proc, "3 chunks")
    sent = time.monotonic()
    proc.send_signal(getattr(signal, how))
    proc.wait(timeout=60)
    stopped_after = time.monotonic() - sent
    if how == "SIGINT":
        line = one_line((tmp_path / "err").read_text())
        assert proc.returncode == EXIT_INTERRUPTED and "interrupted" in line
        assert stopped_after < 10, stopped_after  # (about 1 s; before: background stages ran on)
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    saved = chunk_state(out)
    assert len(saved) >= 3
    rerun = _start(cfg, out, log=tmp_path / "err2")
    assert rerun.wait(timeout=300) == 0, (tmp_path / "err2").read_text()
    assert {k: v for k, v in chunk_state(out).items() if k in saved} == saved
    ref = run_sweep(config(tmp_path, "ref", n=16))
    assert same_results(out, ref.out)


@pytest.mark.slow
def test_a_full_disk_by_rlimit_fsize_one_line_and_resume(tmp_path):
    """A file size limit (RLIMIT_FSIZE, SIGXFSZ ignored: writes past it fail with EFBIG, as
    a full disk fails them with ENOSPC) below a chunk's size: one line naming the chunk,
    exit 5, the chunks saved before intact, and a rerun without the limit completes."""
    cfg = toml(tmp_path)
    out = tmp_path / "out"
    first = _start(cfg, out, "--max-chunks", 2, log=tmp_path / "err0")
    assert first.wait(timeout=300) == 3
    saved = chunk_state(out)
    size = min(len(data) for data, _ in saved.values())

    # the limit set in the child itself (a preexec_fn would fork this multithreaded process)
    limited = (f"import resource, runpy, signal, sys; signal.signal(signal.SIGXFSZ, "
               f"signal.SIG_IGN); resource.setrlimit(resource.RLIMIT_FSIZE, ({size - 1}, "
               f"{size - 1})); sys.argv = ['etverify'] + sys.argv[1:]; "
               f"runpy.run_module('etverify.cli', run_name='__main__')")
    with open(tmp_path / "err", "w") as err:
        proc = subprocess.run([sys.executable, "-c", limited, "sweep", str(cfg), "--out",
                               str(out), "--quiet"], stdout=subprocess.DEVNULL, stderr=err,
                              env=dict(_env(), ETVERIFY_COMPILE_CACHE="0"), timeout=300)
    line = one_line((tmp_path / "err").read_text())
    assert proc.returncode == EXIT_WRITE_FAILED and "main_00002.npz" in line
    assert chunk_state(out) == saved
    rerun = _start(cfg, out, log=tmp_path / "err2")
    assert rerun.wait(timeout=300) == 0
    assert same_results(out, run_sweep(config(tmp_path, "ref")).out)


@pytest.mark.slow
@pytest.mark.parametrize("victim", [1, 0])
def test_a_killed_distributed_peer_ends_the_survivor_in_one_line_and_a_rerun_resumes(
        tmp_path, victim):
    """Two processes joined through jax.distributed; one is killed (SIGKILL) right after it
    claimed a chunk. The survivor (process 0, or the worker when process 0 dies) ends with
    exit 4 and one line naming the lost process, within the peer timeout of reaching the
    barrier where it waits; its chunks stay, and a one-process rerun resumes from them and
    equals an uninterrupted run."""
    cfg = toml(tmp_path, n=16)
    out = tmp_path / "out"
    port, timeout = _free_port(), 5
    procs = [_start(cfg, out, "--coordinator", f"localhost:{port}", "--num-processes", 2,
                    "--process-id", i, "--peer-timeout", timeout, log=tmp_path / f"err{i}")
             for i in range(2)]
    survivor = procs[1 - victim]

    def claimed():
        return any(p.read_text().strip() == str(victim)
                   for p in (out / "chunks" / "cluster").glob("*/claims/*"))

    _wait_for(claimed, survivor, f"a claim of process {victim}")
    procs[victim].kill()
    procs[victim].wait()
    survivor.wait(timeout=300)
    ended = time.time()
    err = (tmp_path / f"err{1 - victim}").read_text()
    lines = [ln for ln in err.splitlines() if ln.startswith("etverify")]
    assert survivor.returncode == EXIT_PEER_LOST, err
    assert "Traceback" not in err and "stack trace" not in err, err
    assert len(lines) == 1 and f"process {victim} of 2 lost" in lines[0]
    arrived = min(p.stat().st_mtime for p in (out / "chunks" / "cluster").glob(
        f"*/barrier/*.{1 - victim}") if not p.name.startswith("setup"))
    assert ended - arrived < timeout + 30  # (the timeout, polling and the exit)
    saved = chunk_state(out)
    assert saved and not (out / "summary.json").exists()
    rerun = _start(cfg, out, log=tmp_path / "err-rerun")
    assert rerun.wait(timeout=300) == 0, (tmp_path / "err-rerun").read_text()
    assert {k: v for k, v in chunk_state(out).items() if k in saved} == saved
    assert same_results(out, run_sweep(config(tmp_path, "ref", n=16)).out)


@pytest.mark.slow
def test_a_lone_process_of_a_distributed_sweep_one_line_within_the_timeout(tmp_path):
    out = tmp_path / "out"
    proc = _start(toml(tmp_path, n=2), out, "--coordinator", f"localhost:{_free_port()}",
                  "--num-processes", 2, "--process-id", 0, "--peer-timeout", 2,
                  log=tmp_path / "err")
    assert proc.wait(timeout=120) == EXIT_PEER_LOST
    line = one_line((tmp_path / "err").read_text())
    assert "process 1 of 2 lost" in line and "did not join within 2 s" in line
