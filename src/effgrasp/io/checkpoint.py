"""Checkpoint weights against the network they are loaded into.

`torch.nn.Module.load_state_dict` reports a checkpoint whose weights do not fit the
network (another U-Net depth, a dropped tensor, another width) as a RuntimeError that
lists every key, several kilobytes; here the mismatch becomes one line naming the file,
the counts and an example of each kind, raised as an `InputError` before anything is
copied.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import torch

from effgrasp.errors import InputError

__all__ = ["load_weights", "weights_mismatch"]


def weights_mismatch(expected: Mapping[str, torch.Tensor], given: Mapping[str, object]) -> str | None:
    """How `given` (a checkpoint's state_dict) fails to fit `expected` (a module's), or None.

    Args:
        expected: ``module.state_dict()`` of the network built from the checkpoint's config.
        given: the checkpoint's ``state_dict``.

    Returns:
        E.g. "3 missing keys, e.g. net.unet.res_blocks.2.norm1.weight, 0 unexpected, 0 of
        another shape", or None when every key is there with its shape.
    """
    missing = [k for k in expected if k not in given]
    unexpected = [k for k in given if k not in expected]
    reshaped = [k for k in expected if k in given and torch.is_tensor(given[k])
                and tuple(given[k].shape) != tuple(expected[k].shape)]
    if not (missing or unexpected or reshaped):
        return None
    parts = [f"{len(missing)} missing keys" + (f", e.g. {missing[0]}" if missing else ""),
             f"{len(unexpected)} unexpected" + (f", e.g. {unexpected[0]}" if unexpected else "")]
    if reshaped:
        k = reshaped[0]
        parts.append(f"{len(reshaped)} of another shape, e.g. {k}: {tuple(given[k].shape)} in the file, "
                     f"{tuple(expected[k].shape)} in the network")
    else:
        parts.append("0 of another shape")
    return ", ".join(parts)


def load_weights(module: torch.nn.Module, state_dict: object, source: str | os.PathLike[str]) -> None:
    """`module.load_state_dict(state_dict)` (strict), a mismatch reported as one line.

    Args:
        module: the network built from the checkpoint's own config.
        state_dict: the checkpoint's ``state_dict``.
        source: the checkpoint file, for the message.

    Raises:
        InputError: no state_dict, or weights that do not fit `module` ("CKPT: weights do
            not fit the network in its net_config (3 missing keys, e.g. ..., 0 unexpected,
            0 of another shape)").
    """
    if not isinstance(state_dict, Mapping):
        raise InputError(f"{source}: the checkpoint has no 'state_dict' (got {type(state_dict).__name__})")
    problem = weights_mismatch(module.state_dict(), state_dict)
    if problem is not None:
        raise InputError(f"{source}: weights do not fit the network in its net_config ({problem})")
    module.load_state_dict(state_dict)
