"""Eligibility traces of an active feature: replacing, accumulating and dutch.

With binary features and a trace shared by every GVF of a Horde, a step changes the trace of
an inactive feature only by the decay, ``e <- decay * e``; the kinds differ in what an active
feature (``x_i = 1``) gets. These functions give that value from the trace before the step.
"""

# Compiled with numba's cache=True. The cache of a kernel holds the code of the kernels it
# calls from other modules and is not invalidated when only those change: after editing any
# kernel module of this package, delete the package's __pycache__ directory.

import numba

REPLACING = 0
ACCUMULATING = 1
DUTCH = 2

KINDS = {"replacing": REPLACING, "accumulating": ACCUMULATING, "dutch": DUTCH}


@numba.njit(cache=True, inline="always")
def active_trace(e, decay, kind, alpha_ex):
    """New trace of an active feature whose trace was ``e`` before the step.

    replacing: ``min(decay * e + 1, 1)``; accumulating: ``decay * e + 1``; dutch (true
    online TD(lambda)): ``decay * e + 1 - alpha * decay * (e . x)``, with ``alpha_ex`` the
    product ``alpha * decay * (e . x)`` (the same for every active feature of the step).
    """
    if kind == REPLACING:
        return min(decay * e + 1.0, 1.0)
    if kind == ACCUMULATING:
        return decay * e + 1.0
    return decay * e + 1.0 - alpha_ex
