"""Trackers as views of run folders: `luseg track` exports runs to MLflow and TensorBoard, and a
training logs to them live when its config or MLFLOW_TRACKING_URI asks. The run folder stays the
source of truth; every export is derived from it and can be redone.

Read bottom-up:
  record              one run folder -> params, per-epoch metric points, tags, artifacts, status
  mlflow_export       a record -> its one MLflow run (found by tag, updated in place)
  tensorboard_export  a record -> its TensorBoard run folder (rewritten)
  live                the trainer's per-epoch hook: the same exports, never stopping the training
  cli                 `luseg track`
"""
