"""Calibration report: residual plots, the projection-uncertainty map, the cross-validation difference
map (PNG, matplotlib Agg) and a summary JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from vservo.calib.quality import CrossValidation, UncertaintyMap
from vservo.calib.result import IntrinsicsResult
from vservo.calib.staged import Staged
from vservo.servo.errors import InputError, needs_extra


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display); MissingExtraError without the plots extra."""
    with needs_extra("plotting"):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

    return plt


def residual_plot(result: IntrinsicsResult, uv: np.ndarray, path: Path) -> None:
    """Residual vectors over the image (scaled to be visible) and their histogram; outliers in red."""
    plt = pyplot()
    fig, (ax, hx) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={"width_ratios": [1.6, 1]})
    r, inl = result.residuals, result.inliers
    scale = 0.05 * result.camera.width / max(float(np.percentile(np.linalg.norm(r[inl], axis=1), 95)), 1e-12)
    ax.quiver(uv[inl, 0], uv[inl, 1], r[inl, 0], r[inl, 1], angles="xy", scale_units="xy", scale=1 / scale,
              width=0.002, color="tab:blue")
    if (~inl).any():
        ax.plot(uv[~inl, 0], uv[~inl, 1], "rx", label=f"{int((~inl).sum())} rejected")
        ax.legend(loc="upper right")
    ax.set_xlim(0, result.camera.width)
    ax.set_ylim(result.camera.height, 0)
    ax.set_aspect("equal")
    ax.set_title(f"{result.method}: residuals ×{scale:.0f}, RMS {result.rms_px:.3f} px per point")
    hx.hist(r[inl].ravel(), bins=40, color="tab:blue")
    hx.set_xlabel("residual per coordinate (px)")
    hx.set_title(f"σ̂ = {result.sigma_px:.3f} px")
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


def map_plot(values: np.ndarray, width: int, height: int, title: str, path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 5.2))
    im = ax.imshow(values, extent=(0, width, height, 0), cmap="viridis", interpolation="bilinear")
    fig.colorbar(im, ax=ax, label="px")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


def write_report(out_dir: str | Path, result: IntrinsicsResult, uv: np.ndarray, umap: UncertaintyMap,
                 cv: CrossValidation | None, summary: dict, staged: Staged) -> list[str]:
    """Stages residuals.png, uncertainty.png, cross_validation.png (when given) and summary.json in
    `out_dir` (created on commit when it does not exist); returns their final paths."""
    out = Path(out_dir)
    staged.folder(out)
    w, h = result.camera.width, result.camera.height
    paths = [out / "residuals.png", out / "uncertainty.png"]
    try:
        residual_plot(result, uv, staged.path(paths[0]))
        map_plot(umap.std_px, w, h, f"projection uncertainty at {umap.depth_m:.2f} m (worst direction)",
                 staged.path(paths[1]))
        if cv is not None:
            paths.append(out / "cross_validation.png")
            title = f"cross-validation difference (ratio to expected {cv.ratio:.2f})"
            map_plot(cv.diff_px, w, h, title, staged.path(paths[2]))
    except OSError as exc:
        raise InputError(f"cannot write the report in {out}: {exc.strerror or exc}; nothing written") \
            from None
    paths.append(out / "summary.json")
    staged.write(paths[-1], json.dumps(summary, indent=2))
    return [str(p) for p in paths]
