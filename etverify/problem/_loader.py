"""Built-in problems and the loader for user problem files (``--problem path/to/file.py:NAME``)."""

from __future__ import annotations

import contextlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

from etverify.errors import InputError
from etverify.problem._check import check_problem_functions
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


def _flexible_joint(gain=None) -> Problem:
    from etverify.problem import flexible_joint

    if gain is None:
        return flexible_joint.FLEXIBLE_JOINT
    try:
        return flexible_joint.make_flexible_joint(K=gain)
    except InputError as exc:
        raise InputError("gain", exc.accepted, exc.got) from None


BUILTIN: dict[str, Callable[..., Problem]] = {"spring": _spring, "pendulum": _pendulum,
                                              "flexible_joint": _flexible_joint}


def load_problem(spec: str, gain=None, sigma=None, r=None) -> Problem:
    """A built-in problem by name, or ``path/to/file.py:NAME`` (NAME a Problem or a factory).

    ``gain`` (the controller gain K of a built-in problem), ``sigma`` and ``r`` override the
    problem's own values; the result is validated (an :class:`InputError` names a bad field),
    its functions' shapes too (:func:`~etverify.problem._check.check_problem_functions`).
    """
    problem = _load(spec, gain)
    check_problem_functions(problem)  # shapes and traceability, before any kernel is built
    changes = {k: v for k, v in (("sigma", sigma), ("r", r)) if v is not None}
    return problem.replace(**changes) if changes else problem


def _user_error(path: Path, what: str, exc: BaseException) -> InputError:
    """One line naming the file and the error (the last frame inside the user's file, if any)."""
    import traceback

    frames = [f for f in traceback.extract_tb(exc.__traceback__)
              if Path(f.filename).resolve() == path.resolve()]
    where = f"{path}:{frames[-1].lineno}" if frames else str(path)
    return InputError("problem", f"{what} ({where}: {type(exc).__name__}: {exc})")


class _beside(contextlib.AbstractContextManager):
    """The problem file's folder first on ``sys.path`` (a module beside it can be imported)."""

    def __init__(self, folder: Path):
        self.folder = str(folder.resolve())

    def __enter__(self):
        sys.path.insert(0, self.folder)
        return self

    def __exit__(self, *exc):
        try:
            sys.path.remove(self.folder)
        except ValueError:  # the user's code removed it
            pass
        return False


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
        with _beside(path.parent):
            try:
                module_spec.loader.exec_module(module)
            except InputError:  # the user's own validation names its field
                raise
            except Exception as exc:  # a user's file failed to import: say where, briefly
                sys.modules.pop(module_name, None)
                raise _user_error(path, "a Python file that imports cleanly", exc) from None
            if not hasattr(module, attr):
                raise InputError("problem", f"a name defined in {path}", attr)
            obj = getattr(module, attr)
            if callable(obj) and not isinstance(obj, Problem):
                try:
                    obj = obj() if gain is None else obj(K=gain)
                except InputError as exc:
                    field_ = "gain" if gain is not None and exc.field in ("K", "gain") \
                        else exc.field
                    raise InputError(field_, exc.accepted, exc.got) from None
                except Exception as exc:  # a factory that raises: one line, not a traceback
                    raise _user_error(path, f"a factory {attr}() that returns a Problem",
                                      exc) from None
            elif gain is not None:
                raise InputError("gain", f"a problem factory; {path}:{attr} is a fixed Problem")
        if not isinstance(obj, Problem):
            raise InputError("problem", f"{path}:{attr} to be an etverify.Problem",
                             type(obj).__name__)
        return obj
    raise InputError("problem", f"one of {sorted(BUILTIN)} or path/to/file.py:NAME", spec)
