"""BLAS threads: small and large engine work with 1 and 2 threads (``elastic_anim.blas``).

Prints one JSON object. Run: ``python bench/bench_blas.py`` from the repo root, with
threadpoolctl importable (the extension bundles it; a dev venv may need
``PYTHONPATH=path/to/threadpoolctl-*.whl``). Each case is timed 3 times per thread count
(min and median, process-wide wall clock; the machine's load average is recorded):

* ``clip``: one exact plane clip of a contact band (``LocalClip.clip``) of a 98306-vertex
  body, the rigid phase's hot call (called tens of thousands of times per bake);
* ``small_solve``: an LU solve of 300 unknowns (a small contact's active set);
* ``large_solve``: an LU solve of 2400 unknowns (the BEM compliance of a 10k ball);
* ``large_product``: a (2400, 2400) x (2400, 400) product (compliance columns).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time

import numpy as np
import scipy.linalg

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from elastic_anim import blas  # noqa: E402
from elastic_anim.dynamics import PlaneCollider  # noqa: E402
from elastic_anim.dynamics.penetration import ClippingMesh  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_scale import blob  # noqa: E402


def timed(fn, repeat: int) -> float:
    """Seconds per call of ``fn`` over ``repeat`` calls."""
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat


def cases() -> dict:
    v, f = blob(7)
    centre = v.mean(axis=0)
    mesh = ClippingMesh(v - centre, f)
    plane = PlaneCollider()
    x = np.array([0.0, 0.0, -float((v - centre)[:, 2].min()) - 0.02])
    band = mesh.local(np.eye(3), x, plane, 0.023)
    rng = np.random.default_rng(3)
    small = rng.normal(size=(300, 300)) + 300.0 * np.eye(300)
    large = rng.normal(size=(2400, 2400)) + 2400.0 * np.eye(2400)
    rhs_small, rhs_large = rng.normal(size=300), rng.normal(size=2400)
    cols = rng.normal(size=(2400, 400))
    return {
        "clip": (lambda: band.clip(np.eye(3), x), 2000),
        "small_solve": (lambda: scipy.linalg.lu_solve(scipy.linalg.lu_factor(small), rhs_small), 200),
        "large_solve": (lambda: scipy.linalg.lu_solve(scipy.linalg.lu_factor(large), rhs_large), 3),
        "large_product": (lambda: large @ cols, 5),
    }


def main() -> None:
    if not blas.info():
        raise SystemExit("bench_blas: threadpoolctl is not importable (or found no BLAS): "
                         "put its wheel on PYTHONPATH")
    load = os.getloadavg()[0]
    out = {"blas": blas.info(), "cases": {}}
    for name, (fn, repeat) in cases().items():
        fn()                                          # warm up (first-call allocations)
        row = {}
        for n in (1, 2):
            with blas.Threads(n):
                times = sorted(timed(fn, repeat) for _ in range(3))
            row[f"threads_{n}_ms_min_median"] = [round(1e3 * times[0], 4), round(1e3 * times[1], 4)]
        out["cases"][name] = row
    out["machine"] = {"python": platform.python_version(), "numpy": np.__version__,
                      "cpus": os.cpu_count(),
                      "load_average_1min_before_after": [round(load, 2), round(os.getloadavg()[0], 2)]}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
