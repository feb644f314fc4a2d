"""The viser UI: scene meshes from a MjModel, the control panel, and the viewer that ties them to a session."""

from app.viewer.viewer import Viewer

__all__ = ["Viewer"]
