"""Memory estimates checked before a large allocation: a size this machine cannot hold is one
line naming the field and its limit, not an allocation traceback, a swap storm or a hang."""

from __future__ import annotations

import os


def physical_memory_bytes() -> int | None:
    """This machine's physical memory in bytes (None where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        return None


def _gib(nbytes: float) -> str:
    return f"{nbytes / 2**30:.3g} GiB"


def require_memory(field: str, value, bytes_per_unit: float, fixed_bytes: float = 0.0,
                   what: str = "") -> None:
    """An :class:`~etverify.errors.InputError` naming ``field`` when ``value`` units of
    ``bytes_per_unit`` bytes each (plus ``fixed_bytes``) exceed this machine's physical
    memory; the message gives the largest value that fits."""
    from etverify.errors import InputError

    total = physical_memory_bytes()
    need = float(value) * bytes_per_unit + fixed_bytes
    if total is None or need <= total:
        return
    limit = max(0, int((total - fixed_bytes) // bytes_per_unit))
    raise InputError(field, f"at most {limit} ({what}about {_gib(need)} of memory needed, this "
                     f"machine has {_gib(total)})", value)
