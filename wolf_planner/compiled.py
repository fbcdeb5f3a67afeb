"""The one loading rule of the compiled (numba) kernels: a `backend` setting ("auto" | "numpy"
| "numba") resolved to a kernel module.

numba is optional for the planner side: every compiled kernel has a numpy reference that gives
the same results, and the kernel modules (wolf_planner/kernels/, and the simulator's
wolf_sim/coverage_kernels.py and raycast.py) are imported only through here, only when asked
for.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
from types import ModuleType

from wolf_planner.errors import WolfError

BACKENDS = ("auto", "numpy", "numba")


def numba_available() -> bool:
    """True when numba is installed (the compiled kernels can be used)."""
    return importlib.util.find_spec("numba") is not None


@functools.cache
def compiled_module(backend: str, module: str, setting: str) -> ModuleType | None:
    """The kernel module `module` (dotted name) for `backend`, or None for the numpy path.

    "auto" takes it when numba imports, "numba" insists (a one-line error without numba),
    "numpy" is the reference. `setting` names the option in errors, e.g. "MapConfig.backend".
    Cached: callers resolve it on every scan.
    """
    if backend not in BACKENDS:
        raise WolfError(f"{setting} must be auto, numpy or numba, got {backend!r}")
    if backend == "numpy":
        return None
    try:
        return importlib.import_module(module)
    except ImportError as exc:  # numba missing (the kernel modules import it at the top)
        if backend == "auto":
            return None
        raise WolfError(f"{setting} 'numba' needs the numba package") from exc


def kernel_module(name: str) -> ModuleType:
    """The planner's kernel module `wolf_planner.kernels.NAME` for a caller that has already
    chosen the compiled path (`numba_available()` decided its setting, e.g.
    `MapConfig.fast_queries`); compiled on first use."""
    return compiled_module("numba", f"wolf_planner.kernels.{name}", f"wolf_planner.kernels.{name}")
