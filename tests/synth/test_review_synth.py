"""Review of synth/: regression tests for defects found in the generator (one test per defect)."""

from __future__ import annotations

import numpy as np
import pytest
from parceldata.synth import assets
from parceldata.synth.config import load_config
from parceldata.synth.sim import Simulator
from parceldata.synth.testing import box_parcel as _box
from parceldata.synth.testing import camera_scene as _scene

from parceldata.errors import ConfigError


@pytest.mark.parametrize("kind", ["folder", "not_utf8"])
def test_unreadable_config_file_is_a_config_error(tmp_path, kind):
    """A --config that is a folder or not UTF-8 escaped as IsADirectoryError / UnicodeDecodeError."""
    path = tmp_path / "cfg.yaml"
    if kind == "folder":
        path.mkdir()
    else:
        path.write_bytes(b"\xff\xfeimage: {}\n")
    with pytest.raises(ConfigError) as e:
        load_config(file=path)
    assert str(path) in str(e.value)


def test_output_folder_that_cannot_be_made_is_a_parceldata_error(tmp_path, capsys):
    """--out under a plain file escaped as NotADirectoryError from mkdir; now one line, exit 1."""
    from parceldata.cli import main

    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "sub"
    assert main(["generate", "--out", str(out), "--scenes", "1", "--preset", "tiny"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(out) in err and "Traceback" not in err


def test_box_texture_tiles_land_on_their_faces(monkeypatch):
    """Tile k of a box's atlas belongs to face region k (+x, -x, +y, -y, +z, -z); the shipping label
    is drawn on tile 4, the +z face. The UVs ignored that v runs up the image, so the top face of
    an upright box showed tile 1 (the -x face's) and the labels of pallet boxes were on their sides."""
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (255, 0, 255), (0, 255, 255)]

    def atlas(tex, tiles, T, *, label_tiles):
        a = np.zeros((2 * T, 3 * T, 3), np.uint8)
        for k, c in enumerate(colours):
            r, cc = divmod(k, 3)
            a[r * T:(r + 1) * T, cc * T:(cc + 1) * T] = c
        return a

    monkeypatch.setattr(assets, "make_texture", atlas)
    spec = _scene([_box(7, (0.3, 0.2, 0.1), (0.02, -0.03, 0.05))])
    with Simulator(load_config("tiny").physics) as sim:
        sim.build(spec, texture_px=32)
        r = sim.render(spec.camera, None)
    top = r.rgb[r.instances == 7].astype(int)  # seen from straight above: only the +z face
    assert np.argmax(top.mean(axis=0) @ np.asarray(colours).T) == 4
