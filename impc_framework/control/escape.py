"""Escape from deadlocks: multi-start on a stalled step, the plan of least merit applied.

On a step whose plan is *stalled* (the rule of :mod:`impc_framework.control.stall` applied to
the planned inputs and terminal state), or on every step with ``trigger: always``, the
controller solves the same problem again from ``seeds`` other initial input sequences
(:func:`seed_inputs`) and applies the plan of least merit, its own plan included. Every
candidate satisfies the same constraints; one whose solve fails is dropped. A step that is not
stalled costs the test only. Why and how: docs/deadlocks.md and docs/choices.md ("Deadlocks:
multi-start, opt-in", "The escape's seeds").
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from impc_framework.config import EscapeConfig
from impc_framework.control.stall import StallTest, at_rest, far_from_target, input_scale
from impc_framework.model.spec import Spec

Plan = TypeVar("Plan")


@dataclass(frozen=True)
class EscapeChoice(Generic[Plan]):
    """What an escape chose, and the merits it compared.

    Parameters
    ----------
    plan : Plan
        The plan applied: the step's own when ``seed`` is None.
    seed : int or None
        Index of the seed whose plan was chosen, or None.
    merit : float
        The chosen plan's merit.
    own_merit : float
        The merit of the step's own plan.
    seed_merits : tuple of float
        The merit of every seed's plan (``inf`` where its solve failed).
    """

    plan: Plan
    seed: int | None
    merit: float
    own_merit: float
    seed_merits: tuple[float, ...]

    @property
    def message(self) -> str:
        """One line for :attr:`StepResult.message`."""
        tried = len(self.seed_merits)
        if self.seed is None:
            return f"escape: none of {tried} seeds lowered the merit {self.own_merit:.8g}"
        return (
            f"escape: seed {self.seed} of {tried} lowered the merit "
            f"{self.own_merit:.8g} → {self.merit:.8g}"
        )


def seed_inputs(spec: Spec, count: int, seed: int) -> tuple[np.ndarray, ...]:
    """Initial input sequences for the escape, inside the input box.

    The seeds live in input space, so they fit any system. First the corners of the half
    input box: every sign pattern of ``u_r ± ½ · scale`` (``scale`` of :func:`input_scale`,
    ``u_r`` the input reference clipped to the box), held for the first ``⌊N/3⌋`` steps (at
    least 1) and ``u_r`` after; then sequences sampled uniformly from the half box around
    ``u_r``, piecewise constant over blocks of ``⌊N/3⌋`` steps, from a generator seeded with
    ``seed``. Every sequence is clipped to the box.

    Parameters
    ----------
    spec : Spec
        The controller's spec (horizon, input box, input reference).
    count : int
        Number of sequences (``mpc.escape.seeds``).
    seed : int
        Seed of the generator of the sampled sequences (``mpc.escape.seed``).

    Returns
    -------
    tuple of (N, q) ndarray
        ``count`` input sequences, the ``min(count, 2^q)`` corners first.
    """
    system, cfg = spec.model.system, spec.mpc
    N, q = cfg.horizon, system.q
    ref = np.clip(cfg.input_ref, system.u_lower, system.u_upper)
    half = 0.5 * input_scale(system.u_lower, system.u_upper)
    third = max(1, N // 3)
    seeds = []
    for signs in itertools.islice(itertools.product((1.0, -1.0), repeat=q), count):
        U = np.tile(ref, (N, 1))
        U[:third] = ref + np.array(signs) * half
        seeds.append(U)
    rng = np.random.default_rng(seed)
    blocks = -(-N // third)
    while len(seeds) < count:
        levels = ref + rng.uniform(-1.0, 1.0, (blocks, q)) * half
        seeds.append(np.repeat(levels, third, axis=0)[:N])
    return tuple(np.clip(U, system.u_lower, system.u_upper) for U in seeds)


class Escape:
    """The escape of one controller: its seeds, its trigger, and the run's initial distance.

    The seeds are drawn once, at construction, so a run is deterministic.

    Parameters
    ----------
    spec : Spec
        The controller's spec; ``spec.mpc.escape`` must be set.
    test : StallTest or None
        The stall rule; ``None``: the summary's defaults.

    Raises
    ------
    ValueError
        If ``spec.mpc.escape`` is not set.
    """

    def __init__(self, spec: Spec, test: StallTest | None = None) -> None:
        config = spec.mpc.escape
        if not isinstance(config, EscapeConfig):
            raise ValueError("Escape needs spec.mpc.escape")
        system = spec.model.system
        self.spec, self.config, self.test = spec, config, test or StallTest()
        self.seeds = seed_inputs(spec, config.seeds, config.seed)
        self._scale = input_scale(system.u_lower, system.u_upper)
        self._states = list(spec.mpc.distance_states) or list(range(system.n))
        self._initial: float | None = None

    def reset(self) -> None:
        """A new run: the next step's distance to the target is the initial one."""
        self._initial = None

    def wanted(self, X: np.ndarray, U: np.ndarray, t: float, parameters: np.ndarray) -> bool:
        """Whether a step runs the escape: ``trigger: always``, or its plan is stalled.

        Stalled: the plan's last ``window`` inputs ≈ ``u_r`` and its terminal state far from
        the target, relative to the run's initial distance (the distance of the first step's
        ``X[0]`` since :meth:`reset`, which this call records).

        Parameters
        ----------
        X : (N+1, n) ndarray
            The plan's states, ``X[0]`` the measured state.
        U : (N, q) ndarray
            The plan's inputs.
        t : float
            Time of the step (s).
        parameters : (n_p,) ndarray
            The step's run-time parameters, resolved.

        Returns
        -------
        bool
            True if the step should be solved again from the seeds.
        """
        spec = self.spec
        if self._initial is None:
            self._initial = self._distance(X[0], t, parameters)
        if self.config.trigger == "always":
            return True
        # The inputs first: on a step that is not stalled this test alone runs (µs).
        if not at_rest(U, spec.mpc.input_ref, self._scale, self.test):
            return False
        end = t + spec.model.system.dt * (X.shape[0] - 1)
        return far_from_target(self._initial, self._distance(X[-1], end, parameters), self.test)

    def _distance(self, x: np.ndarray, t: float, parameters: np.ndarray) -> float:
        idx = self._states
        return float(np.linalg.norm(x[idx] - self.spec.target_at(t, parameters)[idx]))

    def choose(
        self,
        own: Plan,
        own_merit: float,
        solve: Callable[[np.ndarray], tuple[Plan, float]],
    ) -> EscapeChoice[Plan]:
        """Solve from every seed and keep the plan of least merit; ties keep the step's own plan.

        Parameters
        ----------
        own : Plan
            The step's own plan.
        own_merit : float
            Its merit.
        solve : callable
            ``solve(U) → (plan, merit)`` from a seed ``U: (N, q)``; the merit is ``inf`` when
            the solve failed.

        Returns
        -------
        EscapeChoice
            The plan chosen, its seed and every merit compared.
        """
        best, best_merit, best_seed, merits = own, own_merit, None, []
        for k, U in enumerate(self.seeds):
            plan, merit = solve(U)
            merits.append(merit)
            if merit < best_merit:
                best, best_merit, best_seed = plan, merit, k
        return EscapeChoice(best, best_seed, best_merit, own_merit, tuple(merits))
