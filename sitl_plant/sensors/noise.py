"""Sensor noise indexed by the physics step: the value at step k depends on the seed and k only.

A noise source is one table of standard normals, ``width`` per physics step, drawn from its own Generator in
blocks of ``block_steps`` rows (the same table as one large ``standard_normal((n, width))`` draw). A sample
taken at step k reads row k, so how many samples were taken before, and when, never shifts a draw: a stream
whose rate changes, a message requested once, or an extra resend leaves every other value as it was.

The block size does not change a value (every block continues its Generator's stream and the Gauss–Markov
recursion); it sets how long one draw holds the physics loop. A 2048-step block took ≈ 2 ms at 2 kHz for the
attitude error's recursion and the IMU's draw together: a real-time SITL late by that much every 1.024 s.
"""

from __future__ import annotations

import math

import numpy as np

#: rows per draw (32 ms at 2 kHz; ≈ 0.1 ms of drawing for the largest source, at every block's start)
BLOCK_STEPS = 64


class StepNoise:
    """Standard-normal rows, one per physics step (``at(step)``), for steps that never go back."""

    def __init__(self, rng: np.random.Generator, width: int, block_steps: int = BLOCK_STEPS) -> None:
        if width < 1 or block_steps < 1:
            raise ValueError("width and block_steps must be ≥ 1")
        self._rng = rng
        self._width = width
        self._block = block_steps
        self._start = -block_steps  # first step of the current block (none drawn yet)
        self._rows = np.zeros((0, width))

    def _draw(self) -> np.ndarray:
        """The next block of the table: block_steps rows of width values (only the rows sampled become
        Python floats: a stream samples one step in several)."""
        self._start += self._block
        return self._rng.standard_normal((self._block, self._width))

    def _seek(self, step: int) -> None:
        if step < self._start:
            raise ValueError(f"noise asked for step {step}, before the current block at {self._start}")
        rows = self._draw()
        while step >= self._start + self._block:  # blocks nobody sampled are drawn all the same
            rows = self._draw()
        self._rows = rows

    def at(self, step: int) -> list[float]:
        """The ``width`` standard normals of physics step ``step``."""
        i = step - self._start
        if not 0 <= i < self._block:
            self._seek(step)
            i = step - self._start
        row: list[float] = self._rows[i].tolist()
        return row


class GaussMarkovNoise(StepNoise):
    """``width`` first-order Gauss–Markov processes (σ ``sigma``, correlation ``tau_steps`` steps) and
    ``white`` white standard normals per step: row k = [e_1(k) … e_width(k), n_1 … n_white].

    e(k) = a e(k−1) + σ √(1 − a²) n(k), a = exp(−1/tau_steps), e(−1) drawn from the stationary law: the
    process runs at every step whether or not anyone samples it.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        width: int,
        sigma: float,
        tau_steps: float,
        white: int = 0,
        block_steps: int = BLOCK_STEPS,
    ) -> None:
        super().__init__(rng, width + white, block_steps)
        self._gm = width
        self._a = math.exp(-1.0 / tau_steps)
        self._b = sigma * math.sqrt(1.0 - self._a * self._a)
        self._e: list[float] = (sigma * rng.standard_normal(width)).tolist()  # e(−1)

    def _draw(self) -> np.ndarray:
        rows = super()._draw()
        a, b = self._a, self._b
        for i in range(self._gm):  # the recursion in plain floats, one column at a time (no scipy import)
            e = self._e[i]
            out = []
            for x in rows[:, i].tolist():
                e = a * e + b * x
                out.append(e)
            self._e[i] = e
            rows[:, i] = out
        return rows
