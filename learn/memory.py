"""Large arrays in transparent huge pages (2 MiB), where the system offers them.

The learner's table (125 MB for the paper's coder) is read at rows far apart, a few dozen a
step; with 4 KiB pages nearly each of those reads first walks the page tables. It is
allocated here: an anonymous private mapping (page aligned, freed with the array) advised
``MADV_HUGEPAGE`` on Linux; elsewhere, or for small arrays, plain numpy memory. The numbers
computed are the same either way. (Not for arrays that live briefly: the kernel zeroes, and
may first compact, 2 MiB at each fault, which for a trial's encoded features measured
slower than small pages.)
"""

from __future__ import annotations

import mmap

import numpy as np

HUGE_PAGE = 2 << 20
"""Bytes in a huge page, and the size from which an array is mapped in huge pages."""


def huge_empty(shape: tuple[int, ...], dtype: type | np.dtype) -> np.ndarray:
    """An uninitialised C-contiguous array, in huge pages when it is at least one."""
    dtype = np.dtype(dtype)
    count = int(np.prod(shape, dtype=np.int64))
    n_bytes = count * dtype.itemsize
    advise = getattr(mmap, "MADV_HUGEPAGE", None)
    if advise is None or n_bytes < HUGE_PAGE:
        return np.empty(shape, dtype=dtype)
    region = mmap.mmap(-1, -(-n_bytes // HUGE_PAGE) * HUGE_PAGE)
    try:
        region.madvise(advise)
    except OSError:
        pass  # no transparent huge pages in this kernel: small pages, same numbers
    return np.frombuffer(region, dtype=dtype, count=count).reshape(shape)
