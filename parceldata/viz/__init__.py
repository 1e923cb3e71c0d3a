"""Visualisation: rerun logging (:mod:`parceldata.viz.rerun_log`); imports rerun only when used."""
