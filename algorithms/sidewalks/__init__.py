"""Sidewalk segmentation (issue 18): per-frame masks, their projection and fusion into the map, evaluation."""
