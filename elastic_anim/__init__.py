"""elastic_anim engine: equation (1) dynamics, BEM squash, markers and refit.

Pure numpy/scipy (trimesh only for file loading); never imports bpy.
"""

from .errors import CancelledError, ElasticAnimError, MeshError, ParameterError, SceneError, SimulationError

__version__ = "0.1.0"

__all__ = ["ElasticAnimError", "MeshError", "ParameterError", "SceneError",
           "SimulationError", "CancelledError", "__version__"]
