"""Object models: meshes (metres), BOP models folders, taught SIFT and edge features, rendering.

Main entry points: :func:`load_model` (a taught object), :func:`find_models`,
:func:`load_mesh`, :func:`load_features`, :func:`load_edges`, :func:`render`.
"""

from .edges import EdgeFeatures, extract_edges, load_edges, save_edges
from .features import TaughtFeatures, load_features, save_features
from .mesh import TexturedMesh, load_mesh, save_ply_mm
from .model import ModelSource, ObjectModel, find_models, load_model
from .render import RenderItem, look_at, project, render

__all__ = [
    "EdgeFeatures", "ModelSource", "ObjectModel", "RenderItem", "TaughtFeatures",
    "TexturedMesh", "extract_edges", "find_models", "load_edges", "load_features", "load_mesh",
    "load_model", "look_at", "project", "render", "save_edges", "save_features", "save_ply_mm",
]  # fmt: skip
