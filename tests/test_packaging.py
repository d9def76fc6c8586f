"""The wheel ships schemas/ and converters/ inside scenic_usd and works without the checkout."""

import os
import re
import subprocess
import sys
import tomllib

import pytest

from conftest import REPO, SAMPLES


def test_every_package_folder_is_listed():
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {"scenic_usd." + ".".join(p.parent.relative_to(REPO / "scenic_usd").parts)
             for p in (REPO / "scenic_usd").rglob("__init__.py")}
    found = {f.rstrip(".") for f in found} | {"scenic_usd.converters", "scenic_usd.schemas"}
    assert found == listed


def test_readme_test_command_is_what_ci_runs():
    readme = (REPO / "README.md").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    match = re.search(r"```sh\n# run the tests\n(.+?)\n```", readme)
    assert match, "README lacks the '# run the tests' block"
    assert match.group(1).strip() in ci


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_checkout(tmp_path):
    wheel_dir, target = tmp_path / "wheel", tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                    "-w", str(wheel_dir), str(REPO)], check=True, capture_output=True)
    (wheel,) = wheel_dir.glob("scenic_usd-*.whl")
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    assert not (target / "converters").exists(), "a top-level 'converters' module reached site-packages"
    assert (target / "scenic_usd" / "schemas" / "plugInfo.json").exists()
    assert (target / "scenic_usd" / "converters" / "base.py").exists()
    sample = next(SAMPLES.glob("*.usda"))
    code = (
        "import sys, scenic_usd, scenic_usd.converters as c; from pxr import Usd;"
        "assert scenic_usd.__file__.startswith(sys.argv[1]), scenic_usd.__file__;"
        "assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('ScenicGoalAPI');"
        "assert 'terrain' in c.available(), c.available();"
        "from scenic_usd.cli.main import main; main(['inspect', sys.argv[2]])"
    )
    env = dict(os.environ, PYTHONPATH=str(target))
    out = subprocess.run([sys.executable, "-c", code, str(target), str(sample)], capture_output=True, text=True,
                         env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "goals" in out.stdout


# ----------------------------------------------------------------------------- licences of runtime dependencies
#
# A studio's legal review stops a GPL (or AGPL) dependency of this Apache-2.0 package, so
# `pip install scenic-usd` must pull none: the walk below starts at the installed scenic-usd
# distribution's own requirements (extras excluded) and follows every installed dependency's
# requirements recursively. What it reads from each distribution's metadata:
#   * `License-Expression` (SPDX) and `Classifier: License :: ...`;
#   * `License` when it is a one-line name; when it is a whole licence text (scipy, matplotlib
#     and others paste theirs, with the licences of the libraries bundled in the wheel), its
#     first line (the title: "GNU GENERAL PUBLIC LICENSE" for plyfile) and its "License: ..."
#     lines, the convention those wheels use for each bundled component.
# A statement is GPL when every alternative of an "A OR B" choice is GPL/AGPL. Not GPL:
#   * "GPL-3.0-or-later WITH GCC-exception-3.1" (libgfortran/libgcc in scipy's and numpy's
#     wheels): the GCC Runtime Library Exception lets non-GPL programs use them freely;
#   * LGPL, allowed only for the packages in LGPL_REVIEWED with the reason (the LGPL lets a
#     dynamically loaded, replaceable library be used by code under any licence).
# Found on 2026-12 (install of this venv): no runtime dependency declares GPL or AGPL; the only
# copyleft parts are bundled libraries: scipy's libquadmath (LGPL-2.1-or-later, a shared library
# in scipy.libs), matplotlib's FreeType (FTL OR GPL-2.0-or-later: used under the FTL), and the
# ffmpeg *executable* imageio-ffmpeg ships (see test_bundled_ffmpeg_licence_is_the_recorded_one),
# which is why imageio-ffmpeg is the optional `video` extra.

LGPL_REVIEWED = {
    # package: why its LGPL part is acceptable
    "scipy": "bundles libquadmath (LGPL-2.1-or-later) as a separate shared library in scipy.libs, "
             "loaded dynamically and replaceable: the LGPL's condition for use by non-LGPL code",
}

_GPL = re.compile(r"\b(A?GPL|GNU\s+(Affero\s+)?General\s+Public)", re.I)
_LGPL = re.compile(r"\b(LGPL|GNU\s+(Lesser|Library)\s+(General\s+)?Public)", re.I)
_EXCEPTED = re.compile(r"GCC-exception|Runtime\s+Library\s+Exception|Classpath-exception", re.I)


def _statements(dist) -> list[str]:
    m = dist.metadata
    out = [m.get("License-Expression") or ""]
    out += [c for c in (m.get_all("Classifier") or []) if c.startswith("License ::")]
    text = (m.get("License") or "").strip()
    if text and "\n" not in text and len(text) <= 200:
        out.append(text)
    elif text:
        out.append(text.splitlines()[0])
        out += re.findall(r"^\s*License\s*:\s*(.+?)\s*$", text, re.M)
    return [s for s in out if s.strip()]


def _kind(statement: str) -> str:
    """'gpl', 'lgpl' or 'ok' for one licence statement."""
    kinds = []
    for alt in re.split(r"\s+OR\s+", statement.replace("(", " ").replace(")", " ")):
        if _LGPL.search(alt):
            kinds.append("lgpl")
        elif _GPL.search(alt) and not _EXCEPTED.search(alt):
            kinds.append("gpl")
        else:
            kinds.append("ok")
    return "ok" if "ok" in kinds else ("lgpl" if "lgpl" in kinds else "gpl")


def _runtime_closure(requirements) -> dict:
    """{canonical name: (distribution, who requires it)} of every installed runtime requirement."""
    from importlib import metadata
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    found, todo = {}, [(r, "scenic-usd") for r in requirements]
    while todo:
        raw, parent = todo.pop()
        req = Requirement(raw)
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue  # an extra's requirement, or another platform's
        name = canonicalize_name(req.name)
        if name in found:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            continue  # not installed here (an optional marker-less dependency of a dependency)
        found[name] = (dist, parent)
        todo += [(r, name) for r in dist.requires or []]
    return found


def test_licence_classifier_flags_what_it_must():
    assert _kind("GPL-3.0-or-later") == _kind("License :: OSI Approved :: GNU General Public License v3 (GPLv3)") == "gpl"
    assert _kind("GNU GENERAL PUBLIC LICENSE") == _kind("AGPL-3.0-only") == "gpl"
    assert _kind("LGPL-2.1-or-later") == _kind("License :: OSI Approved :: GNU Lesser General Public License v3 (LGPLv3)") == "lgpl"
    for ok in ["MIT", "BSD-3-Clause", "FTL OR GPL-2.0-or-later", "GPL-3.0-or-later WITH GCC-exception-3.1",
               "Apache-2.0 AND (MIT OR GPL-2.0-only)", "MPL-2.0 AND MIT", "LicenseRef-TOST-1.0"]:
        assert _kind(ok) == "ok", ok


def test_no_runtime_dependency_is_gpl():
    from importlib import metadata

    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    installed = metadata.distribution("scenic-usd").requires or []
    names = lambda reqs: sorted(re.split(r"[\s<>=!~;\[]", r, maxsplit=1)[0].lower() for r in reqs if "extra ==" not in r)
    assert names(installed) == names(pyproject), (
        "the installed scenic-usd metadata is stale against pyproject.toml: run `pip install -e .`")
    closure = _runtime_closure(installed)
    assert {"usd-core", "torch", "pyvista", "vtk", "pillow"} <= set(closure)  # the walk reaches the transitive ones
    bad = []
    for name, (dist, parent) in sorted(closure.items()):
        for s in _statements(dist):
            kind = _kind(s)
            if kind == "gpl" or (kind == "lgpl" and name not in LGPL_REVIEWED):
                bad.append(f"{name} {dist.version} (required by {parent}): {kind.upper()}: {s[:100]}")
    assert not bad, "copyleft runtime dependencies:\n" + "\n".join(bad)


def test_the_oracle_plyfile_would_be_caught():
    # plyfile is GPL-3.0 and only in the `test` extra: the check must flag it, and it is not required at runtime.
    from importlib import metadata

    try:
        dist = metadata.distribution("plyfile")
    except metadata.PackageNotFoundError:
        pytest.skip("plyfile (test extra) not installed")
    assert "gpl" in {_kind(s) for s in _statements(dist)}
    runtime = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    assert "plyfile" not in _runtime_closure(runtime)
    assert "imageio-ffmpeg" not in _runtime_closure(runtime)  # its GPL ffmpeg build is the video extra


# The ffmpeg executable inside the imageio-ffmpeg wheel (BSD-2-Clause Python code) is a static
# GPL-3.0-or-later build ("--enable-gpl --enable-version3", with libx264/libx265); the preview
# writes MP4 with libx264, itself GPL. It runs as a separate process (imageio pipes frames to
# it), so scenic-usd's code is not a derivative of it, but whoever redistributes an environment
# with that binary takes on the GPL's source-offer duty. So it is opt-in, the `video` extra (MP4
# previews; `preview` says how to get it), never pulled by `pip install scenic-usd`. Recorded
# here so a change of build is noticed; the README's licence table says it.
BUNDLED_FFMPEG_LICENCE = "GPL-3.0-or-later"


def test_bundled_ffmpeg_licence_is_the_recorded_one():
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    exe = imageio_ffmpeg.get_ffmpeg_exe()
    out = subprocess.run([exe, "-hide_banner", "-version"], capture_output=True, text=True, timeout=60).stdout
    config = re.search(r"^configuration:(.*)$", out, re.M).group(1).split()
    if "--enable-nonfree" in config:
        found = "nonfree (not redistributable)"
    elif "--enable-gpl" in config:
        found = "GPL-3.0-or-later" if "--enable-version3" in config else "GPL-2.0-or-later"
    else:
        found = "LGPL-3.0-or-later" if "--enable-version3" in config else "LGPL-2.1-or-later"
    assert found == BUNDLED_FFMPEG_LICENCE, f"{exe}: the bundled ffmpeg is now {found}; update the record and the README"
