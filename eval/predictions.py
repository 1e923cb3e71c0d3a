"""Compatibility: the predictions reader lives in :mod:`parceldata.formats.predictions` (one reader per
on-disk format, in the core, so that the viewer and ``prelabel`` use it too)."""

from parceldata.formats.predictions import (
    GRASP_KEYS,
    N_KEYPOINTS,
    OPTIONAL,
    REGION_VALUES,
    REQUIRED,
    read_predictions,
    read_region_prediction,
    region_prediction_paths,
    rle_bytes,
    rle_run_lengths,
    validate_predictions,
)

__all__ = ["GRASP_KEYS", "N_KEYPOINTS", "OPTIONAL", "REGION_VALUES", "REQUIRED", "read_predictions",
           "read_region_prediction", "region_prediction_paths", "rle_bytes", "rle_run_lengths",
           "validate_predictions"]
