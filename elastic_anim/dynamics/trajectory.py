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

    def sample(self, times):
        """Positions (k,3) m, orientations (k,4) w,x,y,z and in_contact (k,) bool at times (k,) s."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        pos = np.empty((len(times), 3))
        ori = np.empty((len(times), 4))
        contact = np.zeros(len(times), dtype=bool)
        which = np.clip(np.searchsorted(self._starts, times, side="right") - 1, 0, len(self.phases) - 1)
        for i in np.unique(which):
            sel = np.flatnonzero(which == i)
            p = self.phases[i]
            if isinstance(p, FlightPhase):
                x, _, q = self.model.flight(p.start, times[sel])
            else:
                x, q = _sample_contact(p, times[sel])
                contact[sel] = (times[sel] < p.t[-1]) | (not p.ended)
            pos[sel], ori[sel] = x, q
        # Keep quaternion signs continuous so interpolation in Blender never flips.
        if len(ori) > 1:
            flips = np.cumprod(np.where(np.einsum("ij,ij->i", ori[1:], ori[:-1]) < 0, -1.0, 1.0))
            ori[1:] *= flips[:, None]
        return pos, ori, contact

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


def _sample_contact(p: ContactPhase, times: np.ndarray):
    """Quintic Hermite positions and normalised cubic Hermite orientations inside a contact."""
    tt = np.clip(times, p.t[0], p.t[-1])
    k = np.clip(np.searchsorted(p.t, tt, side="right") - 1, 0, max(len(p.t) - 2, 0))
    if len(p.t) == 1:
        return np.tile(p.x[0], (len(tt), 1)), np.tile(p.q[0], (len(tt), 1))
    # every sample on its own step at once (each step's h and ends per sample: the same
    # arithmetic as one step at a time, without a Python loop over the steps)
    h = p.t[k + 1] - p.t[k]
    s = (tt - p.t[k]) / h
    x, _ = hermite_quintic(p.x[k], p.v[k], p.a[k], p.x[k + 1], p.v[k + 1], p.a[k + 1], h[:, None], s)
    q = hermite_cubic(p.q[k], p.qdot[k], p.q[k + 1], p.qdot[k + 1], h[:, None], s)
    return x, rot.normalize(q)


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
