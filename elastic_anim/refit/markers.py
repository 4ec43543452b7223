"""Collision markers (section 3 of the paper) and proportional redistribution of a drag.

A marker is the centre of mass where contact j starts (``start``) or ends (``end``), plus the
``launch`` point (the initial position). When the artist moves some markers, every marker
that is neither moved nor pinned is relocated by proportional distribution of the
displacement along the path length between the pinned markers around it; markers after the
last pinned one follow its displacement. The launch point is always pinned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SceneError

KINDS = ("launch", "start", "end")


@dataclass
class Marker:
    """``kind`` in KINDS, ``contact`` j (-1 for the launch), ``position`` (3,) m, ``time`` s."""

    kind: str
    contact: int
    position: np.ndarray
    time: float

    @property
    def key(self) -> tuple:
        """(kind, contact): how targets, moves and pins name this marker."""
        return (self.kind, self.contact)


def marker_order(key: tuple) -> tuple:
    """Sort key of a marker key (kind, j): path order (start j before end j before start j+1)."""
    return (key[1], key[0] == "end")


def extract_markers(traj) -> list:
    """Markers of a trajectory in path order: launch, start 0, end 0, start 1, ..."""
    p0, _, _ = traj.sample([0.0])
    out = [Marker("launch", -1, p0[0], 0.0)]
    for c in traj.contacts:
        out.append(Marker("start", c.index, np.asarray(c.start_position, float), c.start_time))
        if c.end_time is not None:
            out.append(Marker("end", c.index, np.asarray(c.end_position, float), c.end_time))
    return out


#: Chords per interval between consecutive asked-for times in ``path_length_at``: a flight
#: is a parabola and a contact a short dip, so 64 chords give its length to ~1e-5 of itself
#: (the chord error falls as 1/n^2), far below a marker tolerance; uniform sampling at a
#: fixed rate would spend thousands of samples (each an orientation too) on the flights.
CHORDS_PER_INTERVAL = 64


def path_length_at(traj, times: np.ndarray, chords: int = CHORDS_PER_INTERVAL) -> np.ndarray:
    """Arc length (m) of the centre-of-mass path from t = 0 to each of ``times`` (k,) s,
    summed over ``chords`` chords between each two consecutive times (and from t = 0)."""
    times = np.asarray(times, dtype=float)
    knots = np.unique(np.concatenate([[0.0], np.clip(times, 0.0, traj.duration)]))
    if len(knots) < 2:
        return np.zeros(len(times))
    frac = np.linspace(0.0, 1.0, chords + 1)[:-1]
    grid = np.concatenate([(knots[:-1, None] + frac[None, :] * np.diff(knots)[:, None]).ravel(),
                           knots[-1:]])
    pos, _, _ = traj.sample(grid)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    return np.interp(times, grid, s)


def redistribute(markers: list, arc: np.ndarray, moved: dict, pinned: set) -> np.ndarray:
    """Target positions (k,3) for every marker after some were moved.

    Args:
        markers: path-ordered markers (``extract_markers``).
        arc: (k,) path length of each marker (``path_length_at``).
        moved: {(kind, contact): new position (3,)} for the markers the artist moved
            (they become pinned at their new place).
        pinned: keys of markers pinned where they are (zero displacement unless moved).
    """
    keys = [m.key for m in markers]
    index = {k: i for i, k in enumerate(keys)}
    for k in list(moved) + list(pinned):
        if k not in index:
            raise SceneError("markers", f"no marker {k[0]} {k[1]} in this trajectory "
                             f"(it has {len(markers) - 1} contact markers)")
    base = np.array([m.position for m in markers], dtype=float)
    disp = np.zeros_like(base)
    fixed = np.zeros(len(markers), dtype=bool)
    fixed[0] = True                                  # the launch is always pinned
    for k in pinned:
        fixed[index[k]] = True
    for k, pos in moved.items():
        i = index[k]
        disp[i] = np.asarray(pos, dtype=float) - base[i]
        fixed[i] = True
    anchors = np.flatnonzero(fixed)
    arc = np.asarray(arc, dtype=float)
    for i in np.flatnonzero(~fixed):
        after = anchors[anchors > i]
        before = anchors[anchors < i]
        a = before[-1]
        if len(after) == 0:
            disp[i] = disp[a]                        # beyond the last pin: follow it
            continue
        b = after[0]
        span = arc[b] - arc[a]
        w = (arc[i] - arc[a]) / span if span > 0 else 0.0
        disp[i] = disp[a] + w * (disp[b] - disp[a])
    return base + disp


# ``targets_from_moves`` has a keyword named ``redistribute`` (part of its signature).
_spread = redistribute


def targets_from_moves(original, moved: dict, pinned=(), redistribute: bool = True,
                       fit_launch_velocity: bool = False) -> dict:
    """Targets {(kind, j): (3,) m} for every marker after the artist moved some.

    Args:
        original: the ``Trajectory`` whose markers were moved.
        moved: {(kind, j): (3,) m} new positions of the moved markers (a "launch" move is
            not a target: it moves the initial position).
        pinned: keys of markers that stay where they are.
        redistribute: relocate the unmoved markers (``redistribute``); False: only the moved
            markers get targets.
        fit_launch_velocity: without it nothing can move ``start 0``, so it is pinned unless
            it was moved itself.
    """
    moved = {tuple(k): np.asarray(v, float) for k, v in moved.items()}
    if not redistribute:
        return {k: v for k, v in moved.items() if k[0] != "launch"}
    marks = extract_markers(original)
    pins = set(tuple(p) for p in pinned)
    if not fit_launch_velocity:
        pins.add(("start", 0))
    arc = path_length_at(original, np.array([m.time for m in marks]))
    pos = _spread(marks, arc, moved, pins)
    return {m.key: pos[i] for i, m in enumerate(marks) if m.kind != "launch"}
