"""The EMG synth's block written out in Python: the reference the compiled block kernel of
``capture/sim/emg.py`` (coefficients, the ten rows summed in order, hum, MAV) is held to
(``tests/capture/sim/test_kernels.py``)."""

from __future__ import annotations

import math

import numpy as np

from dynswitch.capture.sim.emg import EmgSynth


class ReferenceEmgSynth(EmgSynth):
    """An :class:`EmgSynth` whose blocks are made in Python (the same noise stream)."""

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        super().__init__(*args, **kwargs)
        self._prev = [0.0, 0.0, 0.0]
        self._artefact = 0.0

    def block(
        self, activation: np.ndarray, n_samples: int, arm_speed_rad_s: float = 0.0
    ) -> np.ndarray:
        cfg = self.config
        act = activation.tolist() if isinstance(activation, np.ndarray) else list(activation)
        x0, x1, x2 = act
        a0 = 0.0 if x0 < 0.0 else (1.0 if x0 > 1.0 else float(x0))
        a1 = 0.0 if x1 < 0.0 else (1.0 if x1 > 1.0 else float(x1))
        a2 = 0.0 if x2 < 0.0 else (1.0 if x2 > 1.0 else float(x2))
        k = cfg.cocontraction
        a0, a1 = max(a0, k * a1), max(a1, k * a0)
        p0, p1, p2 = self._prev
        self._prev = [a0, a1, a2]
        g = cfg.full_activation_rms_v * (1.0 + cfg.fatigue_amplitude_rise * self.fatigue)
        drive = cfg.motion_artefact_v_per_rad_s * arm_speed_rad_s
        if a2 > p2:
            drive += cfg.press_artefact_v * (a2 - p2)
        art = self._artefact * math.exp(-n_samples / cfg.sample_rate_hz / cfg.artefact_decay_s)
        art = self._artefact = drive if drive > art else art
        b = cfg.baseline_rms_v
        scale = [g * p0, g * p1, g * p2, g * (a0 - p0), g * (a1 - p1), g * (a2 - p2)]
        coef = np.multiply(self._weights, scale + [b, b, b, art], out=self._coef)
        sources, white = self.noise.take(n_samples)
        ramp = np.arange(1, n_samples + 1) / n_samples
        # the ten rows: the sources, the sources times the block's rising ramp, the amplifier
        # noise, the artefact
        rows = np.concatenate((sources[:3], sources[:3] * ramp, white, sources[3:]))
        # each sample the sum over the ten rows in order, a product and an addition at a time
        out = np.empty((3, n_samples))
        for c in range(3):
            s = coef[c, 0] * rows[0]
            for k in range(1, rows.shape[0]):
                s = s + coef[c, k] * rows[k]
            out[c] = s
        if cfg.mains_rms_v:
            peak, w = cfg.mains_rms_v * math.sqrt(2.0), 2.0 * math.pi * cfg.mains_hz
            rate = cfg.sample_rate_hz
            hum = [peak * math.sin(w * ((self._sample + i) / rate)) for i in range(n_samples)]
            out += np.array(hum)
        self._sample += n_samples
        self.mav = np.abs(out).mean(axis=1)
        return out
