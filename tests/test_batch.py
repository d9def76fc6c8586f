"""``scenic-usd batch``: manifests, idempotent reruns, failed rows, crashed workers, both engines.

The generate rows use the shipped model with the smallest settings (DDIM 2 steps, one segment);
workers are spawned processes, so each test with an engine pays a few seconds of start-up.
"""

import json
import os
import shutil

import pytest
from pxr import Usd

from conftest import SAMPLES
from scenic_usd.batch import LocalEngine, RayEngine, read_manifest, run_batch
from scenic_usd.batch.engines import WORKER_DIED
from scenic_usd.batch.tasks import result
from scenic_usd.errors import InputError
from scenic_usd.stage.goals import read_goals
from scenic_usd.stage.validate import ERROR, validate_stage

FAST = {"sampler": "ddim", "steps": 2, "max_segments": 1, "guidance": False}  # the smallest run
STAGES = ["stairs", "flat", "rough", "room"]


def errors(path):
    return [str(f) for f in validate_stage(Usd.Stage.Open(str(path))) if f.severity == ERROR]


def write_jsonl(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


@pytest.fixture
def generate_jobs(tmp_path):
    """Six generate rows over the four samples; the input of ``late`` does not exist yet."""
    for name in STAGES:
        shutil.copy(SAMPLES / f"{name}.usda", tmp_path / f"{name}.usda")
    rows = [{"id": n, "input": f"{n}.usda", "output": f"shots/{n}.usd{'c' if n == 'rough' else 'a'}", **FAST}
            for n in STAGES]
    rows += [{"id": "flat_two", "input": "flat.usda", "output": "shots/flat_two.usda", "samples": 2, "seed": 4, **FAST},
             {"id": "late", "input": "late.usda", "output": "shots/late.usda", **FAST}]
    return write_jsonl(tmp_path / "shots.jsonl", rows)


def statuses(results_file):
    return {r["id"]: r["status"] for r in map(json.loads, results_file.read_text().splitlines())}


def check_generated(manifest):
    for row in read_manifest(manifest, "generate"):
        if os.path.exists(row.output):
            assert errors(row.output) == [], row.id
            layers = json.loads(open(row.output.rsplit(".", 1)[0] + ".batch.json").read())["layers"]
            assert all(errors(layer) == [] for layer in layers[1:]), row.id


# --------------------------------------------------------------------------- manifests


def test_csv_and_jsonl_give_the_same_rows(tmp_path):
    write_jsonl(tmp_path / "a.jsonl", [
        {"input": "in/a.json", "output": "out/a.usda", "goal": ['0,0,0,0,"walk, then stop"', "1,1,0,90"],
         "cell": 0.1, "trust_pickle": False}])
    (tmp_path / "a.csv").write_text('input,output,goal,cell,trust_pickle,format\n'
                                    'in/a.json,out/a.usda,"0,0,0,0,""walk, then stop"" | 1,1,0,90",0.1,no,\n')
    a, b = read_manifest(tmp_path / "a.jsonl", "convert"), read_manifest(tmp_path / "a.csv", "convert")
    assert [(r.input, r.output, r.options) for r in a] == [(r.input, r.output, r.options) for r in b]
    assert a[0].input == str(tmp_path / "in" / "a.json")  # relative to the manifest's folder
    assert a[0].options == {"goal": ['0,0,0,0,"walk, then stop"', "1,1,0,90"], "cell": 0.1, "trust_pickle": False}
    assert a[0].id == "1" and b[0].id == "2"  # the line number


@pytest.mark.parametrize("text, needle", [
    ('{"input": "a.usda", "output": "b.usda", "sampels": 2}', "unknown column 'sampels'"),
    ('{"input": "a.usda"}', "no 'output'"),
    ('{"input": "a.usda", "output": "b.usda", "steps": "five"}', "steps: expected a whole number"),
    ('{"input": "a.usda", "output": "b.usda", "steps": 5}', "steps: ddpm takes every step of the model's schedule"),
    ('{"input": "a.usda", "output": "b.usda", "sampler": "euler"}', "sampler: expected ddpm or ddim"),
    ('{"input": "a.usda", "output": "b.txt"}', "output must end in"),
    ('{"input": "a.usda", "output": "a.usda"}', "output is the input"),
    ('{"input": "a.usda", "output": "b.usda"}\n{"input": "c.usda", "output": "b.usdc"}', "writes the same output as"),
    ('{"input": "a.usda", "output": "b.usda"', "not valid JSON"),
    ("", "the manifest has no rows"),
])
def test_bad_manifest_is_one_line_naming_file_and_line(tmp_path, cli, text, needle):
    path = tmp_path / "jobs.jsonl"
    path.write_text(text)
    with pytest.raises(InputError, match=needle) as info:
        read_manifest(path, "generate")
    assert info.value.where.startswith(str(path))
    r = cli("batch", "generate", path)
    assert r.exit_code == 2 and r.output.count("\n") == 1 and r.output.startswith(f"error: {path}")


def test_ray_engine_without_ray_is_bad_input(tmp_path, cli, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("no ray here")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    path = write_jsonl(tmp_path / "jobs.jsonl", [{"input": "a.usda", "output": "b.usda"}])
    r = cli("batch", "generate", path, "--engine", "ray")
    assert r.exit_code == 2 and "pip install 'scenic-usd[ray]'" in r.output


def test_batch_help_has_examples(cli):
    for args in (["batch"], ["batch", "generate"], ["batch", "convert"]):
        assert "Example:" in cli(*args, "--help").output


# --------------------------------------------------------------------------- local engine


def test_local_generate_reports_failed_row_and_rerun_finishes_it(generate_jobs, cli):
    results = generate_jobs.with_name("shots.results.jsonl")
    r = cli("batch", "generate", generate_jobs, "--engine", "local", "--workers", "2")
    assert r.exit_code == 1
    assert "6 rows: 5 done, 0 skipped, 1 failed" in r.output
    assert "failed: late: " in r.output and "late.usda: no such stage" in r.output
    got = statuses(results)
    assert got.pop("late") == "failed" and set(got.values()) == {"done"}
    workers = {json.loads(line)["worker"] for line in results.read_text().splitlines()}
    assert len(workers) <= 2  # the pool's processes, not one per row
    check_generated(generate_jobs)

    shutil.copy(SAMPLES / "flat.usda", generate_jobs.with_name("late.usda"))  # fix the failed row
    r = cli("batch", "generate", generate_jobs, "--workers", "2")
    assert r.exit_code == 0, r.output
    assert "6 rows: 1 done, 5 skipped, 0 failed" in r.output
    assert statuses(results) == {**dict.fromkeys(got, "skipped"), "late": "done"}
    check_generated(generate_jobs)


def test_local_convert_batch_is_idempotent(tmp_path):
    specs = sorted((SAMPLES / "specs").glob("*.json"))
    (tmp_path / "scenes.csv").write_text("id,input,output,goal,start\n" + "".join(
        f'{p.stem},{p},out/{p.stem}.usda,"0.5,0,0,0,a person walks forward",\n' for p in specs))
    manifest = tmp_path / "scenes.csv"
    first = run_batch("convert", manifest, LocalEngine(2), progress=False)
    assert first.counts == {"done": len(specs), "skipped": 0, "failed": 0}
    for p in specs:
        out = tmp_path / "out" / f"{p.stem}.usda"
        assert errors(out) == []
        assert [g.text for g in read_goals(Usd.Stage.Open(str(out)))] == ["a person walks forward"]
    again = run_batch("convert", manifest, LocalEngine(2), results=tmp_path / "again.jsonl", progress=False)
    assert again.counts == {"done": 0, "skipped": len(specs), "failed": 0}
    assert (tmp_path / "again.jsonl").is_file() and again.rows_per_minute > 0


def crash_on_row_2(row):
    """A task whose worker process dies on the row with id 2."""
    if row.id == "2":
        os._exit(3)
    return result(row, "done")


def _rows(tmp_path, n=5):
    return read_manifest(write_jsonl(tmp_path / "rows.jsonl", [
        {"input": f"in{i}.usda", "output": f"out{i}.usda"} for i in range(n)]), "generate")


def test_local_worker_crash_costs_only_its_row(tmp_path):
    got = {r["id"]: r for r in LocalEngine(2).map(crash_on_row_2, _rows(tmp_path))}
    assert sorted(got) == ["1", "2", "3", "4", "5"]
    assert got.pop("2")["error"] == WORKER_DIED
    assert {r["status"] for r in got.values()} == {"done"}


# --------------------------------------------------------------------------- ray engine


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    import sys

    # Ray's workers cannot import this test module: send crash_on_row_2 by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # never a running cluster
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_generate_and_rerun(local_ray, generate_jobs):
    first = run_batch("generate", generate_jobs, RayEngine(workers=2), progress=False)
    assert first.counts == {"done": 5, "skipped": 0, "failed": 1}
    assert "no such stage" in first.failures[0]["error"]
    check_generated(generate_jobs)
    shutil.copy(SAMPLES / "flat.usda", generate_jobs.with_name("late.usda"))
    again = run_batch("generate", generate_jobs, RayEngine(workers=2), progress=False)
    assert again.counts == {"done": 1, "skipped": 5, "failed": 0}
    check_generated(generate_jobs)


def test_ray_worker_crash_costs_only_its_row(local_ray, tmp_path):
    got = {r["id"]: r for r in RayEngine(workers=2).map(crash_on_row_2, _rows(tmp_path))}
    assert got.pop("2")["error"] == WORKER_DIED
    assert sorted(got) == ["1", "3", "4", "5"] and {r["status"] for r in got.values()} == {"done"}
