"""The simulated motion: a sequence of flight and contact phases, sampled at any times."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import rotation as rot
from .integrator import hermite_cubic, hermite_quintic
from .model import BounceModel
from .state import ContactPhase, FlightPhase


@dataclass
class Contact:
    """One contact: ``index`` j, start/end time (s), centre of mass (3,) m where it starts and
    ends (the paper's collision markers), peak penetrating volume (m^3), collider index, and
    the constants it used. ``end_time`` is None if the simulated time ran out during it."""

    index: int
    start_time: float
    end_time: float | None
    start_position: np.ndarray
    end_position: np.ndarray
    peak_volume: float
    collider: int
    kappa: float
    damping: float
    friction: float = 0.0


class Trajectory:
    """Result of ``simulate``: phases in time order covering [0, duration]."""

    def __init__(self, model: BounceModel, phases: list, duration: float):
        self.model = model
        self.phases = phases
        self.duration = float(duration)
        self._starts = np.array([_phase_start(p) for p in phases])
        self.contacts = [
            Contact(index=p.index, start_time=float(p.t[0]),
                    end_time=float(p.t[-1]) if p.ended else None,
                    start_position=p.x[0].copy(), end_position=p.x[-1].copy(),
                    peak_volume=p.peak_volume, collider=p.collider,
                    kappa=p.params.kappa, damping=p.params.damping, friction=p.params.friction)
            for p in phases if isinstance(p, ContactPhase)]
        self._steps = None
        self._last_sample = None

    def sample(self, times):
        """Positions (k,3) m, orientations (k,4) w,x,y,z and in_contact (k,) bool at times (k,) s.

        The last call's times and result are kept: a bake samples its frame times twice (the
        keys and the squash), and the second call returns copies of the first's arrays."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        last = self._last_sample
        if last is not None and np.array_equal(last[0], times):
            return last[1].copy(), last[2].copy(), last[3].copy()
        pos = np.empty((len(times), 3))
        ori = np.empty((len(times), 4))
        contact = np.zeros(len(times), dtype=bool)
        which = np.clip(np.searchsorted(self._starts, times, side="right") - 1, 0, len(self.phases) - 1)
        steps = self._contact_steps()
        in_phase = steps.count[which] > 0
        for i in np.unique(which[~in_phase]):
            sel = np.flatnonzero(which == i)
            pos[sel], _, ori[sel] = self.model.flight(self.phases[i].start, times[sel])
        sel = np.flatnonzero(in_phase)
        if len(sel):
            pos[sel], ori[sel], contact[sel] = steps.sample(times[sel], which[sel])
        # Keep quaternion signs continuous so interpolation in Blender never flips.
        if len(ori) > 1:
            flips = np.cumprod(np.where(np.einsum("ij,ij->i", ori[1:], ori[:-1]) < 0, -1.0, 1.0))
            ori[1:] *= flips[:, None]
        self._last_sample = (times.copy(), pos, ori, contact)
        return pos.copy(), ori.copy(), contact.copy()

    def _contact_steps(self) -> "_ContactSteps":
        """Every contact phase's step ends in one set of arrays (built at the first sample)."""
        if self._steps is None:
            self._steps = _ContactSteps(self.phases)
        return self._steps

    def sample_velocities(self, times):
        """Centre-of-mass velocities (k,3) m/s and world angular velocities (k,3) rad/s at
        times (k,) s (inside a contact: the quintic velocity, omega linear between steps)."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        vel = np.empty((len(times), 3))
        omega = np.empty((len(times), 3))
        which = np.clip(np.searchsorted(self._starts, times, side="right") - 1, 0, len(self.phases) - 1)
        for i in np.unique(which):
            sel = np.flatnonzero(which == i)
            p = self.phases[i]
            if isinstance(p, FlightPhase):
                _, vel[sel], q = self.model.flight(p.start, times[sel])
                omega[sel] = [self.model.flight_omega(p.start, qq) for qq in q]
            else:
                vel[sel], omega[sel] = _contact_velocities(p, times[sel])
        return vel, omega

    def marker_positions(self) -> np.ndarray:
        """(2k, 3) centre of mass at start and end of every contact, in order."""
        out = []
        for c in self.contacts:
            out.append(c.start_position)
            out.append(c.end_position)
        return np.array(out).reshape(-1, 3)


def _phase_start(p) -> float:
    return p.start.t if isinstance(p, FlightPhase) else float(p.t[0])


class _ContactSteps:
    """The step ends of every contact phase, concatenated in time order: t (m,) s, x, v, a
    (m,3), q, qdot (m,4), and per phase of the trajectory its first row ``offset`` (P,), its
    step count ``count`` (P,) (0 for a flight) and ``ended`` (P,). ``sample`` then takes the
    samples of every contact in one pass of array arithmetic: the arithmetic of sampling each
    phase alone, element for element, without a loop over the phases (a bake's 20 contacts
    cost ~0.4 ms each that way)."""

    def __init__(self, phases: list):
        count = np.array([len(p.t) if isinstance(p, ContactPhase) else 0 for p in phases], dtype=np.int64)
        self.count = count
        self.offset = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
        self.ended = np.array([bool(getattr(p, "ended", True)) for p in phases])
        contacts = [p for p in phases if isinstance(p, ContactPhase)]

        def joined(name, width):
            return (np.concatenate([getattr(p, name) for p in contacts]) if contacts
                    else np.zeros((0, width)))
        self.t = joined("t", 1).reshape(-1)
        self.x, self.v, self.a = joined("x", 3), joined("v", 3), joined("a", 3)
        self.q, self.qdot = joined("q", 4), joined("qdot", 4)

    def sample(self, times: np.ndarray, which: np.ndarray):
        """Quintic Hermite positions (k,3), normalised cubic Hermite orientations (k,4) and
        in_contact (k,) at times (k,) s, each inside the contact phase ``which`` (k,) (an
        index into the trajectory's phases), clipped to its span."""
        off, n = self.offset[which], self.count[which]
        first, last = self.t[off], self.t[off + n - 1]
        tt = np.minimum(np.maximum(times, first), last)
        in_contact = (times < last) | ~self.ended[which]
        pos = self.x[off].copy()                 # a one-step phase: its only point
        ori = self.q[off].copy()
        multi = np.flatnonzero(n > 1)
        if len(multi):
            o, tm = off[multi], tt[multi]
            # the step inside its own phase (as searching the phase's t alone would find)
            k = o + np.clip(np.searchsorted(self.t, tm, side="right") - 1 - o, 0, n[multi] - 2)
            h = self.t[k + 1] - self.t[k]
            s = (tm - self.t[k]) / h
            x, _ = hermite_quintic(self.x[k], self.v[k], self.a[k], self.x[k + 1], self.v[k + 1],
                                   self.a[k + 1], h[:, None], s)
            q = hermite_cubic(self.q[k], self.qdot[k], self.q[k + 1], self.qdot[k + 1], h[:, None], s)
            pos[multi], ori[multi] = x, rot.normalize(q)
        return pos, ori, in_contact


def _contact_velocities(p: ContactPhase, times: np.ndarray):
    """Quintic Hermite velocities (k,3) m/s and step-linear angular velocities (k,3) rad/s."""
    tt = np.clip(times, p.t[0], p.t[-1])
    w = rot.omega_from_qdot(p.q, p.qdot)                    # (n,3) at the step ends
    if len(p.t) == 1:
        return np.tile(p.v[0], (len(tt), 1)), np.tile(w[0], (len(tt), 1))
    k = np.clip(np.searchsorted(p.t, tt, side="right") - 1, 0, len(p.t) - 2)
    h = p.t[k + 1] - p.t[k]
    _, vel = hermite_quintic(p.x[k], p.v[k], p.a[k], p.x[k + 1], p.v[k + 1], p.a[k + 1], h[:, None],
                             (tt - p.t[k]) / h)
    s = ((tt - p.t[k]) / (p.t[k + 1] - p.t[k]))[:, None]
    return vel, (1 - s) * w[k] + s * w[k + 1]
