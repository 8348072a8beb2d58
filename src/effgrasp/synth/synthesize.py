"""One call from an object to accepted grasps: initialise, optimise, filter, retry.

Rejected hands are not repaired: a fresh batch with new approach directions is drawn
for the shortfall (random restarts). The usual reason for rejection on box-like objects
is a force-closure residual that a larger w_fc does not lower (docs/synth.md): a local
minimum, which a new initialisation leaves more cheaply than more steps do.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch

from effgrasp.hand import HandModel

from .filters import geometric_filter
from .initialize import initialize
from .objective import GraspWeights
from .optimize import optimize

__all__ = ["SynthResult", "synthesize"]


@dataclass
class SynthResult:
    """Accepted grasps of one object.

    Attributes:
        states: (M, 33) accepted states, M <= n (M < n when ``rounds`` ran out).
        attempts: hands optimised in total.
        rounds: rounds run.
        seconds: wall time.
        history: per round, ``{"batch", "accepted"}``.
    """

    states: torch.Tensor
    attempts: int
    rounds: int
    seconds: float
    history: list[dict[str, int]] = field(default_factory=list)

    @property
    def acceptance(self) -> float:
        """Accepted grasps over hands optimised."""
        return self.states.shape[0] / max(1, self.attempts)


def synthesize(
    hand: HandModel,
    obj,
    n: int,
    generator: torch.Generator | None = None,
    *,
    rounds: int = 3,
    steps: int = 300,
    weights: GraspWeights | None = None,
    progress: bool = True,
    filter_kwargs: dict | None = None,
    **optimizer_kwargs,
) -> SynthResult:
    """Up to ``n`` accepted grasps of ``obj``, with at most ``rounds`` batches.

    Each round optimises ``ceil(shortfall / acceptance so far)`` fresh hands (``n`` in
    the first round), so later rounds stay small.

    Args:
        hand: the hand model.
        obj: the object.
        n: accepted grasps wanted.
        generator: torch RNG (initialisation and noise).
        rounds: the most batches.
        steps: Adam steps per batch.
        weights: energy weights.
        progress: tqdm bars.
        filter_kwargs: keyword arguments of :func:`geometric_filter`.
        **optimizer_kwargs: other :class:`GraspOptimizer` options.

    Returns:
        SynthResult.

    Raises:
        ValueError: n < 1 or rounds < 1.
    """
    if int(n) < 1 or int(rounds) < 1:
        raise ValueError(f"n and rounds must be >= 1, got n={n}, rounds={rounds}")
    start = time.perf_counter()
    kept: list[torch.Tensor] = []
    have, attempts, history = 0, 0, []
    for _ in range(int(rounds)):
        shortfall = n - have
        rate = have / attempts if attempts else 1.0
        batch = n if attempts == 0 else min(4 * n, math.ceil(shortfall / max(rate, 0.1)))
        h0 = initialize(hand, obj, batch, generator)
        res = optimize(hand, obj, h0, steps=steps, generator=generator, progress=progress, weights=weights,
                       **optimizer_kwargs)
        acc = geometric_filter(hand, obj, res.states, **(filter_kwargs or {}))["accept"]
        kept.append(res.states[acc])
        attempts += batch
        have += int(acc.sum())
        history.append({"batch": batch, "accepted": int(acc.sum())})
        if have >= n:
            break
    states = torch.cat(kept)[:n] if kept else hand.rest_state(0)
    return SynthResult(states=states, attempts=attempts, rounds=len(history),
                       seconds=time.perf_counter() - start, history=history)
