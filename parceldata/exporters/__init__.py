"""Exporters: one module per format, each with ``export(root, out, **options) -> dict``."""
