"""scenic-usd: SCENIC human motion diffusion for OpenUSD pipelines.

Importing the package registers the codeless USD schemas before anything else can touch
USD's schema registry (a plugin registered after the registry is built is silently ignored;
in a host that built it first, ``scenic_usd.stage.apischemas`` writes and reads the schemas
without the registry).
"""

__version__ = "0.1.0"

from scenic_usd import schemas as _schemas  # noqa: E402

_schemas.register()


def __getattr__(name: str):
    # ``scenic_usd.generate(stage, ...)`` and ``scenic_usd.retarget(shot, rig, out)`` without importing
    # torch at ``import scenic_usd``
    if name in ("generate", "retarget"):
        import importlib

        return importlib.import_module(f"scenic_usd.{name}")
    raise AttributeError(f"module 'scenic_usd' has no attribute {name!r}")
