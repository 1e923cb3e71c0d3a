"""ParcelData: labelled RGB-D data, reference models and benchmarks for suction picking of
stacked express parcels. Importing this package has no side effects."""

__version__ = "0.1.0"
