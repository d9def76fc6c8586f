"""The codeless schemas: registered, typed as declared, and the generated files up to date."""

import json
import shutil
import subprocess
import sys

import pytest
from pxr import Sdf, Usd

from scenic_usd import schemas
from conftest import REPO

SCHEMA_DIR = REPO / "schemas"


def declared_properties(api: str) -> dict[str, str]:
    """Property name -> declared type name, read from schema.usda itself."""
    layer = Sdf.Layer.FindOrOpen(str(SCHEMA_DIR / "schema.usda"))
    spec = layer.GetPrimAtPath(f"/{api}")
    out = {}
    for prop in spec.properties:
        out[prop.name] = str(prop.typeName) if isinstance(prop, Sdf.AttributeSpec) else "relationship"
    return out


@pytest.mark.parametrize("api", schemas.SCHEMA_NAMES)
def test_api_is_registered_with_declared_types(api):
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(api)
    assert definition is not None, f"{api} unknown to the schema registry"
    declared = declared_properties(api)
    assert declared, f"{api} declares no properties"
    for name, type_name in declared.items():
        if type_name == "relationship":
            assert definition.GetSchemaRelationshipSpec(name), name
        else:
            spec = definition.GetSchemaAttributeSpec(name)
            assert spec is not None, name
            assert str(spec.typeName) == type_name, (name, spec.typeName, type_name)


@pytest.mark.parametrize("api", schemas.SCHEMA_NAMES)
def test_api_applies_to_a_standard_prim(api):
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/X", APPLIES_TO[api][0])  # Xform, or SkelRoot for generated motion
    assert prim.ApplyAPI(api)
    assert prim.HasAPI(api)
    assert prim.IsA(Usd.Typed)  # still an Xform, so viewers without the plugin keep its transform


def test_plug_info_has_no_placeholders():
    info = json.loads("\n".join(l for l in (SCHEMA_DIR / "plugInfo.json").read_text().splitlines()
                                if not l.lstrip().startswith("#")))
    plugin = info["Plugins"][0]
    assert (plugin["LibraryPath"], plugin["ResourcePath"], plugin["Root"]) == ("", ".", ".")
    assert "@" not in (SCHEMA_DIR / "plugInfo.json").read_text()


def test_generated_files_match_schema_source(tmp_path):
    sys.path.insert(0, str(SCHEMA_DIR))
    from regenerate import fix_plug_info

    shutil.copy(SCHEMA_DIR / "schema.usda", tmp_path / "schema.usda")
    subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", "schema.usda", "."],
                   cwd=tmp_path, check=True, capture_output=True)
    assert (tmp_path / "generatedSchema.usda").read_text() == (SCHEMA_DIR / "generatedSchema.usda").read_text()
    assert fix_plug_info((tmp_path / "plugInfo.json").read_text()) == (SCHEMA_DIR / "plugInfo.json").read_text()


def test_plugin_dir_is_inside_the_package():
    assert (schemas.PLUGIN_DIR / "plugInfo.json").exists()
    assert (schemas.PLUGIN_DIR / "generatedSchema.usda").exists()


# -- issue 16: type names, apiSchemaCanOnlyApplyTo, and hosts whose registry was built first

APPLIES_TO = {
    "ScenicGoalAPI": ["Xform"],
    "ScenicSceneAPI": ["Xform"],
    "ScenicTextAnnotationAPI": ["Xform", "Scope", "SkelRoot"],
    "ScenicCharacterAPI": ["Xform"],
    "ScenicMotionAPI": ["SkelRoot"],
}


def plug_info_types() -> dict:
    text = (SCHEMA_DIR / "plugInfo.json").read_text()
    info = json.loads("\n".join(l for l in text.splitlines() if not l.lstrip().startswith("#")))
    return info["Plugins"][0]["Info"]["Types"]


def test_plug_info_type_names_have_no_doubled_prefix():
    types = plug_info_types()
    assert sorted(types) == sorted(schemas.SCHEMA_NAMES)
    for name, entry in types.items():
        assert not name.startswith("ScenicScenic"), name
        assert entry["schemaIdentifier"] == name
        assert Usd.SchemaRegistry.GetTypeFromSchemaTypeName(name).typeName == name


def test_can_only_apply_to_is_declared_and_used():
    from scenic_usd.stage import apischemas

    types = plug_info_types()
    stage = Usd.Stage.CreateInMemory()
    prims = {t: stage.DefinePrim(f"/{t}", t) for t in ("Xform", "Scope", "SkelRoot", "Mesh")}
    for api, allowed in APPLIES_TO.items():
        assert types[api]["apiSchemaCanOnlyApplyTo"] == allowed
        assert list(Usd.SchemaRegistry.GetAPISchemaCanOnlyApplyToTypeNames(api)) == allowed
        assert apischemas.allowed_prim_types(api) == tuple(allowed)
        for type_name, prim in prims.items():
            registry_says = prim.CanApplyAPI(api)
            registry_says = registry_says[0] if isinstance(registry_says, tuple) else registry_says
            assert apischemas.can_apply(prim, api) == bool(registry_says) == (type_name in allowed), (api, type_name)
    with pytest.raises(ValueError, match="cannot be applied"):
        apischemas.apply_api(prims["Mesh"], "ScenicGoalAPI")
    assert not prims["Mesh"].GetAppliedSchemas()


def test_has_api_reads_the_authored_list():
    from scenic_usd.stage import apischemas

    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/G", "Xform")
    assert not apischemas.has_api(prim, "ScenicGoalAPI")
    assert not apischemas.has_api(stage.GetPrimAtPath("/nothing"), "ScenicGoalAPI")
    prim.AddAppliedSchema("ScenicGoalAPI")  # what a host without our plugin authors
    assert apischemas.has_api(prim, "ScenicGoalAPI")
    apischemas.apply_api(prim, "ScenicGoalAPI")  # already there: nothing added twice
    assert list(prim.GetPrimTypeInfo().GetAppliedAPISchemas()) == ["ScenicGoalAPI"]
    attr = apischemas.set_attr(prim, "scenic:goal:order", 3)
    assert attr.GetTypeName() == Sdf.ValueTypeNames.Int and attr.Get() == 3
    with pytest.raises(ValueError):
        apischemas.set_attr(prim, "scenic:goal:nope", 1)


# Runs in a fresh interpreter without PXR_PLUGINPATH_NAME: the registry is built (as a DCC
# host does at start-up) before scenic_usd is imported, so scenic_usd's plugin comes too late.
HOST_FIRST = r'''
import json, sys, zlib
from pathlib import Path
from pxr import Sdf, Usd
Usd.SchemaRegistry()
warm = Usd.Stage.CreateInMemory()
assert warm.DefinePrim("/Warm", "Xform").ApplyAPI("GeomModelAPI")

import numpy as np
import scenic_usd
from scenic_usd.generate import GenerateOptions
from scenic_usd.model.text import RAW_DIM
from scenic_usd.stage.character import read_character
from scenic_usd.stage.contract import open_stage
from scenic_usd.stage.goals import read_goals
from scenic_usd.stage.validate import ERROR, contract_findings

def encoder(texts):
    return np.stack([np.random.default_rng(zlib.crc32(t.encode())).normal(size=RAW_DIM)
                     for t in texts]).astype(np.float32)

stage_path, shot = Path(sys.argv[1]), Path(sys.argv[2])
result = scenic_usd.generate(stage_path, GenerateOptions(max_segments=1, sampler="ddim", steps=2, seed=5),
                             output=shot, write=True, text_encoder=encoder)
stage = open_stage(shot)
motion = stage.GetPrimAtPath("/World/Character/Motion")
print(json.dumps({
    "registered": [n for n in scenic_usd.schemas.SCHEMA_NAMES
                   if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(n) is not None],
    "sample_layers": [str(p) for p in result.sample_layers],
    "goals": [g.text for g in read_goals(stage)],
    "character": read_character(stage).to_dict(),
    "motion_schemas": list(motion.GetPrimTypeInfo().GetAppliedAPISchemas()),
    "steps": motion.GetAttribute("scenic:motion:steps").Get(),
    "errors": [str(f) for f in contract_findings(stage) if f.severity == ERROR],
}))
'''


def test_generate_in_a_host_that_built_the_registry_first(tmp_path):
    """issue 16: in usdview/Houdini/Omniverse the registry exists before scenic_usd is imported;
    writing must still apply the schemas (apiSchemas authored directly) and reading must work."""
    import os

    from conftest import SAMPLES
    from scenic_usd.generate import GenerateOptions, generate
    from scenic_usd.stage.validate import ERROR, usd_findings
    from test_model_text import FakeEncoder

    host = tmp_path / "host"
    host.mkdir()
    shutil.copy(SAMPLES / "flat.usda", host / "flat.usda")
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env["OMP_NUM_THREADS"] = "1"
    out = subprocess.run([sys.executable, "-c", HOST_FIRST, str(host / "flat.usda"), str(host / "shot.usda")],
                         capture_output=True, text=True, env=env, cwd="/")
    assert out.returncode == 0, out.stderr[-3000:]
    data = json.loads(out.stdout.strip().splitlines()[-1])
    assert data["registered"] == []  # really a host that does not know the schemas
    assert data["errors"] == []
    assert len(data["goals"]) == 2 and all(data["goals"])
    assert data["character"]["body_model"] == "proxy"
    assert data["motion_schemas"] == ["SkelBindingAPI", "ScenicMotionAPI", "ScenicTextAnnotationAPI"]
    assert data["steps"] == 2

    # The written layers carry the schemas and explicitly typed values, like a normal run's.
    (sample,) = data["sample_layers"]
    layer = Sdf.Layer.FindOrOpen(sample)
    spec = layer.GetPrimAtPath("/Character/Motion")
    assert list(spec.GetInfo("apiSchemas").GetAddedOrExplicitItems()) == [
        "SkelBindingAPI", "ScenicMotionAPI", "ScenicTextAnnotationAPI"]
    assert str(spec.properties["scenic:motion:footContacts"].typeName) == "float[]"
    assert spec.properties["scenic:motion:footContacts"].custom is False

    # Same options in this process (registry knows the schemas): the same layer and no errors.
    here = tmp_path / "here"
    here.mkdir()
    shutil.copy(SAMPLES / "flat.usda", here / "flat.usda")
    result = generate(here / "flat.usda", GenerateOptions(max_segments=1, sampler="ddim", steps=2, seed=5),
                      output=here / "shot.usda", text_encoder=FakeEncoder())
    assert Sdf.Layer.FindOrOpen(str(result.sample_layers[0])).ExportToString() == layer.ExportToString()
    shot = Usd.Stage.Open(str(host / "shot.usda"))
    assert [str(f) for f in usd_findings(shot) if f.severity == ERROR] == []
    for prim in shot.Traverse():
        for api in prim.GetPrimTypeInfo().GetAppliedAPISchemas():
            if api in APPLIES_TO:
                assert prim.GetTypeName() in APPLIES_TO[api], (prim.GetPath(), api)
