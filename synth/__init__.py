"""Synthetic data: the scene spec as plain data, the parcel asset factory, the PyBullet adapter,
sensor models, ground-truth labelling and the generation runners."""
