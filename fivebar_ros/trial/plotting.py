"""Figures of the paper from simulation logs (matplotlib, no display needed)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from fivebar_ros.model.dynamics import CaseModel  # noqa: E402
from fivebar_ros.sim.multistep import MultiStepResult  # noqa: E402
from fivebar_ros.sim.simulator import SimLog  # noqa: E402

#: one strip pose every this many seconds (plus each step's first and last)
STRIP_INTERVAL = 0.05


def plot_phi_g(runs: Sequence[tuple[str, SimLog]], path: str | Path, title: str = "Fig. 6: COG angle") -> None:
    """phi_G against time for each run, the 90 deg line and each run's switch to shape mode."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, log in runs:
        (line,) = ax.plot(log.t, np.degrees(log.phi_g), label=label)
        ts = log.switch_time
        if ts is not None:
            k = log.t.index(ts)
            ax.plot([ts], [math.degrees(log.phi_g[k])], "o", color=line.get_color())
        for t, e in log.events:
            if e in ("landed", "fell_back", "lift_off", "slip"):
                k = log.t.index(t)
                ax.plot([t], [math.degrees(log.phi_g[k])], "x", color=line.get_color(), ms=9)
    ax.axhline(90.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("phi_G [deg]")
    ax.set_title(title + "  (o: switch to shape mode, x: end event)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_shape(ax: plt.Axes, model: CaseModel, q: np.ndarray, **kw: object) -> None:
    """The pentagon at q in the floor frame."""
    v = model.vertices(q)
    loop = np.vstack([v, v[:1]])
    ax.plot(loop[:, 0], loop[:, 1], marker="o", ms=2.5, **kw)  # type: ignore[arg-type]


def plot_shapes(runs: Sequence[tuple[str, SimLog, CaseModel]], path: str | Path, n: int = 7) -> None:
    """Fig. 7: configurations along each run (n snapshots), later ones darker; shape mode dashed."""
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 4.2), squeeze=False)
    for ax, (label, log, model) in zip(axes[0], runs, strict=True):
        idx = np.linspace(0, len(log.t) - 1, n).astype(int)
        for rank, k in enumerate(idx):
            shade = 0.25 + 0.75 * rank / max(1, n - 1)
            style = "--" if log.mode[k] == "shape" else "-"
            draw_shape(ax, model, log.q[k], color=(0.1, 0.2, 0.6, shade), ls=style)
        ax.axhline(0.0, color="k", lw=1.0)
        ax.set_aspect("equal")
        ax.set_title(f"{label}: t = 0 .. {log.t[-1]:.2f} s")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
    fig.suptitle("Fig. 7: configurations (dashed: shape mode)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_singularity_map(theta2: np.ndarray, theta4: np.ndarray, cond_g: np.ndarray, cond_s: np.ndarray,
                         limit: float, path: str | Path,
                         trajectories: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = ()) -> None:
    """Fig. 8: areas (a) cond(M_G) > limit only, (b) cond(M_S) > limit, (c) no closure; trajectories.

    ``trajectories`` are (label, theta2, theta4, mode mask of shape mode) in rad.
    """
    area = np.zeros(cond_g.shape)
    area[cond_g > limit] = 1.0
    area[cond_s > limit] = 2.0
    area[~np.isfinite(cond_g)] = 3.0
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    cmap = matplotlib.colors.ListedColormap(["white", "#f4b183", "#c55a11", "#7f7f7f"])
    ax.pcolormesh(np.degrees(theta2), np.degrees(theta4), area.T, cmap=cmap, vmin=-0.5, vmax=3.5, shading="nearest")
    for label, t2, t4, shape_mask in trajectories:
        ax.plot(np.degrees(t2), np.degrees(t4), "-.", color="b", label=label)
        if np.any(shape_mask):
            k = int(np.argmax(shape_mask))
            ax.plot(np.degrees(t2[k]), np.degrees(t4[k]), "x", color="b", ms=10)
    from matplotlib.patches import Patch

    handles = [Patch(color="#f4b183", label=f"(a) cond(M_G) > {limit:g}"),
               Patch(color="#c55a11", label=f"(b) cond(M_S) > {limit:g}"),
               Patch(color="#7f7f7f", label="(c) cannot close")]
    ax.legend(handles=handles + ax.get_legend_handles_labels()[0], loc="upper right", fontsize=8)
    ax.set_xlabel("theta2 [deg]")
    ax.set_ylabel("theta4 [deg]")
    ax.set_title("Fig. 8: singular configurations (x: switch to shape mode)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_strip(result: MultiStepResult, path: str | Path, interval: float = STRIP_INTERVAL) -> None:
    """The chain's configurations along the floor: one pose every ``interval`` s, each step drawn in
    its floor frame shifted to its pivot's place (model view; the robot rolls toward -x)."""
    fig, ax = plt.subplots(figsize=(max(6.0, 3.0 + 2.2 * len(result.segments)), 3.6))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    xs: list[float] = []
    for seg in result.segments:
        colour = colours[(seg.step - 1) % len(colours)]
        t = np.asarray(seg.log.t)
        picks = [0]
        for i in range(1, len(t)):
            if t[i] - t[picks[-1]] >= interval - 1e-12:
                picks.append(i)
        if picks[-1] != len(t) - 1:
            picks.append(len(t) - 1)
        for rank, i in enumerate(picks):
            v = seg.model.vertices(seg.log.q[i]) + np.array([seg.origin, 0.0])
            loop = np.vstack([v, v[:1]])
            alpha = 0.25 + 0.75 * rank / max(1, len(picks) - 1)
            ax.plot(loop[:, 0], loop[:, 1], "-", color=colour, alpha=alpha, lw=1.0,
                    label=f"step {seg.step} ({seg.case})" if rank == 0 else None)
            xs.extend(loop[:, 0].tolist())
        ax.plot([seg.origin], [0.0], "^", color=colour, ms=7)
    ax.axhline(0.0, color="k", lw=1.0)
    if xs:
        ax.set_xlim(min(xs) - 0.05, max(xs) + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x along the floor [m] (model view, rolling toward -x)")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{result.summary()}\none pose per {interval * 1e3:.0f} ms, triangles: pivots", fontsize=8)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_energy(result: MultiStepResult, path: str | Path) -> None:
    """Energy per step: actuator energy, signed work and the kinetic energy the landing dissipates (J)."""
    idx = np.array([s.step for s in result.steps])
    energy = np.array([s.energy for s in result.steps])
    work = np.array([s.work for s in result.steps])
    lost = np.array([s.impact.energy_lost if s.impact else 0.0 for s in result.steps])
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    w = 0.27
    ax.bar(idx - w, energy, w, label="actuator energy  int |tau w| dt")
    ax.bar(idx, work, w, label="signed work  int tau w dt")
    ax.bar(idx + w, lost, w, label="lost in the landing impact")
    for s in result.steps:
        ax.annotate(f"{s.case}\n{s.end}" + (f"\nCoT {s.cost_of_transport:.2f}" if s.distance > 0 else ""),
                    (s.step, max(s.energy, 0.0)), ha="center", va="bottom", fontsize=7)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(idx)
    ax.set_xlabel("step")
    ax.set_ylabel("energy [J]")
    top = max([0.0, *energy.tolist(), *work.tolist(), *lost.tolist()])
    ax.set_ylim(top=1.3 * top + 0.1)
    ax.set_title(f"Energy per step: {result.landings} landing(s), end {result.end}, "
                 f"{result.distance:.3f} m, {result.energy:.2f} J, cost of transport {result.cost_of_transport:.3f}",
                 fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
