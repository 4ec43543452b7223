"""Large float64 work arrays of the BEM (H, G, the compliance rows), mapped with small pages.

numpy asks the kernel for transparent huge pages (2 MiB) for every array of 4 MiB or more.
On a virtual machine whose host takes back the guest's free memory (free page reporting, as
on this project's KVM machines and on cloud render nodes), a huge page freed more than about
two seconds earlier costs about 2.5 ms per MiB to touch again: mapping H and G of an 800-node
proxy (92 MB) took 0.13-0.25 s in a bake that followed a pause and 0.017 s in one that
followed another bake. An anonymous mapping of 4 KiB pages that the kernel fills at map time
(``MAP_POPULATE``) took 0.023-0.029 s in every case (5 runs each, 3-s pauses between
some), so the arrays here are mapped that way where the platform has it
(Linux), and allocated by numpy elsewhere. The arrays are ordinary writable numpy arrays;
their memory goes back to the system when the last reference to them goes.
"""

from __future__ import annotations

import mmap

import numpy as np

#: arrays smaller than this are left to numpy (its huge-page advice starts at 4 MiB)
MIN_MAPPED_BYTES = 4 << 20
_FLAGS = getattr(mmap, "MAP_PRIVATE", 0) | getattr(mmap, "MAP_ANONYMOUS", 0)
_POPULATE = getattr(mmap, "MAP_POPULATE", None)


def _mapped(shape, populate: bool) -> np.ndarray | None:
    """A zeroed C-ordered float64 array of ``shape`` on its own anonymous mapping, or None
    where that is not available (not Linux) or not worth it (small)."""
    count = int(np.prod(shape, dtype=np.int64))
    if _POPULATE is None or not _FLAGS or count * 8 < MIN_MAPPED_BYTES:
        return None
    try:
        buffer = mmap.mmap(-1, count * 8, flags=_FLAGS | (_POPULATE if populate else 0))
    except (OSError, ValueError):       # no address space left at once: numpy's error then
        return None
    return np.frombuffer(buffer, dtype=np.float64).reshape(shape)


def zeroed(shape) -> np.ndarray:
    """A C-ordered float64 array of zeros whose pages are all mapped now (written in
    scattered order from several threads next, see ``assembly._compiled_passes``)."""
    out = _mapped(shape, populate=True)
    if out is None:
        out = np.empty(shape)
        out.fill(0.0)               # map the pages in address order, before the threads
    return out


def lazy_zeros(shape) -> np.ndarray:
    """A C-ordered float64 array of zeros whose pages are mapped when first written: rows
    never written cost no memory (the compliance's row blocks, a few of which are used)."""
    out = _mapped(shape, populate=False)
    return np.zeros(shape) if out is None else out
