"""The tracker view of run folders (luseg.track): the reader, the MLflow agreement rule, live logging.

No server and no tracker package is needed here: the record is read from the fixture run folders, the
rule that decides "update in place" or "replace" is pure, and live logging is checked with a real
tiny training whose trackers cannot work (an unknown MLflow scheme, a TensorBoard folder that is a
file) whether or not mlflow and tensorboard are installed. `nox -s trackers` checks the real exports
through the MLflow and TensorBoard servers.
"""

from __future__ import annotations

import io
import json
import shutil
from datetime import datetime
from pathlib import Path

import pytest
import yaml
from test_train import setup as setup  # a fixture, used by name below
from test_train import tiny_config

from luseg.cli import main
from luseg.errors import LusegError
from luseg.runs import Run, run_id, run_lock
from luseg.track.live import LiveTracking, Target, targets
from luseg.track.mlflow_export import agrees, local_artifact_root
from luseg.track.record import Point, find_runs, flatten, read_record, run_status, runs_root
from luseg.training.trainer import train

FIXTURES = Path(__file__).parent / "fixtures" / "runs"
LUSEG = "main/luseg-59e0b7c4a3"  # a finished fixture run (3 epochs, manifest label "LuSeg")
STOPPED = "main/clft-8f61f18753"  # a fixture run without DONE


@pytest.fixture
def runs(tmp_path) -> Path:
    shutil.copytree(FIXTURES, tmp_path / "runs")
    return tmp_path / "runs"


def _ms(text: str) -> int:
    return int(datetime.strptime(text, "%Y-%m-%dT%H:%M:%S%z").timestamp() * 1000)


# --- the reader ------------------------------------------------------------------------------------


def test_flatten_gives_dotted_keys_and_json_values():
    cfg = {"seed": 0, "data": {"size": [64, 96], "root": "data/x", "limit": None}, "train": {"det": True}}
    assert flatten(cfg) == {
        "seed": "0", "data.size": "[64, 96]", "data.root": "data/x", "data.limit": "null", "train.det": "true",
    }  # fmt: skip


def test_record_of_a_finished_run(runs):
    run = Run(runs / LUSEG)
    record = read_record(run)
    lines = run.read_metrics()
    cfg = yaml.safe_load(run.config.read_text())

    assert record.key == LUSEG and record.status == "FINISHED" and record.name == "LuSeg s0"
    assert record.params == flatten(cfg) and record.params["train.epochs"] == "3"
    val = record.metrics["val/mIoU"]
    assert [(p.step, p.value) for p in val] == [(r["epoch"], r["val"]["mIoU"]) for r in lines]
    assert [p.value for p in record.metrics["loss/total"]] == [r["loss"]["total"] for r in lines]
    assert [p.value for p in record.metrics["lr"]] == [0.01, 0.0095, 0.009025]
    assert [p.value for p in record.metrics["images_per_s"]] == [4.0, 4.0, 4.0]
    assert [p.value for p in record.metrics["seconds/train"]] == [2.0, 2.0, 2.0]
    # time = env.json's start + each epoch's train and validation seconds (2.0 + 0.5), never the clock
    start = _ms("2025-06-02T10:00:00+0000")
    assert record.start_ms == start and [p.timestamp for p in val] == [
        start + 2500,
        start + 5000,
        start + 7500,
    ]

    test = json.loads(run.eval_json("test").read_text())
    assert record.metrics["eval/test/mIoU"] == [
        Point(test["checkpoint_epoch"], test["metrics"]["mIoU"], start + 7500)
    ]
    assert record.end_ms == _ms(run.done.read_text().strip())

    tags = record.tags
    assert tags["luseg.run"] == LUSEG and tags["run_id"] == "luseg-59e0b7c4a3" and tags["sweep"] == "main"
    assert (tags["model"], tags["label"], tags["seed"], tags["profile"]) == ("luseg", "LuSeg", "0", "smoke")
    assert tags["dataset"] == "LunarSeg-sim" and tags["teacher"] == "luseg_rgb-fdf57c2a2b"
    assert tags["git_commit"] == "0" * 40 and tags["hardware"] == "x86_64, cpu, 2 threads"
    assert [(f.name, folder) for f, folder in record.artifacts] == [
        ("config.yaml", "."),
        ("test.json", "eval"),
    ]


def test_overlay_pngs_are_artifacts_and_checkpoints_are_not(runs):
    run = Run(runs / LUSEG)
    (run.path / "viz").mkdir()
    (run.path / "viz" / "overlay.png").write_bytes(b"png")
    (run.path / "checkpoints").mkdir()
    (run.path / "checkpoints" / "weights.png").write_bytes(b"not an overlay")
    assert ("overlay.png", "viz") in [(f.name, d) for f, d in read_record(run).artifacts]
    assert "weights.png" not in [f.name for f, _ in read_record(run).artifacts]


def test_unfinished_runs_are_found_and_told_apart(runs):
    found = [f"{r.path.parent.name}/{r.path.name}" for r in find_runs(runs)]
    assert STOPPED in found and LUSEG in found and len(found) == len(list(runs.glob("*/*/config.yaml")))
    assert [r.path for r in find_runs(runs / "main")] == [
        r.path for r in find_runs(runs) if r.path.parent.name == "main"
    ]
    stopped = Run(runs / STOPPED)
    assert run_status(stopped) == "KILLED"
    with run_lock(stopped.path):  # held by this process, as a training holds it
        assert run_status(stopped) == "RUNNING" and read_record(stopped).status == "RUNNING"
    assert run_status(stopped) == "KILLED"


def test_a_manifest_names_its_rows_and_the_runs_root_is_found(runs):
    manifest = runs / "main" / "sweep-smoke.json"
    rows = json.loads(manifest.read_text())["rows"]
    assert sorted(r.path.name for r in find_runs(manifest)) == sorted(r["run_id"] for r in rows)
    for path in (runs, runs / "main", runs / LUSEG, manifest):
        assert runs_root(path) == runs.resolve()


def test_bad_paths_are_one_line_errors(runs, tmp_path, capsys):
    with pytest.raises(LusegError, match="no such run folder"):
        find_runs(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LusegError, match="no run folders in it"):
        find_runs(tmp_path / "empty")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(LusegError, match=r"list\.json: expected a JSON object"):
        find_runs(tmp_path / "list.json")
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(LusegError, match=r"other\.json: not a sweep manifest"):
        find_runs(tmp_path / "other.json")
    assert main(["track", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "no such run folder" in err and len(err.splitlines()) == 1


def test_local_stores_keep_artifacts_beside_the_database(tmp_path):
    assert (
        local_artifact_root(f"sqlite:///{tmp_path}/runs/mlflow.db")
        == (tmp_path / "runs" / "mlartifacts").as_uri()
    )
    assert local_artifact_root("http://127.0.0.1:5000") is None


# --- when an MLflow run is updated in place, and when it is replaced -------------------------------


def test_an_mlflow_run_agrees_with_its_folder_until_the_folder_changes(runs):
    record = read_record(Run(runs / LUSEG))
    curve = {p.step: p.value for p in record.metrics["val/mIoU"]}
    assert agrees({}, {}, record)  # a new run: everything is to be logged
    assert agrees(dict(record.params), {"val/mIoU": curve}, record)
    assert agrees(dict(record.params), {"val/mIoU": {1: curve[1]}}, record)  # a live run, epochs to come
    assert not agrees({**record.params, "train.epochs": "5"}, {}, record)  # retrained with another value
    assert not agrees({**record.params, "gone": "1"}, {}, record)  # a key the folder no longer has
    assert not agrees(dict(record.params), {"val/mIoU": {**curve, 1: 0.9}}, record)  # --force, new values
    assert not agrees(dict(record.params), {"val/mIoU": {**curve, 4: 0.5}}, record)  # an epoch cut back
    assert not agrees(dict(record.params), {"val/old": {1: 0.1}}, record)


# --- live logging ----------------------------------------------------------------------------------


def test_the_config_or_the_environment_asks_for_live_logging():
    cfg = {"train": {"track": {"tensorboard": "tb"}}}
    assert [t.name for t in targets({"train": {}}, {})] == []
    assert [t.name for t in targets({"train": {}}, {"MLFLOW_TRACKING_URI": "sqlite:///m.db"})] == [
        "MLflow at sqlite:///m.db"
    ]
    assert [t.name for t in targets(cfg, {})] == ["TensorBoard in tb"]
    both = {"train": {"track": {"mlflow": "http://h:1"}}}
    assert [t.name for t in targets(both, {"MLFLOW_TRACKING_URI": "x"})] == ["MLflow at http://h:1"]


def test_the_track_keys_are_checked_and_never_change_a_run_id(setup):
    experiments, _ = setup
    plain = tiny_config(experiments)
    logged = tiny_config(experiments, train={"track": {"mlflow": "sqlite:///m.db", "tensorboard": "tb"}})
    assert run_id(logged) == run_id(plain)
    with pytest.raises(LusegError, match=r"train\.track\.mlflow: expected a string"):
        tiny_config(experiments, train={"track": {"mlflow": 5}})
    with pytest.raises(LusegError, match=r"unknown config key 'train\.track\.wandb'"):
        tiny_config(experiments, train={"track": {"wandb": "x"}})


class Recorder:
    def __init__(self) -> None:
        self.records: list = []

    def export(self, record) -> None:
        self.records.append(record)


def test_a_failing_tracker_warns_once_and_the_others_go_on(runs):
    err, good = io.StringIO(), Recorder()

    def down():
        raise ConnectionError("connection refused\nsecond line")

    live = LiveTracking(Run(runs / LUSEG), [Target("MLflow at x", down), Target("TB", lambda: good)], err)
    live.update("KILLED")  # nothing was exported yet: a status alone is not sent
    assert good.records == [] and err.getvalue() == ""
    for _ in range(3):
        live.update()
    live.update("FAILED")
    assert err.getvalue().count("\n") == 1
    assert err.getvalue().startswith(
        "warning: live logging to MLflow at x is off for this run (connection refused)"
    )
    assert [r.status for r in good.records] == ["FINISHED", "FINISHED", "FINISHED", "FAILED"]


def test_a_training_whose_trackers_cannot_work_finishes_with_one_warning_each(setup, tmp_path, capsys):
    experiments, _ = setup
    (tmp_path / "a-file").write_text("not a folder")
    cfg = tiny_config(
        experiments, train={"track": {"mlflow": "nosuchscheme://x", "tensorboard": str(tmp_path / "a-file")}}
    )
    run = Run(train(cfg, tmp_path / "runs" / "sweep" / "tiny", experiments=experiments))
    assert run.is_done() and len(run.read_metrics()) == 3
    err = capsys.readouterr().err
    assert err.count("warning: live logging to MLflow at nosuchscheme://x is off") == 1
    assert err.count(f"warning: live logging to TensorBoard in {tmp_path / 'a-file'} is off") == 1
