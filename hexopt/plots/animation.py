"""Drawing of stride animations: a top view of the body, legs, feet and forces.

The frames come computed (:class:`hexopt.app.animate.StrideFrames`, read by attribute only);
nothing here computes physics.  Each panel shows, in mm in the inertial frame:

- the body outline (an ellipse along e2) with an arrow for its heading;
- the hips of the stance tripod on the body axis (r + d_i e2), and each stance leg as a
  spring from its hip to its foot (the foot fixed in space during the stance), with a tick
  at the rest length l_i measured from the foot: a tick beyond the hip is a compressed
  spring (F > 0), one short of it a stretched spring;
- the force of each leg on the body as an arrow from the hip, to the scale shown;
- the COM path trailing behind, a clock (model time and the slow-down) and the tripod.

The camera follows the body (``follow``) or stays fixed in the world (``fixed``).
GIF goes through Matplotlib's Pillow writer (no ffmpeg needed); MP4 needs ffmpeg.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation as mpl_animation  # noqa: E402
from matplotlib.patches import FancyArrowPatch, Polygon  # noqa: E402

#: Colour of the left (legs 1-3) and right (legs 4-6) tripods, as in the simulation figures.
TRIPOD_COLORS = {1: "tab:blue", -1: "tab:red"}
#: Body outline: semi-axes along e2 and e1 [m] (a 3 g cockroach is about 45 mm x 20 mm;
#: the outline is drawn slimmer so that the hips stay visible).
BODY_HALF_LENGTH, BODY_HALF_WIDTH = 0.0225, 0.006
#: Half-width of the view with the camera following the body [m].
FOLLOW_HALF_WIDTH = 0.038
#: The largest force is drawn about this long [m] (the scale is rounded to 1, 2 or 5 x 10^k).
FORCE_LENGTH = 0.015
MM = 1e3


def mp4_available() -> bool:
    """True if Matplotlib can write MP4 here (it needs ffmpeg)."""
    return bool(mpl_animation.writers.is_available("ffmpeg"))


def force_scale(panels) -> float:
    """Drawing scale of the force arrows [m/N]: FORCE_LENGTH for the largest force of all
    panels, rounded down to 1, 2 or 5 x 10^k."""
    fmax = max(float(np.nanmax(np.hypot(p.force[..., 0], p.force[..., 1]))) for p in panels)
    if not fmax > 0:
        return 1.0
    raw = FORCE_LENGTH / fmax
    exp = math.floor(math.log10(raw))
    mant = max(m for m in (1, 2, 5) if m * 10 ** exp <= raw)
    return mant * 10.0 ** exp


def _spring(foot, hip, coils=6, amp=0.0008):
    """Zigzag polyline [m] from foot to hip, shape (2 coils + 4, 2)."""
    v = hip - foot
    L = float(np.hypot(*v))
    if L == 0:
        return np.array([foot, hip])
    nrm = np.array([-v[1], v[0]]) / L
    s = np.linspace(0.15, 0.85, 2 * coils + 1)
    off = amp * np.array([0.0] + [(-1) ** i for i in range(1, 2 * coils)] + [0.0])
    pts = foot + s[:, None] * v + off[:, None] * nrm
    return np.vstack([foot, pts, hip])


def _ellipse(com, theta, n=40):
    phi = np.linspace(0, 2 * np.pi, n)
    e1 = np.array([np.cos(theta), np.sin(theta)])
    e2 = np.array([-np.sin(theta), np.cos(theta)])
    return com + np.outer(BODY_HALF_WIDTH * np.cos(phi), e1) + np.outer(BODY_HALF_LENGTH * np.sin(phi), e2)


class AnimationPanel:
    """The artists of one gait in one axes, and their update per frame (:meth:`update`).

    Attributes ``trail``, ``body``, ``heading``, ``com``, ``springs`` (3), ``hips``, ``feet``,
    ``rest`` (the rest-length ticks), ``arrows`` (3), ``clock``, ``note`` are the artists, in mm.
    """

    def __init__(self, ax, frames, timing, camera, scale, span):
        self.ax, self.fr, self.timing, self.camera, self.scale = ax, frames, timing, camera, scale
        ax.set_aspect("equal")
        rel = " - COM" if camera == "follow" else ""
        ax.set_xlabel(f"x{rel} [mm]", fontsize=7)
        ax.set_ylabel(f"y{rel} [mm]", fontsize=7)
        ax.set_title(frames.label, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)
        self.trail, = ax.plot([], [], color="0.45", lw=1.0, zorder=1)
        self.body = Polygon(np.zeros((3, 2)), closed=True, fc="0.85", ec="0.2", lw=1.0, zorder=3)
        ax.add_patch(self.body)
        self.heading = FancyArrowPatch((0, 0), (0, 1), arrowstyle="-|>", mutation_scale=8,
                                       color="0.2", lw=1.0, zorder=4)
        ax.add_patch(self.heading)
        self.com, = ax.plot([], [], "o", color="k", ms=3, zorder=5)
        self.springs = [ax.plot([], [], lw=1.1, zorder=2)[0] for _ in range(3)]
        self.hips, = ax.plot([], [], "o", ms=3.5, mfc="w", zorder=6)
        self.feet, = ax.plot([], [], "s", ms=4, zorder=6)
        self.rest, = ax.plot([], [], lw=1.6, color="k", zorder=6)
        self.arrows = [FancyArrowPatch((0, 0), (0, 0), arrowstyle="-|>", mutation_scale=7,
                                       color="tab:green", lw=1.2, zorder=7) for _ in range(3)]
        for a in self.arrows:
            ax.add_patch(a)
        self.clock = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=7,
                             family="monospace")
        self.note = ax.text(0.02, 0.02, "", transform=ax.transAxes, va="bottom", fontsize=7,
                            color="tab:purple")
        self.dynamic = [self.trail, self.body, self.heading, self.com, *self.springs, self.hips,
                        self.feet, self.rest, *self.arrows, self.clock, self.note]
        for artist in self.dynamic:
            artist.set_animated(True)
        ref = 10 ** math.floor(math.log10(FORCE_LENGTH / scale))  # a round force [N]
        ax.text(0.98, 0.02, f"force arrow: {ref * 1e3:g} mN = {ref * scale * MM:.3g} mm\n"
                            "tick: rest length l_i", transform=ax.transAxes, ha="right",
                va="bottom", fontsize=6, color="tab:green")
        if camera == "fixed":
            pts = np.concatenate([frames.com, frames.feet.reshape(-1, 2),
                                  frames.hips.reshape(-1, 2)]) * MM
            mid = 0.5 * (pts.min(0) + pts.max(0))
        else:  # drawn relative to the COM: the world moves past a still body
            mid, span = np.zeros(2), FOLLOW_HALF_WIDTH * MM
        ax.set_xlim(mid[0] - span, mid[0] + span)
        ax.set_ylim(mid[1] - span, mid[1] + span)

    def update(self, j):
        """Move the artists to frame ``j`` and draw them."""
        fr, m = self.fr, MM
        com, th = fr.com[j], fr.state[j, 2]
        o = com if self.camera == "follow" else np.zeros(2)  # origin of the drawing [m]
        self.trail.set_data((fr.com[:j + 1, 0] - o[0]) * m, (fr.com[:j + 1, 1] - o[1]) * m)
        self.body.set_xy((_ellipse(com, th) - o) * m)
        e2 = np.array([-math.sin(th), math.cos(th)])
        self.heading.set_positions(tuple((com - o) * m),
                                   tuple((com - o + 1.25 * BODY_HALF_LENGTH * e2) * m))
        self.com.set_data([(com[0] - o[0]) * m], [(com[1] - o[1]) * m])
        color = TRIPOD_COLORS[int(fr.sigma[j])]
        ticks = []
        for i in range(3):
            hip, foot = fr.hips[j, i] - o, fr.feet[j, i] - o
            pts = _spring(foot, hip) * m
            self.springs[i].set_data(pts[:, 0], pts[:, 1])
            self.springs[i].set_color(color)
            v = hip - foot
            u = v / np.hypot(*v)
            tip = foot + fr.l[j, i] * u
            nrm = np.array([-u[1], u[0]]) * 0.0013
            ticks += [tip - nrm, tip + nrm, [np.nan, np.nan]]
            f = fr.force[j, i] * self.scale
            self.arrows[i].set_positions(tuple(hip * m), tuple((hip + f) * m))
        ticks = np.array(ticks) * m
        self.rest.set_data(ticks[:, 0], ticks[:, 1])
        hips, feet = (fr.hips[j] - o) * m, (fr.feet[j] - o) * m
        self.hips.set_data(hips[:, 0], hips[:, 1])
        self.hips.set_color(color)
        self.feet.set_data(feet[:, 0], feet[:, 1])
        self.feet.set_color(color)
        side = "left" if fr.sigma[j] > 0 else "right"
        legs = ",".join(str(k) for k in fr.legs[j])
        stride = int(fr.stance[j]) // 2 + 1
        self.clock.set_text(f"t = {fr.t[j] * 1e3:6.1f} ms (slowed {self.timing.slow:g}x)\n"
                            f"stride {stride}, {side} tripod ({legs})\n"
                            f"tau = {fr.tau[j] * 1e3:5.1f} ms")
        tp = fr.perturbation_time
        self.note.set_text("" if tp is None or fr.t[j] < tp - 1e-12 else
                           f"perturbed at t = {tp * 1e3:.1f} ms")
        for artist in self.dynamic:
            self.ax.draw_artist(artist)


class _BlitPillowWriter(mpl_animation.PillowWriter):
    """Matplotlib's Pillow writer, taking each frame from the canvas as it stands (the
    moving artists blitted onto a background drawn once) instead of redrawing the figure."""

    def grab_frame(self, **savefig_kwargs):
        from PIL import Image
        buf = self.fig.canvas.buffer_rgba()
        self._frames.append(Image.frombuffer("RGBA", buf.shape[1::-1], bytes(buf), "raw",
                                             "RGBA", 0, 1).convert("RGB"))


def _fixed_span(panels) -> float:
    """Half-width [mm] of a fixed view that shows every panel's whole path."""
    spans = []
    for fr in panels:
        pts = np.concatenate([fr.com, fr.feet.reshape(-1, 2), fr.hips.reshape(-1, 2)]) * MM
        spans.append(0.5 * float(np.max(pts.max(0) - pts.min(0))))
    return max(spans) + FOLLOW_HALF_WIDTH * MM * 0.35


def animation_figure(panels, timing, *, camera="follow", dpi=72, title=None, panel_inches=4.2):
    """The figure of an animation, its still parts laid out, before any frame is drawn.

    Call ``fig.canvas.draw()`` once, then ``panel.update(j)`` to draw frame ``j``.

    Returns
    -------
    (matplotlib.figure.Figure, list of AnimationPanel)
    """
    scale = force_scale(panels)
    span = _fixed_span(panels) if camera == "fixed" else None
    fig, axes = plt.subplots(1, len(panels), figsize=(panel_inches * len(panels),
                                                      panel_inches + (0.3 if title else 0.0)),
                             squeeze=False)
    if title:
        fig.suptitle(title, fontsize=9)
    drawn = [AnimationPanel(ax, fr, timing, camera, scale, span) for ax, fr in zip(axes[0], panels)]
    fig.tight_layout()
    fig.set_dpi(dpi)
    return fig, drawn


def render_animation(panels, timing, path, *, camera="follow", fmt="gif", dpi=72,
                     title=None, panel_inches=4.2) -> dict:
    """Draw ``panels`` side by side over the frame times of ``timing`` and write ``path``.

    Parameters
    ----------
    panels : sequence of StrideFrames
        One per gait; all have ``timing.n_frames`` frames.
    timing : hexopt.app.animate.Timing
        ``fps`` (video frame rate), ``slow``, ``n_frames``.
    path : path
        Output file.
    camera : {"follow", "fixed"}
    fmt : {"gif", "mp4"}
        GIF via Pillow; MP4 via ffmpeg (see :func:`mp4_available`).
    dpi : int
    title : str, optional
        Figure title.
    panel_inches : float
        Size of each (square) panel [in].

    Returns
    -------
    dict
        ``frames`` written, ``force_scale_m_per_N``.
    """
    path = Path(path)
    n = timing.n_frames
    if any(len(p.t) != n for p in panels):
        raise ValueError("every panel needs timing.n_frames frames")
    fig, drawn = animation_figure(panels, timing, camera=camera, dpi=dpi, title=title,
                                  panel_inches=panel_inches)
    scale = drawn[0].scale
    if fmt == "gif":
        writer = _BlitPillowWriter(fps=timing.fps)
    elif fmt == "mp4":
        writer = mpl_animation.FFMpegWriter(fps=timing.fps)
    else:
        raise ValueError(f"format {fmt!r}: gif or mp4")
    try:
        canvas = fig.canvas
        if fmt == "mp4":  # ffmpeg's writer redraws the whole figure at every frame
            for panel in drawn:
                for artist in panel.dynamic:
                    artist.set_animated(False)
        canvas.draw()  # the still parts (axes, grid, labels), once
        background = canvas.copy_from_bbox(fig.bbox)
        with writer.saving(fig, str(path), dpi):
            for j in range(n):
                canvas.restore_region(background)
                for panel in drawn:
                    panel.update(j)
                writer.grab_frame()
    finally:
        plt.close(fig)
    return {"frames": n, "force_scale_m_per_N": scale}
