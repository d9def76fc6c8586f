"""Putting the add-on where Blender finds it: pure Python, no ``bpy``.

The add-on is one module, ``scenic_usd/blender/addon.py``; Blender sees it as the package
``scenic_usd_blender`` (a folder holding it as ``__init__.py``). The same folder is what
``install`` puts into Blender's user add-on folder (copied, or with ``link=True`` a symbolic
link to the installed package's file, so an upgrade of scenic-usd upgrades the add-on) and what
``build_zip`` packs at the top of a zip for Blender's own "Install from Disk".

Blender's user add-on folder, per version (``bpy.utils.user_resource('SCRIPTS', path='addons')``):

- Linux: ``$XDG_CONFIG_HOME/blender/<ver>/scripts/addons`` (``~/.config`` by default)
- macOS: ``~/Library/Application Support/Blender/<ver>/scripts/addons``
- Windows: ``%APPDATA%\\Blender Foundation\\Blender\\<ver>\\scripts\\addons``

``$BLENDER_USER_SCRIPTS`` replaces ``.../<ver>/scripts`` on every platform, as in Blender.
A given Blender executable is asked directly (``blender --background --python-expr``), which
also tells whether scenic-usd is importable from its Python.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from scenic_usd.errors import InputError
from scenic_usd.io.atomic import atomic_path, staging_dir

ADDON_NAME = "scenic_usd_blender"  # the module name Blender imports the add-on as
ADDON_SOURCE = Path(__file__).resolve().with_name("addon.py")
BLENDER_TIMEOUT_S = 120.0
_VERSION = re.compile(r"^\d+\.\d+$")
_MARK = "SCENIC_USD_BLENDER:"  # the prefix of the lines the probe prints


@dataclass
class BlenderInfo:
    """What a Blender executable says about itself (``probe_blender``)."""

    executable: Path
    version: str  # "4.2"
    addons_dir: Path  # its user add-on folder
    python: str  # its Python executable (where ``pip install scenic-usd`` has to go)
    has_scenic_usd: bool  # whether ``import scenic_usd`` works there


@dataclass
class InstallResult:
    path: Path  # the add-on folder written (<addons>/scenic_usd_blender)
    linked: bool
    replaced: bool  # an earlier install was there
    blender: BlenderInfo | None = None


def addon_bl_info(source: Path = ADDON_SOURCE) -> dict:
    """The add-on's ``bl_info``, read without importing it (it imports ``bpy``)."""
    tree = ast.parse(Path(source).read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "bl_info" for t in node.targets):
            return ast.literal_eval(node.value)
    raise InputError(source, "the add-on has no bl_info")


def user_addons_dir(version: str, platform: str | None = None, env: dict | None = None,
                    home: Path | None = None) -> Path:
    """Blender ``version``'s (``"4.2"``) user add-on folder on ``platform`` (default: this one)."""
    if not _VERSION.match(str(version)):
        raise InputError("--version", f"expected a Blender version such as 4.2, got {version!r}")
    env = os.environ if env is None else env
    home = Path(home) if home is not None else Path.home()
    platform = platform or sys.platform
    if env.get("BLENDER_USER_SCRIPTS"):
        return Path(env["BLENDER_USER_SCRIPTS"]) / "addons"
    if platform.startswith("win"):
        base = Path(env["APPDATA"]) if env.get("APPDATA") else home / "AppData" / "Roaming"
        root = base / "Blender Foundation" / "Blender"
    elif platform == "darwin":
        root = home / "Library" / "Application Support" / "Blender"
    else:
        root = (Path(env["XDG_CONFIG_HOME"]) if env.get("XDG_CONFIG_HOME") else home / ".config") / "blender"
    return root / str(version) / "scripts" / "addons"


def installed_versions(platform: str | None = None, env: dict | None = None, home: Path | None = None) -> list[str]:
    """The Blender versions with a user folder here, oldest first (what ``install`` picks from)."""
    probe = user_addons_dir("0.0", platform, {k: v for k, v in (os.environ if env is None else env).items()
                                               if k != "BLENDER_USER_SCRIPTS"}, home)
    root = probe.parents[2]  # .../Blender
    if not root.is_dir():
        return []
    found = [p.name for p in root.iterdir() if p.is_dir() and _VERSION.match(p.name)]
    return sorted(found, key=lambda v: tuple(int(x) for x in v.split(".")))


_PROBE = (
    "import sys, importlib.util, bpy\n"
    "print('{m}version=' + '%d.%d' % bpy.app.version[:2])\n"
    "print('{m}addons=' + bpy.utils.user_resource('SCRIPTS', path='addons'))\n"
    "print('{m}python=' + sys.executable)\n"
    "print('{m}scenic=' + str(importlib.util.find_spec('scenic_usd') is not None))\n"
).format(m=_MARK)


def probe_blender(executable: str | os.PathLike, timeout: float = BLENDER_TIMEOUT_S) -> BlenderInfo:
    """Ask a Blender executable (``--background --factory-startup --python-expr``) for its
    version, user add-on folder and Python; refuses what is not a working Blender."""
    exe = Path(executable)
    found = shutil.which(str(exe))
    if found is None:
        raise InputError(exe, "no such Blender executable" if not exe.exists() else "is not executable")
    try:
        proc = subprocess.run([found, "--background", "--factory-startup", "--python-exit-code", "1",
                               "--python-expr", _PROBE], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise InputError(exe, f"did not answer within {timeout:.0f} s (is it Blender?)") from None
    except OSError as e:
        raise InputError(exe, f"cannot run it ({e.strerror or e})") from None
    values = {}
    for line in proc.stdout.splitlines():
        if line.startswith(_MARK) and "=" in line:
            key, _, value = line[len(_MARK):].partition("=")
            values[key] = value.strip()
    if proc.returncode != 0 or not {"version", "addons", "python", "scenic"} <= set(values):
        tail = (proc.stderr.strip().splitlines() or proc.stdout.strip().splitlines() or [""])[-1]
        raise InputError(exe, "is not a Blender that runs Python scripts" + (f" ({tail})" if tail else ""))
    return BlenderInfo(Path(found), values["version"], Path(values["addons"]), values["python"],
                       values["scenic"] == "True")


def resolve_target(target: str | os.PathLike | None = None, blender: str | os.PathLike | None = None,
                   version: str | None = None) -> tuple[Path, BlenderInfo | None]:
    """The add-on folder to install into: ``target`` as given, else the one ``blender`` reports,
    else the user folder of ``version`` (default: the newest Blender with a user folder here)."""
    if target is not None:
        return Path(target).expanduser(), None
    if blender is not None:
        info = probe_blender(blender)
        return info.addons_dir, info
    if version is None and os.environ.get("BLENDER_USER_SCRIPTS"):
        return Path(os.environ["BLENDER_USER_SCRIPTS"]) / "addons", None
    if version is None:
        versions = installed_versions()
        if not versions:
            raise InputError("--version", "no Blender user folder found here; pass --version 4.2, --blender PATH "
                                          "or --target DIR")
        version = versions[-1]
    return user_addons_dir(version), None


def install(target: str | os.PathLike | None = None, blender: str | os.PathLike | None = None,
            version: str | None = None, link: bool = False) -> InstallResult:
    """Install the add-on as ``<addons>/scenic_usd_blender`` (see ``resolve_target``), replacing an
    earlier install atomically: the new folder is built beside it and renamed into place."""
    addons, info = resolve_target(target, blender, version)
    addon_bl_info()  # the shipped module is intact
    if addons.exists() and not addons.is_dir():
        raise InputError(addons, "is not a folder")
    try:
        addons.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(addons, f"cannot create the add-on folder ({e.strerror or e})") from None
    final = addons / ADDON_NAME
    if final.exists() and not final.is_dir():
        raise InputError(final, "exists and is not a folder: remove it first")
    staging = staging_dir(addons, prefix=f".{ADDON_NAME}.staging.")
    old = None
    try:
        dest = staging / "__init__.py"
        if link:
            try:
                dest.symlink_to(ADDON_SOURCE)
            except OSError as e:
                raise InputError("--link", f"cannot make a symbolic link here ({e.strerror or e}); "
                                           "install without --link") from None
        else:
            shutil.copyfile(ADDON_SOURCE, dest)
        replaced = final.exists()
        if replaced:  # move the old one aside, rename the new one in, then drop the old
            old = Path(tempfile.mkdtemp(prefix=f".{ADDON_NAME}.old.", dir=addons))
            os.replace(final, old / ADDON_NAME)
        os.replace(staging, final)
    except BaseException:
        if old is not None and not final.exists():
            os.replace(old / ADDON_NAME, final)
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    return InstallResult(final, link, replaced, info)


def build_zip(output: str | os.PathLike) -> Path:
    """The add-on as a zip for Blender's "Install from Disk": ``scenic_usd_blender/__init__.py``
    at its top level. Written atomically."""
    out = Path(output).expanduser()
    if out.suffix.lower() != ".zip":
        raise InputError(out, "the output must end in .zip")
    if out.is_dir():
        raise InputError(out, "is a folder")
    addon_bl_info()
    with atomic_path(out) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.write(ADDON_SOURCE, f"{ADDON_NAME}/__init__.py")
    return out
