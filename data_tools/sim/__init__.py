"""The procedural lunar RGB-D simulator behind `luseg simulate`, bottom-up: scenes (the presets, read by luseg.yamlfile) ->
terrain -> craters, rocks -> landscape -> camera, trajectory -> render, shadows, photometry -> labels -> pipeline
-> writer, plan, pool -> simulate; bench_sim measures it. Below `luseg.config`: it imports only the foundation
and `luseg.data` (docs/architecture.md)."""
