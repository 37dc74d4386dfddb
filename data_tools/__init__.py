"""Dataset tools: the procedural lunar RGB-D simulator (LunarSeg-sim), statistics, NPO sample import."""
