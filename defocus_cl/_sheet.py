"""The ``compare`` contact sheet: labelled panels with one-row intensity profiles.

Drawn with matplotlib when it is installed (imported here, lazily, only by
``defocus-cl compare``), else with NumPy alone and a built-in 5x7 bitmap
font.  Both return a display-encoded (sRGB) ``(H, W, 3)`` float image in
``[0, 1]``.
"""
from __future__ import annotations

import numpy as np

from .io import linear_to_srgb

LUMA = np.array([0.2126, 0.7152, 0.0722])


def display(rgba) -> np.ndarray:
    """Premultiplied linear RGBA over black -> sRGB display values in ``[0, 1]``."""
    return linear_to_srgb(np.clip(np.nan_to_num(np.asarray(rgba, np.float64)[..., :3]), 0.0, 1.0))


def profile(rgba, row) -> np.ndarray:
    """Linear luminance of one row."""
    return np.asarray(rgba, np.float64)[row, :, :3] @ LUMA


def _ylim(profiles):
    top = max(float(np.nanmax(p)) for p in profiles)
    clipped = top > 1.0
    top = min(top, 1.0) if clipped else top
    return max(top, 1e-6) * 1.05, clipped


def draw(panels, row, *, title="", reference=None, use_matplotlib=None):
    """``panels``: list of ``(label, rgba)``; ``reference``: index of the panel drawn dashed in every profile."""
    if use_matplotlib is None or use_matplotlib:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            if use_matplotlib:
                raise
        else:
            return _draw_matplotlib(panels, row, title, reference)
    return _draw_numpy(panels, row, title, reference)


def _draw_matplotlib(panels, row, title, reference):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h, w = panels[0][1].shape[:2]
    n = len(panels)
    # layout in inches, axes placed by hand so the sheet has no dead space
    pw, gap, left, right = 2.6, 0.12, 0.55, 0.15
    ph = pw * h / w
    title_h, label_h, mid_h, prof_h, bottom_h = (0.45 if title else 0.1), 0.3, 0.15, 1.1, 0.45
    W = left + n * pw + (n - 1) * gap + right
    H = title_h + label_h + ph + mid_h + prof_h + bottom_h
    fig = Figure(figsize=(W, H), dpi=max(100, int(round(w / pw))), facecolor="white")
    FigureCanvasAgg(fig)
    profs = [profile(img, row) for _, img in panels]
    top, clipped = _ylim(profs)
    for k, (label, img) in enumerate(panels):
        x = left + k * (pw + gap)
        ax = fig.add_axes([x / W, (bottom_h + prof_h + mid_h) / H, pw / W, ph / H])
        ax.imshow(display(img), interpolation="nearest", aspect="auto")
        ax.axhline(row, color="yellow", lw=0.6, alpha=0.8)
        ax.set_title(label, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        pa = fig.add_axes([x / W, bottom_h / H, pw / W, prof_h / H])
        if reference is not None and reference != k:
            pa.plot(profs[reference], color="0.6", lw=0.8, ls="--", label=panels[reference][0])
        pa.plot(np.minimum(profs[k], top), color="C0", lw=0.9)
        pa.set_xlim(0, w - 1)
        pa.set_ylim(0, top)
        pa.tick_params(labelsize=6)
        if k == 0:
            pa.set_ylabel("luminance" + (" (clip 1)" if clipped else ""), fontsize=7)
        else:
            pa.set_yticklabels([])
        pa.set_xlabel(f"x (row {row})", fontsize=7)
        if reference is not None and k != reference and k == 1:
            pa.legend(fontsize=6, loc="upper right", frameon=False)
    if title:
        fig.text(0.5, 1 - 0.22 / H, title, ha="center", va="center", fontsize=10)
    fig.canvas.draw()
    buf = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    return buf.astype(np.float64) / 255.0


# ---------------------------------------------------------------------------
# NumPy drawing
# ---------------------------------------------------------------------------
_FONT = {
    "A": (0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11), "B": (0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E),
    "C": (0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E), "D": (0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E),
    "E": (0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F), "F": (0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10),
    "G": (0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F), "H": (0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11),
    "I": (0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E), "J": (0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C),
    "K": (0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11), "L": (0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F),
    "M": (0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11), "N": (0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11),
    "O": (0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E), "P": (0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10),
    "Q": (0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D), "R": (0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11),
    "S": (0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E), "T": (0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04),
    "U": (0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E), "V": (0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04),
    "W": (0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A), "X": (0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11),
    "Y": (0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04), "Z": (0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F),
    "0": (0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E), "1": (0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E),
    "2": (0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F), "3": (0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E),
    "4": (0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02), "5": (0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E),
    "6": (0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E), "7": (0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08),
    "8": (0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E), "9": (0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C),
    " ": (0,) * 7, ".": (0, 0, 0, 0, 0, 0x0C, 0x0C), ",": (0, 0, 0, 0, 0x0C, 0x04, 0x08),
    ":": (0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0), "-": (0, 0, 0, 0x1F, 0, 0, 0), "_": (0, 0, 0, 0, 0, 0, 0x1F),
    "=": (0, 0, 0x1F, 0, 0x1F, 0, 0), "(": (0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02),
    ")": (0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08), "/": (0, 0x01, 0x02, 0x04, 0x08, 0x10, 0),
    "+": (0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0), "%": (0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03),
    "?": (0x0E, 0x11, 0x01, 0x02, 0x04, 0, 0x04),
}


def text_mask(text: str, scale: int = 2) -> np.ndarray:
    """Boolean mask of ``text`` (upper-cased) in the 5x7 font, 1 px spacing, times ``scale``."""
    glyphs = [_FONT.get(ch, _FONT["?"]) for ch in text.upper()]
    if not glyphs:
        return np.zeros((7 * scale, 0), bool)
    bits = np.array([[[(row >> (4 - i)) & 1 for i in range(5)] + [0] for row in g] for g in glyphs], bool)
    m = np.concatenate(list(bits), axis=1)[:, :-1]
    return np.kron(m, np.ones((scale, scale), bool)).astype(bool)


def _put_text(canvas, text, y, x, colour, scale=2, max_w=None):
    m = text_mask(text, scale)
    if max_w is not None:
        m = m[:, :max_w]
    hh, ww = m.shape
    hh, ww = min(hh, canvas.shape[0] - y), min(ww, canvas.shape[1] - x)
    if hh <= 0 or ww <= 0:
        return
    region = canvas[y:y + hh, x:x + ww]
    region[m[:hh, :ww]] = colour


def _polyline(canvas, ys, x0, colour, dash=0):
    """Draw y(x) as connected vertical spans starting at column ``x0``."""
    prev = None
    for i, y in enumerate(ys):
        if not np.isfinite(y):
            prev = None
            continue
        y = int(round(y))
        lo, hi = (y, y) if prev is None else (min(prev, y), max(prev, y))
        if not dash or (i // dash) % 2 == 0:
            canvas[max(lo, 0):max(hi + 1, 0), x0 + i] = colour
        prev = y


def _draw_numpy(panels, row, title, reference):
    h, w = panels[0][1].shape[:2]
    n = len(panels)
    gap, label_h, prof_h, title_h = 10, 24, 96, (28 if title else 6)
    H = title_h + label_h + h + gap + prof_h + gap
    W = n * w + (n + 1) * gap
    bgc, fg, axis = np.array([0.13] * 3), np.array([0.92] * 3), np.array([0.5] * 3)
    canvas = np.empty((H, W, 3))
    canvas[:] = bgc
    if title:
        _put_text(canvas, title, 8, gap, fg, 2, W - 2 * gap)
    profs = [profile(img, row) for _, img in panels]
    top, _ = _ylim(profs)
    y_img = title_h + label_h
    y_prof = y_img + h + gap
    for k, (label, img) in enumerate(panels):
        x = gap + k * (w + gap)
        _put_text(canvas, label, title_h + 4, x, fg, 2, w)
        canvas[y_img:y_img + h, x:x + w] = display(img)
        canvas[y_img + row, x:x + w] = 0.5 * canvas[y_img + row, x:x + w] + 0.5 * np.array([1.0, 1.0, 0.0])
        # axes box
        canvas[y_prof, x:x + w] = axis
        canvas[y_prof + prof_h - 1, x:x + w] = axis
        canvas[y_prof:y_prof + prof_h, x] = axis
        canvas[y_prof:y_prof + prof_h, x + w - 1] = axis

        def to_y(p):
            return y_prof + (prof_h - 2) - np.clip(p / top, 0.0, 1.0) * (prof_h - 3)

        if reference is not None and reference != k:
            _polyline(canvas, to_y(profs[reference]), x, np.array([0.55] * 3), dash=4)
        _polyline(canvas, to_y(profs[k]), x, np.array([0.35, 0.7, 1.0]))
    return np.clip(canvas, 0.0, 1.0)
