"""The training report's pictures: KL per latent channel over training, the demonstrations' latent
table, traversals of z_0 and z_1 for each c (end-effector paths in 3-D, like the paper's figures),
and the decoder's goal error over the workspace box."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from atp.constants import PAPER_GOAL_M  # noqa: E402
from atp.evaluation import traversal  # noqa: E402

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


def plot_traversal(path: Path, model, robot, channel: int, goal=PAPER_GOAL_M, demos=None) -> None:
    k = model.config.latent_discrete
    fig = plt.figure(figsize=(3.0 * len(TRAVERSAL_VALUES), 3.0 * k))
    for code in range(k):
        trajs = traversal(model, goal, code, channel, TRAVERSAL_VALUES)
        for j, (v, xi) in enumerate(zip(TRAVERSAL_VALUES, trajs)):
            ax = fig.add_subplot(k, len(TRAVERSAL_VALUES), code * len(TRAVERSAL_VALUES) + j + 1, projection="3d")
            p = robot.fk(xi)
            ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue")
            ax.scatter(*goal, color="tab:orange", s=20)
            if demos is not None:
                for d in demos:
                    dp = robot.fk(d)
                    ax.plot(dp[:, 0], dp[:, 1], dp[:, 2], color="0.8", lw=0.6)
            ax.set_title(f"c={code} z_{channel}={v:+.1f}", fontsize=8)
            ax.set_xlim(-0.4, 0.4)
            ax.set_ylim(-0.9, -0.1)
            ax.set_zlim(0.0, 0.8)
            ax.tick_params(labelsize=5)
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
    per = report["raw_goal_error_m"]["per_code_median"]
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.bar(range(len(per)), np.array(per) * 100)
    ax.set_xlabel("discrete code c")
    ax.set_ylabel("median raw goal error (cm)")
    ax.set_title("decoder goal error, workspace box")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_pictures(out: Path, result, robot, demos, report: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    plot_kl(out / "kl.png", result.history)
    plot_latent_table(out / "latent_table.png", report)
    for ch in (0, 1):
        plot_traversal(out / f"traversal_z{ch}.png", result.model, robot, ch, demos=demos.positions)
    plot_goal_errors(out / "goal_error.png", report)
