"""The tracker check behind `nox -s trackers`: a CI tool, not part of the `luseg` package.

    python tools/track_check.py WORK

In WORK (made afresh): the suite's fixture sweeps (tests/fixtures/runs, finished runs and one stopped
one) plus two tiny real trainings in sweep `live`: one logging live to an MLflow sqlite store (through
MLFLOW_TRACKING_URI) and to TensorBoard (`train.track.tensorboard`), one whose MLflow server is down
(a closed port), which must finish anyway with exactly one warning line. Then `luseg track` twice into
the same store and log folder, `mlflow server` and `tensorboard` on free loopback ports, and through
their HTTP APIs:
- MLflow (`experiments/search`, `runs/search`): exactly one active run per run folder, by its
  `luseg.run` tag, with the folder's status; `metrics/get-history` of `val/mIoU` equal to metrics.jsonl
  (step = epoch, exact values); params from config.yaml; eval/test.json served back as an artifact;
- TensorBoard (`/data/runs`, `/data/plugin/scalars/scalars`): one run per folder, and the same curve
  (float32, as TensorBoard stores scalars).
The servers are stopped whatever happens (tools/servers.py). Exits non-zero on the first failed check.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import numpy as np
from servers import HOST, free_port, get_json, server

from luseg.data.toy import write_toy_dataset
from luseg.runs import Run

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures" / "runs"
LIVE = "live/luseg_rgb"  # the live-logged training, `<sweep>/<run folder>`
DOWN = "live/luseg_rgb_down"  # the one whose tracker is down


def fail(message: str) -> None:
    raise SystemExit(f"track check failed: {message}")


def luseg(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run `luseg ARGS` (this interpreter's), its output captured; a non-zero exit fails the check."""
    cmd = [sys.executable, "-m", "luseg.cli", *args]
    done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    if done.returncode != 0:
        fail(
            f"`luseg {' '.join(args)}` exited {done.returncode}:\n{done.stdout[-2000:]}{done.stderr[-3000:]}"
        )
    return done


def train(out: Path, data: Path, *settings: str, env: dict[str, str] | None = None) -> str:
    """A 2-epoch luseg_rgb smoke training at 32x32 into `out`; its stderr."""
    args = ["--model", "luseg_rgb", "--profile", "smoke", "--data", str(data), "--out", str(out)]
    sets = ["train.epochs=2", "data.size=[32,32]", "threads=1", *settings]
    return luseg("train", *args, "--set", *sets, env=env).stderr


def folders(runs: Path) -> dict[str, Run]:
    """`<sweep>/<run_id>` -> run, for every run folder under `runs`."""
    return {
        f"{p.parent.parent.name}/{p.parent.name}": Run(p.parent) for p in sorted(runs.glob("*/*/config.yaml"))
    }


def curve(run: Run) -> list[tuple[int, float]]:
    return [(int(r["epoch"]), float(r["val"]["mIoU"])) for r in run.read_metrics()]


# --- the trainings ---------------------------------------------------------------------------------


def trainings(work: Path, runs: Path, store: str, tensorboard: Path) -> None:
    data = write_toy_dataset(work / "toy", size=(32, 32))
    start = time.perf_counter()
    train(runs / LIVE, data, f"train.track.tensorboard={tensorboard}", env={"MLFLOW_TRACKING_URI": store})
    print(f"live-logged training: {time.perf_counter() - start:.0f} s")
    check_live_store(store, runs / LIVE)

    start = time.perf_counter()
    down = f"http://{HOST}:{free_port()}"  # nothing listens there
    stderr = train(runs / DOWN, data, "train.epochs=1", f"train.track.mlflow={down}")
    warnings = [line for line in stderr.splitlines() if "warning: live logging to MLflow" in line]
    if len(warnings) != 1 or not Run(runs / DOWN).is_done():
        fail(f"tracker down: expected DONE and one warning line, got {warnings!r}:\n{stderr[-2000:]}")
    print(f"training with its tracker down: {time.perf_counter() - start:.0f} s, done, one warning line")


def check_live_store(store: str, run_path: Path) -> None:
    """Right after the live-logged training, before any export: its one MLflow run holds the curve."""
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=store)
    key = f"{run_path.parent.name}/{run_path.name}"
    found = [
        r
        for e in client.search_experiments()
        for r in client.search_runs([e.experiment_id], filter_string=f"tags.`luseg.run` = '{key}'")
    ]
    if len(found) != 1 or found[0].info.status != "FINISHED":
        fail(f"live logging: {len(found)} MLflow runs for {key} ({[r.info.status for r in found]})")
    history = [(m.step, m.value) for m in client.get_metric_history(found[0].info.run_id, "val/mIoU")]
    if sorted(history) != curve(Run(run_path)):
        fail(f"live logging: val/mIoU {sorted(history)} != metrics.jsonl {curve(Run(run_path))}")
    print(f"live logging: 1 MLflow run for {key}, {len(history)} epochs of val/mIoU, FINISHED")


# --- MLflow through its REST API -------------------------------------------------------------------


def mlflow_runs(api: str) -> list[dict]:
    experiments = get_json(f"{api}/experiments/search", {"max_results": 1000}).get("experiments", [])
    body = {"experiment_ids": [e["experiment_id"] for e in experiments], "max_results": 1000}
    runs, token = [], None
    while True:
        page = get_json(f"{api}/runs/search", {**body, **({"page_token": token} if token else {})})
        runs += page.get("runs", [])
        token = page.get("next_page_token")
        if not token:
            return runs


def check_mlflow(url: str, expected: dict[str, Run]) -> None:
    api = f"{url}/api/2.0/mlflow"
    runs = mlflow_runs(api)
    by_key: dict[str, list[dict]] = collections.defaultdict(list)
    for r in runs:
        tags = {t["key"]: t["value"] for t in r["data"].get("tags", [])}
        by_key[tags.get("luseg.run", "")].append(r)
    counts = {k: len(v) for k, v in by_key.items()}
    if counts != dict.fromkeys(expected, 1):
        fail(f"MLflow: runs per folder {counts}, expected one for each of {sorted(expected)}")
    for key, run in expected.items():
        status = by_key[key][0]["info"]["status"]
        if status != ("FINISHED" if run.is_done() else "KILLED"):
            fail(f"MLflow: {key} has status {status}")
    for key in (LIVE, "main/luseg-59e0b7c4a3"):
        info = by_key[key][0]["info"]
        query = urllib.parse.urlencode({"run_id": info["run_id"], "metric_key": "val/mIoU"})
        history = get_json(f"{api}/metrics/get-history?{query}")["metrics"]
        got = sorted((int(m["step"]), float(m["value"])) for m in history)
        if got != curve(expected[key]):
            fail(f"MLflow: {key} val/mIoU {got} != metrics.jsonl {curve(expected[key])}")
    live = by_key[LIVE][0]
    params = {p["key"]: p["value"] for p in live["data"]["params"]}
    if params.get("train.epochs") != "2" or params.get("data.size") != "[32, 32]":
        fail(f"MLflow: {LIVE} params {params}")
    query = urllib.parse.urlencode({"run_uuid": live["info"]["run_id"], "path": "eval/test.json"})
    served = get_json(f"{url}/get-artifact?{query}")
    if served != json.loads(expected[LIVE].eval_json("test").read_text()):
        fail(f"MLflow: {LIVE} artifact eval/test.json differs from the run folder's")
    print(
        f"MLflow REST: {len(runs)} runs, one per run folder; val/mIoU equal to metrics.jsonl; artifacts served"
    )


# --- TensorBoard through its HTTP API --------------------------------------------------------------


def check_tensorboard(url: str, expected: dict[str, Run], timeout: float = 90.0) -> None:
    want = [(step, float(np.float32(v))) for step, v in curve(expected[LIVE])]
    query = urllib.parse.urlencode({"run": LIVE, "tag": "val/mIoU"})
    deadline = time.monotonic() + timeout
    while True:  # TensorBoard reads the event files in the background after it starts serving
        names = set(get_json(f"{url}/data/runs"))
        got = [(int(step), float(v)) for _, step, v in get_json(f"{url}/data/plugin/scalars/scalars?{query}")]
        if (names == set(expected) and got == want) or time.monotonic() > deadline:
            break
        time.sleep(1)
    if names != set(expected):
        fail(f"TensorBoard: runs {sorted(names)}, expected {sorted(expected)}")
    if got != want:
        fail(f"TensorBoard: {LIVE} val/mIoU {got} != metrics.jsonl (float32) {want}")
    print(f"TensorBoard HTTP: {len(names)} runs, one per run folder; val/mIoU equal to metrics.jsonl")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("work", type=Path)
    work = parser.parse_args().work.resolve()
    shutil.rmtree(work, ignore_errors=True)
    runs, tensorboard = work / "runs", work / "tensorboard"
    store = f"sqlite:///{work / 'mlflow.db'}"
    shutil.copytree(FIXTURES, runs)
    trainings(work, runs, store, tensorboard)

    expected = folders(runs)
    for attempt in (1, 2):
        start = time.perf_counter()
        out = luseg("track", str(runs), "--mlflow", store, "--tensorboard", str(tensorboard)).stdout
        lines = [line for line in out.splitlines() if ": MLflow " in line]
        if len(lines) != len(expected) or (attempt == 2 and not all("unchanged" in x for x in lines)):
            fail(f"luseg track (export {attempt}):\n{out}")
        print(f"luseg track, export {attempt}: {len(lines)} runs, {time.perf_counter() - start:.0f} s")

    bins = Path(sys.executable).parent
    port = free_port()
    mlflow_cmd = [str(bins / "mlflow"), "server", "--backend-store-uri", store, "--host", HOST,
                  "--port", str(port), "--workers", "1"]  # fmt: skip
    tb_port = free_port()
    tb_cmd = [str(bins / "tensorboard"), "--logdir", str(tensorboard), "--host", HOST, "--port", str(tb_port)]
    with server(mlflow_cmd, f"http://{HOST}:{port}/health", work / "mlflow-server.log"):
        check_mlflow(f"http://{HOST}:{port}", expected)
    with server(tb_cmd, f"http://{HOST}:{tb_port}/data/runs", work / "tensorboard.log"):
        check_tensorboard(f"http://{HOST}:{tb_port}", expected)
    print("track check passed")


if __name__ == "__main__":
    main()
