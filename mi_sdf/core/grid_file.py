"""Grid files: Mitsuba's volume format (``.vol``), as its ``sdfgrid`` shape
reads it.

The file is read by Mitsuba's own reader (``mi.VolumeGrid``): a header with
the resolution, the channel count and a bounding box, then float32 samples,
x fastest. ``sdfgrid`` ignores the bounding box (its grid spans the unit
cube, placed by ``to_world``), and so does the grid leaf. Every problem is
one ``ValueError`` line naming the file.
"""

import os

import mitsuba as mi
import numpy as np


def resolve(filename):
    """``filename`` as Mitsuba's file resolver finds it (relative names:
    against the folder of the scene being loaded, then the working
    folder)."""
    if not isinstance(filename, str) or not filename:
        raise TypeError(f"a grid file name must be a non-empty string, got {filename!r}")
    return str(mi.file_resolver().resolve(filename))


def read(filename):
    """The samples of the single-channel volume file ``filename`` as a
    float32 array (nz, ny, nx); ValueError naming the file for a missing,
    unreadable or multi-channel one."""
    path = resolve(filename)
    if not os.path.isfile(path):
        raise ValueError(f"grid file '{filename}' does not exist")
    try:
        grid = mi.VolumeGrid(path)
    except RuntimeError as e:
        reason = str(e).split("] ", 1)[-1].strip().splitlines()[0]
        raise ValueError(f"grid file '{filename}' is not a Mitsuba volume file (.vol): "
                         f"{reason}") from None
    if grid.channel_count() != 1:
        raise ValueError(f"grid file '{filename}' has {grid.channel_count()} channels; a "
                         f"signed distance grid has 1")
    nx, ny, nz = (int(n) for n in grid.size())
    return np.array(grid, dtype=np.float32).reshape(nz, ny, nx)


def write(values, path):
    """Write ``values`` (nz, ny, nx) as a single-channel volume file at
    ``path`` (not atomically: see :func:`mi_sdf.apps.bake.write_grid`)."""
    array = np.ascontiguousarray(np.asarray(values, dtype=np.float32))
    if array.ndim == 3:
        array = array[..., None]
    mi.VolumeGrid(array).write(path)
