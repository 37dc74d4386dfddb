"""Evaluation of trained runs: confusion counts per split and scene, eval files, single-frame prediction."""
