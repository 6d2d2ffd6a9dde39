#!/usr/bin/env python3
"""Writes the small meshes of the gripper test arm (models/arms/meshes/*.obj).

base.obj: an eight-sided frustum, 0.1 m radius at the floor, 0.07 m at its 0.1 m top.
palm.obj: a wedge 0.1 m wide that narrows towards the fingers.
Both are closed, outward-facing triangle meshes in metres.
"""
import math
import os

HERE = os.path.join(os.path.dirname(__file__), "..", "models", "arms", "meshes")


def frustum(sides, r0, r1, h):
    v = []
    for z, r in ((0.0, r0), (h, r1)):
        for k in range(sides):
            a = 2 * math.pi * k / sides
            v.append((r * math.cos(a), r * math.sin(a), z))
    v += [(0.0, 0.0, 0.0), (0.0, 0.0, h)]
    bottom, top = 2 * sides, 2 * sides + 1
    f = []
    for k in range(sides):
        n = (k + 1) % sides
        f += [(k, n, sides + n), (k, sides + n, sides + k)]  # side quad
        f += [(bottom, n, k), (top, sides + k, sides + n)]  # caps
    return v, f


def wedge(w, d0, d1, h):
    # Cross-section in x-z: depth d0 at z = 0, d1 at z = h; width w along y.
    v = []
    for y in (-w / 2, w / 2):
        v += [(-d0 / 2, y, 0.0), (d0 / 2, y, 0.0), (d1 / 2, y, h), (-d1 / 2, y, h)]
    f = [
        (0, 2, 1), (0, 3, 2),  # y = -w/2 face
        (4, 5, 6), (4, 6, 7),  # y = +w/2 face
        (0, 1, 5), (0, 5, 4),  # bottom
        (3, 7, 6), (3, 6, 2),  # top
        (1, 2, 6), (1, 6, 5),  # +x
        (0, 4, 7), (0, 7, 3),  # -x
    ]
    return v, f


def write(name, mesh, comment):
    v, f = mesh
    with open(os.path.join(HERE, name), "w") as out:
        out.write(f"# {comment} (scripts/gen-arm-meshes.py)\n")
        for x, y, z in v:
            out.write(f"v {x:.6f} {y:.6f} {z:.6f}\n")
        for a, b, c in f:
            out.write(f"f {a + 1} {b + 1} {c + 1}\n")


if __name__ == "__main__":
    os.makedirs(HERE, exist_ok=True)
    write("base.obj", frustum(8, 0.1, 0.07, 0.1), "eight-sided frustum")
    write("palm.obj", wedge(0.1, 0.05, 0.03, 0.05), "palm wedge")
