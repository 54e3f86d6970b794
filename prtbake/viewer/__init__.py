"""The interactive viewer: a local HTTP server and a WebGL2 page that relights a bake live.

``prtbake view BAKED --probe FILE`` (:mod:`prtbake.commands.view`) serves the
page; :class:`prtbake.viewer.server.ViewerServer` is the server.  See
``docs/viewer.md``.
"""

from .server import ViewerServer

__all__ = ["ViewerServer"]
