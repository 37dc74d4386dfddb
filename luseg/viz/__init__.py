"""The viewer layer: `luseg view` shows every model of a run or sweep side by side in rerun (a run's
own recording is its `viz.rrd`), and draws the overlay sheet.

Read bottom-up, each module one step of the view:
  selection   which finished runs to show, one per variant, in the paper's order, and their labels
  frames      runs -> the shown test frames (display size) and each model's predictions on them
  error_map   how a prediction differs from the ground truth on one frame (error classes, mIoU)
  rerun_log   the rerun 0.41 recording: entity layout, blueprint, frames, training curves, .rrd file
  sheet       the overlay sheet PNG (a picture for the README)
  cli         `luseg view`: the pipeline above behind one function and its command line
"""
