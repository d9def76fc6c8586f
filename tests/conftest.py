import os
import sys
from pathlib import Path

import pytest

# VTK renders off screen here; no X server.
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
# One thread per test process: on 2 cores, torch's thread pools fighting each other (or a
# training run beside the suite) cost far more than they gain on small test tensors.
os.environ.setdefault("OMP_NUM_THREADS", "1")
# The denoiser runs eager in the suite: "auto" exports every new model to ONNX (10-20 s each,
# and the suite trains many tiny ones); tests/test_model_runtime.py checks the ONNX runtime
# itself, and the export cache goes to a folder of this run, not the user's ~/.cache.
os.environ.setdefault("SCENIC_RUNTIME", "eager")
if "SCENIC_USD_CACHE" not in os.environ:
    import tempfile

    os.environ["SCENIC_USD_CACHE"] = tempfile.mkdtemp(prefix="scenic-usd-test-cache-")

import scenic_usd  # noqa: E402,F401  (registers the schemas before any test touches USD)

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "samples"
SHARED_DATA = REPO.parent / "shared" / "data"
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture
def cli():
    """Run the scenic-usd CLI in-process; returns click's Result."""
    from click.testing import CliRunner

    from scenic_usd.cli.main import cli as group

    runner = CliRunner()

    def run(*args):
        return runner.invoke(group, [str(a) for a in args], catch_exceptions=False)

    return run


@pytest.fixture(scope="session")
def demo_shot(tmp_path_factory):
    """``samples/stairs.usda`` with two synthetic 24-frame walks composed as motion samples by
    the real writer (``preview.demo``): a shot made in a second. Tests only read it."""
    from scenic_usd.preview.demo import make_demo_stage

    folder = tmp_path_factory.mktemp("demo_shot")
    return make_demo_stage(SAMPLES / "stairs.usda", folder / "stairs_shot.usda", num_frames=24, num_samples=2)


@pytest.fixture
def simple_stage(tmp_path):
    """A contract stage with one goal and a character, saved to disk."""
    from scenic_usd.goal import Goal
    from scenic_usd.stage.character import CharacterStart, define_character
    from scenic_usd.stage.contract import create_stage, save_stage
    from scenic_usd.stage.goals import add_goal

    path = tmp_path / "simple.usda"
    stage = create_stage(path)
    add_goal(stage, Goal((1.0, 2.0, 0.0), 90.0, "walk to the door", action="walk"))
    define_character(stage, CharacterStart((0.0, 0.0, 0.0), 0.0))
    save_stage(stage, path)
    return path
