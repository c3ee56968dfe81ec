"""The thesis's FrozenLake (section 5.1) as tabular MDPs.

Maps follow gymnasium's conventions (``S`` start, ``F`` frozen, ``H`` hole, ``G`` goal; actions
0 left, 1 down, 2 right, 3 up; moving off the grid leaves the agent in place), but the slip is the
thesis's: 0.6 in the intended direction and 0.2 to each perpendicular side. Entering the goal pays
+1, entering a hole -0.3; holes and the goal are terminal. ``"2x2"`` is the thesis's lake
``SH/FG``; ``"4x4"`` and ``"8x8"`` are gymnasium's maps.

An optional step limit turns the MDP into a time-augmented one: state ``(s, t)`` has index
``t * S + s`` for ``t = 0..T``; every ``(s, T)`` is terminal (timeout, reward 0).

Examples:
    >>> from torchrl_tg.tabular import make_frozenlake
    >>> lake = make_frozenlake("2x2")
    >>> lake.P[0, 1].tolist(), lake.P[2, 2].tolist()
    ([0.2, 0.2, 0.6, 0.0], [0.2, 0.0, 0.2, 0.6])
    >>> make_frozenlake("2x2", step_limit=4).P.shape
    (20, 4, 20)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["MAPS", "TabularMDP", "make_frozenlake", "time_augment"]

MAPS: dict[str, tuple[str, ...]] = {
    "2x2": ("SH", "FG"),
    "4x4": ("SFFF", "FHFH", "FFFH", "HFFG"),
    "8x8": (
        "SFFFFFFF",
        "FFFFFFFF",
        "FFFHFFFF",
        "FFFFFHFF",
        "FFFHFFFF",
        "FHHFFFHF",
        "FHFFHFHF",
        "FFFHFFFG",
    ),
}

ACTION_NAMES = ("left", "down", "right", "up")
_MOVES = ((0, -1), (1, 0), (0, 1), (-1, 0))


@dataclass
class TabularMDP:
    """A tabular MDP: kernel ``P[s, a, s']``, reward ``R[s, a, s']``, terminal mask, start.

    Attributes:
        P: transition kernel ``[S, A, S]``.
        R: reward ``[S, A, S]``.
        terminal: boolean mask ``[S]`` of absorbing, zero-value states.
        initial_distribution: start distribution over states ``[S]``.
        gamma: the discount this MDP is meant to be solved with.
        n_base_states: number of grid cells (``S`` without time augmentation).
        step_limit: the step limit ``T`` of a time-augmented MDP, else ``None``.
        desc: the map rows.
    """

    P: np.ndarray
    R: np.ndarray
    terminal: np.ndarray
    initial_distribution: np.ndarray
    gamma: float
    n_base_states: int
    step_limit: int | None = None
    desc: tuple[str, ...] | None = None

    @property
    def n_states(self) -> int:
        return int(self.P.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.P.shape[1])

    def state_index(self, s: int, t: int = 0) -> int:
        """Index of grid cell ``s`` at time ``t`` (``t`` must be 0 without a step limit)."""
        if self.step_limit is None:
            if t != 0:
                raise ValueError("state_index: t must be 0 without a step limit")
            return int(s)
        if not 0 <= t <= self.step_limit:
            raise ValueError(f"state_index: t must lie in [0, {self.step_limit}], got {t}")
        return int(t * self.n_base_states + s)

    def deterministic_policy(self, actions: Mapping[int, int] | Sequence[int], default: int = 0) -> np.ndarray:
        """A one-hot policy ``[S, A]`` taking ``actions[s]`` in grid cell ``s`` (at every time).

        Args:
            actions: a mapping cell -> action, or one action per cell.
            default: the action in cells not in the mapping.

        Examples:
            >>> from torchrl_tg.tabular import make_frozenlake
            >>> make_frozenlake("2x2").deterministic_policy({0: 1})[0].tolist()
            [0.0, 1.0, 0.0, 0.0]
        """
        base = np.full(self.n_base_states, int(default))
        items = actions.items() if isinstance(actions, Mapping) else enumerate(actions)
        for s, a in items:
            if not 0 <= int(a) < self.n_actions:
                raise ValueError(f"deterministic_policy: action {a} out of range [0, {self.n_actions})")
            base[int(s)] = int(a)
        cells = np.arange(self.n_states) % self.n_base_states
        pi = np.zeros((self.n_states, self.n_actions))
        pi[np.arange(self.n_states), base[cells]] = 1.0
        return pi


def _grid_mdp(desc: Sequence[str], slip: tuple[float, float, float], goal_reward: float, hole_reward: float):
    rows, cols = len(desc), len(desc[0])
    if any(len(r) != cols for r in desc):
        raise ValueError("desc: all map rows must have the same length")
    cells = "".join(desc)
    if set(cells) - set("SFHG") or cells.count("S") != 1:
        raise ValueError("desc: use only S, F, H, G with exactly one S")
    if len(slip) != 3 or min(slip) < 0 or abs(sum(slip) - 1.0) > 1e-9:
        raise ValueError(f"slip: expected three non-negative probabilities summing to 1, got {slip}")
    S, A = rows * cols, 4
    P = np.zeros((S, A, S))
    R = np.zeros((S, A, S))
    terminal = np.array([c in "HG" for c in cells])

    def move(s: int, a: int) -> int:
        r, c = divmod(s, cols)
        dr, dc = _MOVES[a]
        nr, nc = r + dr, c + dc
        return nr * cols + nc if 0 <= nr < rows and 0 <= nc < cols else s

    for s in range(S):
        for a in range(A):
            if terminal[s]:
                P[s, a, s] = 1.0
                continue
            for direction, prob in ((a, slip[0]), ((a - 1) % 4, slip[1]), ((a + 1) % 4, slip[2])):
                P[s, a, move(s, direction)] += prob
    reward_of = np.array([goal_reward if c == "G" else hole_reward if c == "H" else 0.0 for c in cells])
    R[:, :, :] = reward_of[None, None, :]
    R[terminal] = 0.0
    mu = np.array([c == "S" for c in cells], dtype=float)
    return P, R, terminal, mu


def time_augment(P: np.ndarray, R: np.ndarray, terminal: np.ndarray, initial_distribution: np.ndarray, step_limit: int):
    """Time-augmented MDP with a step limit ``T``: state ``(s, t)`` has index ``t * S + s``.

    From ``(s, t)``, ``t < T``, the kernel moves to ``(s', t + 1)`` with the original probability
    and reward; all ``(s, T)`` and the original terminal states at every ``t`` are terminal.

    Returns:
        ``(P_aug, R_aug, terminal_aug, initial_aug)`` as numpy arrays.

    Examples:
        >>> import numpy as np
        >>> P = np.ones((1, 1, 1)); R = np.ones((1, 1, 1))
        >>> Pa, Ra, term, mu = time_augment(P, R, np.array([False]), np.array([1.0]), 2)
        >>> term.tolist(), Pa[0, 0].tolist()
        ([False, False, True], [0.0, 1.0, 0.0])
    """
    if int(step_limit) < 1:
        raise ValueError(f"step_limit: must be >= 1, got {step_limit}")
    T = int(step_limit)
    P, R = np.asarray(P, dtype=float), np.asarray(R, dtype=float)
    S, A, _ = P.shape
    N = S * (T + 1)
    Pa = np.zeros((N, A, N))
    Ra = np.zeros((N, A, N))
    term = np.zeros(N, dtype=bool)
    for t in range(T + 1):
        block = slice(t * S, (t + 1) * S)
        if t == T:
            term[block] = True
        else:
            nxt = slice((t + 1) * S, (t + 2) * S)
            Pa[block, :, nxt] = P
            Ra[block, :, nxt] = R
            term[block] = np.asarray(terminal, dtype=bool)
    for i in np.nonzero(term)[0]:
        Pa[i] = 0.0
        Ra[i] = 0.0
        Pa[i, :, i] = 1.0
    mu = np.zeros(N)
    mu[:S] = np.asarray(initial_distribution, dtype=float)
    return Pa, Ra, term, mu


def make_frozenlake(
    desc: str | Sequence[str] = "2x2",
    *,
    slip: tuple[float, float, float] = (0.6, 0.2, 0.2),
    goal_reward: float = 1.0,
    hole_reward: float = -0.3,
    gamma: float = 1.0,
    step_limit: int | None = None,
) -> TabularMDP:
    """Builds a FrozenLake tabular MDP.

    Args:
        desc: ``"2x2"`` (the thesis's ``SH/FG``), ``"4x4"``, ``"8x8"`` (gymnasium's maps) or the
            map rows.

    Keyword Args:
        slip: probabilities (intended direction, side ``(a - 1) % 4``, side ``(a + 1) % 4``);
            the default is the thesis's 0.6 / 0.2 / 0.2.
        goal_reward: reward for entering the goal.
        hole_reward: reward for entering a hole.
        gamma: discount stored on the MDP (for convenience; the solvers take it explicitly).
        step_limit: optional step limit ``T`` (time-augmented MDP, timeout reward 0).

    Examples:
        >>> lake = make_frozenlake("4x4")
        >>> lake.n_states, lake.n_actions, int(lake.terminal.sum())
        (16, 4, 5)
    """
    if isinstance(desc, str):
        if desc not in MAPS:
            raise ValueError(f"desc: unknown map {desc!r}; choose from {sorted(MAPS)} or pass rows")
        rows = MAPS[desc]
    else:
        rows = tuple(desc)
    P, R, terminal, mu = _grid_mdp(rows, tuple(float(x) for x in slip), goal_reward, hole_reward)
    S = P.shape[0]
    if step_limit is not None:
        P, R, terminal, mu = time_augment(P, R, terminal, mu, step_limit)
    return TabularMDP(P, R, terminal, mu, float(gamma), S, step_limit, tuple(rows))
