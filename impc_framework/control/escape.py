"""Escape from deadlocks: multi-start on a stalled step, the plan of least merit applied.

A barrier square to the path with the target behind it makes the plan converge to "stop at
the barrier", a local optimum of Eq. (16) (and of the NMPC's NLP) although a detour of lower
cost exists within the horizon (DESIGN.md §6). The iteration is local; what it converges to
depends on where it starts. So, on a step whose plan is *stalled* (the summary's rule of
:mod:`impc_framework.control.stall`, applied to the planned inputs and the planned terminal state) —
or on every step with ``trigger: always`` — the controller solves the same problem again
from ``seeds`` other initial input sequences and applies the plan of least merit, its own
plan included (multi-start local search; docs/choices.md). Every candidate is a solution of
the same constraints, so the escape never trades safety for progress; a candidate whose
solve fails is dropped.

The seeds live in input space, so they fit any system: first the corners of the half input
box (every sign pattern of ``u_r ± ½ · scale``, held for the first third of the horizon —
turn and push, or push diagonally), then sequences sampled uniformly from the half box,
piecewise constant over thirds of the horizon, from a generator seeded with ``seed``.
They are drawn once per controller, so a run is deterministic. The next step starts from
the shifted chosen plan, which keeps the detour.

A step that is not stalled costs the test only: no QP, no NLP.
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
    """What an escape chose: ``plan`` (the step's own when ``seed`` is None), its ``merit``,
    the merit of the step's own plan and of every seed (``inf`` where its solve failed)."""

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
    """``count`` initial input sequences ``(N, q)`` inside the input box (module docstring)."""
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

    Parameters
    ----------
    spec
        The controller's spec; ``spec.mpc.escape`` must be set.
    test
        The stall rule (the summary's defaults).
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
        """Whether a step at time ``t`` (s) whose plan is ``X: (N+1, n)``, ``U: (N, q)`` runs the
        escape: ``always``, or the plan is stalled — its last ``window`` inputs ≈ ``u_r`` and its
        terminal state far from the target, relative to the run's initial distance."""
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
        """Solve from every seed with ``solve(U) → (plan, merit)`` (``inf`` when it failed) and
        keep the plan of least merit; ties keep the step's own plan."""
        best, best_merit, best_seed, merits = own, own_merit, None, []
        for k, U in enumerate(self.seeds):
            plan, merit = solve(U)
            merits.append(merit)
            if merit < best_merit:
                best, best_merit, best_seed = plan, merit, k
        return EscapeChoice(best, best_seed, best_merit, own_merit, tuple(merits))
