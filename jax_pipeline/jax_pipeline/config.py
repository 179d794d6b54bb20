"""The run config, as frozen dataclasses (docs/architecture.md "Boundary rules" 4: one config, parsed twice).

Rust parses the TOML (unknown keys are errors there), writes ``config.resolved.toml`` and hands the
complete resolved config to Python as JSON; :func:`from_json` parses it here. Every default is the
config schema's (``config_schema.toml`` beside this module, which ``psc`` compiles in): each
dataclass below is a :func:`schema_section`, whose fields take their defaults from the schema when
the module is imported, so tests can build a config from a partial dict. Unknown keys are rejected
here too, so a schema drift between the two parsers fails loudly.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable


SCHEMA_PATH = Path(__file__).with_name("config_schema.toml")
# The config schema (every key's type, range, default and meaning), the file psc compiles in.
SCHEMA: dict[str, Any] = tomllib.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
SCHEMA_KEYS: dict[str, dict[str, Any]] = {k["name"]: k for k in SCHEMA["key"]}


class ConfigError(ValueError):
    """A key or value the config schema does not know."""


def _convert(tp: Any, value: Any, path: str) -> Any:
    """Convert a JSON value to the annotated type ``tp`` (dataclasses, tuples, scalars)."""
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a table, got {value!r}")
        return _build(tp, value, path)
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        if len(members) != 1:
            raise ConfigError(f"{path}: unsupported type {tp}")
        return _convert(members[0], value, path)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{path}: expected {len(args)} entries, got {len(value)}")
        return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected a boolean, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{path}: unsupported type {tp}")


def _is_section(tp: Any) -> bool:
    """Whether a field's type is a section (a dataclass, or an optional one)."""
    members = [a for a in typing.get_args(tp) if a is not type(None)] or [tp]
    return all(dataclasses.is_dataclass(m) for m in members)


_SCALAR_TYPES = {"float": float, "int": int, "bool": bool, "string": str, "enum": str}


def _schema_type(dotted: str, ty: str) -> Any:
    """The field type of a schema type: a scalar, or a tuple (``float[2]`` → ``tuple[float,
    float]``, ``string[]`` → ``tuple[str, ...]``, ``float[3][]`` → tuple of 3-tuples)."""
    if ty in _SCALAR_TYPES:
        return _SCALAR_TYPES[ty]
    if ty == "float[3][]":
        return tuple[tuple[float, float, float], ...]
    base, _, rest = ty.partition("[")
    size = rest.removesuffix("]")
    if base in _SCALAR_TYPES and rest.endswith("]") and (size == "" or size.isdigit()):
        elem = _SCALAR_TYPES[base]
        return tuple[elem, ...] if size == "" else tuple[(elem,) * int(size)]
    raise TypeError(f"config.py: {dotted} has type {ty}, which no field type holds")


def schema_section(prefix: str, *, fields_from_schema: bool = False) -> Callable[[type], type]:
    """A frozen dataclass of the config section ``prefix`` ("" = the top level) whose fields take
    their defaults from the schema: a field without an entry, or a key field with a default of its
    own (defaults are written only in the schema), is an error at import. A section field keeps its
    own default: ``field(default_factory=…)``, or ``None`` for an optional section.

    ``fields_from_schema``: the class declares no fields; every key of the section in the schema
    becomes one, in the schema's order, of its schema type (:func:`_schema_type`: arrays are
    tuples), so a new key of the section is one schema entry."""

    def wrap(cls: type) -> type:
        if fields_from_schema:
            if cls.__dict__.get("__annotations__"):
                raise TypeError(f"config.py: [{prefix}] takes its fields from {SCHEMA_PATH.name}; "
                                "it declares none")
            annotations: dict[str, type] = {}
            for dotted, key in SCHEMA_KEYS.items():
                name = dotted.removeprefix(f"{prefix}.")
                if dotted.startswith(f"{prefix}.") and "." not in name:
                    annotations[name] = _schema_type(dotted, key["type"])
            cls.__annotations__ = annotations
        for name, tp in typing.get_type_hints(cls).items():
            dotted = f"{prefix}.{name}" if prefix else name
            if _is_section(tp):
                continue
            if name in cls.__dict__:
                raise TypeError(f"config.py: {dotted} has a default of its own; it is written in "
                                f"{SCHEMA_PATH.name} only")
            if dotted not in SCHEMA_KEYS:
                raise TypeError(f"config.py: {dotted} has no entry in {SCHEMA_PATH.name}")
            setattr(cls, name, _convert(tp, SCHEMA_KEYS[dotted]["default"], dotted))
        return dataclass(frozen=True)(cls)

    return wrap


@schema_section("run")
class RunConfig:
    iterations: int
    checkpoint_every: int
    episode_log: bool
    episode_log_format: str
    compact_checkpoints: bool
    keep_checkpoints: int


@schema_section("runtime")
class RuntimeConfig:
    platform: str
    preallocate: bool
    mem_fraction: float
    compilation_cache: bool
    cache_dir: str
    xla_flags: str


@schema_section("env.terrain")
class TerrainConfig:
    num_levels: int
    num_types: int
    tile_size: float
    horizontal_scale: float
    # Flat border around the tiles (m): wide enough that no env reaches the heightfield's edge at the
    # largest command in the longest episode (docs/environment.md "Terrain").
    border_width: float
    seed: int
    # pyramid_stairs, pyramid_stairs_inv, boxes, random_rough, pyramid_slope, pyramid_slope_inv
    proportions: tuple[float, ...]
    # Tile difficulty d = lo + (hi − lo)·(level + U(0, 1))/num_levels (Isaac Lab's difficulty_range).
    difficulty_range: tuple[float, float]
    max_init_level: int
    # Promote an env when its episode's final distance from spawn exceeds promote_fraction × tile_size
    # (Isaac Lab: 0.5, half a tile; env/contexts.py terrain_progression).
    promote_fraction: float
    # "isaac": Isaac Lab's pyramid-stairs layout (ring count from its formula, platform at the top);
    # "legacy": the layout of runs trained before (one ring fewer, a wider platform).
    stairs: str


@schema_section("env.commands")
class CommandConfig:
    resample_s: float
    lin_vel_x: tuple[float, float]
    lin_vel_y: tuple[float, float]
    ang_vel_z: tuple[float, float]
    heading_stiffness: float
    standing_fraction: float
    num_buckets: int
    max_speed: float
    # "square": Isaac Lab's law, v_x ~ U(lin_vel_x), v_y ~ U(lin_vel_y) independently, buckets = equal-
    # probability speed quantiles of it; "disc": uniform speed in [b, b+1]/B·max_speed, uniform
    # direction (runs trained before). env/commands.py.
    law: str


@schema_section("env.rewards", fields_from_schema=True)
class RewardConfig:
    """Reward-term weights (per second: each term is multiplied by weight × dt) and the terms'
    parameters: one field per ``env.rewards.*`` key of the schema (``env/rewards.py`` reads them
    by name)."""


@schema_section("env.safety", fields_from_schema=True)
class SafetyConfig:
    """Safety cost c_t, the sum of the cost terms switched on (paper Sec. 3); never enters the
    reward. One field per ``env.safety.*`` key of the schema: each term's bool switch (``env/
    safety.py`` reads ``cfg.<switch>``), the discount γ_c, ``d_nom`` and ``contact_threshold``."""


@schema_section("env.events", fields_from_schema=True)
class EventConfig:
    """Randomized events (env/events.py): one field per ``env.events.*`` key of the schema, in its
    order — ``replayable`` (a tuple of names) and each event's ranges (``[lo, hi]`` and half-width
    keys are tuples of floats), which ``events.draw_fresh`` reads by name."""


@schema_section("env")
class EnvConfig:
    num_envs: int
    sim_dt: float
    decimation: int
    episode_length_s: float
    action_scale: float
    kp: float
    kd: float
    effort_limit: float
    # DC motor torque-speed limits (robot.actuator_torques); velocity_limit ≤ 0 switches them off.
    saturation_effort: float
    velocity_limit: float
    # MuJoCo's frictional-to-normal constraint impedance ratio (> 1: stiffer friction, less creep).
    impratio: float
    solver_iterations: int
    ls_iterations: int
    max_contact_points: int
    # "full": spheres along the whole shank; "mid": one mid-shank sphere (runs trained before).
    shank_colliders: str
    noise_scale: float
    # Physics backend: MJX's JAX implementation or MuJoCo Warp (env.physics; docs/environment.md).
    physics: str
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    events: EventConfig = field(default_factory=EventConfig)

    @property
    def control_dt(self) -> float:
        return self.sim_dt * self.decimation

    @property
    def episode_steps(self) -> int:
        return int(round(self.episode_length_s / self.control_dt))


@schema_section("ppo")
class PPOConfig:
    hidden: tuple[int, ...]
    steps_per_env: int
    epochs: int
    minibatches: int
    learning_rate: float
    schedule: str
    desired_kl: float
    lr_min: float
    lr_max: float
    clip: float
    clipped_value_loss: bool
    value_coef: float
    entropy_coef: float
    gamma: float
    lam: float
    max_grad_norm: float
    init_std: float
    std_param: str
    normalize_advantage: bool


@schema_section("safety_critic")
class SafetyCriticConfig:
    enabled: bool
    hidden: tuple[int, ...]
    num_quantiles: int
    kappa: float
    polyak: float
    loss_coef: float
    alpha: float


@schema_section("curriculum")
class CurriculumConfig:
    method: str
    epsilon: float
    lambda_score: float
    lambda_staleness: float
    lambda_coverage: float
    buffer_size: int
    plr_beta: float
    plr_rho: float
    lp_beta: float
    lp_stage_iterations: int
    event_buffer_size: int
    event_replay_prob: float
    replay_before_graduation: bool


@schema_section("eval")
class EvalConfig:
    num_envs: int
    steps: int
    timeout_s: float
    seed: int
    noise_multiplier: float
    # The clean conditions' multiplier of env.noise_scale: 0 = uncorrupted observations.
    clean_noise_scale: float
    occupancy: tuple[int, ...]
    horizon: int
    # Interval pushes during evaluation (Isaac Lab's play config turns them off; the paper is silent).
    pushes: bool
    commands: tuple[tuple[float, float, float], ...]


# The height-scan noise models (the schema's values of distill.scan_noise_model), and the older
# one's name (also the key's `legacy` value: a [distill] section without the key predates it).
SCAN_NOISE_MODELS = tuple(SCHEMA_KEYS["distill.scan_noise_model"]["values"])
LEGACY_SCAN_NOISE_MODEL = "legacy"

# The schema's `legacy` values (config_schema.toml; Rust reads the same entries): the keys of
# optional sections, filled into a config whose section is there without the key, and the others,
# filled into a run's config.resolved.toml that lacks them (:func:`from_run_toml`).
def _legacy_values(optional_sections: bool) -> tuple[tuple[str, Any], ...]:
    """(dotted key, legacy value) of the schema's keys of optional sections, or of the others."""
    return tuple((k["name"], k["legacy"]) for k in SCHEMA["key"] if "legacy" in k
                 and (k["name"].split(".")[0] in SCHEMA["optional_sections"]) == optional_sections)


SECTION_LEGACY_DEFAULTS = _legacy_values(optional_sections=True)
LEGACY_DEFAULTS = _legacy_values(optional_sections=False)


@schema_section("distill")
class DistillConfig:
    """Teacher-student distillation (DAgger) of `psc distill` (docs/distillation.md).

    Present only in a student's config; a teacher's config has no ``[distill]`` section."""

    # Rollout length per iteration (control steps per env); truncated BPTT runs over it.
    steps_per_env: int
    epochs: int
    # Minibatches split the envs (whole sequences), so the GRU is unrolled over full rollouts.
    minibatches: int
    learning_rate: float
    max_grad_norm: float
    # DAgger mixing: an env step runs the teacher's action with probability beta, which falls
    # linearly from beta_start at iteration 0 to 0 at iteration beta_iterations.
    beta_start: float
    beta_iterations: int
    # The first loss_mask_steps control steps of every episode carry no loss.
    loss_mask_steps: int
    # Student policy: GRU belief state of gru_size, then an ELU MLP head on [obs, hidden].
    gru_size: int
    head_hidden: tuple[int, ...]
    # The safety critic starts from the teacher's and keeps learning on the student's transitions.
    safety_critic_learning: bool
    safety_learning_rate: float
    # Perception-noise model of the student's height scan (magnitudes at env.noise_scale = 1).
    scan_point_noise_std: float
    scan_offset_z_std: float
    scan_offset_xy_std: float
    scan_drift_z_std: float
    scan_drift_xy_std: float
    scan_missing_prob: float
    scan_fill_value: float
    scan_outage_prob: float
    scan_outage_steps: int
    # Which height-scan noise model: "miki2022" (Miki et al. 2022's nominal / offset / noisy
    # mixture, the keys below) or "legacy" (the scan_* keys above). A distill section without this
    # key was written before it existed and keeps "legacy" (see _build; Rust does the same).
    scan_noise_model: str
    # Probabilities of the nominal, offset and noisy conditions (drawn per env per episode).
    scan_mode_probs: tuple[float, float, float]
    # z0 … z7 of each condition (standard deviations in m; z5 the outlier probability).
    scan_z_nominal: tuple[float, ...]
    scan_z_offset: tuple[float, ...]
    scan_z_noisy: tuple[float, ...]
    # The curriculum factor c_sk rises 0 → 1 over this many iterations (0: 1 from the start).
    scan_noise_curriculum_iterations: int
    # Draw the condition again at half the episode length.
    scan_mode_redraw_mid_episode: bool
    # Teacher probes: every teacher_probe_every-th env (i % k == k - 1) is driven by the teacher
    # throughout, its episodes logged as teacher/* beside the student's episode/* (0 = none). The
    # probes stay out of what the curriculum sees (episode records, occupancy, resets).
    teacher_probe_every: int


@schema_section("")
class Config:
    seed: int
    run: RunConfig = field(default_factory=RunConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    safety_critic: SafetyCriticConfig = field(default_factory=SafetyCriticConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    # Only a student's config (`psc distill`) has this section.
    distill: DistillConfig | None = None


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = f"{prefix}." if prefix else ""
        raise ConfigError(f"unknown config key {where}{unknown[0]}")
    kwargs = {}
    for name, value in data.items():
        path = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _convert(hints[name], value, path)
    return cls(**kwargs)


def _fill_absent(data: dict[str, Any], table: tuple[tuple[str, Any], ...], create_sections: bool) -> dict[str, Any]:
    """``data`` with each (dotted key, value) of ``table`` it lacks filled in (the sections on the
    way copied, ``data`` itself left as it is); sections it lacks are made (``create_sections``) or
    left out (then so are their keys)."""
    out = dict(data)
    for dotted, value in table:
        *sections, last = dotted.split(".")
        node: dict[str, Any] | None = out
        for part in sections:
            sub = node.get(part, {} if create_sections else None)
            if not isinstance(sub, dict):
                node = None
                break
            node[part] = dict(sub)
            node = node[part]
        if node is not None:
            node.setdefault(last, copy.deepcopy(value))
    return out


def from_dict(data: dict[str, Any]) -> Config:
    """Build a :class:`Config` from a (possibly partial) nested dict; missing keys keep defaults,
    but a section of ``optional_sections`` keeps the schema's ``legacy`` value of a key it lacks
    (a ``[distill]`` without ``scan_noise_model`` predates the key; Rust does the same)."""
    return _build(Config, _fill_absent(data, SECTION_LEGACY_DEFAULTS, create_sections=False), "")


def from_json(text: str) -> Config:
    """Parse the resolved config JSON that Rust hands over."""
    return from_dict(json.loads(text))


def from_toml(path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """Load a config TOML directly (tests and scripts; the CLI goes through Rust)."""
    with open(path, "rb") as f:
        data = tomllib.load(f)
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return from_dict(data)


def from_run_toml(path: str | Path) -> Config:
    """Load a run directory's ``config.resolved.toml`` as ``psc`` does (``psc resume``/``eval``/
    ``play``): a key the file lacks was added after the run was trained, so it gets the schema's
    ``legacy`` value where it has one (the behaviour the run was trained with), else the default."""
    with open(path, "rb") as f:
        data = tomllib.load(f)
    return from_dict(_fill_absent(data, LEGACY_DEFAULTS, create_sections=True))


def split_set_args(argv: list[str]) -> tuple[list[str], dict[str, Any]]:
    """Take ``--set KEY=VALUE`` pairs (as psc's) out of a script's argv: (the other arguments,
    overrides for :func:`from_toml`). VALUE is read as a TOML value (number, boolean, array,
    quoted string); anything else is a plain string, so ``--set env.physics=warp`` works."""
    rest, overrides = [], {}
    it = iter(argv)
    for arg in it:
        if arg != "--set":
            rest.append(arg)
            continue
        pair = next(it, "")
        key, eq, text = pair.partition("=")
        if not eq or not key:
            raise ConfigError(f"--set needs KEY=VALUE, got {pair!r}")
        try:
            overrides[key] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            overrides[key] = text
    return rest, overrides


def to_dict(cfg: Any) -> dict[str, Any]:
    """The config as plain JSON-able data (tuples become lists); an absent optional section
    (``distill`` of a teacher's config) is left out, as Rust leaves it out."""
    data = json.loads(json.dumps(dataclasses.asdict(cfg)))
    if isinstance(data, dict):
        data = {k: v for k, v in data.items() if v is not None}
    return data
