"""Typed configuration: one frozen dataclass per section, one root (`Config`) loaded from TOML.

The sections sit in one module each, beside what reads them: `control` (the method's gains:
nominal, plant, estimator, bilateral, operator, env, arm, identified, gains), `measurement`,
`link` (link, zenoh), `runtime` (sim, runtime, actuator), `streams` (live, ros2), `can`
(can, can.sim, and each motor protocol's keys from `common.motors.protocols`); `fields` is
how a section is declared and read.
This module is the root and the loader; every name the rest of teleop uses is here.

Every gain of the method is a key with the default of the paper's Table II (see
`../shared/spec/ASMADO.md`); none is a literal in the algorithms. Values are in the paper's units:
position in degrees, velocity in deg/s, force in the paper's force units.

`load_config(path, overrides)` reads a TOML file, applies `KEY=VALUE` overrides on top and checks
every value; a bad key or value raises `ConfigError` with a one-line message naming it and what is
allowed.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.config.fields import (build, deep_copy, fld, flatten_keys, parse_value, set_nested,
                                  to_dict)
from common.config.control import (ARM_LOAD_MODELS, DELAY_MODES, ESTIMATOR_KINDS, GAIN_SOURCES,
                                   ROBUST_MODES, ArmConfig, BilateralConfig, EnvConfig,
                                   EstimatorConfig, GainsConfig, IdentifiedConfig, NominalConfig,
                                   OperatorConfig, PlantConfig)
from common.config.measurement import (FIELD_PROFILES, MEASUREMENT_PRESETS, STATE_ESTIMATES,
                                       MeasurementConfig, fill_preset)
from common.config.link import (ENDPOINT_RE, LINK_ALIASES, PLAYOUT_MODES, SCOUTING, SESSION_RE,
                                ZENOH_MODES, ZENOH_RUNTIMES, ChannelConfig, LinkConfig,
                                ZenohConfig, check_link, expand_aliases)
from common.config.runtime import ACTUATOR_KINDS, ActuatorConfig, RuntimeConfig, SimConfig
from common.config.streams import LiveConfig, Ros2Config
from common.config.can import FAULTS as SIM_CAN_FAULTS, CanConfig, CanKeys, CanSimConfig, check_can
from common.errors import ConfigError

__all__ = [
    "ACTUATOR_KINDS", "ARM_LOAD_MODELS", "DELAY_MODES", "ENDPOINT_RE", "ESTIMATOR_KINDS",
    "FIELD_PROFILES", "GAIN_SOURCES", "LINK_ALIASES", "MAX_JOINTS", "MEASUREMENT_PRESETS",
    "PLAYOUT_MODES", "ROBUST_MODES", "SCOUTING", "SESSION_RE", "SIM_CAN_FAULTS", "STATE_ESTIMATES",
    "ZENOH_MODES", "ZENOH_RUNTIMES",
    "ActuatorConfig", "ArmConfig", "BilateralConfig", "CanConfig", "CanKeys", "CanSimConfig",
    "ChannelConfig", "Config", "ConfigError", "EnvConfig", "EstimatorConfig", "GainsConfig",
    "IdentifiedConfig", "LinkConfig", "LiveConfig", "MeasurementConfig", "NominalConfig",
    "OperatorConfig", "PlantConfig", "Ros2Config", "RuntimeConfig", "SimConfig", "ZenohConfig",
    "all_keys", "apply_overrides", "build", "check_can", "flatten_keys", "fld", "from_dict",
    "from_flat", "joint_configs", "load_config", "load_layers", "parse_value", "to_dict",
    "to_toml", "with_overrides",
]

MAX_JOINTS = 256                 # the wire's joint count is one byte (docs/wire.md)


@dataclass(frozen=True)
class Config:
    """The whole resolved configuration. `joints` > 1: a side drives an arm, joint i with the
    shared settings plus the dotted overrides of `joint[i]` (`joint_configs` resolves them)."""
    joints: int = fld(1, "joints per side (an arm); every joint inherits the shared settings",
                      lo=1, hi=MAX_JOINTS)
    joint: list[dict] = fld([], "per-joint overrides, one table per joint (a TOML [[joint]] array of "
                      "tables of dotted keys such as plant.mass or can.motor_id); fewer tables "
                      "than joints: the rest inherit everything")
    nominal: NominalConfig = field(default_factory=NominalConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    bilateral: BilateralConfig = field(default_factory=BilateralConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    can: CanConfig = field(default_factory=CanConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    identified: IdentifiedConfig = field(default_factory=IdentifiedConfig)
    gains: GainsConfig = field(default_factory=GainsConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    ros2: Ros2Config = field(default_factory=Ros2Config)


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> dict:
    """Apply `KEY=VALUE` strings to a nested dict (later ones win)."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. env.stiffness=2000")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key")
        value = parse_value(text.strip())
        if key.startswith("link.") and key.split(".", 1)[1] in LINK_ALIASES:
            alias = key.split(".", 1)[1]
            for d in ("m2s", "s2m"):
                set_nested(data, f"link.{d}.{alias}", value)
        else:
            set_nested(data, key, value)
    return data


def from_dict(data: dict) -> Config:
    """Check and build a Config from a nested dict."""
    data = expand_aliases(data)
    fill_preset(data)
    cfg = build(Config, data, "")
    _cross_check(cfg)
    return cfg


def from_flat(flat: dict[str, Any]) -> Config:
    """Check and build a Config from dotted keys (``{"env.stiffness": 200.0, ...}``), the form
    a side's log keeps its resolved configuration in."""
    data: dict = {}
    for key, value in flat.items():
        set_nested(data, key, value)
    return from_dict(data)


def _paths(paths: Any) -> list[Path]:
    if paths is None:
        return []
    if isinstance(paths, (str, Path)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def _read_toml(p: Path) -> dict:
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError as err:
        raise ConfigError(f"config file {str(p)!r} not found") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {err}") from err
    except OSError as err:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {err.strerror}") from err


def _merge(into: dict, data: dict, source: str, sources: dict[str, str], prefix: str = "") -> None:
    """Merge `data` into `into` key by key (tables recursively, values and lists replaced),
    recording `source` for every leaf key it sets."""
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict) and isinstance(into.get(k, {}), dict):
            _merge(into.setdefault(k, {}), v, source, sources, key)
        else:
            into[k] = v
            sources[key] = source


def load_layers(paths: Any = None, overrides: list[str] | tuple[str, ...] = ()
                ) -> tuple[Config, dict[str, str]]:
    """The configuration from TOML files applied in order (a later file wins key by key), then
    `KEY=VALUE` overrides; and where each key's value came from: ``default``,
    ``file PATH`` or ``--set``."""
    data: dict = {}
    sources: dict[str, str] = {}
    for p in _paths(paths):
        _merge(data, expand_aliases(_read_toml(p)), f"file {p}", sources)
    over: dict = {}
    apply_overrides(over, overrides)
    _merge(data, over, "--set", sources)
    cfg = from_dict(data)
    if cfg.gains.derive == "identified":
        # derived here, where it is known which keys a file or --set chose (those win); a
        # config read back from a log (from_flat) holds the derived values and is not re-derived
        from common.control.derive import derived_keys
        got = {k: v for k, v in derived_keys(cfg).items() if k not in sources}
        for key, (value, how) in got.items():
            set_nested(data, key, value)
            sources[key] = how
        cfg = from_dict(data)
    return cfg, {k: sources.get(k, "default") for k in all_keys(cfg)}


def load_config(path: Any = None, overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """Read TOML files (none, one path or a list; later files win), apply overrides, check
    everything."""
    return load_layers(path, overrides)[0]


def with_overrides(cfg: Config, overrides: list[str] | tuple[str, ...]) -> Config:
    """A copy of `cfg` with `KEY=VALUE` overrides applied and checked.

    An override of `measurement.preset` replaces the measurement keys that still hold the old
    preset's values (a key set to a value of its own stays)."""
    data = to_dict(cfg)
    if any(o.split("=", 1)[0].strip() == "measurement.preset" for o in overrides):
        old = MEASUREMENT_PRESETS[cfg.measurement.preset]
        m = data["measurement"]
        for k, v in old.items():
            if m.get(k) == v:
                del m[k]
    return from_dict(apply_overrides(data, overrides))


def _cross_check(cfg: Config) -> None:
    if cfg.estimator.phi_max < cfg.estimator.adapt_floor:
        raise ConfigError(f"config key 'estimator.phi_max': {cfg.estimator.phi_max} is below "
                          f"estimator.adapt_floor = {cfg.estimator.adapt_floor}")
    for d in ("m2s", "s2m"):
        ch = getattr(cfg.link, d)
        if ch.loss_model == "gilbert_elliott" and 0.0 < ch.loss < 1.0:
            need = ch.loss / (1.0 - ch.loss)
            if ch.burst_length < need:
                raise ConfigError(f"config key 'link.{d}.burst_length': {ch.burst_length} is too "
                                  f"short for loss {ch.loss} (must be ≥ {need:.3g})")
    check_link(cfg)
    if cfg.runtime.period_s * 1e3 >= cfg.link.timeout_ms:
        raise ConfigError(f"config key 'runtime.period_s': {cfg.runtime.period_s} s is not below "
                          f"link.timeout_ms = {cfg.link.timeout_ms} ms, so every remote state "
                          f"would count as lost; shorten the period or raise the timeout")
    pts = cfg.operator.script
    if not pts or not all(isinstance(q, list) and len(q) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in q) for q in pts):
        raise ConfigError(f"config key 'operator.script': {pts!r} must be a list of [t_s, x_h_deg] pairs")
    ts = [q[0] for q in pts]
    if ts != sorted(ts):
        raise ConfigError(f"config key 'operator.script': times {ts} must be increasing")
    check_can(cfg.can)
    joint_configs(cfg)
    if cfg.operator.stop_s < cfg.operator.start_s:
        raise ConfigError(f"config key 'operator.stop_s': {cfg.operator.stop_s} is before "
                          f"operator.start_s = {cfg.operator.start_s}")


def to_toml(cfg: Config, sources: dict[str, str] | None = None) -> str:
    """The whole resolved configuration as TOML, each key with its doc as a comment, and with
    `sources` (from `load_layers`) where its value came from."""
    lines: list[str] = ["# teleop configuration: every key with its value (defaults unless set)"]

    def emit(obj: Any, prefix: str) -> None:
        scalars, tables = [], []
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            (tables if dataclasses.is_dataclass(v) else scalars).append((f, v))
        if scalars:
            lines.append("")
            lines.append(f"[{prefix}]")
            for f, v in scalars:
                doc = f.metadata.get("doc", "")
                if sources is not None:
                    doc = f"[{sources.get(f'{prefix}.{f.name}', 'default')}] {doc}".rstrip()
                lines.append(f"{f.name} = {_toml_value(v)}" + (f"  # {doc}" if doc else ""))
        for f, v in tables:
            emit(v, f"{prefix}.{f.name}")

    lines.append(f"joints = {cfg.joints}  # {_doc(cfg, 'joints')}")
    for f in dataclasses.fields(cfg):
        if dataclasses.is_dataclass(getattr(cfg, f.name)):
            emit(getattr(cfg, f.name), f.name)
    for i, entry in enumerate(cfg.joint):
        lines.append("")
        lines.append(f"[[joint]]  # joint {i}")
        for k, v in flatten_keys(entry).items():
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def _doc(obj: Any, name: str) -> str:
    return next(f.metadata.get("doc", "") for f in dataclasses.fields(obj) if f.name == name)


def _toml_value(v: Any) -> str:
    import tomli_w
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


def all_keys(cfg: Config | None = None) -> list[str]:
    """Every dotted key of the configuration."""
    d = to_dict(cfg or Config())
    out: list[str] = []

    def walk(node: dict, prefix: str) -> None:
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                walk(v, key)
            else:
                out.append(key)
    walk(d, "")
    return out


# -- joints of an arm ---------------------------------------------------------------------------

# What a joint may set for itself: its actuator, plant, model, gains, wall and operator. The rest
# (timing, link, estimator kind, delay mode, measurement) is one setting of the side, because the
# step runs over all joints at once and one message carries them.
JOINT_SECTIONS = ("nominal", "plant", "estimator", "bilateral", "operator", "env", "can")
JOINT_SHARED_KEYS = ("estimator.kind", "bilateral.delay_mode", "bilateral.robust_mode",
                     "bilateral.assumed_delay_ms", "operator.kind", "operator.script",
                     "operator.start_s", "operator.stop_s")


def joint_configs(cfg: Config) -> list[Config]:
    """Each joint's whole configuration (`joints` = 1, no entries): the shared settings with
    `joint[i]`'s overrides on top. A bad entry raises ConfigError naming ``joint[i].key``."""
    if len(cfg.joint) > cfg.joints:
        raise ConfigError(f"config key 'joint': {len(cfg.joint)} entries for joints = "
                          f"{cfg.joints} (one [[joint]] table per joint at most)")
    if cfg.joints == 1 and not cfg.joint:
        return [cfg]
    base = to_dict(cfg)
    base["joints"], base["joint"] = 1, []
    out: list[Config] = []
    for i in range(cfg.joints):
        entry = cfg.joint[i] if i < len(cfg.joint) else {}
        where = f"joint[{i}]"
        if not isinstance(entry, dict):
            raise ConfigError(f"config key {where!r}: expected a table of dotted keys, got {entry!r}")
        flat = flatten_keys(entry)
        for key in flat:
            section = key.split(".", 1)[0]
            if section not in JOINT_SECTIONS or "." not in key:
                raise ConfigError(f"config key '{where}.{key}': not a per-joint key (a joint "
                                  f"sets keys of {', '.join(JOINT_SECTIONS)})")
            if key in JOINT_SHARED_KEYS:
                raise ConfigError(f"config key '{where}.{key}': shared by all joints; set it "
                                  f"once, outside [[joint]]")
        # the entry's own keys checked with their joint's name in every message
        build(Config, {k: v for k, v in entry.items()}, where)
        data = deep_copy(base)
        for key, v in flat.items():
            set_nested(data, key, v)
        try:
            jc = build(Config, data, "")
            _cross_check_joint(jc)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}") from None
        out.append(jc)
    return out


def _cross_check_joint(cfg: Config) -> None:
    """The checks of one joint's own values (the shared ones were checked on the side)."""
    if cfg.estimator.phi_max < cfg.estimator.adapt_floor:
        raise ConfigError(f"config key 'estimator.phi_max': {cfg.estimator.phi_max} is below "
                          f"estimator.adapt_floor = {cfg.estimator.adapt_floor}")
    check_can(cfg.can)
