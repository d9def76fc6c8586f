"""``scenic-usd blender install|zip`` and ``scenic_usd.blender.install``: no Blender needed."""

import ast
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from scenic_usd.blender import install as inst
from scenic_usd.cli.blender import ADDONS_ENV, blender_group

ADDON = Path(inst.__file__).with_name("addon.py")


def run(*args, env=None):
    return CliRunner().invoke(blender_group, [str(a) for a in args], catch_exceptions=False, env=env)


def one_error_line(result):
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


def test_zip_has_the_addon_at_its_top_level(tmp_path):
    out = tmp_path / "scenic_usd_blender.zip"
    res = run("zip", "-o", out)
    assert res.exit_code == 0, res.output
    with zipfile.ZipFile(out) as zf:
        assert zf.namelist() == ["scenic_usd_blender/__init__.py"]
        text = zf.read("scenic_usd_blender/__init__.py").decode()
    assert text == ADDON.read_text()
    tree = ast.parse(text)
    info = next(ast.literal_eval(n.value) for n in tree.body
                if isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "bl_info" for t in n.targets))
    assert info["name"] == "scenic-usd" and tuple(info["blender"]) >= (4, 2, 0)
    assert {"register", "unregister"} <= {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert not list(tmp_path.glob(".*")), "a temporary file was left behind"


def test_zip_refuses_other_suffixes(tmp_path):
    line = one_error_line(run("zip", "-o", tmp_path / "addon.tar"))
    assert "must end in .zip" in line
    assert not list(tmp_path.iterdir())


def test_install_copies_then_replaces(tmp_path):
    target = tmp_path / "addons"
    res = run("install", "--target", target)
    assert res.exit_code == 0, res.output
    init = target / "scenic_usd_blender" / "__init__.py"
    assert init.read_text() == ADDON.read_text() and not init.is_symlink()
    assert "replaced" not in res.output
    res = run("install", "--target", target)
    assert res.exit_code == 0 and "replaced" in res.output
    assert sorted(p.name for p in target.iterdir()) == ["scenic_usd_blender"]  # no staging or old copies left


@pytest.mark.skipif(sys.platform.startswith("win"), reason="symbolic links need extra rights on Windows")
def test_install_link(tmp_path):
    res = run("install", "--target", tmp_path, "--link")
    assert res.exit_code == 0, res.output
    init = tmp_path / "scenic_usd_blender" / "__init__.py"
    assert init.is_symlink() and init.resolve() == ADDON.resolve()


def test_install_target_from_the_environment(tmp_path):
    res = run("install", env={ADDONS_ENV: str(tmp_path / "from_env")})
    assert res.exit_code == 0, res.output
    assert (tmp_path / "from_env" / "scenic_usd_blender" / "__init__.py").exists()


def test_install_version_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "cfg"))
    monkeypatch.delenv("BLENDER_USER_SCRIPTS", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    one_error_line(run("install"))  # no Blender user folder yet: says which options to give
    (tmp_path / "cfg" / "blender" / "4.1").mkdir(parents=True)
    (tmp_path / "cfg" / "blender" / "4.2").mkdir(parents=True)
    res = run("install")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cfg" / "blender" / "4.2" / "scripts" / "addons" / "scenic_usd_blender").is_dir()
    res = run("install", "--version", "4.1")
    assert (tmp_path / "cfg" / "blender" / "4.1" / "scripts" / "addons" / "scenic_usd_blender").is_dir()


def test_user_addons_dir_per_platform(tmp_path):
    home = tmp_path
    assert inst.user_addons_dir("4.2", "linux", {}, home) == home / ".config/blender/4.2/scripts/addons"
    assert inst.user_addons_dir("4.2", "linux", {"XDG_CONFIG_HOME": "/x"}, home) == \
        Path("/x/blender/4.2/scripts/addons")
    assert inst.user_addons_dir("4.2", "darwin", {}, home) == \
        home / "Library/Application Support/Blender/4.2/scripts/addons"
    assert inst.user_addons_dir("4.2", "win32", {"APPDATA": str(home / "Roaming")}, home) == \
        home / "Roaming" / "Blender Foundation" / "Blender" / "4.2" / "scripts" / "addons"
    assert inst.user_addons_dir("4.2", "linux", {"BLENDER_USER_SCRIPTS": "/s"}, home) == Path("/s/addons")


@pytest.mark.parametrize("args, words", [
    (("install", "--version", "four"), "expected a Blender version"),
    (("install", "--blender", "/no/such/blender"), "no such Blender executable"),
])
def test_install_bad_input_is_one_line(args, words):
    assert words in one_error_line(run(*args))


def test_install_into_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    assert "is not a folder" in one_error_line(run("install", "--target", f))


def _fake_blender(tmp_path, body: str) -> Path:
    exe = tmp_path / "blender"
    exe.write_text("#!/bin/sh\n" + textwrap.dedent(body))
    exe.chmod(0o755)
    return exe


@pytest.mark.skipif(sys.platform.startswith("win"), reason="a shell script stands in for Blender")
def test_install_asks_the_given_blender(tmp_path):
    addons = tmp_path / "reported" / "addons"
    exe = _fake_blender(tmp_path, f"""\
        case "$*" in *--background*--python-expr*) ;; *) exit 3 ;; esac
        echo "Blender 4.2.0"
        echo "SCENIC_USD_BLENDER:version=4.2"
        echo "SCENIC_USD_BLENDER:addons={addons}"
        echo "SCENIC_USD_BLENDER:python=/opt/blender/4.2/python/bin/python3.11"
        echo "SCENIC_USD_BLENDER:scenic=False"
        """)
    res = run("install", "--blender", exe)
    assert res.exit_code == 0, res.output
    assert (addons / "scenic_usd_blender" / "__init__.py").exists()
    assert "/opt/blender/4.2/python/bin/python3.11\" -m pip install scenic-usd" in res.output


@pytest.mark.skipif(sys.platform.startswith("win"), reason="a shell script stands in for Blender")
def test_install_refuses_what_is_not_blender(tmp_path):
    exe = _fake_blender(tmp_path, "echo 'not blender' >&2; exit 1\n")
    line = one_error_line(run("install", "--blender", exe))
    assert "is not a Blender" in line and "not blender" in line


def test_help_has_examples():
    for args in ((), ("install",), ("zip",)):
        res = run(*args, "--help")
        assert res.exit_code == 0 and "Example:" in res.output


def test_addon_loads_with_only_bpy():
    """Blender lists the add-on (and its panel says how to install scenic-usd) without scenic-usd:
    the module imports nothing but bpy and the standard library at load time."""
    tree = ast.parse(ADDON.read_text())
    top = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            top |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            top.add(node.module.split(".")[0])
    assert top <= {"bpy", "importlib", "json"}, top


def test_package_imports_nothing_of_blender():
    code = ("import sys, scenic_usd, scenic_usd.generate, scenic_usd.blender, scenic_usd.blender.install, "
            "scenic_usd.cli.blender; "
            "assert 'bpy' not in sys.modules; "
            "assert not [m for m in sys.modules if m.startswith('scenic_usd.blender.') and "
            "m != 'scenic_usd.blender.install']")
    env = dict(os.environ)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr
