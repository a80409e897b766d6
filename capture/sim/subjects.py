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

from ...inputs import TEXT_LIMIT, read_text
from ...schemas.errors import ConfigError
from .user import CHOICES, LIMITS, RANGES, UserConfig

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
        if not p.exists():  # anything there but a regular file is refused as it is read
            raise ConfigError(f"{p}: no such subject profile file")
        user = load_profile(p)
        return Subject(p.stem, user, _subject_seed(p.stem))
    return Subject(name_or_path, UserConfig(), 0)


def load_profile(path: Path) -> UserConfig:
    """A ``UserConfig`` from a TOML or JSON file of field names and values, every value
    checked (:func:`user_config`); a bad file is one :class:`ConfigError` (or, for a path
    that is not a readable regular file, :class:`ReadError`) naming the file."""
    text = read_text(path, "a subject profile", TEXT_LIMIT)
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        else:
            # NaN and Infinity parse, and are then refused by name, as any other bad value
            data = json.loads(text, object_pairs_hook=_unique_pairs)
    except RecursionError:
        raise ConfigError(f"{path}: not a subject profile (nested too deeply)") from None
    except ValueError as e:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise ConfigError(f"{path}: not a readable subject profile ({_line(e)})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a subject profile is a table of UserConfig fields")
    return user_config(data, str(path))


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object, refusing a key given twice (TOML refuses it itself)."""
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"{k!r} is given twice")
        out[k] = v
    return out


def _line(e: Exception) -> str:
    """An exception's text on one line."""
    return " ".join(str(e).split())


def user_config(data: dict[str, Any], where: str = "profile") -> UserConfig:
    """Check ``data`` field by field against ``UserConfig``'s :data:`~.user.LIMITS` and build
    it; the first bad value is one :class:`ConfigError` naming ``where`` and the field."""
    fields = {f.name for f in dataclasses.fields(UserConfig)}
    base = UserConfig()
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key not in fields:
            raise ConfigError(f"{where}: unknown subject field {_show(key)}")
        default = getattr(base, key)
        if isinstance(default, tuple):
            n = len(default)
            if not isinstance(value, list | tuple) or len(value) != n:
                raise ConfigError(f"{where}: {key} takes {n} numbers (a list), not {_show(value)}")
            value = tuple(_number(v, key, where) for v in value)
            if key in RANGES and value[0] > value[1]:
                raise ConfigError(f"{where}: {key} is [lo, hi] with lo <= hi, not {list(value)}")
        else:
            value = _number(value, key, where)
        out[key] = value
    return dataclasses.replace(base, **out)


def _number(v: Any, key: str, where: str) -> float:
    """``v`` as the float of knob ``key`` if it is a number within the knob's limits."""
    lim = LIMITS[key]
    ok = isinstance(v, int | float) and not isinstance(v, bool) and lim.lo <= v <= lim.hi
    if ok and key in CHOICES and v not in CHOICES[key]:
        ok = False
    if not ok:  # NaN fails the comparison; a huge integer is compared exactly
        if key in CHOICES:
            allowed = " or ".join(f"{c:g}" for c in CHOICES[key])
        else:
            allowed = f"a finite number from {lim.lo:g} to {lim.hi:g} ({lim.what})"
        raise ConfigError(f"{where}: {key} must be {allowed}, not {_show(v)}")
    return float(v)


def _show(v: Any, most: int = 40) -> str:
    """``repr(v)`` cut to ``most`` characters: a refusal stays one short line."""
    try:
        text = repr(v)
    except ValueError:  # an integer too long to print
        return "a number too large"
    text = " ".join(text.split())
    return text if len(text) <= most else text[: most - 3] + "..."


MAX_SUBJECTS = 999
"""The largest population: the subject-NN names and ``--subjects`` stop there."""


def population(n: int, seed: int, base: UserConfig | None = None) -> list[Subject]:
    """``n`` subjects drawn around ``base`` (the default subject) from ``seed``.

    Each habit is the base value times a lognormal factor (or, for the approach habit, a
    uniform draw), so subjects differ the way people do while the population's centre stays
    at the calibrated subject.
    """
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_SUBJECTS:
        raise ConfigError(f"a population has 1 to {MAX_SUBJECTS} subjects, not {_show(n)}")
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
