"""The viser UI: scene meshes from a MjModel, the panels (expert, teleop, library, recordings), and the viewer that
shows the live session of a ``backend.runtime.SessionOwner``."""

from app.viewer.viewer import Viewer

__all__ = ["Viewer"]
