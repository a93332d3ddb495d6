"""λ-step windows of the real trajectory in the new encoding: collected step by step, stored in a ring.

A window (o⁺_s, a_s..a_{s+λ-1}, o⁺_{s+1}..o⁺_{s+λ}) is queued once its λ steps are known, or when the
episode ends with the remaining steps masked: targets never cross an episode boundary. Queued windows
move into the :class:`WindowBuffer` in batches (one flush per ``train_freq`` env steps).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from gsrl.policies import action_changed, action_layout


@dataclass
class Windows:
    """A batch of windows; steps past a window's ``length`` are zero padding."""

    start: np.ndarray  # (n, d⁺) o⁺_s
    actions: np.ndarray  # (n, λ[, A]) a_s..a_{s+λ-1}
    future: np.ndarray  # (n, λ, d⁺) o⁺_{s+1}..o⁺_{s+λ}
    length: np.ndarray  # (n,) real steps in each window (1..λ)
    terminated: np.ndarray  # (n,) bool: the window's last real step ended its episode by termination


class WindowBuffer:
    """Ring buffer of λ-step windows (with the paper's stored targets, if asked), preallocated."""

    def __init__(
        self,
        capacity: int,
        lookahead: int,
        new_dim: int,
        old_dim: int,
        members: int,
        store_targets: bool,
        action_shape: tuple[int, ...] = (),
        action_dtype: type = np.int64,
        action_tolerance: float = 0.0,
    ):
        """``action_tolerance``: continuous actions closer than this count as one (eval.action_tolerance)."""
        self.capacity, self.size, self.pos = capacity, 0, 0
        self.discrete = np.issubdtype(action_dtype, np.integer)
        self.action_tolerance = action_tolerance
        self.start = np.zeros((capacity, new_dim), np.float32)
        self.actions = np.zeros((capacity, lookahead, *action_shape), action_dtype)
        self.future = np.zeros((capacity, lookahead, new_dim), np.float32)
        self.length = np.zeros(capacity, np.int64)  # real steps in the window (1..λ)
        self.terminated = np.zeros(capacity, bool)  # its last real step terminated the episode
        self.switch = np.zeros(capacity, np.int64)  # first step whose action differs from a_s (none: length)
        self.targets = (
            np.zeros((capacity, members, lookahead, old_dim), np.float32) if store_targets else None
        )

    def add(self, windows: Windows, targets: np.ndarray | None) -> None:
        """Store a batch of windows (and their targets (n, P, λ, d) when the buffer keeps them)."""
        idx = (self.pos + np.arange(len(windows.start))) % self.capacity
        self.start[idx], self.actions[idx], self.future[idx] = windows.start, windows.actions, windows.future
        self.length[idx], self.terminated[idx] = windows.length, windows.terminated
        self.switch[idx] = first_switch(windows, self.discrete, self.action_tolerance)
        if self.targets is not None:
            self.targets[idx] = targets
        self.pos = int((self.pos + len(windows.start)) % self.capacity)
        self.size = min(self.size + len(windows.start), self.capacity)

    def sample(
        self, rng: np.random.Generator, batch: int, per_window: int = 1, switched_share: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Windows (W,) and k (W, m) inside each: m pairs from each of ⌈batch / m⌉ windows, whose
        targets share one rollout. Uniform (the paper's replay of target pairs), except that the first
        ``switched_share`` of the windows are drawn again among the switched ones, with every k at or
        after the switch: the pairs whose actions changed before their target."""
        idx = rng.integers(0, self.size, -(-batch // per_window))
        k = (rng.random((len(idx), per_window)) * self.length[idx, None]).astype(np.int64)
        n = round(switched_share * len(idx))
        switched = np.flatnonzero(self.switch[: self.size] < self.length[: self.size]) if n else []
        if len(switched):
            idx[:n] = switched[rng.integers(0, len(switched), n)]
            first, length = self.switch[idx[:n], None], self.length[idx[:n], None]
            k[:n] = first + (rng.random((n, per_window)) * (length - first)).astype(np.int64)
        return idx, k


def first_switch(windows: Windows, discrete: bool, tolerance: float) -> np.ndarray:
    """Each window's first step j whose action differs from its first (its length where none does):
    a target at or after it is one the flow of a single action cannot explain (gsrl.identifiability)."""
    real = np.arange(windows.actions.shape[1]) < windows.length[:, None]
    changed = action_changed(windows.actions, discrete, tolerance) & real
    return np.where(changed.any(1), changed.argmax(1), windows.length)


class WindowCollector:
    """The real env stepped with the loop's actions, its trajectory cut into windows as they complete."""

    def __init__(self, env: gym.Env, lookahead: int, seed: int):
        self.env, self.lookahead = env, lookahead
        self.action_shape, self.action_dtype = action_layout(env.action_space)
        self.pending: list[tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]] = []
        self.env_steps = self.episodes = 0
        obs, _ = env.reset(seed=seed)
        self._new_episode(obs)

    def _new_episode(self, obs: np.ndarray) -> None:
        self.traj_obs: list[np.ndarray] = [obs]
        self.traj_act: list[int | np.ndarray] = []

    @property
    def obs(self) -> np.ndarray:
        """o⁺_t, the observation the next action answers."""
        return self.traj_obs[-1]

    def step(self, action: int | np.ndarray) -> None:
        """One real env step and the windows it completes (all of the episode's last ones at its end)."""
        obs, _, terminated, truncated, _ = self.env.step(action)
        self.traj_obs.append(obs)
        self.traj_act.append(action)
        self.env_steps += 1
        t = len(self.traj_act)
        if t >= self.lookahead:
            self._complete(t - self.lookahead, t, terminated)
        if terminated or truncated:
            for s in range(max(0, t - self.lookahead + 1), t):
                self._complete(s, t, terminated)
            self.episodes += 1
            obs, _ = self.env.reset()
            self._new_episode(obs)

    def _complete(self, s: int, end: int, terminated: bool) -> None:
        """Queue the window from start s whose real steps end at ``end`` (never past an episode),
        and whether the step to ``end`` terminated the episode (gymnasium's, not a time limit)."""
        future = np.stack(self.traj_obs[s + 1 : end + 1])
        actions = np.asarray(self.traj_act[s:end])
        self.pending.append((self.traj_obs[s], actions, future, end - s, bool(terminated)))

    def drain(self) -> Windows | None:
        """The queued windows as one zero-padded batch, or None if none completed since the last drain."""
        if not self.pending:
            return None
        n, lam = len(self.pending), self.lookahead
        start = np.stack([w[0] for w in self.pending])
        actions = np.zeros((n, lam, *self.action_shape), self.action_dtype)
        future = np.zeros((n, lam, start.shape[1]), np.float32)
        length = np.array([w[3] for w in self.pending])
        terminated = np.array([w[4] for w in self.pending])
        for i, (_, a, f, k, _) in enumerate(self.pending):
            actions[i, :k], future[i, :k] = a, f
        self.pending = []
        return Windows(start, actions, future, length, terminated)

    def state_dict(self) -> dict:
        """What the collector carries between env steps (the env's own state is gsrl.checkpoint's)."""
        return {
            "pending": self.pending,
            "trajectory": (self.traj_obs, self.traj_act),
            "counters": (self.env_steps, self.episodes),
        }

    def load_state_dict(self, state: dict) -> None:
        self.pending = state["pending"]
        self.traj_obs, self.traj_act = state["trajectory"]
        self.env_steps, self.episodes = state["counters"]
