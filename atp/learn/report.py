"""The training report's pictures: KL per latent channel over training, the demonstrations' latent
table, traversals of z_0 and z_1 for each c at the demonstrations' goal (end-effector paths, as in the
paper's figures, in the plane in which the hand moves most: atp.robot.views), and the decoder's goal
error over the model's goal region."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from atp.learn.evaluation import traversal  # noqa: E402
from atp.robot.views import axis_label, robot_view  # noqa: E402

TRAVERSAL_VALUES = np.linspace(-2.0, 2.0, 5)


def plot_kl(path: Path, history) -> None:
    kl = np.array(history.kl_continuous)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    axes[0].plot(history.kl_discrete, color="k")
    axes[0].set_title("KL(q(c|xi) || p(c))")
    axes[0].set_xlabel("epoch")
    axes[0].set_ylabel("nats")
    for i in range(kl.shape[1]):
        axes[1].plot(kl[:, i], label=f"z_{i}")
    axes[1].set_title("KL(q(z_i|xi) || p(z_i))")
    axes[1].set_xlabel("epoch")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def demonstrations_goal(robot, demos: np.ndarray) -> np.ndarray:
    """The goal traversals are drawn at: the mean end-effector position of the demonstrations' last
    waypoints (N, T, D) -> (3,) m."""
    return robot.fk(demos[:, -1]).mean(axis=0)


def plot_traversal(path: Path, model, robot, channel: int, goal, demos=None, region=None) -> None:
    """goal (3,) m; demos (N, T, D) rad drawn faint; region (atp.learn.region.GoalRegion) drawn as its
    box. Each panel: the hand paths in the base-frame plane in which the demonstrations' hands (else the
    traversals') move most, equal aspect, the same limits in every panel, from the paths and the arm's
    reach (atp.robot.views)."""
    k = model.config.latent_discrete
    goal = np.asarray(goal, dtype=np.float64)
    paths = {code: [robot.fk(xi) for xi in traversal(model, goal, code, channel, TRAVERSAL_VALUES)] for code in range(k)}
    demo_paths = [robot.fk(d) for d in demos] if demos is not None else []
    hand = np.concatenate([p for ps in paths.values() for p in ps] + demo_paths)
    shown = [goal[None]]
    box = None
    if region is not None:
        box = np.asarray(region.box_m, dtype=np.float64)
        shown.append(box.T)
    # The plane from the demonstrations when given (the motions the model was taught, the same for
    # every channel's picture; an undertrained decoder's jitter does not turn it), the limits from all.
    view = robot_view(robot, np.concatenate(demo_paths) if demo_paths else hand, show=np.concatenate(shown + [hand]))
    i, j = view.plane
    (h_lo, h_hi), (v_lo, v_hi) = view.plane_limits()
    fig = plt.figure(figsize=(2.6 * len(TRAVERSAL_VALUES), 2.6 * k + 0.4))
    for code in range(k):
        for n, (v, p) in enumerate(zip(TRAVERSAL_VALUES, paths[code])):
            ax = fig.add_subplot(k, len(TRAVERSAL_VALUES), code * len(TRAVERSAL_VALUES) + n + 1)
            if box is not None:
                ax.add_patch(plt.Rectangle((box[i, 0], box[j, 0]), box[i, 1] - box[i, 0], box[j, 1] - box[j, 0],
                                           fill=False, ec="0.6", lw=0.6, ls=":"))
            for dp in demo_paths:
                ax.plot(dp[:, i], dp[:, j], color="0.75", lw=0.6)
            ax.plot(p[:, i], p[:, j], color="tab:blue", lw=1.0)
            ax.scatter(goal[i], goal[j], color="tab:orange", s=20, zorder=3)
            ax.set_title(f"c={code} z_{channel}={v:+.1f}", fontsize=8)
            ax.set_xlim(h_lo, h_hi)
            ax.set_ylim(v_lo, v_hi)
            ax.set_aspect("equal", adjustable="box")
            ax.tick_params(labelsize=5)
            if code == k - 1:
                ax.set_xlabel(axis_label(i), fontsize=7)
            if n == 0:
                ax.set_ylabel(axis_label(j), fontsize=7)
    fig.suptitle(f"traversals of z_{channel}: hand paths, {view.title} (grey: demonstrations, dotted: goal region)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def plot_latent_table(path: Path, report: dict) -> None:
    rows = [[lab, str(c), " ".join(f"{p:.2f}" for p in probs), "[" + ", ".join(f"{v:+.2f}" for v in z) + "]"]
            for lab, c, probs, z in zip(report["demo_labels"], report["demo_codes"], report["demo_c_probs"],
                                        report["demo_z"])]
    fig, ax = plt.subplots(figsize=(10, 0.5 + 0.4 * len(rows)))
    ax.axis("off")
    table = ax.table(cellText=rows, colLabels=["demonstration", "c", "q(c | xi)", "z"], loc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_goal_errors(path: Path, report: dict) -> None:
    """Median raw goal error per code, and over the region's grid (the codes the demonstrations use)."""
    rep = report["raw_goal_error_m"]
    per = rep["per_code_median"]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 3.4))
    ax.bar(range(len(per)), np.array(per) * 100)
    ax.set_xlabel("discrete code c")
    ax.set_ylabel("median raw goal error (cm)")
    ax.set_title("decoder goal error, goal region")
    grid = np.asarray(rep.get("grid_m", []), dtype=float).reshape(-1, 3)
    if len(grid):
        err = np.asarray(rep["per_goal_median_m"]) * 100
        sc = ax2.scatter(grid[:, 0], grid[:, 1], c=err, s=12 + 6 * (grid[:, 2] - grid[:, 2].min()) / max(np.ptp(grid[:, 2]), 1e-9) * 5,
                         cmap="viridis")
        fig.colorbar(sc, ax=ax2, label="raw goal error (cm)")
        ax2.set_xlabel("goal x (m)")
        ax2.set_ylabel("goal y (m)")
        ax2.set_title("over the region's grid (marker size: z)", fontsize=9)
        ax2.set_aspect("equal", adjustable="datalim")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_pictures(out: Path, result, robot, demos, report: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    plot_kl(out / "kl.png", result.history)
    plot_latent_table(out / "latent_table.png", report)
    goal = demonstrations_goal(robot, demos.positions)
    for ch in range(min(2, result.model.config.latent_continuous)):
        plot_traversal(out / f"traversal_z{ch}.png", result.model, robot, ch, goal, demos=demos.positions,
                       region=result.region)
    plot_goal_errors(out / "goal_error.png", report)
