"""One setting of a sweep (a label, an agent, real time or not, config overrides) and how a
setting becomes the :class:`RunSpec` that ``rtrl train`` would build (docs/sweeps.md).

Overrides use the flat field names of ``rtrl train``'s flags with underscores
(``pop_art``, ``beta``, ``separate``, ``start_training``, ``env_kwargs``): any field of
``EnvConfig``, the agent's config or ``TrainConfig``. They are applied, like explicit flags,
over the ``paper`` preset of ``rtrl train``.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from typing import Any

from rtrl.envs import EnvConfig
from rtrl.experiments.presets import PRESETS, Preset
from rtrl.training import TrainConfig
from rtrl.training.spec import AGENTS, RunSpec

#: Folder-safe names: setting labels and env folder names.
FOLDER_NAME = re.compile(r"[A-Za-z0-9._-]+")
#: The file a sweep writes in its folder; no setting may take its name.
SWEEP_FILE = "sweep.json"
#: Fields the sweep sets for every run itself (field -> where they come from).
SWEEP_OWNED = {
    "env": "the sweep's envs",
    "id": "the sweep's envs",
    "real_time": "the setting's real_time",
    "seed": "the sweep's seeds",
    "steps": "the sweep's steps",
    "out": "the sweep folder",
    "progress": "the sweep (always off)",
}
SETTING_KEYS = ("label", "agent", "real_time", "overrides", "clock")


class SweepError(ValueError):
    """A problem with a sweep's definition or with its folder (one clear line)."""


def check_folder_name(name: object, what: str) -> str:
    """``name`` if it is a safe folder name (``[A-Za-z0-9._-]+``, not starting with ``.``
    or ``-``, not ``sweep.json``), else :class:`SweepError` quoting it."""
    if (
        not isinstance(name, str)
        or not FOLDER_NAME.fullmatch(name)
        or name[0] in ".-"
        or name == SWEEP_FILE
    ):
        raise SweepError(
            f"{what} {name!r} is not a folder name: use letters, digits, '.', '_' and '-' "
            f"(not first: '.', '-'), and not {SWEEP_FILE!r}"
        )
    return name


@cache
def field_sections(agent: str) -> dict[str, tuple[tuple[str, str], ...]]:
    """Flat field name -> the ``(section, field)`` pairs it sets, as ``rtrl train``'s flags:
    ``EnvConfig.id`` is ``env``; a name in several configs sets all of them."""
    sections: dict[str, list[tuple[str, str]]] = {}
    for section, config_class in (
        ("env", EnvConfig),
        ("agent", AGENTS[agent][1]),
        ("train", TrainConfig),
    ):
        for f in dataclasses.fields(config_class):
            name = "env" if (config_class, f.name) == (EnvConfig, "id") else f.name
            sections.setdefault(name, []).append((section, f.name))
    return {name: tuple(targets) for name, targets in sections.items()}


def unknown_field_message(name: str, agent: str | None, where: str) -> str:
    """``where``: ``name`` is not a field of ``agent``'s configs (of TrainConfig if None),
    with close matches."""
    known = field_sections(agent) if agent else _train_fields()
    close = difflib.get_close_matches(name, list(known), n=3)
    hint = f" (did you mean {' or '.join(close)}?)" if close else ""
    if agent is None:
        return (
            f"{where}: {name!r} is not a TrainConfig field{hint}; agent and env fields go in "
            "a setting's overrides"
        )
    return (
        f"{where}: {name!r} is not a field of EnvConfig, {AGENTS[agent][1].__name__} or "
        f"TrainConfig{hint}; use rtrl train's flag names with underscores (pop_art, beta)"
    )


def _train_fields() -> dict[str, tuple[tuple[str, str], ...]]:
    return {name: (("train", name),) for name in TrainConfig.field_names()}


def resolve_run_spec(
    agent: str, fields: Mapping[str, Any], preset: Preset = PRESETS["paper"]
) -> RunSpec:
    """The :class:`RunSpec` that ``rtrl train AGENT --preset PRESET`` with the flags
    ``fields`` (flat names, see :func:`field_sections`) builds.

    Raises:
        ValueError, TypeError: an unknown field (naming it), or an invalid value or
            combination (the configs' own validation).
    """
    known = field_sections(agent)
    base = {"env": preset.env, "agent": getattr(preset, agent), "train": preset.train}
    changes: dict[str, dict[str, Any]] = {section: {} for section in base}
    for name, value in fields.items():
        if name not in known:
            raise ValueError(unknown_field_message(name, agent, "rtrl train"))
        for section, field_name in known[name]:
            changes[section][field_name] = tuple(value) if isinstance(value, list) else value
    configs = {s: dataclasses.replace(c, **changes[s]) for s, c in base.items()}
    return RunSpec(agent, configs["env"], configs["agent"], configs["train"])


def check_fields(fields: Mapping[str, Any], agent: str | None, where: str) -> dict[str, Any]:
    """``fields`` as a plain dict (lists as tuples) after checking its names: fields of
    ``agent``'s configs (of TrainConfig if None), not set by the sweep itself;
    :class:`SweepError` naming the first bad one."""
    if not isinstance(fields, Mapping) or not all(isinstance(k, str) for k in fields):
        raise SweepError(f"{where} must be a table of config fields, got {fields!r}")
    for name in fields:
        if name in SWEEP_OWNED:
            raise SweepError(f"{where}: {name!r} is set by {SWEEP_OWNED[name]}, not here")
        if name not in (field_sections(agent) if agent else _train_fields()):
            raise SweepError(unknown_field_message(name, agent, where))
    return {k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()}


def jsonable(fields: Mapping[str, Any]) -> dict[str, Any]:
    """Config fields as JSON/TOML values (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}


@dataclass(frozen=True)
class Setting:
    """One line of a figure's legend: an agent in one interaction setting, with overrides.

    Example:
        >>> setting = Setting("sac-e", "sac", real_time=False, overrides={"pop_art": False})
        >>> setting.overrides, setting.clock
        ({'pop_art': False}, None)
    """

    label: str
    """Folder name of the setting's runs (``[A-Za-z0-9._-]+``), unique in a sweep."""
    agent: str
    """``sac`` or ``rtac``."""
    real_time: bool = True
    """False: the turn-based env E (SAC only; RTAC is built for RTMDP(E))."""
    overrides: Mapping[str, Any] = field(default_factory=dict)
    """Config fields by flat name (``{"pop_art": False}``, ``{"beta": 0.4}``), over the
    paper defaults and the sweep's ``train``."""
    clock: Mapping[str, Any] | None = None
    """Train against a clock (``rtrl train --clock``): the fields of
    :class:`~rtrl.realtime.live_config.LiveConfig` by name (``{"clock": "virtual", "dt":
    0.05, "compute_ms": 145, "inference_workers": "auto"}``); None: the turn-based loop."""

    def __post_init__(self) -> None:
        label = check_folder_name(self.label, "setting label")
        if self.agent not in AGENTS:
            raise SweepError(
                f"setting {label!r}: unknown agent {self.agent!r}; choose one of {sorted(AGENTS)}"
            )
        if not isinstance(self.real_time, bool):
            raise SweepError(f"setting {label!r}: real_time must be true or false")
        if self.agent == "rtac" and not self.real_time:
            raise SweepError(
                f"setting {label!r}: rtac runs in real time only (its critic reads the action "
                "part of the RTMDP observation); use agent sac for real_time = false"
            )
        where = f"setting {label!r} overrides"
        object.__setattr__(self, "overrides", check_fields(self.overrides, self.agent, where))
        self.spec({})  # the values too, over the paper defaults
        if self.clock is not None:
            object.__setattr__(self, "clock", self.live_config().to_dict())

    def live_config(self) -> Any:
        """The :class:`~rtrl.realtime.live_config.LiveConfig` of :attr:`clock` (None without
        one); :class:`SweepError` naming the setting if it is invalid."""
        if self.clock is None:
            return None
        from rtrl.realtime.live_config import LiveConfig

        if not isinstance(self.clock, Mapping):
            raise SweepError(f"setting {self.label!r}: clock is a table of clock settings")
        if not self.real_time:
            raise SweepError(
                f"setting {self.label!r}: a clock gives the agent x = (s, a): real_time must "
                "be true"
            )
        try:
            return LiveConfig.from_dict(dict(self.clock))
        except (ValueError, TypeError) as error:
            raise SweepError(f"setting {self.label!r} clock: {error}") from None

    def spec(self, fields: Mapping[str, Any]) -> RunSpec:
        """The run's spec: paper defaults, then ``fields`` (the sweep's), then this setting's
        overrides and real_time; :class:`SweepError` naming the setting if invalid."""
        try:
            return resolve_run_spec(
                self.agent, {**fields, **self.overrides, "real_time": self.real_time}
            )
        except (ValueError, TypeError) as error:
            raise SweepError(f"setting {self.label!r}: {error}") from None

    def to_dict(self) -> dict[str, Any]:
        """JSON/TOML-ready; :meth:`from_dict` inverts it."""
        data = {
            "label": self.label,
            "agent": self.agent,
            "real_time": self.real_time,
            "overrides": jsonable(self.overrides),
        }
        if self.clock is not None:  # a setting without one writes what it always did
            data["clock"] = jsonable(self.clock)
        return data

    @classmethod
    def from_dict(cls, data: Any) -> Setting:
        """A setting from a ``[[settings]]`` table; :class:`SweepError` naming a bad key."""
        if not isinstance(data, Mapping):
            raise SweepError(f"a setting is a table with {', '.join(SETTING_KEYS)}, not {data!r}")
        name = f"setting {data.get('label')!r}" if "label" in data else "a setting"
        unknown = sorted(set(data) - set(SETTING_KEYS))
        if unknown:
            raise SweepError(
                f"{name}: unknown key {unknown[0]!r} (keys: {', '.join(SETTING_KEYS)}; config "
                "fields go in [settings.overrides])"
            )
        missing = [key for key in ("label", "agent") if key not in data]
        if missing:
            raise SweepError(f"{name}: missing key {missing[0]!r}")
        return cls(**data)
