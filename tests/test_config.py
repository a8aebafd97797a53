import pytest

from rosam.config import Config, load_config, to_dict
from rosam.core.errors import ConfigError


def test_defaults_without_file():
    assert isinstance(load_config(None), Config)


def test_toml_overrides_and_keeps_other_defaults(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[run]\nrefine = false\n[sim]\nseed = 7\n")
    c = load_config(p)
    assert c.run.refine is False and c.sim.seed == 7
    assert c.run.progress == Config().run.progress


@pytest.mark.parametrize("text, match", [
    ("[run]\nrefin = false\n", "run.refin"),
    ("[nosection]\nx = 1\n", "nosection"),
    ("[run]\nrefine = 3\n", "true or false"),
    ("[run\n", "not valid TOML"),
])
def test_bad_config_is_rejected_with_the_key(tmp_path, text, match):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_config(p)


def test_missing_file():
    with pytest.raises(ConfigError, match="not found"):
        load_config("/nonexistent/rosam.toml")


def test_to_dict_is_json_ready():
    import json

    json.dumps(to_dict(Config()))
