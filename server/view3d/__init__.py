"""The viser 3D view of the console (view-only, its own port, rate-capped, off the loop's path)."""

from server.view3d.view import ViserView

__all__ = ["ViserView"]
