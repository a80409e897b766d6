"""Learner configuration: a frozen dataclass with the paper's defaults, JSON round-trip."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from typing import Any

from dynswitch.learn.errors import LearnError
from dynswitch.learn.tiles import TileCoderConfig

TRACES = ("replacing", "accumulating")
TRACE_DECAYS = ("gamma_lambda", "lambda")
ALGORITHMS = ("td_lambda", "true_online")


@dataclass(frozen=True)
class LearnerConfig:
    """Configuration of a Horde of GVFs; the defaults are the paper's (Algorithm 1).

    All GVFs of a Horde share one feature vector, one gamma, one lambda and one step size,
    hence one eligibility trace. GVFs that need another gamma belong in another Horde.

    Attributes:
        gamma: discount per 20 ms step (0.992: half-life about 125 steps, 2.5 s).
        lambda_: trace-decay parameter.
        alpha: step size; None means 0.3 / n_active (0.3 / 169 for the paper's coder).
        trace: "replacing" (paper) or "accumulating"; TD(lambda) only (true online TD(lambda)
            always uses its dutch trace and ignores this field).
        trace_decay: "gamma_lambda" (standard TD(lambda), RLPark: the trace decays by
            gamma * lambda) or "lambda" (Algorithm 1 read literally: by lambda alone).
        algorithm: "td_lambda" or "true_online" (van Seijen and Sutton 2014).
        n_gvfs: number of GVFs G, one cumulant each.
        tiles: the tile coder.
    """

    gamma: float = 0.992
    lambda_: float = 0.999
    alpha: float | None = None
    trace: str = "replacing"
    trace_decay: str = "gamma_lambda"
    algorithm: str = "td_lambda"
    n_gvfs: int = 4
    tiles: TileCoderConfig = field(default_factory=TileCoderConfig)

    def __post_init__(self) -> None:
        for name in ("gamma", "lambda_"):
            value = getattr(self, name)
            if not _is_real(value) or not 0.0 <= value <= 1.0:
                raise LearnError(f"{name} must be a number in [0, 1], got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.alpha is not None:
            if not _is_real(self.alpha) or not (math.isfinite(self.alpha) and self.alpha > 0):
                raise LearnError(f"alpha must be a positive number or None, got {self.alpha!r}")
            object.__setattr__(self, "alpha", float(self.alpha))
        if self.trace not in TRACES:
            raise LearnError(f"trace must be one of {TRACES}, got {self.trace!r}")
        if self.trace_decay not in TRACE_DECAYS:
            raise LearnError(f"trace_decay must be one of {TRACE_DECAYS}, got {self.trace_decay!r}")
        if self.algorithm not in ALGORITHMS:
            raise LearnError(f"algorithm must be one of {ALGORITHMS}, got {self.algorithm!r}")
        if isinstance(self.n_gvfs, bool) or not isinstance(self.n_gvfs, int) or self.n_gvfs < 1:
            raise LearnError(f"n_gvfs must be a positive integer, got {self.n_gvfs!r}")
        if not isinstance(self.tiles, TileCoderConfig):
            raise LearnError("tiles must be a TileCoderConfig")

    @property
    def step_size(self) -> float:
        """The step size actually used: ``alpha``, or 0.3 / n_active when it is None."""
        return self.alpha if self.alpha is not None else 0.3 / self.tiles.n_active

    @property
    def decay(self) -> float:
        """Per-step trace decay factor: gamma * lambda_, or lambda_ alone."""
        return self.gamma * self.lambda_ if self.trace_decay == "gamma_lambda" else self.lambda_

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dictionary; ``tiles`` is nested."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["tiles"] = self.tiles.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LearnerConfig:
        """Inverse of :meth:`to_dict`; raises LearnError on unknown or malformed fields."""
        if not isinstance(d, dict):
            raise LearnError("learner configuration must be a JSON object")
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise LearnError(f"unknown learner configuration fields: {sorted(unknown)}")
        kwargs = dict(d)
        if "tiles" in kwargs:
            kwargs["tiles"] = TileCoderConfig.from_dict(kwargs["tiles"])
        return cls(**kwargs)

    def to_json(self) -> str:
        """JSON text of :meth:`to_dict`, with sorted keys (stable, fit for metadata)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> LearnerConfig:
        """Inverse of :meth:`to_json`."""
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LearnError(f"learner configuration is not valid JSON: {exc}") from exc
        return cls.from_dict(d)


def _is_real(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
