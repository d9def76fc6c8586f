"""``scenic-usd train-recogniser`` and ``scenic-usd eval`` end to end on the synthetic dataset."""

import json

import pytest
import torch

from scenic_usd.train import train
from scenic_usd.train.synthetic import make_synthetic_dataset
from test_model_text import FakeEncoder

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from click.testing import CliRunner

    from scenic_usd.cli.main import cli

    root = tmp_path_factory.mktemp("evalcli")
    data = make_synthetic_dataset(root / "data", n_train=64, n_test=16, shard_size=32)
    train(data, root / "run", {"width": 32, "layers": 1, "heads": 4, "batch_size": 8, "steps": 3, "warmup_steps": 1,
                                "num_threads": 1}, text_encoder=FakeEncoder(), progress=False)
    runner = CliRunner()
    res = runner.invoke(cli, ["train-recogniser", "--data", str(data), "--out", str(root / "rec"), "--steps", "20",
                              "--batch-size", "16"])
    assert res.exit_code == 0, res.output
    return runner, cli, root, data


def test_train_recogniser_writes_weights_and_reports_accuracy(setup):
    _, _, root, _ = setup
    meta = json.loads((root / "rec" / "recogniser.json").read_text())
    assert 0.0 <= meta["metrics"]["test_accuracy"] <= 1.0
    assert (root / "rec" / "recogniser.safetensors").is_file()


def test_eval_prints_the_table_for_every_method_and_writes_json(setup, tmp_path):
    runner, cli, root, data = setup
    out = tmp_path / "eval.json"
    res = runner.invoke(cli, ["eval", "--data", str(data / "test"), "--methods", f"gt,tiny={root / 'run'},mm",
                              "--windows", "3", "--repeats", "2", "--workers", "2", "--sampler", "ddim", "--steps", "2", "--no-guidance",
                              "--recogniser", str(root / "rec"), "--stage", "samples/flat.usda", "--json", str(out),
                              "--markdown", str(tmp_path / "eval.md")])
    assert res.exit_code == 0, res.output
    for name in ("ground truth", "tiny", "motion matching", "FID", "Text acc.", "Stages: samples/flat.usda"):
        assert name in res.output
    doc = json.loads(out.read_text())
    names = [r["name"] for r in doc["test"]]
    assert names == ["ground truth", "tiny", "motion matching"]
    gt = doc["test"][0]["summary"]
    assert gt["goal_pos_cm"]["mean"] == pytest.approx(0.0, abs=1e-3)
    tiny = doc["test"][1]
    assert len(tiny["repeats"]) == 2 and "multimodality" in tiny["summary"]
    assert [r["name"] for r in doc["stages"]] == ["flat: tiny", "flat: motion matching"]
    assert (tmp_path / "eval.md").read_text().count("| tiny") == 1


@pytest.mark.parametrize("args, message", [
    (["--data", "nowhere"], "not a dataset folder"),
    (["--methods", "gt,bogus"], "unknown method"),
    (["--methods", "x=no/such/model"], "no such model folder"),
    (["--methods", "x=scenic?stepz=3"], "not FIELD=VALUE of a guidance field"),
    (["--methods", "x=scenic?steps=many"], "is not a int for steps"),
])
def test_eval_bad_input_is_one_line_and_exit_2(setup, args, message):
    runner, cli, root, data = setup
    base = ["eval", "--data", str(data), "--recogniser", str(root / "rec")]
    res = runner.invoke(cli, base + args)
    assert res.exit_code == 2
    assert message in res.output and "Traceback" not in res.output


def test_a_method_may_set_guidance_fields_for_itself():
    """A before / after pair in one run: the same model, one method with its own guidance."""
    from scenic_usd.cli.eval import parse_methods

    spec = parse_methods("gt,scenic,before=scenic?active_margin=0&steps=12&enabled=false,abl=runs/x", "models/m")
    assert [s[0] for s in spec] == ["ground truth", "SCENIC (ours)", "before", "abl"]
    assert spec[2][1:] == ("model", "models/m", {"active_margin": 0.0, "steps": 12, "enabled": False})
    assert spec[1][3] == {} and spec[3][2:] == ("runs/x", {})


def test_tables_show_a_model_below_the_working_directory_by_its_relative_path(tmp_path, monkeypatch):
    from scenic_usd.cli.eval import _shown

    (tmp_path / "models" / "m").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert _shown(tmp_path / "models" / "m") == "models/m"
    assert _shown("/elsewhere/m") == "/elsewhere/m"
