"""A compact replay buffer for attempt sequences.

Observations are stored once each, in a ring of *slots*; a transition refers to its observation and
to the next one by slot index. Because attempts chain (the next observation of attempt t is the
observation of attempt t + 1), an episode of k attempts uses k + 1 slots instead of 2k. Flow is
kept as float16 (marker flow in pixels, ~1e-3 px resolution at 1 px), RGB as uint8 and F/T as
float32; the critic's state (the true error) as float32 beside each slot.

Memory per stored observation: flow (12, 4, 24, 32) float16 = 73,728 B; rgb (12, 6, 48, 64)
uint8 = 221,184 B; ft (32, 5) float32 = 640 B. ``ReplayBuffer.nbytes_for`` computes the total for
a given number of transitions and episodes (see docs/benchmarks.md for 3000 transitions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

STORAGE_DTYPES: dict[str, np.dtype] = {
    "flow": np.dtype(np.float16),
    "rgb": np.dtype(np.uint8),
    "ft": np.dtype(np.float32),
    "vector": np.dtype(np.float32),
}


@dataclass
class Batch:
    """A sampled mini-batch as numpy arrays (obs in its storage dtype)."""

    obs: np.ndarray
    state: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    next_state: np.ndarray
    not_done: np.ndarray
    # Per row, the bit mask of the mirror symmetries its environment has
    # (``tactinsert.agents.symmetry``); None where the buffer does not record them.
    symmetries: np.ndarray | None = None


class ReplayBuffer:
    """FIFO buffer of ``capacity`` transitions over ``2 * capacity + 1`` observation slots.

    Each transition allocates at most two new slots (its first observation, for the first attempt
    of an episode, and its next observation), so every slot a live transition refers to is still
    intact. Slot arrays are zero-allocated, so untouched slots cost no resident memory.
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        state_dim: int,
        action_dim: int,
        obs_dtype: str | np.dtype = "flow",
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity: expected >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs_shape = tuple(obs_shape)
        dtype = STORAGE_DTYPES[obs_dtype] if isinstance(obs_dtype, str) else np.dtype(obs_dtype)
        self.obs_dtype = dtype
        self.n_slots = 2 * self.capacity + 1
        self.obs = np.zeros((self.n_slots, *self.obs_shape), dtype)
        self.state = np.zeros((self.n_slots, state_dim), np.float32)
        self.obs_idx = np.zeros(self.capacity, np.int64)
        self.next_idx = np.zeros(self.capacity, np.int64)
        self.action = np.zeros((self.capacity, action_dim), np.float32)
        self.reward = np.zeros(self.capacity, np.float32)
        self.done = np.zeros(self.capacity, np.bool_)
        self.symmetries = np.zeros(self.capacity, np.uint8)  # 0: none recorded
        self.size = 0
        self.ptr = 0  # next transition row
        self.slot_ptr = 0  # next observation slot
        self.current_slot = -1  # slot of the observation the next transition starts from
        self._fresh_start = False  # current_slot came from start_episode, no transition yet

    # -- writing -------------------------------------------------------------------------------
    def _put(self, obs: np.ndarray, state: np.ndarray) -> int:
        if obs.shape != self.obs_shape:
            raise ValueError(f"obs: expected shape {self.obs_shape}, got {obs.shape}")
        i = self.slot_ptr
        if np.issubdtype(self.obs_dtype, np.integer):
            self.obs[i] = obs
        else:
            self.obs[i] = np.asarray(obs, np.float32)
        self.state[i] = state
        self.slot_ptr = (i + 1) % self.n_slots
        return i

    def start_episode(self, obs: np.ndarray, state: np.ndarray) -> None:
        """Store the first observation of an episode (from ``reset``).

        An episode start with no transition after it (an abandoned reset) reuses its slot, which
        keeps the two-slots-per-transition bound.
        """
        if self._fresh_start:
            self.slot_ptr = self.current_slot
        self.current_slot = self._put(obs, state)
        self._fresh_start = True

    def add(
        self,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        next_state: np.ndarray,
        terminated: bool,
        symmetries: int = 0,
    ) -> None:
        """Store one transition from the current observation; ``next_obs`` becomes the current.
        ``symmetries``: the bit mask of the mirror symmetries of the environment it was made in
        (``symmetry.mask_of``), for augmentation; 0 records none."""
        if self.current_slot < 0:
            raise RuntimeError("add() before start_episode()")
        nxt = self._put(next_obs, next_state)
        r = self.ptr
        self.obs_idx[r] = self.current_slot
        self.next_idx[r] = nxt
        self.action[r] = action
        self.reward[r] = reward
        self.done[r] = terminated
        self.symmetries[r] = symmetries
        self.ptr = (r + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.current_slot = nxt
        self._fresh_start = False

    # -- reading -------------------------------------------------------------------------------
    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """``batch_size`` transitions drawn uniformly, with replacement, with ``rng``."""
        rows = rng.integers(0, self.size, size=batch_size)
        return self.gather(rows)

    def gather(self, rows: np.ndarray) -> Batch:
        """The transitions at ``rows`` (indices below ``size``) as one batch of copies."""
        o, n = self.obs_idx[rows], self.next_idx[rows]
        return Batch(
            obs=self.obs[o],
            state=self.state[o],
            action=self.action[rows],
            reward=self.reward[rows],
            next_obs=self.obs[n],
            next_state=self.state[n],
            not_done=(~self.done[rows]).astype(np.float32),
            symmetries=self.symmetries[rows],
        )

    def __len__(self) -> int:
        return self.size

    # -- memory and persistence ----------------------------------------------------------------
    def slots_used(self) -> int:
        """Slots holding data (all of them once the ring has wrapped)."""
        return self.n_slots if self.size == self.capacity else self.slot_ptr

    def nbytes(self) -> int:
        """Bytes of stored data (slots in use and transition rows)."""
        per_slot = self.obs[0].nbytes + self.state[0].nbytes
        per_row = 8 + 8 + self.action[0].nbytes + 4 + 1 + 1
        return self.slots_used() * per_slot + self.size * per_row

    @staticmethod
    def nbytes_for(
        transitions: int,
        episodes: int,
        obs_shape: tuple[int, ...],
        obs_dtype: str,
        state_dim: int = 3,
    ) -> int:
        """Bytes needed for ``transitions`` stored over ``episodes`` episodes (k + 1 slots each)."""
        per_obs = int(np.prod(obs_shape)) * STORAGE_DTYPES[obs_dtype].itemsize + 4 * state_dim
        per_row = 8 + 8 + 4 * 3 + 4 + 1 + 1
        return (transitions + episodes) * per_obs + transitions * per_row

    def state_dict(self) -> dict:
        """The filled part of the buffer for a checkpoint (arrays as torch tensors, which
        ``torch.save`` writes without pickling copies)."""
        used = self.slots_used()

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a).copy())

        return {
            "capacity": self.capacity,
            "obs_shape": self.obs_shape,
            "obs_dtype": str(self.obs_dtype),
            "size": self.size,
            "ptr": self.ptr,
            "slot_ptr": self.slot_ptr,
            "current_slot": self.current_slot,
            "fresh_start": self._fresh_start,
            "obs": t(self.obs[:used]),
            "state": t(self.state[:used]),
            "obs_idx": t(self.obs_idx[: self.size]),
            "next_idx": t(self.next_idx[: self.size]),
            "action": t(self.action[: self.size]),
            "reward": t(self.reward[: self.size]),
            "done": t(self.done[: self.size]),
            "symmetries": t(self.symmetries[: self.size]),
        }

    def load_state_dict(self, d: dict) -> None:
        """Refill the buffer from ``state_dict``'s output; ValueError if it does not fit (another
        observation shape, or more transitions than this capacity holds)."""
        wrapped = int(d["size"]) == int(d["capacity"])
        # A buffer that never wrapped loads into any larger one (a resumed run with more budget).
        fits = int(d["capacity"]) == self.capacity or (
            not wrapped and self.capacity > int(d["size"])
        )
        if not fits or tuple(d["obs_shape"]) != self.obs_shape:
            raise ValueError(
                f"replay: checkpoint has capacity {d['capacity']} and obs shape "
                f"{tuple(d['obs_shape'])}, this buffer {self.capacity} and {self.obs_shape}"
            )
        used, size = len(d["obs"]), int(d["size"])
        self.obs[:used] = np.asarray(d["obs"])
        self.state[:used] = np.asarray(d["state"])
        for name in ("obs_idx", "next_idx", "action", "reward", "done"):
            getattr(self, name)[:size] = np.asarray(d[name])
        # Checkpoints from before the masks were recorded: none (no augmentation of their rows).
        self.symmetries[:size] = np.asarray(d["symmetries"]) if "symmetries" in d else 0
        self.size, self.ptr = size, int(d["ptr"])
        self.slot_ptr, self.current_slot = int(d["slot_ptr"]), int(d["current_slot"])
        self._fresh_start = bool(d["fresh_start"])
