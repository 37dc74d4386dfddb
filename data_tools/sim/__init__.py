"""The procedural lunar RGB-D simulator behind `luseg simulate` (specs/simulator.md), bottom-up: terrain ->
craters, rocks -> landscape -> camera, trajectory -> render, shadows, photometry -> labels -> pipeline -> writer."""
