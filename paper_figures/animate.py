"""An animation of one run, from its run folder: ``scp-dzone animate RUN_DIR``.

Each frame is :func:`scp_dzone.reporting.plotting.plot_trajectories` at one step, with fading
trails, over limits fixed for the whole run. Written as a GIF with matplotlib's
``PillowWriter`` (Pillow ships with matplotlib), or as an MP4 when ffmpeg is on PATH.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from scp_dzone.errors import SettingsError
from scp_dzone.loop.simulate import SimulationResult
from scp_dzone.reporting.runs import RUN_FILE

from . import style
from .trajectories import view_limits

__all__ = ["SUFFIXES", "animate", "check_output", "default_output", "has_ffmpeg"]

SUFFIXES = (".gif", ".mp4")
#: Inches and resolution of a frame (PNG-equivalent 792 × 576 pixels).
FRAME, FRAME_DPI = (8.8, 6.4), 90


def has_ffmpeg() -> bool:
    """True when an ``ffmpeg`` executable is on PATH (needed for MP4)."""
    return shutil.which("ffmpeg") is not None


def default_output(run_dir: str | Path) -> Path:
    """``RUN_DIR/animation.mp4`` when ffmpeg is available, else ``RUN_DIR/animation.gif``."""
    return Path(run_dir) / ("animation.mp4" if has_ffmpeg() else "animation.gif")


def check_output(run_dir: str | Path, out: str | Path | None) -> Path:
    """Validate the run folder and the output path (cheap, before any drawing).

    Raises
    ------
    SettingsError
        When ``run_dir`` is not a run folder, the suffix is not .gif or .mp4, or an MP4
        is asked for without ffmpeg.
    """
    if not (Path(run_dir) / RUN_FILE).is_file():  # written last: the folder is complete
        raise SettingsError("RUN_DIR", str(run_dir), "must be a run folder (from `scp-dzone run`)")
    path = default_output(run_dir) if out is None else Path(out)
    if path.suffix.lower() not in SUFFIXES:
        raise SettingsError("--out", str(path), "animation suffix must be .gif or .mp4")
    if path.suffix.lower() == ".mp4" and not has_ffmpeg():
        raise SettingsError("--out", str(path), "MP4 needs ffmpeg on PATH; use a .gif")
    return path


def animate(
    run_dir: str | Path, out: str | Path | None = None, *, fps: int = 6, trail: int | None = 15
) -> Path:
    """Write the animation of the run in ``run_dir``; returns the file written.

    Parameters
    ----------
    run_dir : str or Path
        A folder written by ``scp-dzone run`` (or
        :meth:`~scp_dzone.reporting.result.SimulationResult.save`).
    out : str or Path, optional
        ``.gif`` or ``.mp4``; default :func:`default_output`.
    fps : int
        Frames (steps) per second.
    trail : int, optional
        Steps of trail drawn behind each robot and target (None: the whole path).
    """
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    from scp_dzone.reporting.plotting import legend_handles, plot_trajectories

    path = check_output(run_dir, out)
    res = SimulationResult.load(run_dir)
    xlim, ylim = view_limits(res)
    with style.figure(*FRAME, layout=None) as (fig, axes):
        ax = axes[0, 0]
        # A fixed box (no layout engine): a layout recomputed per frame would make it jump.
        ax.set_position((0.07, 0.09, 0.62, 0.84))
        fig.legend(
            handles=legend_handles(res.scenario),
            loc="center left",
            bbox_to_anchor=(0.71, 0.5),
            fontsize=7,
        )

        def frame(k: int):
            ax.clear()
            plot_trajectories(
                res,
                ax,
                step=k,
                trail=trail,
                legend=False,
                title=f"{res.scenario.name} — {res.formulation}, step {k}",
            )
            ax.set_xlim(*xlim)
            ax.set_ylim(*ylim)
            ax.set_aspect("equal", adjustable="box")
            return ()

        anim = FuncAnimation(fig, frame, frames=range(res.n_steps + 1), blit=False)
        writer = FFMpegWriter(fps=fps) if path.suffix.lower() == ".mp4" else PillowWriter(fps=fps)
        path.parent.mkdir(parents=True, exist_ok=True)
        anim.save(path, writer=writer, dpi=FRAME_DPI)
        plt.close(fig)
    return path
