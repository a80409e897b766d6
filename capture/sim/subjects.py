"""Simulated subjects: named profiles, profile files, and a seeded population.

A subject is a :class:`~dynswitch.capture.sim.user.UserConfig` (every knob documented there
with its unit and default) and a seed of its own, so two subjects on the same recording seed
meet different balls and make different choices.

- Named profiles: ``default`` (the calibrated subject; ``sim-subject`` is the same), ``regular``
  (variability 0: the plan of every ball follows from the task's state, nothing random but the
  balls), ``varied`` (variability 2).
- A profile file: TOML or JSON naming any fields of ``UserConfig`` (tuples as lists), e.g.
  ``wrist_first_chance = 0.4`` and ``switch_time_s = [1.0, 1.6, 2.1]``; unnamed fields keep
  their defaults. Files are data: read with ``tomllib`` / ``json``, checked field by field.
- A population (:func:`population`): N subjects whose habits differ from one to the next, drawn
  around the default from one seed: approach habit, speed, switching pace, tendencies to
  correct, overshoot, hesitate and re-grasp, how quickly a changed list becomes familiar, and
  how fast they tire.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...schemas.errors import ConfigError
from .user import UserConfig

PROFILES: dict[str, UserConfig] = {
    "default": UserConfig(),
    "sim-subject": UserConfig(),
    "regular": UserConfig(variability=0.0),
    "varied": UserConfig(variability=2.0),
}
"""Built-in subjects by name."""


@dataclass(frozen=True)
class Subject:
    """A simulated subject: its name (recorded as the subject id), habits and own seed."""

    name: str
    user: UserConfig
    seed: int


def _subject_seed(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def profile(name_or_path: str) -> Subject:
    """The subject of ``--subject``: a built-in name, a profile file, or, for any other name,
    the default habits under that name (a real subject's id on the rig)."""
    p = Path(name_or_path)
    if name_or_path in PROFILES:
        return Subject(name_or_path, PROFILES[name_or_path], 0)
    if p.suffix.lower() in (".toml", ".json"):
        if not p.is_file():
            raise ConfigError(f"{p}: no such subject profile file")
        user = load_profile(p)
        return Subject(p.stem, user, _subject_seed(p.stem))
    return Subject(name_or_path, UserConfig(), 0)


def load_profile(path: Path) -> UserConfig:
    """A ``UserConfig`` from a TOML or JSON file of field names and values."""
    try:
        raw = path.read_bytes()
        data = tomllib.loads(raw.decode()) if path.suffix.lower() == ".toml" else json.loads(raw)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ConfigError(f"{path}: not a readable subject profile ({e})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a subject profile is a table of UserConfig fields")
    return user_config(data, str(path))


def user_config(data: dict[str, Any], where: str = "profile") -> UserConfig:
    """Check ``data`` field by field against ``UserConfig`` and build it."""
    fields = {f.name: f for f in dataclasses.fields(UserConfig)}
    base = UserConfig()
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key not in fields:
            raise ConfigError(f"{where}: unknown subject field {key!r}")
        default = getattr(base, key)
        if isinstance(default, tuple):
            if not isinstance(value, list | tuple) or len(value) != len(default):
                raise ConfigError(f"{where}: {key} takes {len(default)} numbers")
            value = tuple(_number(v, key, where) for v in value)
        else:
            value = _number(value, key, where)
        out[key] = value
    return dataclasses.replace(base, **out)


def _number(v: Any, key: str, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
        raise ConfigError(f"{where}: {key} must be a finite number >= 0, not {v!r}")
    return float(v)


def population(n: int, seed: int, base: UserConfig | None = None) -> list[Subject]:
    """``n`` subjects drawn around ``base`` (the default subject) from ``seed``.

    Each habit is the base value times a lognormal factor (or, for the approach habit, a
    uniform draw), so subjects differ the way people do while the population's centre stays
    at the calibrated subject.
    """
    if n < 1:
        raise ConfigError("a population has at least one subject")
    b = base or UserConfig()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5B1EC7]))
    out = []
    for k in range(n):

        def f(sigma: float) -> float:
            return float(math.exp(sigma * rng.standard_normal()))

        pace = f(0.10)
        speed = f(0.15)
        user = dataclasses.replace(
            b,
            switch_time_s=tuple(round(t * pace, 4) for t in b.switch_time_s),
            max_speed=tuple(round(v * speed, 3) for v in b.max_speed),
            wrist_first_chance=round(float(rng.uniform(0.02, 0.6)), 4),
            overshoot_chance=round(min(1.0, b.overshoot_chance * f(0.5)), 4),
            regrasp_chance=round(min(1.0, b.regrasp_chance * f(0.5)), 4),
            correction_chance=round(min(1.0, b.correction_chance * f(0.5)), 4),
            hesitation_chance=round(min(1.0, b.hesitation_chance * f(0.5)), 4),
            list_error_chance=round(min(1.0, b.list_error_chance * f(0.4)), 4),
            familiarity_half_switches=round(b.familiarity_half_switches * f(0.5), 3),
            fatigue_per_trial=round(b.fatigue_per_trial * f(0.4), 5),
            fatigue_per_min=round(b.fatigue_per_min * f(0.4), 5),
        )
        name = f"subject-{k + 1:02d}"
        out.append(Subject(name, user, _subject_seed(f"{seed}/{name}")))
    return out
