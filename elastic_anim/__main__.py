"""``python -m elastic_anim``: see cli.py.

A command is a short process, and most of what it allocates (numpy's, numba's and scipy's
modules, numba's type registries, the compiled loops) lives until it exits. The cyclic
collector would walk all of it again and again for nothing, and once more at exit (about
0.12 s here after numba has loaded its cache). So the imports run with the collector off,
what they made is frozen (``gc.freeze``: kept out of every later collection), and what is
left at the end is frozen too before the interpreter tears down. Collection stays on while
the command works, so a long bake still frees its cycles. numba's BLAS probe, which would
import all of scipy.linalg at the first compiled call, is answered before it runs
(``jit.skip_blas_probe``).
"""

import gc
import sys

gc.disable()
from .cli import main  # noqa: E402  (imported with the collector off, see above)
from .jit import skip_blas_probe  # noqa: E402

skip_blas_probe()

gc.freeze()
gc.enable()
code = main()
gc.freeze()
sys.exit(code)
