"""Colliders and the penetrating volume V of equation (1)."""

from .penetration import ClippingMesh, PlaneCollider, Penetration, penetration

__all__ = ["ClippingMesh", "PlaneCollider", "Penetration", "penetration"]
