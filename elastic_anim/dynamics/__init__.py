"""Rigid phase: the RIGID contact model and the paper's equation (1), and their integration
(no Blender).

Public API (everything else in this package is internal to it):

* ``PlaneCollider``, ``MeshCollider``, ``ClippingMesh``, ``Penetration``: colliders (planes
  and any static mesh) and exact clipping of the rest mesh (the penetrating volume V and its
  centroid).
* ``ContactParams``, ``State``, ``FlightPhase``, ``ContactPhase``: parameters and states.
* ``BounceModel``: one body against its colliders under ``contact_model`` 'rigid' (default)
  or 'paper' (``CONTACT_MODELS``): contact integration, flight, event location.
* ``simulate``, ``run``, ``initial_state``, ``params_for_contact``: whole simulations.
* ``Trajectory``, ``Contact``: a simulation sampled at frames.
* ``clear_prepared_meshes``: forget the clip data kept for the last bodies (memory).
"""

from ..rotation import tangent_basis
from .clip_cache import clear as clear_prepared_meshes
from .contact import CLIP_BAND, EVENT_TOL
from .mesh_collider import MeshCollider
from .model import BounceModel
from .penetration import ClippingMesh, Penetration, PlaneCollider
from .simulation import initial_state, params_for_contact, run, simulate
from .state import (
                    CONTACT_MODELS,
                    DEFAULT_CONTACT_MODEL,
                    DEFAULT_FRICTION,
                    DEFAULT_RTOL,
                    DRAFT_RTOL,
                    MAX_PHASES,
                    ContactParams,
                    ContactPhase,
                    FlightPhase,
                    State,
)
from .trajectory import Contact, Trajectory

__all__ = [
    "CLIP_BAND", "CONTACT_MODELS", "DEFAULT_CONTACT_MODEL", "DEFAULT_FRICTION", "DEFAULT_RTOL", "DRAFT_RTOL",
    "EVENT_TOL", "MAX_PHASES", "BounceModel", "ClippingMesh", "Contact", "ContactParams", "ContactPhase",
    "FlightPhase", "MeshCollider", "Penetration", "PlaneCollider", "State", "Trajectory", "initial_state",
    "clear_prepared_meshes", "params_for_contact", "run", "simulate", "tangent_basis",
]
