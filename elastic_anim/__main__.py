"""``python -m elastic_anim``: see cli.py.

A command is a short process, and most of what it allocates (numpy's, numba's and scipy's
modules, numba's type registries, the compiled loops) lives until it exits. The cyclic
collector would walk all of it again and again for nothing, and once more at exit (about
0.12 s here after numba has loaded its cache). So the imports run with the collector off,
what they made is frozen (``gc.freeze``: kept out of every later collection), and what is
left at the end is frozen too before the interpreter tears down. Collection stays on while
the command works, so a long bake still frees its cycles. numba's BLAS probe, which would
import all of scipy.linalg at the first compiled call, is answered before it runs
(``jit.skip_blas_probe``), and each compiled loop loads where it is first called, not all
of them at the first contact as Blender wants them for a drag (``jit.load_on_first_use``).

Where ``PYTHONDONTWRITEBYTECODE`` is set (common in containers and CI machines) Python keeps
no compiled bytecode, and every command would compile the engine's ~60 modules from source
again (about 0.2 s of a one-second refit here). The command line writes the bytecode of what
it imports to ``__pycache__`` beside the sources, where numba already keeps the compiled
loops (nothing is written where that folder is read-only).
"""

import gc
import sys

sys.dont_write_bytecode = False
gc.disable()
from .cli import main  # noqa: E402  (imported with the collector off, see above)
from .jit import load_on_first_use, skip_blas_probe  # noqa: E402

skip_blas_probe()
load_on_first_use()

gc.freeze()
gc.enable()
code = main()
gc.freeze()
sys.exit(code)
