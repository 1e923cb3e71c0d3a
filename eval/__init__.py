"""Evaluation: metrics as pure functions, grasp pose from depth, sorting-order strategies, and the
logic behind `parceldata evaluate`."""
