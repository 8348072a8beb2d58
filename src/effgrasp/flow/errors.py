"""Errors raised by the samplers."""

from __future__ import annotations

__all__ = ["NonFiniteSampleError"]


class NonFiniteSampleError(FloatingPointError):
    """NaN or inf appeared during sampling.

    Attributes:
        step: index of the solver step (0-based) at which it was detected.
        n_affected: number of samples (rows of the batch) with a non-finite value.
        source: what produced it: "velocity" (the network), "guidance", "state".
    """

    def __init__(self, step: int, n_affected: int, n_total: int, source: str, t: float, detail: str = "") -> None:
        self.step, self.n_affected, self.n_total, self.source, self.t = step, n_affected, n_total, source, t
        msg = (f"non-finite values from the {source} at step {step} (t={t:.4f}): "
               f"{n_affected} of {n_total} samples affected")
        super().__init__(msg + (f"; {detail}" if detail else ""))
