"""The scenic-usd codeless USD schemas, as a tiny package that registers itself.

``register()`` must run before anything asks the schema registry about a type: USD builds the
registry once, and a plugin registered afterwards is silently ignored. ``import scenic_usd``
calls it first thing. Host applications that never import scenic_usd (usdview, Omniverse,
Houdini) find the schemas through ``PXR_PLUGINPATH_NAME=<this folder>`` instead. In a host
that built the registry before importing scenic_usd, ``register()`` comes too late; writers and
readers do not depend on it (``scenic_usd.stage.apischemas``).
"""

from __future__ import annotations

from pathlib import Path

PLUGIN_DIR = Path(__file__).resolve().parent
SCHEMA_NAMES = (
    "ScenicGoalAPI",
    "ScenicSceneAPI",
    "ScenicTextAnnotationAPI",
    "ScenicCharacterAPI",
    "ScenicMotionAPI",
)

_registered = False


def register() -> None:
    """Register the plugin with USD once per process."""
    global _registered
    if _registered:
        return
    from pxr import Plug

    Plug.Registry().RegisterPlugins([str(PLUGIN_DIR)])
    _registered = True
