"""Synthetic surface EMG for the simulated rig.

Surface EMG is modelled as band-limited noise (20-450 Hz) whose amplitude follows the muscle's
activation, on top of a baseline of amplifier and electrode noise, at 2 kHz, in volts at the
DAQ input (after the Bagnoli's hardware gain of 1000).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EmgSynthConfig:
    """Synthetic EMG: rates in Hz, amplitudes in volts RMS at the DAQ."""

    sample_rate_hz: float = 2000.0
    band_hz: tuple[float, float] = (20.0, 450.0)
    baseline_rms_v: float = 0.004
    full_activation_rms_v: float = 0.45
    segment_s: float = 60.0


class BandLimitedNoise:
    """Unit-RMS noise band-limited to ``band_hz``, produced in segments from one generator.

    Each segment is white Gaussian noise shaped in the frequency domain by a raised-cosine
    band-pass, so its spectrum lies within the band; segments are drawn in order from ``rng``,
    so the stream is a deterministic function of the seed.
    """

    def __init__(self, config: EmgSynthConfig, n_channels: int, rng: np.random.Generator) -> None:
        self.config = config
        self.n_channels = n_channels
        self.rng = rng
        self._segment = np.zeros((n_channels, 0))
        self._white = np.zeros((n_channels, 0))
        self._pos = 0
        n = int(config.segment_s * config.sample_rate_hz)
        f = np.fft.rfftfreq(n, 1.0 / config.sample_rate_hz)
        lo, hi = config.band_hz
        edge = 10.0  # Hz of raised-cosine roll-off at each edge
        mask = np.clip((f - lo) / edge + 0.5, 0.0, 1.0) * np.clip((hi - f) / edge + 0.5, 0.0, 1.0)
        self._mask = np.sin(0.5 * np.pi * mask) ** 2
        self._n = n
        self._ahead: list[tuple[np.ndarray, np.ndarray]] = []

    def _make_segment(self) -> tuple[np.ndarray, np.ndarray]:
        white = self.rng.standard_normal((self.n_channels, self._n))
        shaped = np.fft.irfft(np.fft.rfft(white, axis=1) * self._mask, n=self._n, axis=1)
        shaped /= shaped.std(axis=1, keepdims=True)
        # the amplifier's own (white) noise, drawn in bulk alongside
        return shaped, self.rng.standard_normal((self.n_channels, self._n))

    def prefill(self, duration_s: float) -> None:
        """Draw the segments for the next ``duration_s`` seconds now (the same numbers as
        drawing them when needed), so a real-time loop never waits for one."""
        have = len(self._ahead) * self._n + self._segment.shape[1] - self._pos
        while have < duration_s * self.config.sample_rate_hz:
            self._ahead.append(self._make_segment())
            have += self._n

    def _refill(self) -> None:
        if self._ahead:
            self._segment, self._white = self._ahead.pop(0)
        else:
            self._segment, self._white = self._make_segment()
        self._pos = 0

    def take(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` samples per channel of band-limited and of white unit noise,
        each (channels, n)."""
        if self._pos + n <= self._segment.shape[1]:  # the common case: one slice
            a = self._pos
            self._pos += n
            return self._segment[:, a : a + n], self._white[:, a : a + n]
        band = np.empty((self.n_channels, n))
        white = np.empty((self.n_channels, n))
        filled = 0
        while filled < n:
            if self._pos >= self._segment.shape[1]:
                self._refill()
            k = min(n - filled, self._segment.shape[1] - self._pos)
            band[:, filled : filled + k] = self._segment[:, self._pos : self._pos + k]
            white[:, filled : filled + k] = self._white[:, self._pos : self._pos + k]
            self._pos += k
            filled += k
        return band, white


class EmgSynth:
    """Turns per-step muscle activations into raw 2 kHz EMG blocks."""

    def __init__(self, config: EmgSynthConfig, n_channels: int, rng: np.random.Generator) -> None:
        self.config = config
        self.noise = BandLimitedNoise(config, n_channels, rng)
        self.rng = rng
        self._prev = np.zeros(n_channels)
        self._ramp: np.ndarray | None = None

    def block(self, activation: np.ndarray, n_samples: int) -> np.ndarray:
        """Activations (channels,) in [0, 1] at the end of this block -> volts (channels, n).

        The envelope ramps linearly from the previous block's activation, so a contraction has
        no step edge inside the signal.
        """
        cfg = self.config
        if self._ramp is None or self._ramp.shape[0] != n_samples:
            self._ramp = np.arange(1, n_samples + 1) / n_samples
        act = np.clip(np.asarray(activation, dtype=np.float64), 0.0, 1.0)
        env = self._prev[:, None] + (act - self._prev)[:, None] * self._ramp[None, :]
        self._prev = act
        band, white = self.noise.take(n_samples)
        return band * (env * cfg.full_activation_rms_v) + white * cfg.baseline_rms_v
