"""Physics-energy time over the kinematics time, on the same states in the same run.

Two state sets on a mug, each (n_grasps, n_proposals) as the guidance calls the energy:

- `random`: hands around the object (t ~ N(0, 8 cm), random rotations and joints), the
  states this benchmark always used;
- `near`: palms put on the object's surface (1 cm inside to 3 cm outside), and
  proposals around them with the guidance's sigma_local = 0.05: what late guidance
  steps evaluate.

For each set, the kinematics (`hand.point_sets`: forward kinematics, surface points,
keypoints) and the energy calls are each timed back to back (after an untimed call):
the kinematics, `eff`, `eff_torch` and `original` calls in four rounds taking turns
(2 x `repeats` calls each), the slower ones in two (`repeats` each); medians. `*_over_kinematics` is
the energy call's median over the kinematics' median.
"""

from __future__ import annotations

import statistics
import time

import torch
from scipy.spatial import cKDTree

from ..energy import PhysicsEnergy, kernels, nearest_index, original_kernel
from ..hand import ShadowHand, random_rotation_matrix
from ..objects.shapes import make_object

__all__ = ["near_states", "random_states", "run"]


def random_states(hand, n: int, seed: int = 0) -> torch.Tensor:
    """(n, D) hands around the origin: t ~ N(0, 0.08 m), random rotations, joints in their limits."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = hand.joint_limits[:, 0].cpu(), hand.joint_limits[:, 1].cpu()
    q = lo + (hi - lo) * torch.rand(n, hand.n_joints, generator=g)
    return hand.make_state(0.08 * torch.randn(n, 3, generator=g), random_rotation_matrix(n, generator=g), q)


def near_states(hand, obj, n_grasps: int, n_proposals: int, sigma: float = 0.05, seed: int = 0) -> torch.Tensor:
    """(n_grasps, n_proposals, D): grasps with the palm centre on the object's surface
    (-1..+3 cm along the normal), and Gaussian proposals around each in normalised space."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = hand.joint_limits[:, 0].cpu(), hand.joint_limits[:, 1].cpu()
    q = lo + (hi - lo) * (0.2 + 0.6 * torch.rand(n_grasps, hand.n_joints, generator=g))
    h = hand.make_state(torch.zeros(n_grasps, 3), random_rotation_matrix(n_grasps, generator=g), q)
    palm = hand.point_sets(h).palm.cpu()
    pts, nrm = obj.points.cpu(), obj.normals.cpu()
    pick = torch.randint(0, pts.shape[0], (n_grasps,), generator=g)
    h[:, :3] = pts[pick] + (-0.01 + 0.04 * torch.rand(n_grasps, 1, generator=g)) * nrm[pick] - palm
    x = hand.normalize(h).cpu()
    noise = sigma * torch.randn(n_grasps, n_proposals, hand.dim, generator=g)
    noise[:, 0] = 0.0  # the grasp itself is one of them
    return hand.denormalize(x.unsqueeze(1) + noise).cpu()


def run(n_grasps: int = 16, n_proposals: int = 64, n_surface_points: int = 2048, device: str = "cpu",
        repeats: int = 5) -> dict:
    """Time the kinematics and one `PhysicsEnergy` call per variant on (n_grasps, n_proposals) states.

    Returns:
        JSON-serialisable dict: per state set (`random`, `near`) the medians
        `kinematics_ms`, `{eff,eff_torch,original,original_unskipped}_call_ms`,
        `..._over_kinematics`, `original_over_eff` and `..._states_per_s` (`eff`: the
        fused kernel where it runs, `eff_torch`: the culled torch path; `original`: the
        compiled search with its skips, `original_unskipped`: every point searched), on
        CPUs `scipy_search_ms` (SciPy's k-d tree over every hand point: the original
        forms' search before issue 12 item 3, without the kinematics and the terms) and
        `scipy_search_over_original`, and `original_index_build_ms` (the compiled
        search's index, built once per object cloud).
    """
    hand = ShadowHand(device=device, n_surface_points=n_surface_points)
    obj = make_object("mug", seed=0).to(device)
    n = n_grasps * n_proposals
    sets = {"random": random_states(hand, n).reshape(n_grasps, n_proposals, hand.dim),
            "near": near_states(hand, obj, n_grasps, n_proposals)}
    obj.sdf(sets["random"][0, :1, :3].to(device))  # build the SDF grid outside the timing
    out = {"n_grasps": n_grasps, "n_proposals": n_proposals, "n_surface_points": hand.n_surface_points,
           "n_object_points": int(obj.points.shape[0]), "device": device, "repeats": repeats,
           "torch_threads": torch.get_num_threads()}
    if kernels.available() and device == "cpu":
        # Built once per object cloud and cached, as the SDF grid is: timed here, outside the calls.
        cloud, normals = obj.points.double().numpy(), obj.normals.double().numpy()
        nearest_index.build_cloud_index(cloud, normals)  # loads the compiled code
        start = time.perf_counter()
        nearest_index.build_cloud_index(cloud, normals)
        out["original_index_build_ms"] = 1e3 * (time.perf_counter() - start)
    # eff: what guidance calls (no autograd: the fused kernel on CPUs); eff_torch: the
    # culled torch path that autograd callers take, for comparison. original: DGA's forms
    # (on CPUs the compiled search, which skips the points that cannot change a term);
    # original_unskipped: the same with every hand point searched (fused=False).
    energies = {"eff": PhysicsEnergy(), "eff_torch": PhysicsEnergy(fused=False),
                "original": PhysicsEnergy(variant="original"),
                "original_unskipped": PhysicsEnergy(variant="original", fused=False)}
    scipy_tree = cKDTree(obj.points.double().cpu().numpy())
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    with torch.no_grad():
        for name, h in sets.items():
            h = h.to(device)
            calls = {"kinematics": lambda h=h: hand.point_sets(h),
                     **{v: (lambda h=h, e=e: e(hand, obj, h)) for v, e in energies.items()}}
            if device == "cpu":  # the original forms' search before issue 12 item 3: SciPy's tree, every point
                surface = hand.point_sets(h).surface.reshape(-1, 3).double().numpy()
                calls["scipy_search"] = lambda q=surface: scipy_tree.query(q, k=1, workers=-1)
            times: dict[str, list[float]] = {k: [] for k in calls}
            # Each call timed back to back after an untimed one. Timed right after a long
            # call of another kind, the 10 ms kinematics measured up to 2x slower (its
            # threads and caches gone cold), which flattered every ratio over it. The
            # calls of the headline ratios (kinematics, eff, original: 10-50 ms each) and
            # eff_torch take turns in four rounds within a second or two, so that the
            # load drift of a shared machine hits them alike; the slow ones (0.5-1 s)
            # follow, in two.
            fast = ("kinematics", "eff", "eff_torch", "original")
            for keys, rounds in ((fast, 4), (tuple(k for k in calls if k not in fast), 2)):
                for _ in range(rounds):
                    for key in keys:
                        fn = calls[key]
                        fn()
                        for _ in range(max(1, (repeats + 1) // 2)):
                            sync()
                            start = time.perf_counter()
                            fn()
                            sync()
                            times[key].append(time.perf_counter() - start)
            med = {k: statistics.median(v) for k, v in times.items()}
            row = {"kinematics_ms": 1e3 * med["kinematics"]}
            for v in energies:
                row[f"{v}_call_ms"] = 1e3 * med[v]
                row[f"{v}_over_kinematics"] = med[v] / med["kinematics"]
                row[f"{v}_states_per_s"] = n / med[v]
            row["original_over_eff"] = med["original"] / med["eff"]
            if "scipy_search" in med:
                row["scipy_search_ms"] = 1e3 * med["scipy_search"]
                row["scipy_search_over_original"] = med["scipy_search"] / med["original"]
            out[name] = row
    # The keys of earlier versions of this benchmark (random states).
    out["eff_call_ms"] = out["random"]["eff_call_ms"]
    out["original_call_ms"] = out["random"]["original_call_ms"]
    out["eff_states_per_s"] = out["random"]["eff_states_per_s"]
    out["original_states_per_s"] = out["random"]["original_states_per_s"]
    return out


if __name__ == "__main__":  # python -m effgrasp.benchmarks.energy
    import json

    print(json.dumps(run(), indent=2))
