"""Run CoACD on one mesh in its own process: `python -m effgrasp.sim._coacd_worker IN OUT`.

CoACD is native code, and on some real meshes it crashes (a segfault on a pybullet_data
mesh took the whole `effgrasp-study` process with it). `decomposition` calls this module
through `subprocess`, so a crash ends this process only and the caller falls back to
V-HACD. IN is an .npz with `vertices` (V, 3) float64, `faces` (F, 3) int64, `seed` and
`settings` (CoACD's keyword arguments as JSON, so that the child imports only numpy and
CoACD: importing effgrasp would add ~0.6 s to every decomposition); OUT gets
`v0, f0, v1, f1, ...`: each part's vertices and faces.
"""

from __future__ import annotations

import json
import sys

import numpy as np


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m effgrasp.sim._coacd_worker IN.npz OUT.npz", file=sys.stderr)
        return 2
    import coacd

    data = np.load(argv[0])
    settings = json.loads(str(data["settings"]))
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(data["vertices"], data["faces"]), seed=int(data["seed"]), **settings)
    out = {}
    for i, (verts, faces) in enumerate(parts):
        out[f"v{i}"], out[f"f{i}"] = np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    np.savez(argv[1], **out)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
