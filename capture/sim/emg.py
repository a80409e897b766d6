"""Synthetic surface EMG for the simulated rig, shaped like a forearm's.

Each muscle under an electrode is a source of Gaussian noise with the surface-EMG spectrum of
Shwedyk, Balasubramanian and Scott (1977), "A nonstationary model for the electromyogram",
IEEE Trans. Biomed. Eng. 24(5), the shape Farina and Merletti (2000, J. Electromyogr.
Kinesiol. 10(5)) use to test EMG estimators:

    P(f) = f_h^4 f^2 / ((f^2 + f_l^2) (f^2 + f_h^2)^2)

seen through the amplifier's band (the Bagnoli's 20 Hz high-pass and 450 Hz low-pass, here
second- and fourth-order Butterworth magnitudes). With f_l = 60 Hz and f_h = 100 Hz the
spectrum peaks near 60 Hz, its median frequency is about 86 Hz and about 63% of its power lies
in 50-150 Hz, as in forearm recordings (median frequencies of 60-120 Hz; Merletti and Parker
(2004), "Electromyography: Physiology, Engineering, and Noninvasive Applications", ch. 9).

A source's amplitude follows its muscle's activation. Every electrode also picks up a fraction
of its neighbours' sources (crosstalk, a mixing matrix), the antagonist of a driven control
muscle co-contracts a little, and the amplifier adds its own noise; optionally mains hum and
motion artefacts (low-frequency transients when the arm moves fast and at a press). Fatigue
(0 fresh to 1 exhausted) compresses the spectrum toward low frequencies (the median frequency
falls as conduction velocity does; Merletti, Knaflitz and De Luca (1990), J. Appl. Physiol.
69(5)) and raises the amplitude for the same activation. Samples are 2 kHz volts at the DAQ
input (after the Bagnoli's hardware gain of 1000).

The numbers are the same on every x86-64 CPU: the responses use products, not numpy's power
(whose CPU-specific loops round differently), and a block is summed in a fixed order in a
compiled kernel, not by a BLAS library (``tests/capture/sim/test_determinism.py``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..emg import mav, mav_into


@dataclass(frozen=True)
class EmgSynthConfig:
    """Synthetic EMG. Every knob with its unit; the defaults are a fresh forearm."""

    sample_rate_hz: float = 2000.0  # Hz
    band_hz: tuple[float, float] = (20.0, 450.0)  # amplifier high-pass and low-pass, Hz
    spectrum_hz: tuple[float, float] = (60.0, 100.0)  # Shwedyk f_l, f_h at no fatigue, Hz
    baseline_rms_v: float = 0.004  # amplifier and electrode noise, V RMS per channel
    full_activation_rms_v: float = 0.45  # an electrode's own muscle at activation 1, V RMS
    # crosstalk[c][j]: the fraction of source j's amplitude that electrode c picks up
    # (extensor, flexor, switch); the diagonal is ignored (each electrode sees its own muscle
    # whole). Forearm muscles lie close together, so neighbours are seen (Mogk and Keir
    # (2003), J. Electromyogr. Kinesiol. 13(1)); the switch site is further from both.
    crosstalk: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.12, 0.04),
        (0.12, 1.0, 0.04),
        (0.05, 0.05, 1.0),
    )
    cocontraction: float = 0.08  # antagonist activation per unit of the driven control one
    mains_hz: float = 50.0  # mains frequency, Hz (50 or 60)
    mains_rms_v: float = 0.0  # mains hum on every channel, V RMS (0: none)
    motion_artefact_v_per_rad_s: float = 0.01  # artefact V RMS per rad/s of summed joint speed
    press_artefact_v: float = 0.012  # artefact V RMS at the onset of a full switch contraction
    artefact_decay_s: float = 0.15  # time constant of an artefact's decay, s
    artefact_hz: float = 12.0  # artefacts' low-pass corner (before the amplifier's high-pass)
    fatigue: float = 0.0  # 0 (fresh) to 1 (exhausted), dimensionless
    fatigue_frequency_drop: float = 0.3  # relative fall of the spectrum's frequencies at 1
    fatigue_amplitude_rise: float = 0.5  # relative rise of the amplitude at fatigue 1
    segment_samples: int = 40960  # noise is shaped by FFT in segments this long (samples)


def shape(config: EmgSynthConfig, f_hz: np.ndarray, fatigue: float = 0.0) -> np.ndarray:
    """Amplitude response (sqrt of the power spectrum, unnormalised) of one muscle's EMG at
    frequencies ``f_hz``: the Shwedyk shape, frequencies scaled down by fatigue, times the
    amplifier's band."""
    scale = 1.0 - config.fatigue_frequency_drop * min(max(fatigue, 0.0), 1.0)
    fl, fh = config.spectrum_hz[0] * scale, config.spectrum_hz[1] * scale
    f2 = f_hz * f_hz
    fh2 = fh * fh
    d = f2 + fh2
    p = (fh2 * fh2) * f2 / ((f2 + fl * fl) * (d * d))
    return np.sqrt(p) * amplifier_band(config, f_hz)


def amplifier_band(config: EmgSynthConfig, f_hz: np.ndarray) -> np.ndarray:
    """Magnitude response of the amplifier: 2nd-order high-pass, 4th-order low-pass."""
    lo, hi = config.band_hz
    x = f_hz / lo
    x2 = x * x
    hp = x2 / np.sqrt(1.0 + x2 * x2)
    y2 = (f_hz / hi) * (f_hz / hi)
    y4 = y2 * y2
    return hp / np.sqrt(1.0 + y4 * y4)


_Segment = tuple[np.ndarray, np.ndarray]  # draws, or a shaped segment: (sources, noise)


class ShapedNoise:
    """Unit-RMS noise sources for the synth, in FFT-shaped segments from one generator.

    A segment holds a muscle source per channel with the EMG spectrum of :func:`shape`, the
    amplifier's own noise per channel (white) and one low-frequency artefact source (cable
    and skin movement, seen by every electrode), drawn in order from ``rng``, so the stream
    is a deterministic function of the seed. :meth:`take` returns the sources and the
    artefact (four rows) and the three amplifier noises, as views of the segment.
    """

    def __init__(self, config: EmgSynthConfig, n_channels: int, rng: np.random.Generator) -> None:
        self.config = config
        self.n_channels = n_channels
        self.rng = rng
        self.fatigue = config.fatigue
        n = self._n = int(config.segment_samples)
        f = np.fft.rfftfreq(n, 1.0 / config.sample_rate_hz)
        self._f = f
        y2 = (f / config.artefact_hz) * (f / config.artefact_hz)
        lp = 1.0 / np.sqrt(1.0 + y2 * y2)
        self._artefact_filter = amplifier_band(config, f) * lp
        self._emg_filters: dict[float, np.ndarray] = {}
        # spectral bins drawn: up to where a response (the EMG's at no fatigue, its widest)
        # falls below 1% of its peak (power 1e-4) for good; the rest are zero
        self._emg_bins = _support(shape(config, f, 0.0))
        self._artefact_bins = _support(self._artefact_filter)
        self._segment = (np.zeros((n_channels + 1, 0)), np.zeros((n_channels, 0)))
        self._pos = 0
        self._ahead: list[tuple[_Segment, float, _Segment]] = []

    def _filters(self, fatigue: float) -> np.ndarray:
        """(4, bins) amplitude responses: the muscle sources (at ``fatigue``), the artefact."""
        filt = self._emg_filters.get(fatigue)
        if filt is None:
            emg = shape(self.config, self._f, fatigue)
            filt = np.stack([emg] * self.n_channels + [self._artefact_filter])
            self._emg_filters = {fatigue: filt}
        return filt

    def _draw(self) -> tuple[np.ndarray, np.ndarray]:
        """The random numbers of one segment: (4, bins, 2) normals, the real and imaginary
        parts of the spectrum of each source and the artefact; (3, n) amplifier noise."""
        c = self.n_channels
        z = np.zeros((c + 1, self._f.size, 2))
        z[:c, : self._emg_bins] = self.rng.standard_normal((c, self._emg_bins, 2))
        z[c, : self._artefact_bins] = self.rng.standard_normal((self._artefact_bins, 2))
        return z, self.rng.standard_normal((c, self._n))

    def _shaped(
        self, draws: tuple[np.ndarray, np.ndarray], fatigue: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """White Gaussian noise has independent Gaussian Fourier coefficients: coloured
        noise is their product with the response, transformed back once (a circular
        segment), each row scaled to unit RMS. -> (the three sources and the artefact,
        the amplifier noise), (4, n) and (3, n)."""
        z, white = draws
        spectrum = z.view(np.complex128)[..., 0] * self._filters(fatigue)  # (re, im) pairs
        coloured = np.fft.irfft(spectrum, n=self._n, axis=1)
        coloured /= np.sqrt(np.einsum("ij,ij->i", coloured, coloured) / self._n)[:, None]
        return coloured, white

    def prefill(self, duration_s: float) -> None:
        """Draw and shape the segments for the next ``duration_s`` seconds now (the same
        numbers as when needed), so a real-time loop never waits for one."""
        have = len(self._ahead) * self._n + self._segment[0].shape[1] - self._pos
        while have < duration_s * self.config.sample_rate_hz:
            draws = self._draw()
            self._ahead.append((draws, self.fatigue, self._shaped(draws, self.fatigue)))
            have += self._n

    def _refill(self) -> None:
        if self._ahead:
            draws, fatigue, shaped = self._ahead.pop(0)
            # fatigue changed since it was shaped: the same draws, the spectrum of now
            self._segment = shaped if fatigue == self.fatigue else self._shaped(draws, self.fatigue)
        else:
            self._segment = self._shaped(self._draw(), self.fatigue)
        self._pos = 0

    def take(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` samples: (4, n) the sources and the artefact, (3, n) the amplifier
        noise (views of the segment, or copies where a block spans two segments)."""
        sources, white = self._segment
        a = self._pos
        if a + n <= sources.shape[1]:
            self._pos = a + n  # the common case: slices of the segment
            return sources[:, a : a + n], white[:, a : a + n]
        out_s = np.empty((sources.shape[0], n))
        out_w = np.empty((white.shape[0], n))
        filled = 0
        while filled < n:
            if self._pos >= self._segment[0].shape[1]:
                self._refill()
            sources, white = self._segment
            k = min(n - filled, sources.shape[1] - self._pos)
            out_s[:, filled : filled + k] = sources[:, self._pos : self._pos + k]
            out_w[:, filled : filled + k] = white[:, self._pos : self._pos + k]
            self._pos += k
            filled += k
        return out_s, out_w


def _support(response: np.ndarray) -> int:
    """Bins up to the last where ``response`` is at least 1% of its peak."""
    return int(np.flatnonzero(response >= 0.01 * response.max())[-1]) + 1


# _consts of EmgSynth: co-contraction, gain (V RMS at activation 1, with the fatigue),
# motion artefact per rad/s, press artefact, baseline noise
_COCONTRACTION, _GAIN, _MOTION, _PRESS, _BASELINE = range(5)
_BLOCK_SIGNATURE = (
    "void(float64, float64, float64, float64, float64, float64[::1], float64[::1],"
    " float64[:, ::1], float64[:, ::1], float64[:, :], float64[:, :], float64, float64, int64,"
    " float64, float64[:, ::1], float64[::1])"
)


def _coefficients(x0, x1, x2, arm_speed, decay, state, consts, weights, coef):  # noqa: ANN001, ANN202
    """A block's coefficients of the noise rows into ``coef`` (3, 10): activations clipped
    to [0, 1], the co-contraction of the antagonist, the envelope from ``state[:3]`` (the
    previous block's) to the new, the artefact (``state[3]``) decayed and jolted by the
    arm's speed and a rising press. Each operation is the Python one of the synth before
    (``tests/reference/emg.py``), in its order; max(a, b) is ``b if b > a else a``."""
    a0 = 0.0 if x0 < 0.0 else (1.0 if x0 > 1.0 else x0)
    a1 = 0.0 if x1 < 0.0 else (1.0 if x1 > 1.0 else x1)
    a2 = 0.0 if x2 < 0.0 else (1.0 if x2 > 1.0 else x2)
    k = consts[_COCONTRACTION]
    c0, c1 = k * a1, k * a0
    a0, a1 = (c0 if c0 > a0 else a0), (c1 if c1 > a1 else a1)
    p0, p1, p2 = state[0], state[1], state[2]
    state[0], state[1], state[2] = a0, a1, a2
    g = consts[_GAIN]
    drive = consts[_MOTION] * arm_speed
    if a2 > p2:
        drive += consts[_PRESS] * (a2 - p2)
    art = state[3] * decay
    art = drive if drive > art else art
    state[3] = art
    b = consts[_BASELINE]
    scale = (g * p0, g * p1, g * p2, g * (a0 - p0), g * (a1 - p1), g * (a2 - p2), b, b, b, art)
    for c in range(weights.shape[0]):
        for i in range(10):
            coef[c, i] = weights[c, i] * scale[i]


_coefficients_into = njit(cache=True)(_coefficients)  # compiled with the block kernel


def _block(x0, x1, x2, arm_speed, decay, state, consts, weights, coef, sources, white, hum_v,  # noqa: ANN001, ANN202, E501
           hum_w, sample, rate_hz, out, mav_out):  # fmt: skip
    """One block of volts into ``out`` (3, n) from the rows of :meth:`ShapedNoise.take`
    (``sources`` (4, n): three muscles' sources then the artefact; ``white`` (3, n)). The
    coefficients of :func:`_coefficients` weigh ten rows: the three sources, the sources
    times the rising ramp (i + 1) / n of the block (the envelope from the last block's
    activation to this one's), the three amplifier noises and the artefact. Each sample is
    the sum over the ten in that order, one product and one addition at a time (no fused
    multiply-add, no reassociation: the same bits on every CPU, which a BLAS product, whose
    kernel is chosen for the CPU it runs on, does not give), plus the mains hum (``hum_v``
    volts peak, ``hum_w`` rad/s; none at 0), whose phase counts from sample ``sample``. With
    8 to 128 samples ``mav_out`` gets the block's MAV (``capture.emg.mav``)."""
    _coefficients_into(x0, x1, x2, arm_speed, decay, state, consts, weights, coef)
    n = sources.shape[1]
    for c in range(out.shape[0]):
        for i in range(n):
            ramp = (i + 1) / n
            s0, s1, s2 = sources[0, i], sources[1, i], sources[2, i]
            s = coef[c, 0] * s0
            s += coef[c, 1] * s1
            s += coef[c, 2] * s2
            s += coef[c, 3] * (s0 * ramp)
            s += coef[c, 4] * (s1 * ramp)
            s += coef[c, 5] * (s2 * ramp)
            s += coef[c, 6] * white[0, i]
            s += coef[c, 7] * white[1, i]
            s += coef[c, 8] * white[2, i]
            s += coef[c, 9] * sources[3, i]
            out[c, i] = s
    if hum_v != 0.0:
        for i in range(n):
            h = hum_v * math.sin(hum_w * ((sample + i) / rate_hz))
            for c in range(out.shape[0]):
                out[c, i] += h
    if 8 <= n <= 128:
        mav_into(out, mav_out)


@functools.cache
def _block_kernel() -> Callable[..., None]:
    """:func:`_block` compiled (or loaded from numba's cache) at its first use."""
    return njit(_BLOCK_SIGNATURE, cache=True)(_block)


class EmgSynth:
    """Turns per-step muscle activations into raw 2 kHz EMG blocks.

    ``fatigue`` (0-1, dimensionless; default ``config.fatigue``) may be changed between
    blocks: the amplitude follows at once, the spectrum from the next noise segment on (at
    most ``segment_samples`` later, about 20 s at the defaults).
    """

    def __init__(self, config: EmgSynthConfig, n_channels: int, rng: np.random.Generator) -> None:
        if n_channels != 3:  # the mixing matrix and the rows of block() are the rig's
            raise ValueError("the EMG synth models the rig's three electrodes")
        self.config = config
        self.noise = ShapedNoise(config, n_channels, rng)
        self.rng = rng
        mix = np.array(config.crosstalk, dtype=np.float64)
        np.fill_diagonal(mix, 1.0)
        self.mixing = mix  # (electrode, source)
        # the previous block's activations (3) and the artefact's V RMS now
        self._state = np.zeros(4)
        self._consts = np.array(
            [config.cocontraction, 0.0, config.motion_artefact_v_per_rad_s,
             config.press_artefact_v, config.baseline_rms_v]
        )  # fmt: skip
        self._kernel = _block_kernel()
        # the mains hum: volts peak and rad/s (0: none)
        self._hum = (config.mains_rms_v * math.sqrt(2.0), 2.0 * math.pi * config.mains_hz)
        self.mav: np.ndarray | None = None  # the last block's MAV (capture.emg.mav), (3,)
        self._sample = 0  # index of the next sample (for the mains phase)
        # block: coefficients = weights * (gains of the ten rows of _block)
        eye = np.eye(n_channels)
        self._weights = np.concatenate((mix, mix, eye, np.ones((n_channels, 1))), axis=1)
        self._coef = np.empty_like(self._weights)
        self._gain_fatigue = math.nan  # the fatigue the gain in _consts was computed at
        self._decay: dict[int, float] = {}  # the artefact's decay over a block, by its length

    @property
    def fatigue(self) -> float:
        return self.noise.fatigue

    @fatigue.setter
    def fatigue(self, value: float) -> None:
        self.noise.fatigue = min(max(float(value), 0.0), 1.0)

    def block(
        self, activation: np.ndarray, n_samples: int, arm_speed_rad_s: float = 0.0
    ) -> np.ndarray:
        """Activations (3,) in [0, 1] at the end of this block -> volts (3, n).

        Each muscle's envelope ramps linearly from the previous block's activation, so a
        contraction has no step edge inside the signal. ``arm_speed_rad_s`` (the summed
        speed of the joints) drives the motion artefact.
        """
        cfg = self.config
        x0, x1, x2 = activation
        fatigue = self.noise.fatigue
        if fatigue != self._gain_fatigue:  # the gain changes only with the fatigue
            self._consts[_GAIN] = cfg.full_activation_rms_v * (
                1.0 + cfg.fatigue_amplitude_rise * fatigue
            )
            self._gain_fatigue = fatigue
        decay = self._decay.get(n_samples)
        if decay is None:
            decay = self._decay[n_samples] = math.exp(
                -n_samples / cfg.sample_rate_hz / cfg.artefact_decay_s
            )
        # the envelopes and the artefact into the (3, 10) coefficients of ShapedNoise.take's
        # rows, the volts their sum over the rows, the hum and the MAV: one kernel (_block)
        out = np.empty((3, n_samples))
        m = np.empty(3)
        hum_v, hum_w = self._hum
        sources, white = self.noise.take(n_samples)
        self._kernel(
            float(x0), float(x1), float(x2), float(arm_speed_rad_s), decay, self._state,
            self._consts, self._weights, self._coef, sources, white, hum_v, hum_w,
            self._sample, cfg.sample_rate_hz, out, m,
        )  # fmt: skip
        self.mav = m if 8 <= n_samples <= 128 else mav(out)
        self._sample += n_samples
        return out
