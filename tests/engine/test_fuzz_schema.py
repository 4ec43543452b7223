"""Fuzzing the whole SCENE.json and TARGETS.json schemas through the real command line.

The examples: legal scenes with every number drawn over a wide physical range; the base
scene (or targets file) with numbers scaled across 60 orders of magnitude; and the base with
one to three of its fields replaced by anything: a number from 1e-30 to 1e30, a non-finite or
wrong-typed value, a huge array or a deeply nested one, a deleted field or an unknown one.
Each runs ``python -m elastic_anim`` in
a child process under a hard cap (``cli_runner``: 10 s, 1 GB of address space) with a
``--time-limit`` below the cap. Every example must end by itself with exit 0, or exit 2 and
one line on stderr; a large share of them must reach the integrator (the count is printed).

``make test`` runs a few dozen derandomized examples (about a minute on two cores);
``ELASTIC_ANIM_FUZZ_EXAMPLES=400`` runs that many scenes (and a third as many targets).
"""

import json
import math
import os
import re
from concurrent.futures import ThreadPoolExecutor

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cli_runner import HARD_MEMORY, HARD_SECONDS, run_cli

#: Scene examples in CI; targets examples are a third of them (a refit runs many simulations).
CI_EXAMPLES = 36
EXAMPLES = int(os.environ.get("ELASTIC_ANIM_FUZZ_EXAMPLES", CI_EXAMPLES))
#: The CLI's own budget (s), under the hard cap so a slow but legal example ends by itself.
TIME_BUDGET = 5.0
#: Child processes at a time (the machine has two cores).
WORKERS = 2
#: Shares of the examples that must reach the integrator (measured: see the printed counts).
SCENE_FLOOR = 0.45
TARGETS_FLOOR = 0.5
#: Shares of the scene examples: legal scenes over wide physical ranges, the base scene with
#: numbers scaled by up to 1e+-30, and anything anywhere.
PLAUSIBLE_SHARE = 0.4
SCALED_SHARE = 0.3
#: Sizes of the huge arrays and the deepest nesting tried.
HUGE = 100_000
DEEPEST = 20_000
ONE_LINE = re.compile(r"^elastic_anim: error: [^\n]+\n$")

SCENE = {"version": 1,
         "body": {"mesh": {"primitive": "icosphere", "radius": 0.5, "subdivisions": 2}, "mass": 1.0},
         "colliders": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 1]}],
         "gravity": [0, 0, -9.81],
         "initial": {"position": [0, 0, 1.0], "velocity": [0.5, 0, 0], "orientation": [1, 0, 0, 0],
                     "angular_velocity": [0, 0, 0]},
         "contact": {"kappa": 2.5e5, "damping": 0.5}, "segments": [{"kappa": 3e5, "damping": 0.2}],
         "air_drag": 0.0, "time": {"duration": 1.5, "fps": 24}, "tolerance": 1e-6}
SCENE_NUMBERS = [("body", "mass"), ("body", "mesh", "radius"), ("colliders", 0, "point", 2),
                 ("colliders", 0, "normal", 0), ("gravity", 2), ("gravity", 0),
                 ("initial", "position", 2), ("initial", "velocity", 0), ("initial", "velocity", 2),
                 ("initial", "orientation", 1), ("initial", "angular_velocity", 1),
                 ("contact", "kappa"), ("contact", "damping"), ("segments", 0, "kappa"),
                 ("segments", 0, "damping"), ("air_drag",), ("time", "duration"), ("time", "fps"),
                 ("tolerance",)]
SCENE_FIELDS = SCENE_NUMBERS + [("version",), ("body",), ("body", "mesh"), ("body", "density"),
                                ("body", "mesh", "primitive"), ("body", "mesh", "subdivisions"),
                                ("colliders",), ("colliders", 0), ("colliders", 0, "type"),
                                ("initial",), ("contact",), ("segments",), ("time",),
                                ("gravity",), ("initial", "orientation")]
TARGETS = {"markers": [{"contact": 1, "kind": "end", "position": [0.9, 0.1, 0.0]}],
           "pinned": [{"contact": 0, "kind": "start"}], "redistribute": True, "mode": "auto",
           "fit_launch_velocity": False, "max_deflection_deg": 0}
TARGETS_NUMBERS = [("markers", 0, "position", 0), ("markers", 0, "position", 2),
                   ("markers", 0, "contact"), ("pinned", 0, "contact"), ("max_deflection_deg",)]
TARGETS_FIELDS = TARGETS_NUMBERS + [("markers",), ("markers", 0), ("markers", 0, "kind"),
                                    ("pinned",), ("redistribute",), ("mode",),
                                    ("fit_launch_velocity",)]


# ------------------------------------------------------------------ values
def magnitudes():
    """Signed numbers from 1e-30 to 1e30 (60 orders of magnitude), and some exact integers."""
    return st.one_of(
        st.builds(lambda s, m, e: s * m * 10.0 ** e, st.sampled_from([1.0, 1.0, -1.0]),
                  st.floats(1.0, 9.99), st.integers(-30, 30)),
        st.integers(-10 ** 12, 10 ** 12), st.sampled_from([0, 0.0, -0.0, 1e308, 5e-324, 2 ** 63]))


def non_finite():
    """Values json.dumps writes as NaN / Infinity, and NaN as a string."""
    return st.sampled_from([math.nan, math.inf, -math.inf, "NaN", "1e400"])


def wrong_types():
    return st.one_of(st.none(), st.booleans(), st.text(max_size=4),
                     st.lists(st.integers(-3, 3), max_size=4),
                     st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@st.composite
def huge(draw):
    """A huge array, list of vectors or string (marked for the writer: see ``dumps``)."""
    kind = draw(st.sampled_from(["floats", "vectors", "string", "objects"]))
    return {"__huge__": kind, "n": draw(st.integers(HUGE // 10, HUGE))}


@st.composite
def deep(draw):
    return {"__deep__": draw(st.integers(50, DEEPEST))}


def replacements():
    return st.one_of(magnitudes(), magnitudes().map(abs), non_finite(), wrong_types(), huge(),
                     deep(), st.just("__delete__"))


@st.composite
def mutated(draw, base, numbers, fields):
    """``base`` with 1-3 fields replaced by anything (numbers, non-finite, wrong types, huge,
    deep, deleted), and now and then an unknown field."""
    doc = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 3))):
        put(doc, draw(st.sampled_from(fields)), draw(replacements()))
    if draw(st.booleans()) and draw(st.booleans()):
        doc["unknown_field"] = 1
    return doc


@st.composite
def scaled(draw, base, numbers):
    """``base`` with one or two numbers multiplied by a power of ten in 1e-30 .. 1e30."""
    doc = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 2))):
        path = draw(st.sampled_from(numbers))
        node = doc
        for k in path[:-1]:
            node = node[k]
        value = node[path[-1]] or 1.0
        node[path[-1]] = value * 10.0 ** draw(st.integers(-30, 30))
    return doc


def log_uniform(low: float, high: float):
    """10**U(log10 low, log10 high)."""
    return st.floats(math.log10(low), math.log10(high)).map(lambda e: 10.0 ** e)


def vectors(low: float, high: float, size: int = 3):
    return st.lists(st.floats(low, high), min_size=size, max_size=size)


@st.composite
def plausible(draw):
    """A legal scene with every number drawn over a wide but physical range."""
    doc = json.loads(json.dumps(SCENE))
    r = draw(log_uniform(0.03, 3.0))
    if draw(st.booleans()):
        doc["body"]["mesh"] = {"primitive": "icosphere", "radius": r, "subdivisions": draw(st.integers(0, 3))}
    else:
        doc["body"]["mesh"] = {"primitive": "box", "extents": draw(vectors(0.2 * r, 2 * r))}
    doc["body"]["mass"] = draw(log_uniform(1e-2, 1e3)) * r ** 3
    doc["colliders"][0]["normal"] = draw(vectors(-0.3, 0.3))
    doc["colliders"][0]["normal"][2] = 1.0
    doc["gravity"] = [0.0, 0.0, -draw(log_uniform(0.1, 100.0))]
    doc["initial"] = {"position": [0, 0, r * draw(st.floats(1.5, 5.0))], "velocity": draw(vectors(-3, 3)),
                      "orientation": draw(vectors(-1, 1, 4)), "angular_velocity": draw(vectors(-5, 5))}
    doc["initial"]["orientation"][0] = 1.0
    doc["contact"] = {"kappa": draw(log_uniform(1e4, 1e7)), "damping": draw(st.floats(0.0, 5.0)) * r ** 3}
    doc["segments"] = [{"kappa": draw(log_uniform(1e4, 1e7)), "damping": 0.0}]
    doc["air_drag"] = draw(st.sampled_from([0.0, 0.0, 0.1]))
    doc["time"] = {"duration": draw(st.floats(0.3, 2.0)), "fps": draw(log_uniform(1.0, 1000.0))}
    doc["tolerance"] = draw(log_uniform(1e-8, 1e-3))
    return doc


def _holds(node, key) -> bool:
    """Whether ``node`` (a dict or list) has ``key`` (earlier mutations change the types)."""
    if isinstance(node, dict):
        return key in node
    return isinstance(node, list) and isinstance(key, int) and key < len(node)


def put(doc, path, value):
    node = doc
    for k in path[:-1]:
        if not _holds(node, k):
            return                                    # an earlier mutation replaced a parent
        node = node[k]
    last = path[-1]
    if not (isinstance(node, dict) or _holds(node, last)):
        return
    if value == "__delete__":
        if isinstance(node, dict):
            node.pop(last, None)
        return
    node[last] = value


def _huge_text(kind: str, n: int) -> str:
    item = {"floats": "1.5", "vectors": "[0.1,0.2,0.3]", "objects": '{"kappa":1e5}'}.get(kind)
    return '"' + "x" * n * 10 + '"' if item is None else "[" + ",".join([item] * n) + "]"


def dumps(doc) -> str:
    """JSON text of ``doc``; huge and deep markers become their text here (json.dumps itself
    would recurse too deeply)."""
    marks = {}

    def mark(obj):
        if isinstance(obj, dict) and ("__huge__" in obj or "__deep__" in obj):
            key = f"__MARK{len(marks)}__"
            marks[key] = (_huge_text(obj["__huge__"], obj["n"]) if "__huge__" in obj
                          else "[" * obj["__deep__"] + "1" + "]" * obj["__deep__"])
            return key
        if isinstance(obj, dict):
            return {k: mark(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [mark(v) for v in obj]
        return obj

    text = json.dumps(mark(doc))
    for key, value in marks.items():
        text = text.replace(f'"{key}"', value)
    return text


def draw_examples(strategy, n: int) -> list:
    """``n`` derandomized examples of ``strategy`` (the same every run)."""
    out = []

    @settings(max_examples=n, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def collect(example):
        out.append(example)

    collect()
    return out[:n]


# ------------------------------------------------------------------ runs
def run_all(tmp_path, jobs) -> list:
    """Run each (argv builder) in a capped child, two at a time -> outcomes."""
    with ThreadPoolExecutor(WORKERS) as pool:
        return list(pool.map(lambda job: run_cli(job(), HARD_SECONDS, HARD_MEMORY), jobs))


def check(outcomes, docs, floor: float, what: str):
    for out, doc in zip(outcomes, docs):
        where = f"{what} example {dumps(doc)[:300]}"
        assert not out.killed, f"{where}: killed after {out.seconds:.1f} s"
        assert out.rc == 0 or (out.rc == 2 and ONE_LINE.match(out.stderr)), f"{where}: rc {out.rc} {out.stderr[-2000:]}"
        assert out.peak_bytes < HARD_MEMORY
    reached = sum(out.reached for out in outcomes)
    worst = max(out.seconds for out in outcomes)
    print(f"fuzz {what}: {len(outcomes)} examples, {reached} reached the integrator, "
          f"{sum(out.rc == 0 for out in outcomes)} succeeded, slowest {worst:.1f} s, peak "
          f"{max(out.peak_bytes for out in outcomes) / 2 ** 20:.0f} MB")
    assert reached >= floor * len(outcomes), f"only {reached} of {len(outcomes)} reached the integrator"


def split(n: int) -> tuple[int, int, int]:
    """(plausible, scaled, anything) example counts out of ``n``."""
    a, b = round(PLAUSIBLE_SHARE * n), round(SCALED_SHARE * n)
    return a, b, n - a - b


def test_scene_schema_fuzz(tmp_path):
    n_plausible, n_scaled, n_any = split(EXAMPLES)
    docs = (draw_examples(plausible(), n_plausible) + draw_examples(scaled(SCENE, SCENE_NUMBERS), n_scaled)
            + draw_examples(mutated(SCENE, SCENE_NUMBERS, SCENE_FIELDS), n_any))

    def job(i, doc):
        path = tmp_path / f"scene{i}.json"
        path.write_text(dumps(doc))
        return lambda: ["simulate", str(path), "-o", str(tmp_path / f"out{i}.json"), "-q",
                        "--time-limit", str(TIME_BUDGET)]

    check(run_all(tmp_path, [job(i, d) for i, d in enumerate(docs)]), docs, SCENE_FLOOR, "scene")


def test_targets_schema_fuzz(tmp_path):
    n = max(EXAMPLES // 3, 6)
    docs = (draw_examples(scaled(TARGETS, TARGETS_NUMBERS[:2]), n // 2)
            + draw_examples(mutated(TARGETS, TARGETS_NUMBERS, TARGETS_FIELDS), n - n // 2))
    scene = tmp_path / "scene.json"
    scene.write_text(dumps(SCENE))

    def job(i, doc):
        path = tmp_path / f"targets{i}.json"
        path.write_text(dumps(doc))
        return lambda: ["refit", str(scene), "--targets", str(path), "-o", str(tmp_path / f"out{i}.json"),
                        "-q", "--time-limit", str(TIME_BUDGET)]

    check(run_all(tmp_path, [job(i, d) for i, d in enumerate(docs)]), docs, TARGETS_FLOOR, "targets")
