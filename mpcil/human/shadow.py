"""The synthetic human as a labeller: its noise-free steering along a trajectory it does not drive.

DAgger (Ross, Gordon & Bagnell 2011) asks the expert which action it would take at the states
the learner visits. :class:`HumanDriver` is not a function of the state: it sees the road with a
perception-action delay, accumulates evidence before it corrects, launches corrections that last
1-2 s and steers through a neuromuscular lag. So "its action at a state" needs a definition.

mpcil's definition (docs/algorithms.md, DAgger): the driver in **shadow mode**, as a person does
when DAgger is run with a human labeller watching the car and steering a wheel that is not
connected to it. From the start of a rollout, the driver's internal state (the delay line of
what it has seen, the accumulator and its refractory hold, the corrections it has launched, the
wheel behind the neuromuscular lag) is **propagated along the learner's trajectory**: at every
internal step (``internal_dt``, 0.02 s) it perceives the car's true observation, exactly as in
:meth:`HumanDriver.drive`, and updates its wheel; the label at a sampling instant is that wheel
angle, the driver's commanded road-wheel angle (what :meth:`HumanDriver.drive` records as the
action). The stochastic terms are set to their means (**noise-free**): no accumulator or motor
noise, the per-lap offset at ``offset_mean``, no drift. Why:

* Propagated, not reset: a driver reset at each state has an empty accumulator and no
  correction under way, so its command is the anticipatory (curvature) steering alone, blind to
  ``d`` and ``phi``: labels without the corrective information DAgger is for.
* Propagated along the driver's own trajectory, it returns the driver's own actions: with the
  noise switched off in :class:`HumanDriver` too, labelling the driver's own lap gives back the
  lap's actions exactly (``tests/test_dagger.py``, the known answer).
* Noise-free: a label is then a function of the trajectory (reproducible), the driver's intended
  command rather than one noisy draw; the regression target of BC is the mean action anyway.

Known limitation: in shadow mode the driver counts on the corrections it launched, which do not
act on the car. While a correction is under way (pulse plus settling, about 2.5 s) its prediction
expects the error to shrink; afterwards it sees the error again and corrects again. The labels
then repeat corrections of the right sign and size every ~2.5 s while the error lasts.
"""

from __future__ import annotations

import numpy as np

from mpcil.human import laps
from mpcil.human.driver import PAST_WINDOW, SETTLE, HumanDriver


class ShadowDriver:
    """A noise-free copy of ``driver`` that perceives a car it does not steer (module docstring).

    Usage, per internal step ``k`` of ``driver.h`` seconds: ``wheel = shadow.perceive(obs)`` with
    ``obs`` (B, 6) the plant's observation at that step (before the step); the car is then
    stepped by whoever drives it. ``wheel`` (B,) is the driver's commanded road-wheel angle over
    the step.

    Args:
        driver: the human driver (its plant, road tables, internal model and parameters).
        obs0: observations (B, 6) at the start; the delay line is filled with them (the driver
            has seen the car there for its delay) and the wheel starts at their ``delta``
            column (the commanded angle), as :meth:`HumanDriver.drive` starts at 0 on a lap.
        n_steps: internal steps that will be perceived (sizes the buffer of corrections).
    """

    def __init__(self, driver: HumanDriver, obs0: np.ndarray, n_steps: int) -> None:
        obs0 = laps.shadow_start(obs0, n_steps)
        self.driver = driver
        p, h, v = driver.params, driver.h, driver.plant.v_x
        b = obs0.shape[0]
        self.b, self.v, self.n_max = b, v, int(n_steps)
        # the constants of HumanDriver.drive (same expressions, same order)
        self.n_delay = int(round(p.delay / h))
        self.n_past = int(round(PAST_WINDOW / h))
        self.heading, self.lateral = driver._heading, driver._lateral
        n_pulse = max(self.heading.size, self.lateral.size)
        self.t_cue = p.delay + p.anticipation
        self.t_end = p.delay + n_pulse * h + SETTLE
        n_cue, n_end = int(round(self.t_cue / h)), int(round(self.t_end / h))
        response = driver.response
        self.cue_chi, self.cue_d = response.prediction_weights(self.t_cue, self.n_past, n_cue, h)
        self.end_chi, self.end_d = response.prediction_weights(self.t_end, self.n_past, n_end, h)
        effect = np.column_stack(
            [
                response.effect(self.heading, p.delay, self.t_end, h),
                response.effect(self.lateral, p.delay, self.t_end, h),
            ]
        )
        self.sizing = -p.correction_gain * np.linalg.inv(effect)
        self.lag = 1.0 - np.exp(-h / p.tau_nm)
        self.n_refractory = int(round(p.refractory / h))
        # noise-free preferred position: the mean per-lap offset, no drift
        self.offset = np.full(b, p.offset_mean)
        self.offset_rate = np.zeros(b)
        # the driver's memory
        self.history = np.repeat(obs0[None], self.n_delay + 1, axis=0)
        self.base = self.n_past + self.n_delay + 1
        self.commands = np.zeros((self.base + self.n_max + n_end + n_pulse + 1, b))
        self.accumulator = np.zeros(b)
        self.hold = np.zeros(b, dtype=int)
        self.wheel = obs0[:, 5].copy()
        self.k = 0
        self.corrections = 0

    def perceive(self, obs: np.ndarray) -> np.ndarray:
        """One internal step: see ``obs`` (B, 6) (the car now; the driver acts on what it saw
        ``delay`` s ago), maybe launch a correction, and return the wheel angle (B,) it commands
        over the step. The same operations as one step of :meth:`HumanDriver.drive` with its
        noise terms at zero.

        Args:
            obs: the plant's observations now, ``(beta, yaw_rate, sigma, d, phi, delta_cmd)``
                per lap, shape (B, 6).

        Returns:
            The commanded road-wheel angle (rad) per lap, shape (B,).

        Raises:
            RuntimeError: called more often than the internal steps it was sized for.
        """
        if self.k >= self.n_max:
            raise RuntimeError(f"the shadow driver was sized for {self.n_max} internal steps")
        d, p, h, v, k = self.driver, self.driver.params, self.driver.h, self.v, self.k
        n_delay = self.n_delay
        if n_delay:
            # drive() stores the observation after stepping at (k + 1) % (n_delay + 1)
            if k > 0:
                self.history[k % (n_delay + 1)] = obs
            seen = self.history[(k - n_delay) % (n_delay + 1)]
        else:
            seen = obs
        e_chi, e_d = d.errors(seen, self.offset, self.offset_rate)
        k0 = self.base + k - n_delay - self.n_past
        cue = e_d + v * self.t_cue * e_chi + self.cue_d @ self.commands[k0 : k0 + self.cue_d.size]
        self.accumulator += (p.acc_gain * cue - p.acc_leak * self.accumulator) * h
        self.accumulator[self.hold > 0] = 0.0
        self.hold -= 1
        decide = np.abs(self.accumulator) >= 1.0
        if decide.any():
            idx = np.flatnonzero(decide)
            window = self.commands[k0 : k0 + self.end_d.size, idx]
            pred = np.vstack(
                [
                    e_chi[idx] + self.end_chi @ window,
                    e_d[idx] + v * self.t_end * e_chi[idx] + self.end_d @ window,
                ]
            )
            amp = self.sizing @ pred
            b = self.base
            self.commands[b + k : b + k + self.heading.size, idx] += self.heading[:, None] * amp[0]
            self.commands[b + k : b + k + self.lateral.size, idx] += self.lateral[:, None] * amp[1]
            self.accumulator[idx] = 0.0
            self.hold[idx] = self.n_refractory
            self.corrections += int(idx.size)
        command = d.anticipatory_steering(seen[:, 2] + v * p.delay) + self.commands[self.base + k]
        self.wheel += self.lag * (command - self.wheel)
        self.k += 1
        return self.wheel.copy()
