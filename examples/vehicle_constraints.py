"""The paper's driving constraints, derived symbolically: lane keeping and an off-centre obstacle disk.

Run: ``python -m examples.vehicle_constraints``. Prints each HOCBF's relative degree, the terms of the
paper's eq. (NCBF), and the rows ``A u + c >= 0`` at one state, then evaluates them in a batch with torch.
"""

import numpy as np

from examples.vehicle.model import DISK_RADIUS, disk_centre, driving_constraints

# One state of the 5-state layer model (s m, d m, mu rad, v m/s, delta rad) and the scene.
STATE = np.array([0.0, 0.3, 0.05, 6.0, 0.02])
KAPPA = 0.01                   # road curvature (1/m)
OBSTACLE = (20.0, 1.2)         # obstacle car (s m, d m): the disk centre is pushed 5 m away from the lane centre
PENALTIES = (1.5, 2.0)         # dCBF penalties p1, p2 (the network's outputs in BarrierNet)


def main():
    rows = driving_constraints(n_obstacles=1)
    print(rows)
    for cbf in rows.constraints:
        print(f"\n{cbf.name}: b = {cbf.barrier}   {cbf.relative_degree.describe()}")
        terms = cbf.terms
        print(f"  L_g L_f b        = {terms.lg_lf_b}")
        print(f"  class-K term     = {terms.class_k}")
    params = {"kappa": KAPPA, "obs0_s": OBSTACLE[0], "obs0_d": float(disk_centre(OBSTACLE[1])),
              "obs0_p1": PENALTIES[0], "obs0_p2": PENALTIES[1]}
    out = rows.evaluate(STATE, params)
    print(f"\nAt x = {STATE} (disk radius {DISK_RADIUS} m):")
    for name, a, c, b in zip(rows.row_names, out["A"], out["c"], out["b"]):
        print(f"  {name:10s}  b = {b:8.3f}   row: {a[0]:+8.3f} a {a[1]:+8.3f} omega {c:+9.3f} >= 0")
    try:
        import torch
    except ImportError:
        return
    batch = torch.tensor(np.repeat(STATE[None], 4096, axis=0))
    theta = torch.tensor(rows.params_vector(params))
    A = rows.evaluator("torch")(batch, theta)["A"]
    print(f"\nbatched torch evaluation: A has shape {tuple(A.shape)}, equal to CasADi: "
          f"{np.allclose(A[0].numpy(), out['A'], rtol=1e-12)}")


if __name__ == "__main__":
    main()
