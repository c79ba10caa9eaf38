"""Writing renders: EXR, tonemapped PNG and iteration heatmaps.

Every file is written to a temporary name in the destination folder and
renamed into place only when complete, so a failed or interrupted render
never leaves a partial file under the requested name; :func:`write_render`
renames the EXR and its PNG together, or neither.
"""

import contextlib
import os
import tempfile

import mitsuba as mi
import numpy as np


#: Prefix of the temporary files written before the rename into place.
PARTIAL = ".partial-"


def stale_partials(path):
    """Temporary files of ``path`` left behind by a process killed while
    writing it (a SIGKILL runs no clean-up)."""
    folder = os.path.dirname(os.path.abspath(path))
    prefix = f"{PARTIAL}{os.path.basename(path)}."
    with contextlib.suppress(FileNotFoundError):
        return [os.path.join(folder, f) for f in os.listdir(folder) if f.startswith(prefix)]
    return []


def _temporary_beside(path):
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    suffix = os.path.splitext(path)[1]
    # The target's name in the temporary one: a process killed mid-write
    # leaves a file that says which output it was (see stale_partials).
    fd, tmp = tempfile.mkstemp(prefix=f"{PARTIAL}{os.path.basename(path)}.", suffix=suffix,
                               dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; match a plain open()
    return tmp


@contextlib.contextmanager
def atomic_paths(*paths):
    """Yield one temporary path beside each of ``paths``; rename them all into
    place on success. On any failure or interrupt (also during the renames)
    the temporary files and those already renamed are deleted."""
    temps, placed = [], []
    try:
        for path in paths:
            temps.append(_temporary_beside(path))
        yield temps[0] if len(temps) == 1 else temps
        for tmp, path in zip(temps, paths):
            os.replace(tmp, path)
            placed.append(path)
    except BaseException:
        for leftover in temps + placed:
            with contextlib.suppress(FileNotFoundError):
                os.remove(leftover)
        raise


def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it to ``path`` on success,
    delete it on any failure."""
    return atomic_paths(path)


def _exr(image, path):
    mi.Bitmap(image).write(path)


def _png(image, path):
    rgb = np.array(image)[..., :3]
    bmp = mi.Bitmap(np.ascontiguousarray(rgb), mi.Bitmap.PixelFormat.RGB)
    bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True).write(path)


def write_exr(image, path):
    """Write a rendered tensor (H, W, C) as an OpenEXR file."""
    with atomic_path(path) as tmp:
        _exr(image, tmp)


def write_png(image, path):
    """Write the first three channels tonemapped to 8-bit sRGB."""
    with atomic_path(path) as tmp:
        _png(image, tmp)


def write_render(image, exr, png):
    """Write the EXR and its tonemapped PNG: both files appear, or neither."""
    with atomic_paths(exr, png) as (tmp_exr, tmp_png):
        _exr(image, tmp_exr)
        _png(image, tmp_png)


def write_heatmap(values, path, title="sphere-tracing evaluations per pixel"):
    """Write a 2D array as a heatmap with a colour bar (matplotlib). The
    colour scale ends at the 99.5th percentile, so that a few crawling
    grazing rays do not wash out the picture; the title gives the maximum."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = np.asarray(values)
    h, w = values.shape
    top = max(float(np.percentile(values, 99.5)), 1.0)
    fig, ax = plt.subplots(figsize=(w / 100 + 1.4, h / 100 + 0.6), dpi=100)
    im = ax.imshow(values, cmap="inferno", interpolation="nearest", vmin=0, vmax=top)
    ax.set_axis_off()
    ax.set_title(f"{title}\n(mean {values.mean():.1f}, max {values.max():.0f}; "
                 f"scale clipped at {top:.0f})", fontsize=8)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, bbox_inches="tight", format=os.path.splitext(path)[1][1:] or "png")
    plt.close(fig)
