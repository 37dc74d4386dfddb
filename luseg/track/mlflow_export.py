"""A run folder -> one MLflow run, found again by its `luseg.run` tag and updated in place.

The MLflow run of a folder is the active run of experiment `luseg/<sweep>` whose tag `luseg.run` is
`<sweep>/<run_id>`. An export logs only what that run lacks: the params it does not hold, the metric
points at steps it has not seen, the tags and artifacts (overwritten), the status and end time; so a
second export of an unchanged folder changes nothing, and the live logging of a training and a later
`luseg track` meet in the same run. MLflow cannot change a param or remove a metric point, so when the
folder disagrees with its run (retrained with `--force`, moved so `data.root` changed, an epoch cut back
and redone) the old run is deleted and the folder exported afresh: still one run per folder.

Two processes exporting a new folder at once (a training's live logging and `luseg track`) may each
create a run; both then keep the earliest-created one, by (start time, MLflow id), and delete the other.
Local stores (`sqlite:///…`) keep artifacts beside the database in `mlartifacts/`, not in the working
directory; a tracking server (`http://…`) keeps them where it is configured to.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from luseg.errors import LusegError
from luseg.track.record import RunRecord

KEY_TAG = "luseg.run"
# MLflow's own limits on one log_batch call (mlflow.utils.validation).
MAX_PARAMS, MAX_TAGS, MAX_METRICS = 100, 100, 1000
INSTALL_HINT = "pip install -c constraints.txt -e '.[track]'"
# The MLflow UI opens an experiment of this kind on its training-runs table and charts, not on the
# GenAI (traces) overview that it shows for an experiment of unknown kind.
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}


def experiment_name(sweep: str) -> str:
    return f"luseg/{sweep}"


def local_artifact_root(uri: str) -> str | None:
    """`<database folder>/mlartifacts` as a file URI for a `sqlite:///` store; None for any other store."""
    if not uri.startswith("sqlite:///"):
        return None
    database = Path(uri[len("sqlite:///") :])
    return (database.resolve().parent / "mlartifacts").as_uri()


class MlflowExport:
    """Exports run records to the MLflow tracking store at `uri` (module docstring)."""

    def __init__(self, uri: str, experiment: str | None = None) -> None:
        try:
            from mlflow import MlflowClient
        except ImportError:
            raise LusegError(f"MLflow is not installed ({INSTALL_HINT})") from None
        # A tracking server that is down must cost seconds, not the minutes of MLflow's default
        # retries; a user's own setting of these wins.
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "20")
        if uri.startswith("sqlite:///"):
            Path(uri[len("sqlite:///") :]).resolve().parent.mkdir(parents=True, exist_ok=True)
        self.uri, self.experiment = uri, experiment
        self.client = MlflowClient(tracking_uri=uri)
        self._experiments: dict[str, str] = {}

    def export(self, record: RunRecord) -> tuple[str, str]:
        """Bring the MLflow run of `record` up to date; (MLflow run id, what happened: created |
        updated | unchanged | replaced)."""
        experiment_id = self.experiment_id(self.experiment or experiment_name(record.sweep))
        run = self.find(experiment_id, record.key)
        outcome = "created"
        if run is not None:
            logged = {key: self._history(run, key) for key in run.data.metrics}
            outcome = "updated" if agrees(run.data.params, logged, record) else "replaced"
            if outcome == "replaced":
                self.client.delete_run(run.info.run_id)
                run = None
        if run is None:
            run, logged = self._create(experiment_id, record), {}
        changed = self._log(run, record, logged)
        changed = self._finish(run, record) or changed
        return run.info.run_id, "unchanged" if outcome == "updated" and not changed else outcome

    # --- finding the run ---------------------------------------------------------------------------

    def experiment_id(self, name: str) -> str:
        if name not in self._experiments:
            self._experiments[name] = self._experiment_id(name)
        return self._experiments[name]

    def _experiment_id(self, name: str) -> str:
        from mlflow.exceptions import MlflowException

        found = self.client.get_experiment_by_name(name)
        if found is None:
            try:
                return self.client.create_experiment(
                    name, artifact_location=local_artifact_root(self.uri), tags=EXPERIMENT_TAGS
                )
            except MlflowException:  # created by another process since: use that one
                found = self.client.get_experiment_by_name(name)
                if found is None:
                    raise
        if found.lifecycle_stage != "active":
            raise LusegError(
                f"MLflow experiment {name!r} at {self.uri} is deleted: restore it in MLflow "
                "(`mlflow experiments restore`) or pass --experiment NAME"
            )
        return found.experiment_id

    def find(self, experiment_id: str, key: str) -> Any | None:
        """The one active run tagged `luseg.run = key`; extra ones (a creation race) are deleted."""
        runs = self.runs(experiment_id, key)
        for extra in runs[1:]:
            self.client.delete_run(extra.info.run_id)
        return runs[0] if runs else None

    def runs(self, experiment_id: str, key: str) -> list[Any]:
        """Active runs tagged `luseg.run = key`, earliest created first."""
        from mlflow.entities import ViewType

        found = self.client.search_runs(
            [experiment_id], filter_string=f"tags.`{KEY_TAG}` = '{key}'", run_view_type=ViewType.ACTIVE_ONLY,
            max_results=100,
        )  # fmt: skip
        return sorted(found, key=lambda r: (r.info.start_time or 0, r.info.run_id))

    def _create(self, experiment_id: str, record: RunRecord) -> Any:
        self.client.create_run(
            experiment_id, start_time=record.start_ms, tags={KEY_TAG: record.key}, run_name=record.name
        )
        # Re-read, so that of two processes creating at once both keep the same one (module docstring).
        return self.find(experiment_id, record.key)

    # --- comparing and logging ---------------------------------------------------------------------

    def _history(self, run: Any, key: str) -> dict[int, float]:
        """Step -> value of metric `key` in `run` (a step logged twice with two values is kept as NaN,
        which equals nothing, so the run counts as disagreeing)."""
        out: dict[int, float] = {}
        for m in self.client.get_metric_history(run.info.run_id, key):
            out[m.step] = m.value if out.get(m.step, m.value) == m.value else float("nan")
        return out

    def _log(self, run: Any, record: RunRecord, logged: dict[str, dict[int, float]]) -> bool:
        """Log the params, metric points and tags `run` lacks (`logged`: its metric histories); upload
        the artifacts. Whether anything new was logged."""
        from mlflow.entities import Metric, Param, RunTag

        run_id = run.info.run_id
        params = [Param(k, v) for k, v in sorted(record.params.items()) if k not in run.data.params]
        metrics = []
        for key, points in sorted(record.metrics.items()):
            seen = logged.get(key, {})
            metrics += [Metric(key, p.value, p.timestamp, p.step) for p in points if p.step not in seen]
        tags = {
            **record.tags,
            "mlflow.runName": record.name,
            "mlflow.source.name": str(record.path.resolve()),
        }
        if "git_commit" in record.tags:
            tags["mlflow.source.git.commit"] = record.tags["git_commit"]
        new_tags = [RunTag(k, v) for k, v in sorted(tags.items()) if run.data.tags.get(k) != v]
        for chunk in _chunks(params, MAX_PARAMS):
            self.client.log_batch(run_id, params=chunk)
        for chunk in _chunks(new_tags, MAX_TAGS):
            self.client.log_batch(run_id, tags=chunk)
        for chunk in _chunks(metrics, MAX_METRICS):
            self.client.log_batch(run_id, metrics=chunk)
        for path, folder in record.artifacts:
            self.client.log_artifact(run_id, str(path), artifact_path=None if folder == "." else folder)
        return bool(params or metrics or new_tags)

    def _finish(self, run: Any, record: RunRecord) -> bool:
        """Set the run's status and end time as the folder tells them; whether they changed."""
        info = run.info
        if record.status == "RUNNING":
            if info.status == "RUNNING":
                return False
            self.client.update_run(info.run_id, status="RUNNING")
        elif info.status != record.status or info.end_time != record.end_ms:
            self.client.set_terminated(info.run_id, status=record.status, end_time=record.end_ms)
        else:
            return False
        return True


def agrees(params: dict[str, str], logged: dict[str, dict[int, float]], record: RunRecord) -> bool:
    """Whether an MLflow run holding `params` and metric histories `logged` (key -> step -> value) is
    a part of `record`: no param with another value or absent from the folder, no metric point the
    folder does not have at that step with that value."""
    if set(params) - set(record.params) or any(record.params[k] != v for k, v in params.items()):
        return False
    for key, history in logged.items():
        folder = {p.step: p.value for p in record.metrics.get(key, [])}
        if any(folder.get(step) != value for step, value in history.items()):
            return False
    return True


def _chunks(items: Sequence[Any], size: int) -> Iterator[list[Any]]:
    for start in range(0, len(items), size):
        yield list(items[start : start + size])
