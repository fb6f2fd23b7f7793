"""Run configuration: dataclass sections, TOML presets that hold only overrides, ``--set``.

A run's config has the sections ``model`` (:class:`ModelConfig`),
``channel`` (:class:`airgnn_mesh.channel.ChannelConfig`), ``train`` (:class:`TrainConfig`) and
``data`` (the task's data config), plus ``task``, ``mode`` and ``seed``. Presets
(``airgnn_mesh/presets/<task>-<preset>.toml``) override defaults; ``--set section.key=value``
overrides the preset. The fully resolved config is saved in every checkpoint and result.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import typing
from dataclasses import dataclass
from importlib import resources
from typing import Any

from .channel import IDEAL, ChannelConfig
from .local import NONLINEARITIES
from .tasks.flocking import FlockingConfig
from .tasks.own_data import OwnDataConfig
from .tasks.source_localization import SourceLocalizationConfig

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

MODES = ("ideal", "gnn-air", "airgnn-nocsi", "airgnn-csi")
DATA_CONFIGS = {
    "source-localization": SourceLocalizationConfig,
    "flocking": FlockingConfig,
    "own-data": OwnDataConfig,  # a graph and node data from a file (tasks/own_data.py)
}  # task -> its data section
TASKS = tuple(DATA_CONFIGS)
PRESETS = ("quick", "paper")  # the scales every task has
# presets of one task: source localization on a 1,000-node geometric graph (data.graph = "geometric")
TASK_PRESETS = {"source-localization": ("geometric-1000",)}
LR_SCHEDULES = ("constant", "cosine")


class ConfigError(ValueError):
    """A bad config key or value; the message names it."""


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of an AirGNN (eq. 7): L layers of F_l filters of order K, a per-node readout
    (the ``model`` section; torch-free: the torch layers are in :mod:`airgnn_mesh.filters`, which
    re-exports this class).

    Args:
        in_features: F0, values per node per sample.
        hidden: (F_1, ..., F_L), the filters of each layer.
        n_shifts: K, shifts per filter (taps k = 0..K).
        nonlinearity: sigma of every layer, "relu" | "tanh" | "identity".
        readout: C, outputs of a per-node linear readout shared by all nodes; None (the
            default): no readout, the last layer's F_L features are the output.
        output_nonlinearity: after the readout.
        dtype: the parameters' dtype at construction ("float32" | "float64"); ``.to()`` changes it.
        bias: a bias per filter bank and readout output (default); False: eq. 7's bias-free layers.

    Example:
        >>> ModelConfig(in_features=3, hidden=(16,), n_shifts=2, readout=4).feature_sizes()
        [3]
    """

    in_features: int = 1  # F0: values per node per sample (1 for source localization)
    hidden: tuple[int, ...] = (32, 32)  # F per layer (L = len(hidden)); paper: two layers of 32
    n_shifts: int = 5  # K: shifts per filter (taps k = 0..K); paper: order 5
    nonlinearity: str = "relu"  # paper: ReLU (source localization), tanh (flocking)
    readout: int | None = None  # C: per-node readout outputs; None = last layer is output (tasks set theirs)
    output_nonlinearity: str = "identity"  # after the readout
    dtype: str = "float32"  # "float32" | "float64": the parameters' dtype at construction
    bias: bool = True  # a bias per filter bank and readout output; false = eq. 7's bias-free layers

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.in_features < 1 or not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"model sizes must be >= 1, got in_features={self.in_features}, hidden={self.hidden}")
        if self.n_shifts < 0:
            raise ValueError(f"model.n_shifts must be >= 0, got {self.n_shifts}")
        if self.nonlinearity not in NONLINEARITIES:
            raise ValueError(f"model.nonlinearity must be one of {NONLINEARITIES}, got {self.nonlinearity!r}")
        if self.output_nonlinearity not in NONLINEARITIES:
            raise ValueError(
                f"model.output_nonlinearity must be one of {NONLINEARITIES}, got {self.output_nonlinearity!r}"
            )
        if self.readout is not None and self.readout < 1:
            raise ValueError(f"model.readout must be >= 1 or None, got {self.readout}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"model.dtype must be 'float32' or 'float64', got {self.dtype!r}")

    @property
    def torch_dtype(self) -> Any:
        """``torch.float32`` or ``torch.float64`` (imports torch: only the torch side asks)."""
        import torch

        return torch.float64 if self.dtype == "float64" else torch.float32

    def feature_sizes(self) -> list[int]:
        """F_in of each layer: the frame size a node transmits in that layer's rounds."""
        return [self.in_features, *self.hidden[:-1]]


@dataclass(frozen=True)
class TrainConfig:
    """Optimization (Adam, paper Sec. VII: beta1 = 0.9, beta2 = 0.999)."""

    epochs: int = 30  # passes over the training set
    lr: float = 1e-3  # paper: 1e-3 (source localization), 5e-4 (flocking)
    batch_size: int = 50  # paper: 50 (source localization), 20 (flocking)
    weight_decay: float = 0.0
    lr_schedule: str = "constant"  # "constant" | "cosine": lr * (1 + cos(pi t / T)) / 2 over the T steps
    train_draws: str = "batch"  # "batch": one channel draw per minibatch (paper, Alg. 4); "sample"
    eval_draws: str = "sample"  # evaluation draws the channel per sample
    eval_batch_size: int = 500  # samples per evaluation forward (memory only)
    val_every: int = 1  # validate (and keep the best model) every this many epochs
    device: str = "cpu"  # "cpu" | "cuda"
    progress: bool = True  # show a progress bar on stderr
    # divide tap k by E[g]^k of the training channel (filters.AirGF tap_gain): the same model
    # class, better-conditioned optimization; exported taps are plain (no effect on the mesh)
    precondition: bool = True
    # probability that a node is dead (sends nothing, outputs nothing) in one training minibatch:
    # each node independently, silenced in every shift of every layer and left out of the loss
    # (docs/dead-nodes.md); 0 = off, and a 0 training is the one made before the option existed
    # (no extra random draws)
    dead_node_probability: float = 0.0

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "eval_batch_size", "val_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name} must be >= 1, got {getattr(self, name)!r}")
        if not self.lr > 0:
            raise ConfigError(f"train.lr must be > 0, got {self.lr!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"train.lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        for name in ("train_draws", "eval_draws"):
            if getattr(self, name) not in ("batch", "sample"):
                raise ConfigError(f"train.{name} must be 'batch' or 'sample', got {getattr(self, name)!r}")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ConfigError(f"train.device must be 'cpu' or 'cuda', got {self.device!r}")
        p = self.dead_node_probability
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p < 1.0:
            raise ConfigError(f"train.dead_node_probability must be a probability in [0, 1), got {p!r}")


# config keys renamed since runs were first saved: (section, old name) -> new name. The old name
# is read as the new one everywhere (a saved checkpoint or metrics.json, --set, a TOML file), so
# old runs load and old commands still work; a config that gives both names is refused.
RENAMED_KEYS = {("train", "sender_dropout"): "dead_node_probability"}


def renamed(section: str, values: Any) -> Any:
    """``values`` (one section's keys) with the old names of :data:`RENAMED_KEYS` replaced by the new."""
    if not isinstance(values, dict):
        return values
    out = dict(values)
    for (sec, old), new in RENAMED_KEYS.items():
        if sec == section and old in out:
            if new in out:
                raise ConfigError(f"{section}.{old} is the old name of {section}.{new}: give one of them")
            out[new] = out.pop(old)
    return out


def _section_types() -> dict[str, type]:
    return {"model": ModelConfig, "channel": ChannelConfig, "train": TrainConfig}


def data_config_type(task: str) -> type:
    """The data-config dataclass of a task (the ``data`` section of its config)."""
    if not isinstance(task, str) or task not in DATA_CONFIGS:
        raise ConfigError(f"task must be one of {TASKS}, got {task!r}")
    return DATA_CONFIGS[task]


@dataclass(frozen=True)
class RunConfig:
    """The full resolved config of one training run."""

    task: str
    mode: str
    seed: int
    model: Any
    channel: ChannelConfig
    train: TrainConfig
    data: Any
    preset: str = "quick"

    def to_dict(self) -> dict:
        return {
            "task": self.task,
            "mode": self.mode,
            "seed": self.seed,
            "preset": self.preset,
            "model": _to_plain(dataclasses.asdict(self.model)),
            "channel": _to_plain(dataclasses.asdict(self.channel)),
            "train": _to_plain(dataclasses.asdict(self.train)),
            "data": _to_plain(dataclasses.asdict(self.data)),
        }

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        """A saved config (checkpoint, metrics.json); old key names (:data:`RENAMED_KEYS`) are read as the new."""
        try:
            types = _section_types()
            task = d["task"]
            if d["mode"] not in MODES:
                raise ConfigError(f"mode must be one of {MODES}, got {d['mode']!r}")
            return cls(
                task=task,
                mode=d["mode"],
                seed=_coerce(d["seed"], int, "seed"),
                preset=d.get("preset", "quick"),
                model=_build(types["model"], d["model"], "model"),
                channel=_build(ChannelConfig, d["channel"], "channel"),
                train=_build(TrainConfig, d["train"], "train"),
                data=_build(data_config_type(task), d["data"], "data"),
            )
        except KeyError as exc:
            raise ConfigError(f"config lacks {exc.args[0]!r}") from None

    def with_overrides(self, overrides: dict[str, dict[str, Any]]) -> RunConfig:
        """A copy with ``{section: {key: value}}`` applied (values already typed)."""
        d = self.to_dict()
        for section, kv in overrides.items():
            if section in ("task", "mode", "seed", "preset"):
                d[section] = kv
                continue
            if section not in d:
                raise ConfigError(f"unknown config section {section!r} (have model, channel, train, data)")
            d[section].update(renamed(section, kv))
        return RunConfig.from_dict(d)


def _to_plain(v: Any) -> Any:
    """JSON-safe: tuples -> lists, inf -> 'inf'."""
    if isinstance(v, dict):
        return {k: _to_plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_to_plain(x) for x in v]
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def _build(cls: type, values: dict, section: str) -> Any:
    if not isinstance(values, dict):
        raise ConfigError(f"config section {section!r} must be a table, got {type(values).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    values = renamed(section, values)
    unknown = set(values) - names
    if unknown:
        raise ConfigError(f"unknown key {section}.{sorted(unknown)[0]} (known: {', '.join(sorted(names))})")
    typed = {k: _coerce(v, hints[k], f"{section}.{k}") for k, v in values.items()}
    try:
        return cls(**typed)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc)) from None


def _coerce(value: Any, hint: Any, name: str) -> Any:
    """Convert a TOML/JSON/CLI value to the field's declared type, or raise ConfigError."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], name)
    if origin in (tuple, list):
        if isinstance(value, str):
            value = [v for v in value.strip("[]() ").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name} must be a list, got {value!r}")
        return tuple(_coerce(v, args[0] if args else int, name) for v in value)
    try:
        if hint is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on"):
                return True
            if isinstance(value, str) and value.lower() in ("false", "0", "no", "off"):
                return False
            raise ValueError
        if hint is int:
            if isinstance(value, bool):
                raise ValueError
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(value)
        if hint is float:
            if isinstance(value, bool):
                raise ValueError
            out = float(value)
            if math.isnan(out):
                raise ValueError
            return out
        if hint is str:
            return str(value)
    except (ValueError, TypeError):
        raise ConfigError(f"{name} must be {getattr(hint, '__name__', hint)}, got {value!r}") from None
    return value


def parse_set(items: list[str]) -> dict[str, dict[str, str]]:
    """``["channel.beta=1.5", ...]`` -> ``{"channel": {"beta": "1.5"}}`` (untyped strings)."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set expects section.key=value, got {item!r}")
        key, value = item.split("=", 1)
        section, name = key.split(".", 1)
        if not section or not name:
            raise ConfigError(f"--set expects section.key=value, got {item!r}")
        out.setdefault(section.strip(), {})[name.strip()] = value.strip()
    return out


def load_preset(task: str, preset: str) -> dict[str, dict[str, Any]]:
    """The override sections of a packaged preset (``presets/<task>-<preset>.toml``)."""
    every = PRESETS + tuple(p for names in TASK_PRESETS.values() for p in names)
    if preset not in every:
        raise ConfigError(f"preset must be one of {every}, got {preset!r}")
    name = f"{task}-{preset}.toml"
    try:
        text = resources.files("airgnn_mesh.presets").joinpath(name).read_text()
    except FileNotFoundError:
        raise ConfigError(f"no preset {preset!r} for task {task!r}") from None
    return tomllib.loads(text)


SECTIONS = ("model", "channel", "train", "data")
RUN_KEYS = {"task": str, "mode": str, "seed": int, "preset": str}  # a config file's top-level keys


def load_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """A full or partial config in the preset format (``--config FILE.toml``).

    Tables ``[model]``, ``[channel]``, ``[train]``, ``[data]`` hold overrides, as in a preset;
    top-level ``task``, ``mode``, ``seed`` and ``preset`` may stand in for the command's flags.
    A saved run's config (``metrics.json``'s "config", as TOML) is a full config. Returns the
    parsed document; ConfigError naming the file and the bad key or value otherwise.
    """
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"--config {path}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"--config {path}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--config {path}: not valid TOML ({exc})") from None
    for key, value in doc.items():
        if key in SECTIONS:
            if not isinstance(value, dict):
                raise ConfigError(f"--config {path}: [{key}] must be a table, got {value!r}")
        elif key in RUN_KEYS:
            doc[key] = _coerce(value, RUN_KEYS[key], key)
        else:
            raise ConfigError(f"--config {path}: unknown key {key!r} (have {', '.join([*RUN_KEYS, *SECTIONS])})")
    return doc


def merge_overrides(*sources: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Section overrides of several sources, later ones winning key by key (file, then --set)."""
    out: dict[str, dict[str, Any]] = {}
    for src in sources:
        for section, kv in src.items():
            if section in SECTIONS:
                out.setdefault(section, {}).update(renamed(section, kv))
    return out


def resolve(
    task: str, mode: str, preset: str = "quick", seed: int = 0, overrides: dict[str, dict[str, Any]] | None = None
) -> RunConfig:
    """Defaults <- preset <- overrides, validated. Raises ConfigError naming a bad value."""
    if task not in TASKS:
        raise ConfigError(f"task must be one of {TASKS}, got {task!r}")
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
    sections: dict[str, dict[str, Any]] = {"model": {}, "channel": {}, "train": {}, "data": {}}
    for src in (load_preset(task, preset), overrides or {}):
        for section, kv in src.items():
            if section not in sections:
                raise ConfigError(f"unknown config section {section!r} (have model, channel, train, data)")
            if not isinstance(kv, dict):
                raise ConfigError(f"config section {section!r} must be a table")
            sections[section].update(renamed(section, kv))
    types = _section_types()
    run = RunConfig(
        task=task,
        mode=mode,
        seed=int(seed),
        preset=preset,
        model=_build(types["model"], sections["model"], "model"),
        channel=_build(ChannelConfig, sections["channel"], "channel"),
        train=_build(TrainConfig, sections["train"], "train"),
        data=_build(data_config_type(task), sections["data"], "data"),
    )
    return run


def channels_for_mode(cfg: RunConfig) -> tuple[ChannelConfig, ChannelConfig]:
    """(training channel, test channel) of a mode (paper Sec. VII-A's four methods).

    * ``ideal``: a GNN trained and tested without fading or noise (reference upper bound).
    * ``gnn-air``: trained ideal, tested over the channel without CSI (the practical baseline).
    * ``airgnn-nocsi``: trained and tested over the channel without CSI (Alg. 3).
    * ``airgnn-csi``: trained and tested with truncated channel inversion (Alg. 2).
    """

    air = dataclasses.replace(cfg.channel, csi=False)
    if cfg.mode == "ideal":
        return IDEAL, IDEAL
    if cfg.mode == "gnn-air":
        return IDEAL, air
    if cfg.mode == "airgnn-nocsi":
        return air, air
    return dataclasses.replace(cfg.channel, csi=True), dataclasses.replace(cfg.channel, csi=True)


def channel_from_dict(d: dict) -> ChannelConfig:
    """A ChannelConfig from a saved (JSON) config section."""
    return _build(ChannelConfig, d, "channel")
