"""Synthetic stand-in for the paper's 204 kinesthetic demonstrations (section VI-C).

Each row is an end-effector pose near the hole in the unit box of the ergodic space:
position (3) and orientation in the tangent space of the mean (3), both scaled to [0, 1].
About half the points have the peg inside the hole (a narrow column below the entrance),
the rest are spread over the approach region, with grasp offsets of about 15 mm in position
and 10 degrees in orientation. Seeded: `python3 make_insertion_demos.py` rewrites the same
file. The simulator (sim-bridge) generates real ones from its Panda model.
"""
import math
import random

random.seed(204)
rows = []
for i in range(204):
    grasp = [random.gauss(0.0, 0.15) for _ in range(3)]  # ~15 mm over a 0.1 m box side
    tilt = [random.gauss(0.0, 0.12) for _ in range(3)]   # ~10 deg over the tangent box
    inside = i % 2 == 0
    if inside:
        depth = random.uniform(0.15, 0.45)
        p = [0.5 + 0.3 * grasp[0], 0.5 + 0.3 * grasp[1], depth]
    else:
        p = [0.5 + grasp[0] + random.gauss(0, 0.08), 0.5 + grasp[1] + random.gauss(0, 0.08),
             0.55 + abs(random.gauss(0.0, 0.12))]
    o = [0.5 + t for t in tilt]
    rows.append([min(max(v, 0.02), 0.98) for v in p + o])

with open("insertion-6d-demos.csv", "w") as f:
    f.write("x,y,z,rx,ry,rz\n")
    for r in rows:
        f.write(",".join(f"{v:.6f}" for v in r) + "\n")
