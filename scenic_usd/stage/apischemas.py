"""Applying, testing and authoring scenic-usd's API schemas, with or without USD's registry.

A host that built USD's schema registry before ``import scenic_usd`` ran (usdview, Houdini,
Omniverse loading a plug-in) never learns our codeless schemas: ``prim.ApplyAPI`` then fails,
``prim.HasAPI`` answers False and ``prim.GetAttribute`` finds no schema attribute. Everything
that writes or reads one of our schemas therefore goes through this module:

- ``apply_api(prim, name)`` applies the schema with ``ApplyAPI`` when the registry knows it,
  else authors the same ``apiSchemas`` entry with ``AddAppliedSchema``; either way only on a
  prim type the schema's ``apiSchemaCanOnlyApplyTo`` allows.
- ``has_api(prim, name)`` reads the authored ``apiSchemas`` list, not the registry.
- ``schema_attr`` / ``schema_rel`` create a schema property with its declared type (read from
  the shipped ``generatedSchema.usda``), and ``set_attr`` authors a value on it: every value is
  authored explicitly, so a reader never depends on a schema fallback.

The written layers are the same bytes in both cases.
"""

from __future__ import annotations

import json
from functools import lru_cache

from pxr import Sdf, Usd

from scenic_usd import schemas


@lru_cache(maxsize=1)
def _declared() -> dict[str, dict]:
    """Per schema: its properties (name -> Sdf.ValueTypeName, None for a relationship) and the
    prim type names it may apply to, from the shipped generatedSchema.usda and plugInfo.json."""
    layer = Sdf.Layer.OpenAsAnonymous(str(schemas.PLUGIN_DIR / "generatedSchema.usda"))
    text = (schemas.PLUGIN_DIR / "plugInfo.json").read_text()
    info = json.loads("\n".join(l for l in text.splitlines() if not l.lstrip().startswith("#")))
    types = {v["schemaIdentifier"]: v for v in info["Plugins"][0]["Info"]["Types"].values()}
    out = {}
    for name in schemas.SCHEMA_NAMES:
        spec = layer.GetPrimAtPath(f"/{name}")
        props = {p.name: (p.typeName if isinstance(p, Sdf.AttributeSpec) else None) for p in spec.properties}
        out[name] = {"properties": props, "apply_to": tuple(types[name].get("apiSchemaCanOnlyApplyTo", ()))}
    return out


@lru_cache(maxsize=1)
def _property_owner() -> dict[str, str]:
    return {prop: api for api, d in _declared().items() for prop in d["properties"]}


def _check_name(name: str) -> dict:
    try:
        return _declared()[name]
    except KeyError:
        raise ValueError(f"{name!r} is not a scenic-usd API schema ({', '.join(schemas.SCHEMA_NAMES)})") from None


def registry_knows(name: str) -> bool:
    """Whether this process's schema registry has ``name`` (False in a host that built the
    registry before scenic_usd registered its plugin)."""
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(name) is not None


def allowed_prim_types(name: str) -> tuple[str, ...]:
    """The prim type names ``name`` may apply to (its apiSchemaCanOnlyApplyTo)."""
    return _check_name(name)["apply_to"]


def can_apply(prim: Usd.Prim, name: str) -> bool:
    """Whether ``prim``'s type is one ``name`` may apply to; needs no registry entry for ``name``."""
    allowed = allowed_prim_types(name)
    if not allowed:
        return True
    return any(prim.IsA(Usd.SchemaRegistry.GetTypeFromSchemaTypeName(t)) for t in allowed)


def apply_api(prim: Usd.Prim, name: str) -> None:
    """Apply the scenic-usd API schema ``name`` to ``prim`` (ApplyAPI, or the same apiSchemas
    entry authored directly when the registry does not know the schema)."""
    _check_name(name)
    if not can_apply(prim, name):
        raise ValueError(f"{name} cannot be applied to {prim.GetPath()} of type {prim.GetTypeName() or 'none'}; "
                         f"it applies to {', '.join(allowed_prim_types(name))}")
    if has_api(prim, name):
        return
    ok = prim.ApplyAPI(name) if registry_knows(name) else prim.AddAppliedSchema(name)
    if not ok:
        raise ValueError(f"could not apply {name} to {prim.GetPath()}")


def has_api(prim: Usd.Prim, name: str) -> bool:
    """Whether ``prim``'s composed apiSchemas list holds ``name`` (independent of the registry)."""
    return bool(prim) and name in prim.GetPrimTypeInfo().GetAppliedAPISchemas()


def schema_attr(prim: Usd.Prim, attr_name: str) -> Usd.Attribute:
    """The schema attribute ``attr_name`` on ``prim``, created with its declared type."""
    owner = _property_owner().get(attr_name)
    type_name = _declared()[owner]["properties"][attr_name] if owner else None
    if type_name is None:
        raise ValueError(f"{attr_name!r} is not an attribute of a scenic-usd API schema")
    return prim.CreateAttribute(attr_name, type_name, False)


def set_attr(prim: Usd.Prim, attr_name: str, value) -> Usd.Attribute:
    """Author ``value`` (default time) on the schema attribute ``attr_name``; returns it."""
    attr = schema_attr(prim, attr_name)
    if not attr.Set(value):
        raise ValueError(f"could not set {attr_name} on {prim.GetPath()} to {value!r}")
    return attr


def schema_rel(prim: Usd.Prim, rel_name: str) -> Usd.Relationship:
    """The schema relationship ``rel_name`` on ``prim``, created when missing."""
    owner = _property_owner().get(rel_name)
    if owner is None or _declared()[owner]["properties"][rel_name] is not None:
        raise ValueError(f"{rel_name!r} is not a relationship of a scenic-usd API schema")
    return prim.CreateRelationship(rel_name, False)
