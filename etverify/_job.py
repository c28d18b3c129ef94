"""A subpackage named after its job that can be called as the job: ``etverify.certify`` is
the :mod:`etverify.certify` subpackage and calling it runs :func:`etverify.certify.certify`
(likewise :mod:`etverify.falsify`), so that the top-level entry point and the subpackage share
one name without one hiding the other."""

from __future__ import annotations

import inspect
import sys
import types


class _JobModule(types.ModuleType):
    """A module that calls its ``__job__`` when called."""

    def __call__(self, *args, **kwargs):
        return self.__job__(*args, **kwargs)


def callable_module(name: str, job) -> None:
    """Make the module ``name`` (already in ``sys.modules``) call ``job`` when called; its
    signature is ``job``'s."""
    module = sys.modules[name]
    module.__job__ = job
    module.__signature__ = inspect.signature(job)
    module.__class__ = _JobModule
