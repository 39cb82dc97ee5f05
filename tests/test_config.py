import dataclasses

import pytest

from common.config import ConfigError, apply_overrides, from_dict, load, read_file, to_dict, to_toml


@dataclasses.dataclass(frozen=True)
class Inner:
    rate: float = 1.0
    name: str = "a"


@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner = dataclasses.field(default_factory=Inner)
    steps: int = 3
    sizes: tuple[int, ...] = (1, 2)
    mode: str | None = None


def test_round_trip_and_int_to_float():
    config = from_dict(Outer, {"inner": {"rate": 2}, "sizes": [4, 5, 6]})
    assert config.inner.rate == 2.0 and isinstance(config.inner.rate, float)
    assert config.sizes == (4, 5, 6)
    assert from_dict(Outer, to_dict(config)) == config


def test_unknown_key_names_the_path():
    with pytest.raises(ConfigError, match=r"inner: unknown setting\(s\) rat"):
        from_dict(Outer, {"inner": {"rat": 2}})


def test_wrong_type_names_the_path():
    with pytest.raises(ConfigError, match=r"steps: expected an integer"):
        from_dict(Outer, {"steps": "many"})
    with pytest.raises(ConfigError, match=r"inner.rate: expected a number"):
        from_dict(Outer, {"inner": {"rate": True}})


def test_overrides_parse_toml_literals_and_fall_back_to_strings():
    data = apply_overrides({}, ["inner.rate=0.5", "inner.name=hello", "steps=7"])
    assert data == {"inner": {"rate": 0.5, "name": "hello"}, "steps": 7}
    with pytest.raises(ConfigError, match="section.field=value"):
        apply_overrides({}, ["novalue"])


def test_load_file_plus_overrides(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('steps = 9\n[inner]\nname = "file"\n')
    config = load(Outer, path, ["inner.name=cli"])
    assert config.steps == 9 and config.inner.name == "cli"
    with pytest.raises(ConfigError, match="does not exist"):
        load(Outer, tmp_path / "missing.toml")


def test_to_toml_reads_back_equal(tmp_path):
    config = Outer(inner=Inner(rate=float("inf"), name='a "quoted"\nname\\'), sizes=(), mode=None)
    data = {**to_dict(config), "table": {"odd key": [1, [2.5, "x"]], "empty": {}}}
    path = tmp_path / "out.toml"
    path.write_text(to_toml(data))
    back = read_file(path)
    assert from_dict(Outer, {k: v for k, v in back.items() if k != "table"}) == config
    assert back["table"] == {"odd key": [1, [2.5, "x"]], "empty": {}} and "mode" not in back
