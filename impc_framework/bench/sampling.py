"""The benchmark's initial states: the paper's distribution, sampled with a seed, or a CSV file.

The paper (Sec. IV, Tables I and II) draws every state coordinate uniformly on the state box
and rejects positions inside the obstacle; :func:`sample_states` does the same for any spec:
uniform on ``[x_lower, x_upper]``, rejection unless ``h(x) > 0`` for every barrier.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from impc_framework import limits
from impc_framework.errors import SpecError
from impc_framework.model.barriers import Model

# Candidates are drawn in batches of a fixed size, so the first k states of a seed do not
# depend on how many are asked for: a sweep over 100 states is a prefix of one over 1000.
_BATCH = 1024
_MAX_BATCHES = 10_000


MAX_SEED = 2**63 - 1


def sample_states(model: Model, count: int, seed: int) -> np.ndarray:
    """Draw ``count`` states uniform on the state box with ``h(x) > 0`` for every barrier.

    Candidates are drawn in fixed batches, so the first ``k`` states of a seed do not depend
    on ``count``.

    Parameters
    ----------
    model : Model
        The spec's model: its state bounds and barriers.
    count : int
        Number of states, ``≥ 1`` and within :data:`impc_framework.limits.STATES`.
    seed : int
        Seed of NumPy's default generator, in ``0 … 2**63 − 1`` (the store's SQLite integer).

    Returns
    -------
    (count, n) ndarray
        The states, one per row.

    Raises
    ------
    SpecError
        If ``count`` or ``seed`` is not an integer in range, if a state bound is infinite
        (the distribution needs a box), or if the safe part of the box is too small to be
        sampled by rejection.
    LimitError
        If ``count`` exceeds the limit of states (``IMPC_MAX_STATES``).
    """
    system = model.system
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise SpecError("states", count, "the number of states must be an integer ≥ 1")
    limits.STATES.check(count, "states")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        # The store keeps the seed in a SQLite INTEGER (64-bit signed): refused before any trial
        # is computed, not when the first block is stored.
        raise SpecError("seed", seed, f"must be an integer in 0 … {MAX_SEED} (2**63 − 1)")
    lower, upper = system.x_lower, system.x_upper
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise SpecError(
            "system.state_bounds",
            {"lower": lower.tolist(), "upper": upper.tolist()},
            "sampling the paper's distribution needs finite lower and upper bounds on every "
            "state; give them in the spec or pass --states-file",
        )
    rng = np.random.default_rng(seed)
    kept: list[np.ndarray] = []
    found = 0
    for _ in range(_MAX_BATCHES):
        X = rng.uniform(lower, upper, size=(_BATCH, system.n))
        safe = np.all(model.barrier_values(X) > 0.0, axis=1)
        kept.append(X[safe])
        found += int(safe.sum())
        if found >= count:
            return np.concatenate(kept)[:count]
    raise SpecError(
        "barriers",
        [b.name for b in model.barriers],
        f"only {found} of {_BATCH * _MAX_BATCHES} uniform states lie in the safe set",
    )


@dataclass(frozen=True)
class StateSet:
    """The states of a sweep; a trial's ``state_index`` is the row number.

    Parameters
    ----------
    states : (S, n) ndarray
        The initial states, one per row.
    source : str
        Where they came from: ``sample(seed=…)`` or a file path.
    seed : int, optional
        The sampler's seed (``None`` for a file).
    """

    states: np.ndarray
    source: str
    seed: int | None = None

    @classmethod
    def sample(cls, model: Model, count: int, seed: int) -> StateSet:
        """Sample the paper's distribution (:func:`sample_states`).

        Parameters
        ----------
        model : Model
            The spec's model.
        count : int
            Number of states.
        seed : int
            The sampler's seed.

        Returns
        -------
        StateSet
            ``count`` states, ``source`` ``sample(seed=<seed>)``.

        Raises
        ------
        SpecError
            As :func:`sample_states`.
        LimitError
            As :func:`sample_states`.
        """
        return cls(sample_states(model, count, seed), f"sample(seed={seed})", seed)

    @classmethod
    def from_csv(cls, path: str | Path, model: Model) -> StateSet:
        """Read a CSV in the format of ``initial_states_1000.csv``.

        One header row naming the spec's states in order (``x,y,theta,v``), one state per row
        (empty rows skipped). Every state must be finite and inside the safe set (``h ≥ 0``),
        as an initial state of the spec must be.

        Parameters
        ----------
        path : str or Path
            The CSV file (UTF-8).
        model : Model
            The spec's model: its state names and barriers.

        Returns
        -------
        StateSet
            The file's states ``(S, n)``, ``source`` the path, no seed.

        Raises
        ------
        SpecError
            Field ``states_file``: a missing file, not UTF-8 CSV, a header other than the
            state names, a non-number, no rows or rows of another length, a non-finite state
            or one outside the safe set (the first five such rows named).
        """
        path = Path(path)
        names = list(model.system.states)
        if not path.is_file():
            raise SpecError("states_file", str(path), "no such file")
        try:
            with path.open(newline="", encoding="utf-8") as fh:
                rows = list(csv.reader(fh))
        except (UnicodeDecodeError, csv.Error) as exc:
            raise SpecError("states_file", str(path), f"is not a UTF-8 CSV file ({exc})") from None
        if not rows or [c.strip() for c in rows[0]] != names:
            raise SpecError(
                "states_file",
                str(path),
                f"the header must name the spec's states in order: {','.join(names)}",
            )
        try:
            X = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=float)
        except ValueError as exc:
            raise SpecError("states_file", str(path), f"holds a non-number ({exc})") from exc
        if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] != len(names):
            raise SpecError(
                "states_file", str(path), f"needs at least one row of {len(names)} numbers"
            )
        if not np.all(np.isfinite(X)):
            raise SpecError("states_file", str(path), "every state must be finite")
        h = model.barrier_values(X)
        unsafe = np.flatnonzero(np.any(h < 0.0, axis=1))
        if unsafe.size:
            raise SpecError(
                "states_file",
                str(path),
                f"rows {unsafe[:5].tolist()} (0-based, after the header) lie outside the safe set",
            )
        return cls(X, str(path), None)
