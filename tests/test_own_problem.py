"""A user's own design: certify checks its premises, the loader speaks plainly,
TOML errors name their key, figures for any problem. Problems in tests/user_problems/."""

from __future__ import annotations

import io
import math
import re
from contextlib import redirect_stdout
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from etverify.certify._premises import guarantee
from etverify.cli import main
from etverify.problem._lyapunov import quadratic_lyapunov
from etverify.problem.spring import A, B
from etverify.verdicts import FALSIFIED, UNKNOWN, VERIFIED, Verdict
from tests.helpers import last_json as _last_json

HERE = Path(__file__).parent / "user_problems"
MISMATCHED = f"{HERE / 'mismatched.py'}:MISMATCHED"


def test_guarantee_from_premise_verdicts():
    v, f, u = (Verdict(s, "x") for s in (VERIFIED, FALSIFIED, UNKNOWN))
    assert guarantee([v, v]) == "certified"
    assert guarantee([v, u]) == "conditional"
    assert guarantee([u, f]) == "none"
    assert guarantee([]) == "conditional"


def test_mismatched_lyapunov_data_breaks_A1_independently():
    """The test problem is what it claims: with V from the wrong gain, dV/dxt G + alpha3 > 0
    at some state (closed form: G = (A + B K) xt for the spring's cancelling controller)."""
    from tests.user_problems.beside_gains import WRONG_LYAPUNOV_GAIN

    lyap = quadratic_lyapunov(A + np.outer(B, WRONG_LYAPUNOV_GAIN), np.eye(2), B,
                              field_name="K")
    Acl = A + np.outer(B, [-20.0, -20.0])
    Q = Acl.T @ lyap.P + lyap.P @ Acl + np.eye(2)  # dV.G + |xt|^2 = xt^T Q xt
    assert np.max(np.linalg.eigvalsh(Q)) > 0


@pytest.mark.slow
def test_certify_refuses_a_guarantee_when_a_premise_is_false(capsys):
    """A controller that does not match its Lyapunov data: certify exits 1, no T_certified."""
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["certify", "--problem", MISMATCHED, "--x0-box=0.5,0.5:0.6,0.6",
                   "--phases", "0:0.1", "--horizon", "0.5", "--budget", "5", "--rtol", "0.5",
                   "--json", "--quiet"])
    assert rc == 1
    o = _last_json(buf.getvalue())
    assert o["guarantee"] == "none" and o["T_certified"] is None
    dec = [p for p in o["premises"] if p["name"].startswith("decrease")]
    assert dec and dec[0]["verdict"] == FALSIFIED
    ce = dec[0]["evidence"]["counterexample"]
    # Replay the counterexample independently: D_sigma = dV.G + sigma alpha3 at that point.
    from etverify.problem._loader import load_problem

    P = load_problem(MISMATCHED)
    ref = P.reference("case1")
    xt = np.asarray(ce["xt"])
    xd, w, mode = ref.initial(jnp.float64(ce["reference_time"]))
    v = np.asarray(ref.exo_output(w, mode))
    xi = jnp.asarray(np.concatenate([xt, np.asarray(xd), v]))
    G = np.asarray(P.plant(xi[:2] + xi[2:4], P.controller(xi))) - np.asarray(
        ref.dynamics(xi[2:4], xi[4:]))
    D = 2 * xt @ P.lyapunov.P @ G + P.sigma * float(np.sum(xt**2))  # H = I: alpha3 = s^2
    assert D > 0 and D == pytest.approx(ce["D_sigma"], rel=1e-9)
    # proven by the enclosure at that point, not by the float value alone
    assert 0 < ce["D_sigma_lower"] <= ce["D_sigma"] and "proven" not in ce


def _one_line_error(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def test_loader_factory_that_raises_is_one_line(capsys):
    spec = f"{HERE / 'mismatched.py'}:make"
    _one_line_error(capsys, ["simulate", "--problem", spec, "--gain", "1,2,3", "--horizon",
                             "0.01"], "mismatched.py", "ValueError")
    _one_line_error(capsys, ["simulate", "--problem", f"{HERE / 'mismatched.py'}:broken"],
                    "mismatched.py:", "RuntimeError", "the user's factory fails")


def test_loader_imports_a_module_beside_the_file(capsys):
    from etverify.problem._loader import load_problem

    p = load_problem(MISMATCHED)  # mismatched.py imports beside_gains.py from its folder
    assert p.name == "mismatched"
    assert str(HERE.resolve()) not in __import__("sys").path  # and the path is restored


def test_loader_broken_file_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy\nx = 1 / 0\n")
    _one_line_error(capsys, ["simulate", "--problem", f"{bad}:P"], f"{bad}:2",
                    "ZeroDivisionError")


_SHAPE_FAULTS = {  # a spring variant with one function of the wrong shape -> field, got
    "lipschitz=lambda R: jnp.ones(3) * R": ("lipschitz", "(3,)"),
    "controller=lambda xi: xi[0] + xi[1]": ("controller", "()"),
    "plant=lambda x, u: x[:1] + u[0]": ("plant", "(1,)"),
    "m=2": ("controller", "or m = 1 if the design has 1 input "),  # the plant takes u[0]
    "controller=lambda xi: xi[:1] if xi[0] > 0 else -xi[:1]": ("controller",
                                                                "TracerBoolConversionError"),
    "controller=lambda xi: xi[:1] * jnp.ones(4)": ("controller", "(4,)"),
    "controller=lambda xi: xi[:1] @ jnp.ones((3, 1))": ("controller", "TypeError"),
    "lyapunov=dataclasses.replace(SPRING.lyapunov, V=lambda xt: xt ** 2)": ("lyapunov.V",
                                                                             "(2,)"),
    "references={'c': dataclasses.replace(CASE1, initial=lambda p: CASE1.initial(p)[:2])}":
        ("references['c'].initial", "tuple"),
    "references={'c': dataclasses.replace(CASE1, dynamics=lambda xd, v: xd[:1])}":
        ("references['c'].dynamics", "(1,)"),
    "references={'c': dataclasses.replace(CASE1, exo_output=lambda w, m: w)}":
        ("references['c'].exo_output", "(2,)"),
    "references={}": ("references", "at least one Reference"),
    "references={'c': 'case1'}": ("references['c']", "str"),
    "lipschitz=lambda R: -jnp.ones(5) * (1 + R)": ("lipschitz", "finite values >= 0"),
}


@pytest.mark.parametrize("change", sorted(_SHAPE_FAULTS))
def test_a_function_of_the_wrong_shape_is_named_before_anything_runs(tmp_path, capsys, change):
    """Each function of a user's problem is traced abstractly at load time: a wrong output
    shape (one the engine would broadcast silently, e.g. a scalar control for two inputs) or
    a Python branch on a value is a one-line error naming the field, exit 2; so are a
    problem without references or with a non-Reference, and a negative claimed L(r)."""
    path = tmp_path / "faulty.py"
    path.write_text("import dataclasses\nimport jax.numpy as jnp\n"
                    "from etverify.problem.spring import SPRING, CASE1\n"
                    f"P = dataclasses.replace(SPRING, {change})\n")
    field, got = _SHAPE_FAULTS[change]
    err = _one_line_error(capsys, ["simulate", "--problem", f"{path}:P"], f"{field}:")
    assert got in err, err
    if "Tracer" in err or "TypeError" in err:
        assert f"{path}:4" in err  # the user's line


_SHRUNK = ("import dataclasses\nimport numpy as np\n"
           "from etverify.problem.spring import SPRING, CASE1\n"
           "lo, hi = (np.asarray(b) for b in CASE1.{box})\n"
           "ref = dataclasses.replace(CASE1, {box}=(lo + np.r_[{raise_lo}], "
           "hi - np.r_[{cut_hi}]))\n"
           "P = dataclasses.replace(SPRING, references={{'c': ref}})\n")


@pytest.mark.parametrize("box,raise_lo,cut_hi,label", [
    ("bounds", "0, 0, 0", "0, 0.5, 0", "[xd; v][1]"),
    ("exo_bounds", "0, 0.01", "0, 0", "w[1]")])
@pytest.mark.parametrize("command", [
    ["bounds", "--radii", "1"],
    ["certify", "--x0-box=0.5,0.5:1,1", "--phases", "0:0.1", "--horizon", "1"]])
def test_a_reference_leaving_its_box_is_named_with_the_time(tmp_path, capsys, box, raise_lo,
                                                            cut_hi, label, command):
    """(A3) is a claim the bounds and certify build on: the spring's Case I box with
    ``xd2 = cos t`` capped at 0.5 (or its exosystem's ``w2 = -cos t`` kept above -0.99) is
    refused with the state, the component and a time where it is outside, before any
    kernel is built."""
    path = tmp_path / "shrunk.py"
    path.write_text(_SHRUNK.format(box=box, raise_lo=raise_lo, cut_hi=cut_hi))
    err = _one_line_error(capsys, [command[0], "--problem", f"{path}:P", *command[1:]],
                          f"references['c'].{box}:", label, "at t = ")
    t = float(err.split("at t = ")[1].split(",")[0])
    # the closed form at that time: xd2 = cos t, w2 = -cos t (etverify/problem/spring.py)
    assert (np.cos(t) > 0.5) if box == "bounds" else (-np.cos(t) < -0.99), t


def test_a_reference_that_turns_nan_is_not_in_its_box(tmp_path, capsys):
    path = tmp_path / "nanref.py"
    path.write_text("import dataclasses\nimport jax.numpy as jnp\n"
                    "from etverify.problem.spring import SPRING, CASE1\n"
                    "def initial(p):\n    xd, w, m = CASE1.initial(p)\n"
                    "    return xd * jnp.where(p > 0.5, jnp.nan, 1.0), w, m\n"
                    "ref = dataclasses.replace(CASE1, initial=initial)\n"
                    "P = dataclasses.replace(SPRING, references={'c': ref})\n")
    _one_line_error(capsys, ["bounds", "--problem", f"{path}:P", "--radii", "1"],
                    "references['c'].bounds:", "= nan at t = ")


def test_verify_refuses_a_wrong_beta_before_anything_is_written(tmp_path, capsys):
    """The bound stage samples the Lyapunov data (beta here, halved) at the sweep's largest
    ||xt(t_0)||; verify checks them at a radius above it (the initial box minus the
    reference's) before the first chunk, not after the whole sweep."""
    path = tmp_path / "halfbeta.py"
    path.write_text("import dataclasses\nfrom etverify.problem.spring import SPRING\n"
                    "L = SPRING.lyapunov\nP = SPRING.replace(lyapunov=dataclasses.replace("
                    "L, beta=lambda s: 0.5 * L.beta(s)))\n")
    out = tmp_path / "out"
    cfg = tmp_path / "v.toml"
    cfg.write_text(f"""[problem]\nname = "{path}:P"\n
[initial_states]\nsampling = "uniform"\nlo = [4.0, -1.0]\nhi = [5.0, 0.0]\n
[phases]\nsampling = "grid"\nlo = 0.0\nhi = 1.0\n
[sweep]\nn = 16\nseed = 1\nhorizon = 1.0\nchunk = 16\nout = "{out}"\n""")
    _one_line_error(capsys, ["verify", str(cfg)], "lyapunov.beta:", "at xt = [")
    assert not out.exists()
    # the library's run_sweep with a bound stage refuses it as early (it was the CLI's check)
    from etverify.errors import InputError
    from etverify.problem import load_problem
    from etverify.sweep import load_config, run_sweep

    with pytest.raises(InputError, match="lyapunov.beta"):
        run_sweep(load_config(cfg), problem=load_problem(f"{path}:P"), quiet=True,
                  bounds=lambda problem, reference, R: {})
    assert not out.exists()


def test_verify_past_the_case2_box_is_refused_before_anything_is_written(tmp_path, capsys):
    """The spring's Case II box holds for reference times up to 2 pi + 20 s (its xd1
    drifts): a 30 s verify is refused at once, not after simulating its chunks."""
    out = tmp_path / "out"
    cfg = tmp_path / "c2.toml"
    cfg.write_text(f"""[problem]\nname = "spring"\nreference = "case2"\n
[initial_states]\nsampling = "uniform"\nlo = [4.0, -1.0]\nhi = [5.0, 0.0]\n
[phases]\nsampling = "grid"\nlo = 0.0\nhi = 6.283185307179586\n
[sweep]\nn = 16\nseed = 1\nhorizon = 30.0\nchunk = 16\nout = "{out}"\n""")
    _one_line_error(capsys, ["verify", str(cfg)], "references['case2'].bounds:", "at t = ")
    assert not out.exists()


_SCALAR_JUMP = Path(__file__).parent / "user_problems" / "scalar_jump.py"


@pytest.mark.parametrize("old,new,field,got", [
    ("    jump_size=2 * AMP,\n", "", "jump_size", "v jumps by 1 at t in"),  # J_v = 0: default
    ("jump_size=2 * AMP", "jump_size=0.9", "jump_size", "v jumps by 1 at t in"),
    ("    dwell_time=math.pi,\n", "", "dwell_time", "inf, but v jumps at t in"),
    ("dwell_time=math.pi", "dwell_time=4.0", "dwell_time", "4, but v jumps at t in")])
def test_jump_claims_are_sampled_where_certify_builds_on_them(tmp_path, capsys, old, new,
                                                              field, got):
    """(A5)'s ``jump_size`` and ``dwell_time`` are claims certify's bound adds up (``J_v`` per
    jump, ``floor(T / T_v) + 1`` jumps): a triangle-wave reference whose ``v = +-0.5`` jumps
    by 1 every pi s, with ``jump_size`` left out (0: certify then gave 0.0109 s, where a jump
    can fire the trigger at once) or too small, or ``dwell_time`` left out (inf) or too long,
    is refused naming the field and the sampled jump."""
    text = _SCALAR_JUMP.read_text()
    assert old in text
    path = tmp_path / "jumps.py"
    path.write_text(text.replace(old, new))
    err = _one_line_error(capsys, ["certify", "--problem", f"{path}:SCALAR", "--x0-box=-1:1",
                                   "--phases", "0:0.1", "--horizon", "8"],
                          f"references['triangle'].{field}:", got)
    t = float(err.split("at t in [")[1].split(",")[0])
    assert abs(t / math.pi - round(t / math.pi)) * math.pi <= 0.011  # a switch: t = k pi


def test_jump_claims_that_hold_pass_the_sample():
    from etverify.problem import load_problem
    from etverify.problem._check import check_reference_box
    from etverify.problem.spring import SPRING

    check_reference_box(SPRING, SPRING.reference("case2"), 0.0, 2 * math.pi + 20.0)
    scalar = load_problem(f"{_SCALAR_JUMP}:SCALAR")
    check_reference_box(scalar, scalar.reference("triangle"), 0.0, 20.0)


@pytest.mark.parametrize("change,field", [
    ("next_mode=None", "next_mode"), ("switch=None", "switch"), ("jump_size=-0.1", "jump_size"),
    ("jump_size=float('nan')", "jump_size"), ("dwell_time=0.0", "dwell_time")])
def test_jump_data_out_of_range_is_named(tmp_path, capsys, change, field):
    path = tmp_path / "badjump.py"
    path.write_text("import dataclasses\nfrom etverify.problem.spring import SPRING, CASE2\n"
                    f"P = dataclasses.replace(SPRING, references={{'c': dataclasses.replace("
                    f"CASE2, {change})}})\n")
    _one_line_error(capsys, ["simulate", "--problem", f"{path}:P"], f"references['c'].{field}:")


@pytest.mark.parametrize("change,field,got", [
    ("alpha1=lambda s: 2.0 * L.alpha1(s)", "alpha1", "> V(xt)"),  # above V on the minor axis
    ("alpha2=lambda s: 0.5 * L.alpha2(s)", "alpha2", "> alpha2(||xt||)"),
    ("alpha2_inv=lambda y: jnp.sqrt(y)", "alpha2_inv", "alpha2_inv(alpha2(s))"),
    # s^2 / (1 + s^3) falls beyond s = 2^(1/3): not class K
    ("alpha3=lambda s: L.alpha3(s) / (1 + s**3)", "alpha3", "non-decreasing"),
    ("beta=lambda s: 0.5 * L.beta(s)", "beta", "|dV/dxt . Df| / ||Df|| =")])
@pytest.mark.parametrize("command", [
    ["bounds", "--radii", "1"],
    ["certify", "--x0-box=0.5,0.5:1,1", "--phases", "0:0.1", "--horizon", "1"]])
def test_lyapunov_data_that_contradict_themselves_are_refused(tmp_path, capsys, change, field,
                                                              got, command):
    """The alphas and beta are claims too: certify fills the ball alpha1^{-1}(V_bar) with its
    cover, bounds builds the box of S(R) from mu(R) = alpha1^{-1}(alpha2(R)), and both divide
    by beta in the threshold. The spring's data with alpha1 doubled (then above V where P's
    small eigenvalue lies), alpha2 halved, a wrong inverse, an alpha3 that falls or beta
    halved are refused with the sampled state, before any kernel."""
    path = tmp_path / "alphas.py"
    path.write_text("import dataclasses\nimport jax.numpy as jnp\n"
                    "from etverify.problem.spring import SPRING\nL = SPRING.lyapunov\n"
                    f"P = SPRING.replace(lyapunov=dataclasses.replace(L, {change}))\n")
    err = _one_line_error(capsys, [command[0], "--problem", f"{path}:P", *command[1:]],
                          f"lyapunov.{field}:", got)
    if field == "alpha3":  # the two reported values, against the closed form
        s1, s2 = (float(v) for v in re.findall(r"alpha3\(([-0-9.e+]+)\)", err)[-2:])
        assert s1 > s2 and s1 > 2 ** (1 / 3)
        assert s1**2 / (1 + s1**3) < s2**2 / (1 + s2**3)
        return
    assert "at xt = [" in err, err
    xt = np.array([float(v) for v in err.split("at xt = [")[1].split("]")[0].split(",")])
    from etverify.problem.spring import SPRING

    L = SPRING.lyapunov
    s, V = np.linalg.norm(xt), float(xt @ L.P @ xt)
    if field == "alpha1":  # the closed form: 2 lambda_min s^2 > xt^T P xt there
        assert 2 * float(L.alpha1(s)) > V
    elif field == "alpha2":
        assert V > 0.5 * float(L.alpha2(s))
    elif field == "beta":  # closed form: the rate moves along B only, |dV/dxt . B| = 2|B'P xt|
        need = float(err.split("||Df|| = ")[1].split()[0])
        assert need == pytest.approx(2 * abs(B @ L.P @ xt), rel=1e-5)  # xt printed to 6 digits
        assert need > 0.5 * float(L.beta(s)) * (1 + 1e-7)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # nor numpy warnings on the way
def test_bounds_refuses_a_controller_that_is_nan_everywhere_at_once(tmp_path, capsys):
    """Right shapes, no finite value: refused before any bound is computed (one line naming
    the controller, exit 2), not after the whole budget."""
    path = tmp_path / "nan_u.py"
    path.write_text("import dataclasses\nimport jax.numpy as jnp\n"
                    "from tests.toy_problems import integrator_problem\n"
                    "P = dataclasses.replace(integrator_problem(), "
                    "controller=lambda xi: jnp.nan * xi[:1])\n")
    _one_line_error(capsys, ["bounds", "--problem", f"{path}:P", "--radii", "1", "--budget",
                             "5"], "controller:", "NaN or infinite")


def test_toml_lo_of_the_wrong_length_names_lo(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[problem]\nname = "spring"\nreference = "case1"\n'
                   '[initial_states]\nsampling = "uniform"\nlo = [0.0, 0.0, 0.0]\n'
                   'hi = [1.0, 1.0]\n[phases]\nsampling = "grid"\nlo = 0.0\nhi = 1.0\n'
                   f'[sweep]\nn = 4\nseed = 0\nhorizon = 0.1\nout = "{tmp_path / "o"}"\n')
    err = _one_line_error(capsys, ["sweep", str(cfg)], "initial_states.lo")
    assert "initial_states.hi" not in err


def test_default_reference_is_the_problems_first(capsys):
    from types import SimpleNamespace

    from etverify.cli._common import problem_from_args

    args = SimpleNamespace(problem="flexible_joint", reference=None, gain=None, sigma=None,
                           r=None)
    problem, reference = problem_from_args(args)
    assert reference.name == next(iter(problem.references)) == "sine"


@pytest.mark.slow
def test_figures_for_a_user_problem(tmp_path, capsys):
    """`figures --problem FILE:NAME`: the trace and the gap plot, PNG and PDF each."""
    spec = f"{HERE / 'mismatched.py'}:make"
    out = tmp_path / "figs"
    rc = main(["figures", "--problem", spec, "--x0=1,-0.5", "--phase", "0.3", "--horizon",
               "0.5", "--out", str(out), "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out.split()
    names = sorted(Path(p).name for p in printed)
    assert names == ["spring_case1_gap_vs_xt.pdf", "spring_case1_gap_vs_xt.png",
                     "spring_case1_trace.pdf", "spring_case1_trace.png"]
    for p in printed:
        data = Path(p).read_bytes()
        assert data[:4] in (b"\x89PNG", b"%PDF") and len(data) > 1000


@pytest.mark.slow
def test_flexible_joint_matches_an_independent_physical_simulation():
    """The built-in arm against scipy in physical coordinates (tests/flexible_joint_scipy.py):
    the same event times, so the coordinate change, controller, L(R) and engine agree."""
    from etverify.engine._config import EngineConfig
    from etverify.engine._driver import simulate
    from etverify.problem.flexible_joint import ARM, FLEXIBLE_JOINT
    from tests import flexible_joint_scipy as ref

    x_phys = np.array([-0.3, 0.5, -0.3 + 0.1 * np.sin(-0.3), 0.0])
    phi, horizon = 1.5, 1.0
    z0 = ARM.to_z(x_phys)
    assert np.allclose(ref.T(x_phys), z0, rtol=0, atol=1e-14)
    events_ref = ref.simulate(x_phys, phi, horizon)
    ro = simulate(FLEXIBLE_JOINT, "sine", z0[None, :], np.array([phi]),
                  EngineConfig(horizon=horizon, max_events=4096))
    n = int(ro.n_events[0])
    events = np.asarray(ro.event_times[0, :n])
    assert len(events_ref) > 20
    assert n == len(events_ref)
    assert np.max(np.abs(events - events_ref)) < 1e-6


@pytest.mark.parametrize("L1,expected", [
    pytest.param(3.0, "certified", marks=pytest.mark.slow),
    pytest.param(1.0, "none", marks=pytest.mark.slow)])
def test_integrator_premises_closed_form(L1, expected):
    """x' = u, u = -k xt (tests/toy_problems.py): the true Lipschitz constant of f(gamma) in
    xt is k = 2, and dV/dxt G + sigma alpha3 = -2 k xt^2 + sigma xt^2 < 0 (V = xt^2). A claim
    L1 = 3 >= k: both premises VERIFIED, "certified". L1 = 1 < k: L(R) FALSIFIED, "none"."""
    from etverify import certify as C
    from tests.toy_problems import integrator_problem

    problem = integrator_problem(k=2.0, L1=L1)
    region = C.Region(np.array([0.5]), np.array([1.0]), 0.0, 0.0, 2.0)
    res = C.certify(problem, "still", region, budget_s=60, max_rounds=10, rtol=0.1,
                    per_axis=8)
    statuses = {v.check.split(" ")[0]: v.status for v in res.premise_verdicts}
    assert res.guarantee == expected
    assert statuses["decrease:"] == VERIFIED
    assert statuses["L(R)"] == (VERIFIED if L1 >= 2.0 else FALSIFIED)


@pytest.mark.parametrize("B_in", [np.array([0.0, 0.5]), np.array([0.0, 3.0]),
                                  np.array([[1.0, 1.0], [0.0, 2.0]]), np.array([[2.0], [1.0]])])
def test_quadratic_beta_is_the_gradient_along_the_input_range(B_in):
    """beta(s) = sup over ||xt|| = s of the part of dV/dxt = 2 P xt in range(B) (what the
    trigger divides by, with L bounding ||B du||), brute force over the circle: it does not
    scale with B's length (2 ||P B|| s would be half of it for B = [0; 0.5], an unsound
    threshold) and is ||dV/dxt|| itself for a B of full rank."""
    Acl = np.array([[0.0, 1.0], [-20.0, -21.0]])
    lyap = quadratic_lyapunov(Acl, np.eye(2), B_in)
    Bm = B_in.reshape(2, -1)
    Q, _ = np.linalg.qr(Bm)
    Q = Q[:, :np.linalg.matrix_rank(Bm)]
    angles = np.linspace(0, 2 * np.pi, 200001)
    xt = np.stack([np.cos(angles), np.sin(angles)])
    along = np.linalg.norm(Q.T @ (2 * lyap.P @ xt), axis=0).max()
    assert float(lyap.beta(1.0)) == pytest.approx(along, rel=1e-9)
    if np.linalg.matrix_rank(Bm) == 2:
        assert float(lyap.beta(1.0)) == pytest.approx(2 * np.linalg.eigvalsh(lyap.P)[-1])


def test_beta_check_on_a_short_input_matrix():
    """A plant whose input matrix is [0; 0.5]: the data from quadratic_lyapunov pass the
    sampled beta check; the former 2 ||P B|| s (half of it) is refused with the state."""
    from etverify._config import configure
    from etverify.errors import InputError
    from etverify.problem._check import check_beta
    from etverify.problem.spring import CASE1, SPRING

    configure()
    short = SPRING.replace(plant=lambda x, u: SPRING.plant(x, 0.5 * u))
    Acl = A + np.outer(B, [-20.0, -20.0])
    lyap = quadratic_lyapunov(Acl, np.eye(2), 0.5 * B)
    check_beta(short.replace(lyapunov=lyap), CASE1, 8.0)
    old = 2 * np.linalg.norm(lyap.P @ (0.5 * B))
    import dataclasses
    wrong = short.replace(lyapunov=dataclasses.replace(lyap, beta=lambda s: old * s))
    with pytest.raises(InputError, match=r"lyapunov\.beta.*at xt = \["):
        check_beta(wrong, CASE1, 8.0)


@pytest.mark.parametrize("command", [
    ["bounds", "--radii", "1"],
    ["certify", "--x0-box=0.5,0.5:1,1", "--phases", "0:0.1", "--horizon", "1"]])
def test_a_reference_whose_initial_is_not_its_own_flow_is_refused(tmp_path, capsys, command):
    """certify and bounds enclose the reference over a cell of times from initial() at its
    ends, the engine integrates dynamics from initial(phase): Case I with xd2 shifted by 0.01
    in initial() (xd2' = v still holds, so xd1 drifts by 0.01 per second) is refused, and the
    reported values are the closed form's: the flow's xd1 exceeds initial()'s by 0.01 D."""
    path = tmp_path / "shifted.py"
    path.write_text("import dataclasses\nimport jax.numpy as jnp\n"
                    "from etverify.problem.spring import SPRING, CASE1\n"
                    "def initial(p):\n    xd, w, mode = CASE1.initial(p)\n"
                    "    return xd + jnp.array([0.0, 0.01]), w, mode\n"
                    "box = (CASE1.bounds[0] - 0.1, CASE1.bounds[1] + 0.1)  # still in it\n"
                    "P = SPRING.replace(references={'c': dataclasses.replace(CASE1, "
                    "initial=initial, bounds=box)})\n")
    err = _one_line_error(capsys, [command[0], "--problem", f"{path}:P", *command[1:]],
                          "references['c'].initial:", "integrated from t = ")
    got, want = (float(v) for v in re.findall(r"(?:\] = |gives )([-0-9.e+]+)", err)[-2:])
    t0, t1 = (float(v) for v in re.findall(r"from t = ([-0-9.e+]+) to ([-0-9.e+]+)", err)[0])
    assert "xd[0] = " in err, err  # xd2 and w move as they should
    assert got - want == pytest.approx(0.01 * (t1 - t0), rel=1e-5)
    assert want == pytest.approx(math.pi / 3 + math.sin(t1), abs=1e-8)
