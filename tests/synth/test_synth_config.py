"""Config loading: presets resolve, unknown keys and bad values are refused naming the key."""

from __future__ import annotations

import pytest
from parceldata.synth.config import PRESETS, GeneratorConfig, config_from_dict, config_to_dict, load_config

from parceldata.errors import ConfigError


def test_default_yaml_matches_the_dataclass_defaults():
    assert load_config() == GeneratorConfig()
    assert load_config("default") == GeneratorConfig()


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_loads_and_round_trips(preset):
    cfg = load_config(preset)
    assert config_from_dict(config_to_dict(cfg)) == cfg


def test_condition_suites_set_what_they_name():
    assert load_config("dim").lighting.lumens == (450.0, 450.0)
    assert load_config("bright").lighting.lumens == (1600.0, 1600.0)
    assert load_config("tilt45").camera.tilt_deg == (45.0, 45.0)
    assert load_config("occlusion50").occlusion.target_degree == 0.5
    tiny = load_config("tiny")
    assert (tiny.image.width, tiny.image.height) == (160, 120) and tiny.parcels.count == (3, 5)


def test_overrides_dotted_and_nested():
    cfg = load_config("tiny", overrides={"pick.enabled": False, "image": {"width": 200}})
    assert cfg.pick.enabled is False and cfg.image.width == 200 and cfg.image.height == 120


@pytest.mark.parametrize("overrides, key", [
    ({"camera.tlt_deg": [0, 1]}, "camera.tlt_deg"),
    ({"nonsense": 1}, "nonsense"),
    ({"parcels.categories": {"crate": 1.0}}, "parcels.categories.crate"),
    ({"image.width": "wide"}, "image.width"),
    ({"camera.tilt_deg": [30.0, 10.0]}, "camera.tilt_deg"),
    ({"sensor.flying_pixel_prob": 1.5}, "sensor.flying_pixel_prob"),
    ({"pick.enabled": "yes"}, "pick.enabled"),
])
def test_bad_config_names_the_key(overrides, key):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=overrides)
    assert f"field '{key}'" in str(e.value)


def test_bad_file_names_file_and_key(tmp_path):
    f = tmp_path / "gen.yaml"
    f.write_text("physics:\n  max_settle_step: 10\n")
    with pytest.raises(ConfigError) as e:
        load_config(file=f)
    assert str(f) in str(e.value) and "physics.max_settle_step" in str(e.value)
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config("foggy")
