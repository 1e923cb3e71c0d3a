"""One reader (and writer, where this package writes the file) per on-disk format, the way bop_toolkit
keeps one ``inout.py``. ``datasets/README.md`` specifies every format.

- :mod:`parceldata.io`: datasets (``dataset.json``, scenes, images), atomic writes, safe paths;
- :mod:`.manifest`: the one builder of ``dataset.json`` (synth, import, split, merge, toy data);
- :mod:`.predictions`: COCO results with ParcelData's extension fields, and region PNGs;
- :mod:`.picklog`: the closed-loop pick test's log;
- :mod:`.latency`: latency records;
- :mod:`.camerafile`: intrinsics and ``T_world_cam`` files given to the importers.

Every reader raises :class:`parceldata.errors.FormatError` naming the file and the field.
"""
