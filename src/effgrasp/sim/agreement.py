"""How far two engines' verdicts agree: per-grasp agreement, Cohen's kappa, 2x2 table.

`compare(a, b)` takes two boolean verdict lists of the same grasps (Suc.6 of engine A and
engine B) and returns the confusion table, the fraction of grasps on which they agree,
and Cohen's kappa, the agreement corrected for what two independent raters with the
same pass rates would reach by chance:

    p_o = (both_pass + both_fail) / n
    p_e = (pass_a / n)(pass_b / n) + (fail_a / n)(fail_b / n)
    kappa = (p_o - p_e) / (1 - p_e)

kappa is 1 for identical verdicts, 0 for chance-level agreement. When p_e = 1 (both
engines give every grasp the same single verdict) kappa is undefined; it is reported as
1.0 if they agree on every grasp (they do then), else None.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["compare", "compare_by_object", "iter_agreement_rows"]


def compare(a: Sequence[bool], b: Sequence[bool], names: tuple[str, str] = ("a", "b")) -> dict:
    """Agreement of two verdict lists.

    Args:
        a, b: per-grasp verdicts (True: pass) of the two engines, same grasps, same order.
        names: the engines' names, for the table's keys.

    Returns:
        {"n", "agreement" (percent), "kappa" (None when undefined), "confusion":
        {"both_pass", "<a>_only", "<b>_only", "both_fail"}, "pass_<a>", "pass_<b>"
        (percent)}.
    """
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"verdict lists differ in length: {a.shape} vs {b.shape}")
    n = int(a.size)
    both_pass = int(np.sum(a & b))
    a_only = int(np.sum(a & ~b))
    b_only = int(np.sum(~a & b))
    both_fail = int(np.sum(~a & ~b))
    na, nb = names
    out = {
        "n": n,
        "confusion": {"both_pass": both_pass, f"{na}_only": a_only, f"{nb}_only": b_only, "both_fail": both_fail},
    }
    if n == 0:
        out.update({"agreement": None, "kappa": None, f"pass_{na}": None, f"pass_{nb}": None})
        return out
    p_o = (both_pass + both_fail) / n
    pa, pb = (both_pass + a_only) / n, (both_pass + b_only) / n
    p_e = pa * pb + (1 - pa) * (1 - pb)
    if p_e < 1.0:
        kappa = (p_o - p_e) / (1.0 - p_e)
    else:
        kappa = 1.0 if p_o == 1.0 else None
    out.update({"agreement": 100.0 * p_o, "kappa": kappa, f"pass_{na}": 100.0 * pa, f"pass_{nb}": 100.0 * pb})
    return out


def compare_by_object(
    a: Sequence[bool], b: Sequence[bool], object_index: Sequence[int], objects: Sequence[dict],
    names: tuple[str, str] = ("a", "b"),
) -> dict:
    """`compare` over all grasps, plus one row per object ("objects": [{name, index, ...}])."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    idx = np.asarray(object_index)
    out = compare(a, b, names)
    rows = []
    for k, entry in enumerate(objects):
        sel = idx == k
        if sel.any():
            rows.append({"name": entry["name"], "index": k, **compare(a[sel], b[sel], names)})
    out["objects"] = rows
    return out


def _num(value, fmt: str) -> str:
    return format(value, fmt) if value is not None else "-".rjust(len(format(0.0, fmt)))


def iter_agreement_rows(agreement: dict, names: tuple[str, str]) -> list[str]:
    """Lines of the agreement table printed by `effgrasp-eval --engine both`."""
    na, nb = names
    head = f"{'object':<28} {'n':>6} {'agree %':>8} {'kappa':>7} {'both ok':>8} {na + ' only':>14} {nb + ' only':>12} {'both fail':>9}"
    lines = [f"Suc.6 agreement, {na} vs {nb}", head]
    for row in [*agreement["objects"], {"name": "ALL", **agreement}]:
        c = row["confusion"]
        lines.append(
            f"{row['name'][:28]:<28} {row['n']:>6d} {_num(row['agreement'], '8.1f')} {_num(row['kappa'], '7.3f')} "
            f"{c['both_pass']:>8d} {c[na + '_only']:>14d} {c[nb + '_only']:>12d} {c['both_fail']:>9d}"
        )
    return lines
