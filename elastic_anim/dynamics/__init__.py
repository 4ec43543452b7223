"""Rigid phase: equation (1) and its integration (no Blender).

Public API (everything else in this package is internal to it):

* ``PlaneCollider``, ``ClippingMesh``, ``Penetration``: colliders and exact clipping of the
  rest mesh (the penetrating volume V and its centroid).
* ``ContactParams``, ``State``, ``FlightPhase``, ``ContactPhase``: parameters and states.
* ``BounceModel``: equation (1) for one body against its colliders (contact integration,
  closed-form flight, event location).
* ``simulate``, ``run``, ``initial_state``, ``params_for_contact``: whole simulations.
* ``Trajectory``, ``Contact``: a simulation sampled at frames.
"""

from .contact import CLIP_BAND, EVENT_TOL
from .force import tangent_basis
from .model import BounceModel
from .penetration import ClippingMesh, Penetration, PlaneCollider
from .simulation import initial_state, params_for_contact, run, simulate
from .state import MAX_PHASES, ContactParams, ContactPhase, FlightPhase, State
from .trajectory import Contact, Trajectory

__all__ = [
    "CLIP_BAND", "EVENT_TOL", "MAX_PHASES", "BounceModel", "ClippingMesh", "Contact", "ContactParams",
    "ContactPhase", "FlightPhase", "Penetration", "PlaneCollider", "State", "Trajectory",
    "initial_state", "params_for_contact", "run", "simulate", "tangent_basis",
]
