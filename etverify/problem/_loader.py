"""Built-in problems and the loader for user problem files (``--problem path/to/file.py:NAME``)."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

from etverify.errors import InputError
from etverify.problem._types import Problem


def _spring(gain=None) -> Problem:
    from etverify.problem.spring import SPRING, make_spring

    if gain is None:
        return SPRING
    try:
        return make_spring(K=gain)
    except InputError as exc:  # name the option the user typed
        raise InputError("gain", exc.accepted, exc.got) from None


def _pendulum(gain=None) -> Problem:
    from etverify.problem import pendulum

    if gain is None:
        return pendulum.PENDULUM
    return pendulum.make_pendulum(K=gain)


BUILTIN: dict[str, Callable[..., Problem]] = {"spring": _spring, "pendulum": _pendulum}


def load_problem(spec: str, gain=None, sigma=None, r=None) -> Problem:
    """A built-in problem by name, or ``path/to/file.py:NAME`` (NAME a Problem or a factory).

    ``gain`` (the controller gain K of a built-in problem), ``sigma`` and ``r`` override the
    problem's own values; the result is validated (an :class:`InputError` names a bad field).
    """
    problem = _load(spec, gain)
    changes = {k: v for k, v in (("sigma", sigma), ("r", r)) if v is not None}
    return problem.replace(**changes) if changes else problem


def _load(spec: str, gain) -> Problem:
    if spec in BUILTIN:
        return BUILTIN[spec](gain=gain)
    if ":" in spec and spec.rsplit(":", 1)[0].endswith(".py"):
        path_text, attr = spec.rsplit(":", 1)
        path = Path(path_text)
        if not path.is_file():
            raise InputError("problem", "a built-in name or an existing file.py:NAME", spec)
        module_name = f"etverify_user_problem_{abs(hash(path.resolve()))}"
        module_spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[module_name] = module
        try:
            module_spec.loader.exec_module(module)
        except InputError:
            raise
        except Exception as exc:  # a user's file failed to import: say where, briefly
            raise InputError("problem", f"a Python file that imports cleanly ({path}: "
                             f"{type(exc).__name__}: {exc})") from None
        if not hasattr(module, attr):
            raise InputError("problem", f"a name defined in {path}", attr)
        obj = getattr(module, attr)
        if callable(obj) and not isinstance(obj, Problem):
            obj = obj() if gain is None else obj(K=gain)
        elif gain is not None:
            raise InputError("gain", f"a problem factory; {path}:{attr} is a fixed Problem")
        if not isinstance(obj, Problem):
            raise InputError("problem", f"{path}:{attr} to be an etverify.Problem",
                             type(obj).__name__)
        return obj
    raise InputError("problem", f"one of {sorted(BUILTIN)} or path/to/file.py:NAME", spec)
