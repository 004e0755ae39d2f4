"""Render one exported mesh with matplotlib's plot_trisurf (vertex colours averaged per face)."""
import sys
import numpy as np, trimesh, matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
src, dst = sys.argv[1], sys.argv[2]
m = trimesh.load(src, force="mesh")
v, f = m.vertices, m.faces
c = m.visual.vertex_colors[:, :3].astype(float) / 255
fig = plt.figure(figsize=(6, 4), dpi=100)
ax = fig.add_subplot(projection="3d")
surf = ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=f, linewidth=0, antialiased=False, shade=False)
surf.set_facecolor(c[f].mean(1))
ax.set_box_aspect(np.ptp(v, 0))
ax.view_init(elev=20, azim=45)
ax.set_xlabel("x (m, forward)"); ax.set_ylabel("y (m, left)"); ax.set_zlabel("z (m)")
ax.set_title(src.split("/")[-2][:20] + ": mesh.glb (object frame)", fontsize=9)
fig.tight_layout()
fig.savefig(dst)
