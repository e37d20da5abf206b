"""PNG figures of a scenario run, laid out like the papers' figures (000 Figs. 1–2, 6, 9; 001 Figs. 2–3):
feature paths in the image, feature error against time, camera translation against time, 3-D camera
path."""

from __future__ import annotations

from pathlib import Path

from vservo.servo.errors import needs_extra
from vservo.sim_backends.scenario import RunResult, Scenario

with needs_extra("plotting"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


def plot_run(result: RunResult, scenario: Scenario, path: str | Path) -> Path:
    """Writes one 2×2 PNG for a run and returns its path."""
    path = Path(path)
    fig = plt.figure(figsize=(11, 8.5))
    title = f"{result.scenario} / {result.law}: " + ("converged" if result.converged else result.failure)
    fig.suptitle(title, fontsize=10)

    ax = fig.add_subplot(2, 2, 1)
    cam = scenario.camera
    ax.plot([-0.5, cam.width - 0.5, cam.width - 0.5, -0.5, -0.5],
            [-0.5, -0.5, cam.height - 0.5, cam.height - 0.5, -0.5], "k-", lw=0.8)
    uv = result.points_px
    for i in range(uv.shape[1]):
        ax.plot(uv[:, i, 0], uv[:, i, 1], lw=1)
    ax.plot(uv[0, :, 0], uv[0, :, 1], "o", mfc="none", mec="k", label="initial")
    ax.plot(result.desired_px[:, 0], result.desired_px[:, 1], "k*", label="desired")
    ax.set_xlim(-0.1 * cam.width, 1.1 * cam.width)
    ax.set_ylim(1.1 * cam.height, -0.1 * cam.height)  # v down, as in the image
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_title("feature paths in the image", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")

    ax = fig.add_subplot(2, 2, 2)
    ax.semilogy(result.t, result.error_px)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("RMS feature error (px)")
    ax.set_title("feature error", fontsize=9)
    ax.grid(True, which="both", lw=0.3)

    ax = fig.add_subplot(2, 2, 3)
    p = result.X_TC[:, :3, 3]
    for k, name in enumerate("xyz"):
        ax.plot(result.t, p[:, k], label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("camera position in T (m)")
    ax.set_title("camera translation", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(True, lw=0.3)

    ax = fig.add_subplot(2, 2, 4, projection="3d")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.2)
    ax.plot(*scenario.X_TC_initial[:3, 3], "ko", mfc="none")
    ax.plot(*scenario.X_TC_desired[:3, 3], "k*")
    ax.scatter(scenario.points_T[:, 0], scenario.points_T[:, 1], scenario.points_T[:, 2], c="r", s=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("camera path (target frame)", fontsize=9)

    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
