"""Pictures of the world: a scene in BEV and its raster channels. The ego drives up the page:
the horizontal axis is -y (metres to the right), the vertical axis is x (metres ahead)."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..geometry import box_corners, ego_box_corners
from .config import LAYOUTS, WorldConfig
from .observe import COMMANDS
from .roads import MAP_CLASSES
from .scenario import AGENT_CLASSES, EVENTS
from .sensor import CHANNELS

MAP_COLOURS = {"lane_divider": "tab:orange", "road_boundary": "black", "ped_crossing": "tab:purple", "stop_line": "tab:red"}
AGENT_COLOURS = {"car": "tab:blue", "truck": "navy", "cyclist": "tab:green", "pedestrian": "tab:red", "obstacle": "grey"}


def _xy(pts):
    pts = np.asarray(pts)
    return -pts[..., 1], pts[..., 0]


def draw_scene(ax, sample: dict, cfg: WorldConfig, noisy: bool = False, title: str | None = None):
    """Map elements, drivable area, agents (heading tick, future), ego history and expert future."""
    for poly, count in zip(sample["drivable"], sample["drivable_count"]):
        if count:
            ax.fill(*_xy(poly[:count]), color="0.93", zorder=0)
    for pts, cls, ev in zip(sample["map_noisy" if noisy else "map_points"], sample["map_class"], sample["map_evidence"]):
        if cls >= 0:
            name = MAP_CLASSES[cls]
            ax.plot(*_xy(pts), color=MAP_COLOURS[name], lw=1.2, ls="--" if name == "lane_divider" else "-", zorder=1)
            if noisy:
                ax.scatter(*_xy(pts[~ev]), s=6, color="red", marker="x", zorder=2)
    for box, cls, fut in zip(sample["agent_box"], sample["agent_class"], sample["agent_future"]):
        if cls < 0:
            continue
        colour = AGENT_COLOURS[AGENT_CLASSES[cls]]
        c = box_corners(*box)
        ax.fill(*_xy(c), facecolor=colour, alpha=0.35, edgecolor=colour, zorder=3)
        ax.plot(*_xy(np.stack([box[:2], box[:2] + 0.6 * box[3] * np.array([np.cos(box[4]), np.sin(box[4])])])), color=colour, lw=1, zorder=3)
        if np.abs(fut[-1, :2] - box[:2]).sum() > 0.5:
            ax.plot(*_xy(np.concatenate([box[None, :2], fut[:, :2]])), color=colour, lw=0.8, alpha=0.7, marker=".", ms=2, zorder=3)
    for box, kind in zip(sample["phantom_box"], sample["phantom_kind"]):
        if kind >= 0:
            ax.plot(*_xy(np.concatenate([c := box_corners(*box), c[:1]])), color="magenta", ls=":", lw=1.5, zorder=4)
    ego_now = ego_box_corners(np.zeros((1, 2)), np.zeros(1))[0]
    ax.fill(*_xy(ego_now), color="gold", edgecolor="k", zorder=5)
    ax.plot(*_xy(sample["ego_past"][:, :2]), color="k", marker="o", ms=3, lw=1, zorder=5, label="ego history")
    ax.plot(*_xy(np.concatenate([[[0, 0]], sample["ego_future"][:, :2]])), color="darkorange", marker="o", ms=3,
            lw=2, zorder=5, label="expert future")
    ax.set_xlim(-cfg.bev_y[1], -cfg.bev_y[0])
    ax.set_ylim(*cfg.bev_x)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title is None:
        title = (f"{LAYOUTS[int(sample['layout'])]} | {COMMANDS[int(sample['command'])]} | "
                 f"event: {EVENTS[int(sample['event'])]}")
    ax.set_title(title, fontsize=8)


def draw_raster(axes, sample: dict, cfg: WorldConfig):
    """One panel per raster channel, drawn in the same orientation as draw_scene."""
    for ax, name, img in zip(np.ravel(axes), CHANNELS, sample["raster"]):
        ax.imshow(img, origin="lower", cmap="magma", vmin=0, vmax=255,
                  extent=(cfg.bev_y[0], cfg.bev_y[1], cfg.bev_x[0], cfg.bev_x[1]))
        ax.invert_xaxis()  # columns run along +y (left): flip so the picture matches draw_scene
        ax.set_title(name, fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])


def overview(samples: list[dict], cfg: WorldConfig, path, cols: int = 4):
    """Grid of scenes, saved to path; returns the figure."""
    rows = int(np.ceil(len(samples) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    for ax, s in zip(axes.ravel(), samples):
        draw_scene(ax, s, cfg)
    for ax in axes.ravel()[len(samples):]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return fig


def draw_plan(ax, plan: np.ndarray, modes: np.ndarray | None = None, scores: np.ndarray | None = None,
              colour: str = "tab:cyan", label: str = "plan"):
    """A planned trajectory (6, 2) from the ego, and optionally the other modes (K, 6, 2), faded by
    their softmax score."""
    if modes is not None:
        weights = np.exp(scores - scores.max()) if scores is not None else np.ones(len(modes))
        weights = weights / weights.sum()
        for traj, w in zip(modes, weights):
            ax.plot(*_xy(np.concatenate([[[0, 0]], traj])), color=colour, lw=1, alpha=0.15 + 0.85 * w, zorder=6)
    ax.plot(*_xy(np.concatenate([[[0, 0]], plan])), color=colour, lw=2, marker="o", ms=3, zorder=7, label=label)


def draw_uncertainty(ax, vertices: np.ndarray, scale: np.ndarray, colour: str = "tab:red", n_sigma: float = 1.0):
    """Predicted vertices (..., 2) with an axis-aligned ellipse of half-axes n_sigma * b per axis."""
    from matplotlib.patches import Ellipse

    for (x, y), (bx, by) in zip(vertices.reshape(-1, 2), scale.reshape(-1, 2)):
        # plot axes: horizontal -y, vertical x
        ax.add_patch(Ellipse((-y, x), 2 * n_sigma * by, 2 * n_sigma * bx, facecolor=colour, alpha=0.25,
                             edgecolor="none", zorder=6))
    ax.scatter(*_xy(vertices.reshape(-1, 2)), s=3, color=colour, zorder=7)
