"""PNG plots of a recorded run: feature paths in the image, feature errors, twists, the 3-D scene (camera
path, target and goal pose in the base frame). Each names the law and how the run ended in its title
(daemon/app/run_scene.py takes both, and the scene, from the recording)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vservo.daemon.app.run_scene import Scene, config_value, run_scene, run_title
from vservo.drivers.recording import channels as ch
from vservo.drivers.recording.reader import Recording, Tick
from vservo.servo.errors import InputError, VservoError, needs_extra
from vservo.servo.laws.base import Goal
from vservo.servo.se3 import inv

with needs_extra("plotting"):
    from matplotlib.figure import Figure  # the object API: no pyplot state, no GUI backend

PLOTS = ("feature_paths.png", "feature_errors.png", "twists.png", "camera_path_3d.png")
PLAN_PLOT = "plan.png"  # written too when the run recorded a plan (law `planned`)


def _goal(recording: Recording) -> Goal | None:
    """The recorded goal, else the one the recorded config implies (daemon.pipeline.goal_from_pose)."""
    goal = recording.first(ch.GOAL)
    if goal is not None or not recording.frames:
        return goal
    X_TD = config_value(recording, "goal", "camera_in_target")
    size = config_value(recording, "target", "tag_size_m")
    if X_TD is None or size is None:
        return None
    from vservo.daemon.pipeline import goal_from_pose
    from vservo.servo.pose_setting import Pose

    pose = Pose(tuple(X_TD["translation_m"]), tuple(X_TD["rotation_uthetadeg"])).matrix()
    return goal_from_pose(recording.frames[0].camera, inv(pose), float(size))


def _servoed_ids(recording: Recording) -> list[int] | None:
    """The marker ids the run servoed on, in the goal's order: a board's every marker (its recorded
    config), else the one tag (None: whichever tag was seen first, for recordings without a config)."""
    board = config_value(recording, "target", "board")
    if isinstance(board, dict):
        from vservo.daemon.app.cell import target_board
        from vservo.daemon.app.replay import recorded_config

        try:
            found = target_board(recorded_config(recording))
        except VservoError:
            found = None  # a config this version cannot read: follow the tag id as for one tag
        if found is not None:
            return list(found.ids)
    tag_id = config_value(recording, "target", "tag_id")
    return None if tag_id is None else [int(tag_id)]


def _tracks(ticks: list[Tick], ids: list[int] | None) -> tuple[np.ndarray, np.ndarray]:
    """(times (N,), corners (N, 4 × markers, 2)) of the servoed markers, NaN where one was not seen."""
    times, corners = [], []
    unseen = np.full((4, 2), np.nan)
    for tick in ticks:
        dets = tick.get(ch.DETECTIONS)
        if ids is None:
            tags = [dets.tags[0] if dets is not None and dets.tags else None]
        else:
            tags = [dets.find(i) if dets is not None else None for i in ids]
        times.append(tick.frame.t_capture)
        corners.append(np.vstack([tag.corners if tag is not None else unseen for tag in tags]))
    t = np.asarray(times)
    points = 4 * (1 if ids is None else len(ids))
    return t - (t[0] if t.size else 0.0), np.asarray(corners).reshape(-1, points, 2)


def _point_style(i: int, ids: list[int] | None) -> dict[str, str | None]:
    """Colour and legend entry of point i: one per corner of one tag; one per marker of a board."""
    if ids is None or len(ids) == 1:
        return {"color": f"C{i}", "label": f"corner {i}"}
    return {"color": f"C{i // 4}", "label": f"marker {ids[i // 4]}" if i % 4 == 0 else None}


def _timed(recording: Recording, topic: str, t0: float) -> tuple[np.ndarray, np.ndarray]:
    entries = recording.of(topic)
    t = np.array([e.t for e in entries]) - t0
    v = np.array([np.zeros(6) if e.value is None else e.value for e in entries]).reshape(-1, 6)
    return t, v


def _figure(size: tuple[float, float], title: str) -> Figure:
    """A figure whose first line names the run (law, how it ended); constrained layout keeps the title,
    axes labels and legends apart."""
    fig = Figure(figsize=size, layout="constrained")
    fig.suptitle(title, fontsize=11, fontweight="bold")
    return fig


def figures(recording: Recording) -> dict[str, Figure]:
    """The run's figures by file name (PLOTS, and PLAN_PLOT when the run recorded a plan)."""
    if not recording.frames:
        raise InputError(f"{recording.path}: the recording holds no frames to plot")
    ids = _servoed_ids(recording)
    ticks = recording.ticks()
    t, corners = _tracks(ticks, ids)
    t0 = recording.frames[0].t_capture
    goal = _goal(recording)
    cam = recording.frames[0].camera
    title = run_title(recording)
    out: dict[str, Figure] = {}

    fig = out[PLOTS[0]] = _figure((7, 5.8), title)
    ax = fig.subplots()
    for i in range(corners.shape[1]):
        ax.plot(corners[:, i, 0], corners[:, i, 1], "-", lw=1.2, **_point_style(i, ids))
        ax.plot(corners[:1, i, 0], corners[:1, i, 1], "o", color=ax.lines[-1].get_color())
    if goal is not None:
        ax.plot(goal.points_px[:, 0], goal.points_px[:, 1], "k*", ms=10, label="desired")
    ax.set(xlim=(-0.5, cam.width - 0.5), ylim=(cam.height - 0.5, -0.5), xlabel="u (px)", ylabel="v (px)",
           title="feature paths in the image (o start, * goal)", aspect="equal")
    ax.legend(loc="best", fontsize=8)

    fig = out[PLOTS[1]] = _figure((7, 4.3), title)
    ax = fig.subplots()
    if goal is not None and goal.points_px.shape == corners.shape[1:]:
        err = np.linalg.norm(corners - goal.points_px[None], axis=2)
        for i in range(err.shape[1]):
            ax.plot(t, err[:, i], lw=1, **_point_style(i, ids))
        ax.plot(t, np.sqrt(np.nanmean(err**2, axis=1)), "k", lw=2, label="RMS (markers seen)")
        ax.set_yscale("log")
    ax.set(xlabel="t (s)", ylabel="|s - s*| (px)", title="feature errors")
    ax.legend(loc="best", fontsize=8)

    fig = out[PLOTS[2]] = _figure((7, 6.3), title)
    axes = fig.subplots(2, 1, sharex=True)
    for topic, style in ((ch.TWIST_RAW, ":"), (ch.TWIST_CMD, "-")):
        tt, V = _timed(recording, topic, t0)
        for k, name in enumerate(("x", "y", "z")):
            axes[0].plot(tt, V[:, k], style, color=f"C{k}", label=f"v{name} {topic.rsplit('_', 1)[-1]}")
            axes[1].plot(tt, V[:, 3 + k], style, color=f"C{k}", label=f"ω{name} {topic.rsplit('_', 1)[-1]}")
    axes[0].set(ylabel="m/s", title="speedL twist (dotted: law, solid: after safety filter)")
    axes[1].set(ylabel="rad/s", xlabel="t (s)")
    for a in axes:
        a.legend(loc="best", fontsize=7, ncol=2)

    scene = run_scene(recording)
    out[PLOTS[3]] = _scene_figure(scene, title, config_value(recording, "target", "tag_id"))
    plans = recording.of(ch.PLAN)
    if plans:
        states = recording.values(ch.ROBOT_STATE)
        out[PLAN_PLOT] = _plot_plan(plans, t, corners, _plan_clock(ticks), t0,
                                    np.array([s.t_received for s in states]) - t0, scene.camera_path, cam,
                                    title)
    return out


def plot_run(recording: Recording, out: str | Path) -> list[Path]:
    """Every figure of the run as a PNG in the folder `out` (made if missing); InputError in one line when
    it cannot be written there."""
    figs = figures(recording)
    out = _folder(Path(out))
    files = []
    for name, fig in figs.items():
        files.append(out / name)
        _save(fig, files[-1])
    return files


def _folder(out: Path) -> Path:
    """The plots' folder, made if missing; an existing file, or a place no folder can be made, is one
    line."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        what = "is a file, not a folder" if out.exists() else f"cannot make the folder ({exc.strerror})"
        raise InputError(f"--out {out}: {what}") from None
    return out


def _save(fig: Figure, path: Path) -> None:
    try:
        fig.savefig(path, dpi=100)
    except OSError as exc:
        raise InputError(f"--out {path.parent}: cannot write {path.name} ({exc.strerror})") from None


def _scene_figure(scene: Scene, title: str, tag_id: object) -> Figure:
    """The camera path, the target's markers and the goal camera pose (its optical axis) in B, to scale
    (equal axes); the legend below the axes, so no label sits on the drawing or on another label. A
    fixed camera: the camera and its axis, the tool marker's path, its last pose and the goal marker."""
    from matplotlib.ticker import MaxNLocator
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = _figure((7, 7.2), title)
    ax = fig.add_subplot(projection="3d")
    p = scene.camera_path
    points = [p]
    fixed = scene.X_BC is not None  # eye-to-hand: the path is the tool marker's, the goal a marker pose
    moving, goal = (("tool marker origin", "goal marker pose") if fixed else
                    ("camera origin", "goal camera pose"))
    if fixed:
        o, z = scene.X_BC[:3, 3], scene.X_BC[:3, 2]
        ax.plot(*o[:, None], "s", color="b", ms=8, label="fixed camera")
        reach = 0.3 * np.linalg.norm(o - p[-1]) if len(p) else 0.1
        ax.plot(*np.stack([o, o + reach * z], axis=1), "b:", lw=1, label="its optical axis")
        points.append(o[None])
    if len(p):
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "b-", label=moving)
        ax.plot(*p[0, :, None], "o", color="g", label="start")
        ax.plot(*p[-1, :, None], "o", color="r", label="end")
    if scene.X_BT is not None and len(scene.outlines):
        what = "target" if tag_id is None or len(scene.outlines) > 1 else f"tag {tag_id}"
        ax.add_collection3d(Poly3DCollection(list(scene.outlines), facecolor="0.6", edgecolor="k", lw=0.8,
                                             alpha=0.8, label=f"{what} ({scene.target_source})"))
        points.append(scene.outlines.reshape(-1, 3))
    if scene.X_BD is not None and scene.X_BT is not None:
        o, z = scene.X_BD[:3, 3], scene.X_BD[:3, 2]
        reach = 0.25 * np.linalg.norm(o - scene.X_BT[:3, 3]) if not fixed else 0.05
        ax.plot(*o[:, None], "*", color="m", mfc="none", ms=14, label=goal)
        ax.plot(*np.stack([o, o + reach * z], axis=1), "m--", lw=1,
                label="goal marker normal" if fixed else "goal optical axis")
        points.append(o[None])
    cloud = np.concatenate(points) if points else np.zeros((0, 3))
    if len(cloud):
        c, r = (cloud.max(axis=0) + cloud.min(axis=0)) / 2, max(np.ptp(cloud, axis=0).max() / 2, 0.01)
        ax.set(xlim=(c[0] - r, c[0] + r), ylim=(c[1] - r, c[1] + r), zlim=(c[2] - r, c[2] + r))
    ax.set_box_aspect((1, 1, 1), zoom=0.82)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))
        axis.set_rotate_label(False)  # level labels: compact boxes, clear of the tick labels
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x_B (m)", labelpad=20)
    ax.set_ylabel("y_B (m)", labelpad=20)
    ax.set_zlabel("z_B (m)", labelpad=20)
    ax.set_title(("fixed camera, tool marker path" if fixed else "camera path") + ", target and goal in the "
                 "base frame", fontsize=9)
    fig.legend(loc="outside lower center", ncol=3, fontsize=8)
    return fig


def _plan_clock(ticks: list[Tick]) -> np.ndarray:
    """τ of the `planned` law at each tick (its diagnostics' plan_time_s), NaN where not recorded."""
    out = []
    for tick in ticks:
        law = tick.get(ch.LAW)
        out.append(law.diagnostics.get("plan_time_s", np.nan) if law is not None else np.nan)
    return np.asarray(out, dtype=float)


def _plot_plan(plans: list, t: np.ndarray, corners: np.ndarray, plan_clock: np.ndarray, t0: float,
               t_robot: np.ndarray, camera_path: np.ndarray, cam, title: str) -> Figure:
    """Each recorded plan (the first, then re-plans) against the run: planned image paths (dashed) over the
    measured corners, the tracking error (measured − planned at the law's plan clock) and the planned camera
    path in the base frame against the measured one."""
    fig = _figure((12, 4.8), title)
    ax_img, ax_err, ax_cam = fig.subplots(1, 3)
    for i in range(corners.shape[1]):
        ax_img.plot(corners[:, i, 0], corners[:, i, 1], "-", color=f"C{i}", lw=1.2)
    for k, entry in enumerate(plans):
        plan, start = entry.value, entry.t - t0
        P, tau_plan = np.asarray(plan["points_px"], dtype=float), np.asarray(plan["t"], dtype=float)
        # each tick of this plan, at the law's own plan clock τ (it waits through stalls; older
        # recordings without it: the time since the plan)
        end = plans[k + 1].t - t0 if k + 1 < len(plans) else np.inf
        tau = np.where(np.isfinite(plan_clock), plan_clock, t - start)
        inside = (t >= start) & (t < end) & (tau <= tau_plan[-1])
        for i in range(P.shape[1]):
            ax_img.plot(P[:, i, 0], P[:, i, 1], "--", color=f"C{i}", lw=1, alpha=0.8)
            planned = np.column_stack([np.interp(tau[inside], tau_plan, P[:, i, c]) for c in (0, 1)])
            ax_err.plot(t[inside], np.linalg.norm(corners[inside, i] - planned, axis=1), color=f"C{i}", lw=1,
                        label=f"corner {i}" if k == 0 else None)
        if "camera_in_base_m" in plan:
            C = np.asarray(plan["camera_in_base_m"], dtype=float)
            for c, name in enumerate("xyz"):
                label = f"{name} planned" if k == 0 else None
                ax_cam.plot(start + tau_plan, C[:, c], "--", color=f"C{c}", lw=1, label=label)
    for c, name in enumerate("xyz"):
        if len(camera_path):
            ax_cam.plot(t_robot, camera_path[:, c], "-", color=f"C{c}", lw=1.2, label=f"{name} measured")
    ax_img.set(xlim=(-0.5, cam.width - 0.5), ylim=(cam.height - 0.5, -0.5), xlabel="u (px)", ylabel="v (px)",
               title="planned (dashed) and followed image paths", aspect="equal")
    ax_err.set(xlabel="t (s)", ylabel="|s − s*(t)| (px)", title=f"tracking error ({len(plans)} plan(s))")
    ax_cam.set(xlabel="t (s)", ylabel="camera origin in the base frame (m)", title="camera path")
    for a in (ax_err, ax_cam):
        a.legend(loc="best", fontsize=7)
    return fig
