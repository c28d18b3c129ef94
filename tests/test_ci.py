"""etverify in a user's CI (docs/ci.md): the JUnit report and the Markdown summary of a
``verify`` run, and, with ``-m slow``, a user's repository built from docs/ci.md in a
temporary folder on which the workflow's commands run."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from etverify.sweep import junit_xml, summary_markdown
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "ci.md"


def _summary():
    def v(status, check, **ev):
        return {"status": status, "check": check, "evidence": ev}

    return {
        "problem": {"name": "toy", "reference": "still"}, "n_trajectories": 8,
        "config": {"problem": "toy.py:PROBLEM", "sigma": None, "r": None, "gain": None},
        "overall": FALSIFIED,
        "checks": {
            "a_inter_event_T": v(UNKNOWN, "gap >= T", reason="T not computed"),
            "b_ultimate_bound": v(VERIFIED, "||xt|| <= r1"),
            "c_decrease": v(FALSIFIED, "Vdot <= -(1 - sigma) alpha3",
                            counterexample={"trajectory": 3, "replay": "etverify simulate --x0=1"}),
        },
        "verdicts_bounds": {"lipschitz": v(FALSIFIED, "L(R) claim",
                                           counterexample={"R": 1.0, "component": 0})},
    }


def _bounds():
    return {"verdict_over_radii": {"radii": [0.001, 0.1, 1.0],
                                   "statuses": [VERIFIED, UNKNOWN, FALSIFIED]},
            "undecided": [{"R": 0.1, "component": 1, "coordinate": "xt", "sampled": 1.5,
                           "certified": 2.5, "claimed": 2.0}],
            "counterexample": {"R": 1.0, "component": 0, "xi": [1.0]}}


def test_junit_report_has_a_case_per_check_and_radius():
    root = ET.fromstring(junit_xml(_summary(), _bounds()))
    cases = root.findall(".//testcase")
    assert len(cases) == 4 + 3  # four verdicts, three radii
    failures = [c for c in cases if c.find("failure") is not None]
    skipped = [c for c in cases if c.find("skipped") is not None]
    assert len(failures) == 3 and len(skipped) == 2  # c, lipschitz, R = 1; a, R = 0.1
    suite = root.find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("skipped")) == ("7", "3", "2")
    texts = {c.get("name"): (c.find("failure").text or "") for c in failures}
    assert "replay: etverify simulate --x0=1" in texts["c_decrease: Vdot <= -(1 - sigma) alpha3"]
    at_R = next(t for n, t in texts.items() if n.startswith("L(R) claim eqn:lip_gamma at R = 1"))
    assert "etverify bounds --problem toy.py:PROBLEM --reference still --R 1.0" in at_R
    bracket = next(c for c in skipped if "R = 0.1" in c.get("name")).find("skipped")
    assert "sampled 1.5, certified 2.5" in bracket.get("message")


def test_summary_markdown_names_the_verdicts_and_the_replays():
    md = summary_markdown(_summary(), _bounds())
    assert md.startswith("## etverify verify: toy / still: **FALSIFIED**")
    assert "| c_decrease: Vdot <= -(1 - sigma) alpha3 | **FALSIFIED** |" in md
    assert "replay: etverify simulate --x0=1" in md


def _block(kind: str, after: str) -> str:
    """The first ``kind`` code block of docs/ci.md after the text ``after``."""
    text = DOC.read_text()
    return re.search(rf"```{kind}\n(.*?)```", text[text.index(after):], re.S).group(1)


PROBLEM_FILE = textwrap.dedent('''
    import jax.numpy as jnp
    import numpy as np

    from etverify import Lyapunov, Problem, Reference

    STILL = Reference(
        name="still", description="xd = 0, v = 0",
        dynamics=lambda xd, v: 0.0 * xd, exo_dynamics=lambda w: 0.0 * w,
        exo_output=lambda w, mode: w[:1] * 0.0,
        initial=lambda phase: (jnp.zeros(1), jnp.zeros(1), jnp.zeros(())),
        bounds=(np.zeros(2), np.zeros(2)), exo_bounds=(np.zeros(1), np.zeros(1)))

    PROBLEM = Problem(
        name="integrator", n=1, m=1, q=1, plant=lambda x, u: u,
        controller=lambda xi: -2.0 * xi[:1],
        lyapunov=Lyapunov(V=lambda xt: jnp.sum(xt ** 2), alpha1=lambda s: s ** 2,
                          alpha2=lambda s: s ** 2, alpha3=lambda s: s ** 2,
                          beta=lambda s: 2.0 * s, alpha1_inv=jnp.sqrt, alpha2_inv=jnp.sqrt),
        lipschitz=lambda R: jnp.stack([L1 + 0.0 * R, 1.0 + 0.0 * R, 1.0 + 0.0 * R]),
        sigma=0.5, r=0.05, x0=np.array([1.0]), references={"still": STILL})
''')


def _workflow_commands() -> list[str]:
    """The GitHub workflow's ``run:`` commands that test and verify (not the install, not the
    step summary)."""
    runs = re.findall(r"- run: (.*)", _block("yaml", "## GitHub Actions"))
    runs = [re.sub(r"\s+#.*$", "", r) for r in runs]
    return [r for r in runs if not r.startswith(("pip ", "cat "))]


def _count_falsified(repo: Path) -> int:
    s = json.loads((repo / "out" / "verify" / "summary.json").read_text())
    n = sum(v["status"] == FALSIFIED
            for v in {**s["checks"], **(s.get("verdicts_bounds") or {})}.values())
    bounds = json.loads((repo / "out" / "verify" / "chunks" / "bounds.json").read_text())
    return n + bounds["bounds"].get("verdict_over_radii", {}).get("statuses", []).count(
        FALSIFIED)


@pytest.mark.slow
@pytest.mark.parametrize("L1, honest", [(2.5, True), (1.0, False)])
def test_a_users_repository_from_the_ci_doc(tmp_path, L1, honest):
    """The workflow's commands on a repository made of docs/ci.md's files and a scalar
    integrator (``u = -2 xt``: ``L1 >= 2`` is honest): all pass on the honest claim; on the
    planted ``L1 = 1`` the test suite and ``verify`` fail, and the JUnit report has one
    failure per FALSIFIED verdict."""
    repo = tmp_path / "repo"
    (repo / "tests").mkdir(parents=True)
    (repo / "problem.py").write_text(f"L1 = {L1!r}\n" + PROBLEM_FILE)
    (repo / "tests" / "test_design.py").write_text(_block("python", "`tests/test_design.py`"))
    (repo / "verify.toml").write_text(_block("toml", "`verify.toml`"))
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "ETVERIFY_COMPILE_CACHE_DIR": str(tmp_path / "jax-cache")}
    commands = _workflow_commands()
    assert [c.split()[:3] for c in commands] == [["python", "-m", "pytest"],
                                                 ["etverify", "verify", "verify.toml"]]
    codes = [subprocess.run(c, shell=True, cwd=repo, env=env, capture_output=True,
                            text=True, timeout=3000) for c in commands]
    if honest:
        assert [c.returncode for c in codes] == [0, 0], [c.stdout[-3000:] for c in codes]
    else:
        assert codes[0].returncode == 1 and codes[1].returncode == 1
        assert "FALSIFIED" in codes[0].stdout and "replay: etverify" in codes[0].stdout
    report = ET.parse(repo / "etverify.xml").getroot()
    failures = report.findall(".//testcase/failure")
    assert len(failures) == _count_falsified(repo)
    assert (len(failures) == 0) == honest
    assert all("replay: etverify" in (f.text or "") for f in failures)
    assert (repo / "etverify.md").read_text().startswith("## etverify verify: integrator")
