"""One config, parsed twice: Rust's resolved config is exactly what Python's schema expects.

`psc config FILE --json` prints what `psc train` hands to `jax_pipeline.config.from_json`.
"""

from __future__ import annotations

import json

from conftest import run_psc

from jax_pipeline import config as pyconfig


def resolved_json(psc, repo, *args):
    return run_psc(psc, "config", "--json", *args, cwd=repo).stdout


def test_rust_defaults_equal_python_defaults(psc, repo, tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    from_rust = pyconfig.from_json(resolved_json(psc, repo, str(empty)))
    assert from_rust == pyconfig.Config()
    # And Rust's JSON has exactly the keys of Python's schema (no silent extras on either side).
    assert json.loads(resolved_json(psc, repo, str(empty))) == pyconfig.to_dict(pyconfig.Config())


def test_paper_config_is_the_default(psc, repo):
    out = resolved_json(psc, repo, "configs/anymal_d_rough.toml")
    assert pyconfig.from_json(out) == pyconfig.Config()
    assert pyconfig.from_toml(repo / "configs/anymal_d_rough.toml") == pyconfig.Config()


def test_quickstart_and_overrides_agree(psc, repo):
    out = resolved_json(psc, repo, "configs/quickstart.toml", "--set", "seed=19",
                        "--set", "curriculum.method=plr", "--set", "env.sim_dt=0.01")
    want = pyconfig.from_toml(repo / "configs/quickstart.toml",
                              {"seed": 19, "curriculum.method": "plr", "env.sim_dt": 0.01})
    assert pyconfig.from_json(out) == want


def test_resolved_toml_parses_in_python(psc, repo, tmp_path):
    toml_text = run_psc(psc, "config", "configs/quickstart.toml", cwd=repo).stdout
    resolved = tmp_path / "config.resolved.toml"
    resolved.write_text(toml_text)
    assert pyconfig.from_toml(resolved) == pyconfig.from_toml(repo / "configs/quickstart.toml")


def _schema_keys(repo):
    import tomllib

    with open(repo / "jax_pipeline" / "jax_pipeline" / "config_schema.toml", "rb") as f:
        return tomllib.load(f)["key"]


def _dotted(data, prefix=""):
    for k, v in data.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            yield from _dotted(v, f"{path}.")
        else:
            yield path, v


def test_python_defaults_equal_the_schema(repo):
    """One source per default: every dataclass default is the schema's (the repo's
    jax_pipeline/jax_pipeline/config_schema.toml, which psc compiles in, is the file the package
    read), and every key of the schema is a field of the dataclasses (a student's [distill]
    included)."""
    schema_file = repo / "jax_pipeline" / "jax_pipeline" / "config_schema.toml"
    assert pyconfig.SCHEMA_PATH.read_bytes() == schema_file.read_bytes()
    schema = {k["name"]: k["default"] for k in _schema_keys(repo)}
    python = dict(_dotted(pyconfig.to_dict(pyconfig.Config(distill=pyconfig.DistillConfig()))))
    assert sorted(python) == sorted(schema)
    for name, default in schema.items():
        assert python[name] == default, f"{name}: config.py has {python[name]!r}, the schema {default!r}"


def test_a_section_takes_no_default_of_its_own_and_no_key_the_schema_lacks():
    """Defaults are written in the schema only: a dataclass field with its own default, or one the
    schema does not list, is refused when the module is imported."""
    import pytest

    with pytest.raises(TypeError, match="ppo.clip has a default of its own"):
        @pyconfig.schema_section("ppo")
        class _OwnDefault:
            clip: float = 0.3

    with pytest.raises(TypeError, match="ppo.clipp has no entry in config_schema.toml"):
        @pyconfig.schema_section("ppo")
        class _Unknown:
            clipp: float

    @pyconfig.schema_section("ppo")
    class _Part:
        clip: float
        hidden: tuple[int, ...]

    assert _Part() == _Part(clip=0.2, hidden=(512, 256, 128))


def test_the_reward_section_takes_its_fields_from_the_schema(repo):
    """[env.rewards] declares no field: one per `env.rewards.*` key of the schema, in its order,
    with its type and default; a class that also declares fields is refused."""
    import dataclasses

    import pytest

    keys = [k for k in _schema_keys(repo) if k["name"].startswith("env.rewards.")]
    fields = dataclasses.fields(pyconfig.RewardConfig)
    assert [f.name for f in fields] == [k["name"].removeprefix("env.rewards.") for k in keys]
    assert all(f.type is float for f in fields)
    assert [getattr(pyconfig.RewardConfig(), f.name) for f in fields] == [k["default"] for k in keys]

    with pytest.raises(TypeError, match="takes its fields from config_schema.toml"):
        @pyconfig.schema_section("env.rewards", fields_from_schema=True)
        class _Declared:
            lin_vel_z: float


def test_the_safety_section_takes_its_fields_from_the_schema(repo):
    """[env.safety] declares no field: the cost terms' bool switches and the typed keys are the
    schema's `env.safety.*` keys, in its order, with their types and defaults."""
    import dataclasses

    types = {"bool": bool, "float": float}
    keys = [k for k in _schema_keys(repo) if k["name"].startswith("env.safety.")]
    fields = dataclasses.fields(pyconfig.SafetyConfig)
    assert [f.name for f in fields] == [k["name"].removeprefix("env.safety.") for k in keys]
    assert [f.type for f in fields] == [types[k["type"]] for k in keys]
    assert [getattr(pyconfig.SafetyConfig(), f.name) for f in fields] == [k["default"] for k in keys]
    assert {f.name for f in fields if f.type is bool} >= {"orientation", "distance", "contact"}


def test_the_event_section_takes_its_fields_from_the_schema(repo, psc):
    """[env.events] declares no field: `replayable` and each event's ranges are the schema's
    `env.events.*` keys, in its order, arrays as tuples of their schema type, and Rust's JSON of the
    section reads back into the same values."""
    import dataclasses

    types = {"string[]": tuple[str, ...], "float": float, "float[2]": tuple[float, float],
             "float[3]": tuple[float, float, float]}
    keys = [k for k in _schema_keys(repo) if k["name"].startswith("env.events.")]
    fields = dataclasses.fields(pyconfig.EventConfig)
    assert [f.name for f in fields] == [k["name"].removeprefix("env.events.") for k in keys]
    assert [f.type for f in fields] == [types[k["type"]] for k in keys]
    events = pyconfig.EventConfig()
    assert [getattr(events, f.name) for f in fields] == [
        tuple(k["default"]) if isinstance(k["default"], list) else k["default"] for k in keys]
    assert events.replayable == ("friction", "base_mass", "base_com", "push")
    assert events.base_com == (0.05, 0.05, 0.01) and isinstance(events.push_velocity, float)
    out = resolved_json(psc, repo, "configs/quickstart.toml", "--set", "env.events.friction=[1, 2]",
                        "--set", "env.events.replayable=[\"push\"]")
    got = pyconfig.from_json(out).env.events
    assert got == dataclasses.replace(events, friction=(1.0, 2.0), replayable=("push",))
    assert all(isinstance(x, float) for x in got.friction)


def test_schema_types_become_field_types():
    """A section that takes its fields from the schema types each key as a hand-written field of
    its schema type would be: scalars, and tuples for arrays (fixed length where the type says)."""
    import pytest

    assert pyconfig._schema_type("k", "enum") is str
    assert pyconfig._schema_type("k", "float[8]") == tuple[(float,) * 8]
    assert pyconfig._schema_type("k", "int[]") == tuple[int, ...]
    assert pyconfig._schema_type("k", "float[3][]") == tuple[tuple[float, float, float], ...]
    for bad in ("table", "float[x]", "float[2"):
        with pytest.raises(TypeError, match="k has type"):
            pyconfig._schema_type("k", bad)
    for key in _schema_keys(pyconfig.SCHEMA_PATH.parents[2]):
        pyconfig._schema_type(key["name"], key["type"])
