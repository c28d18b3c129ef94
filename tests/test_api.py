"""The public API: one entry point per job at the top level, the command line a client of
public names only, no subpackage importing another's private names, and docs/api.md's
examples (compiled and their names resolved in the default run; executed with ``-m slow``)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import etverify

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "etverify"
JOBS = ("simulate", "bounds_report", "run_sweep", "verify", "certify", "certificate",
        "falsify", "timing_map", "reach_set")


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def test_every_job_is_a_public_top_level_callable():
    for name in JOBS:
        assert name in etverify.__all__ and callable(getattr(etverify, name)), name
    # the subpackages named after their job stay subpackages, and run their job when called
    assert etverify.certify.Region is etverify.Region
    assert etverify.falsify.falsify.__name__ == "falsify"
    assert set(etverify.__all__) == {n for n in dir(etverify) if not n.startswith("_")} - {
        "bounds", "cli", "engine", "errors", "fileio", "figures", "loop", "problem", "sweep",
        "timing", "verdicts", "statistics", "testing", "reproduce", "reach"}


def test_the_cli_imports_public_names_only():
    """The same test as ``grep -rnE "from (etverify|\\.\\.?)[a-z_.]*\\._[a-z]" etverify/cli``."""
    pattern = re.compile(r"from (etverify|\.\.?)[a-z_.]*\._[a-z]")
    hits = [f"{p.name}:{i}: {line.strip()}" for p in (PACKAGE / "cli").glob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert hits == []


def test_no_module_imports_a_private_name_of_another_subpackage():
    found = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE).parts
        own = rel[0] if len(rel) > 1 else None
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.ImportFrom) and node.module and node.level == 0
                    and node.module.startswith("etverify.")):
                continue
            parts = node.module.split(".")
            sub = parts[1]
            if sub == own or sub.startswith("_"):  # its own subpackage, or the shared base
                continue
            private_module = any(p.startswith("_") for p in parts[2:])
            private_name = any(a.name.startswith("_") for a in node.names)
            if private_module or private_name:
                found.append(f"{'/'.join(rel)}:{node.lineno}: from {node.module} import "
                             + ", ".join(a.name for a in node.names))
    assert found == []


def test_api_doc_examples_compile_and_name_public_things():
    blocks = _python_blocks(ROOT / "docs" / "api.md")
    assert len(blocks) >= 9
    for code in blocks:
        tree = ast.parse(code)  # a syntax error fails here
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id == "etverify"):
                assert not node.attr.startswith("_") and hasattr(etverify, node.attr), node.attr


@pytest.mark.slow
def test_api_doc_examples_run(tmp_path, monkeypatch):
    """docs/api.md's code blocks, in order, in one namespace (their asserts check the
    results: against the closed-form inter-event time of the walk-through's integrator, the
    static bound for the dynamic rule, the period for PETC)."""
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for code in _python_blocks(ROOT / "docs" / "api.md"):
        exec(compile(code, "docs/api.md", "exec"), namespace)


def test_results_have_repr_dict_json_and_verdicts():
    """The result types of the jobs (built here without running a job)."""
    import json

    import numpy as np

    from etverify._result import BoundsReport, Certificate
    from etverify.verdicts import VERIFIED, Verdict

    report = BoundsReport({"problem": "p", "reference": "r", "R": 1.0, "verdict": VERIFIED,
                           "L_certified": [float("inf")]})
    assert report.verdicts == {"L(R) eqn:lip_gamma": VERIFIED}
    assert "verdict='VERIFIED'" in repr(report)
    assert json.loads(report.to_json())["L_certified"] == ["inf"]
    cert = Certificate({"T_certified": 0.1, "guarantee": "certified",
                        "premises": [{"name": "L(R)", "verdict": VERIFIED}]})
    assert cert.verdicts == {"L(R)": VERIFIED} and "T_certified=0.1" in repr(cert)
    res = etverify.CertifyResult(0.1, 0.2, {}, 4, 1, True, 0.5, 1.0, 2.0, np.ones(3),
                                 "adaptive", "E", ("p",),
                                 premise_verdicts=(Verdict(VERIFIED, "L(R)"),),
                                 guarantee="certified")
    assert res.verdicts == {"L(R)": VERIFIED} and "T_certified=0.1" in repr(res)
    assert json.loads(res.to_json())["L0_cap"] == [1.0, 1.0, 1.0]


def test_bounds_report_takes_a_reference_by_name():
    """Like every entry point, ``bounds_report`` takes the name of one of the problem's
    references; an unknown name is the input error naming the field, before any work."""
    from etverify.errors import InputError

    spring = etverify.load_problem("spring")
    with pytest.raises(InputError, match="reference"):
        etverify.bounds_report(spring, "case9")
