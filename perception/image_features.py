"""Per-point features over each point's neighbourhood in its image, which stereo's depth errors do not mix.

``point_features`` pools points by 3-D voxel. A stereo point given a wrong depth (block matching's halo at
a depth edge, a leaf matched at a fruit's depth, a fruit's surface scattered by depth noise) pools with the
wrong neighbours there. Pooled over the image instead, a point's neighbours are the pixels round it
whatever depth they were given (issue 14: stereo fruit IoU was 0.57–0.90 on per-point and voxel features).

The image is binned into square cells of ``image_cell_px`` pixels (hashed as the voxels are: one pass, no
sort). For each window of ``image_windows_cells`` cells centred on a point's cell, the sums of the colours
of the cloud's points in it give three kinds of column:

- the mean colour, as ``point_features``' colour columns: over the frame's channel medians, hue, saturation
  and value;
- the share of the window's pixels that have an in-range point: holes, and the edges of what is in range.
  The window counts its full area even where it runs past the image's edge, so the share falls towards the
  border too (training sees the same);
- for the first window only, the brightness contrast, the standard deviation over the mean of r + g + b. A
  leaf's veins and its shading have more of it than a fruit's smooth skin.

The sums are integers from one summed-area table over the cells, so they are exactly the brute-force sums
over each window (the tests compare), whatever the order of the points.
"""
from __future__ import annotations

import numba
import numpy as np

from harvest.perception.clustering import voxel_index

#: The widest and tallest span of pixels a cloud may cover (the cell table is sized by it): a 4K image's
#: 3840 columns, with room; a corrupt pixel coordinate of 65535 would otherwise ask for gigabytes.
MAX_IMAGE_SPAN_PX = 4096

#: Added to the window's mean of r + g + b before the contrast divides by it: a black window (exposure 0.3×
#: in shade) has no texture to measure, and sensor noise alone (σ 12 per channel) would read as contrast.
CONTRAST_FLOOR = 12.0


def image_column_names(windows_cells: tuple[int, ...], cell_px: int, colour_names: tuple[str, ...]) -> list[str]:
    """The columns ``image_tables`` gives, in order: per window (named by its side in pixels) its mean
    colour's ``colour_names`` and ``fill``; then the first window's ``contrast``."""
    names = []
    for k in windows_cells:
        names += [f"image{k * cell_px}_{n}" for n in colour_names] + [f"image{k * cell_px}_fill"]
    if windows_cells:
        names.append(f"image{windows_cells[0] * cell_px}_contrast")
    return names


def image_tables(pixels: np.ndarray, colours: np.ndarray, median: np.ndarray, cell_px: int,
                 windows_cells: tuple[int, ...], colour_features) -> tuple[np.ndarray, np.ndarray]:
    """Each point's cell (N,) int64 and each cell's columns (M, ``image_column_names``) float32, for points at
    ``pixels`` (N, 2) uint16 (u, v) with ``colours`` (N, 3) uint8; ``colour_features(rgb (M, 3) float32,
    median)`` makes the colour columns."""
    cu = pixels[:, 0].astype(np.int64) // cell_px
    cv = pixels[:, 1].astype(np.int64) // cell_px
    # The table spans only the cells the points cover (windows past it would hold no points anyway).
    cu -= cu.min()
    cv -= cv.min()
    span = max(int(cu.max()), int(cv.max())) * cell_px
    if span >= MAX_IMAGE_SPAN_PX:
        raise ValueError(f"pixels span {span} px or more, over the {MAX_IMAGE_SPAN_PX} px an image may have")
    width = int(cu.max()) + 1
    inverse, first, _ = voxel_index(cv * width + cu)
    halves = np.asarray([k // 2 for k in windows_cells], np.int64)
    sums = _window_sums(cu, cv, np.ascontiguousarray(colours, np.uint8), first, width, int(cv.max()) + 1, halves)
    columns = []
    for w, k in enumerate(windows_cells):
        count = sums[:, w, 3].astype(np.float64)
        mean = (sums[:, w, :3] / count[:, None]).astype(np.float32)
        columns.append(colour_features(mean, median))
        columns.append((count / float(k * cell_px) ** 2)[:, None])
    if windows_cells:
        n, s, q = sums[:, 0, 3], sums[:, 0, 4], sums[:, 0, 5]
        # std / (mean + floor) of r + g + b = sqrt(n·Σs² − (Σs)²) / (Σs + floor·n); the root's argument an
        # exact integer (at most (n·765)², inside int64 for windows of up to 4·10⁶ pixels)
        spread = np.sqrt(np.maximum(n * q - s * s, 0).astype(np.float64))
        columns.append((spread / (s + CONTRAST_FLOOR * n))[:, None])
    table = np.concatenate(columns, axis=1).astype(np.float32) if columns else np.zeros((len(first), 0), np.float32)
    return inverse, table


@numba.njit(cache=True)
def _window_sums(cu, cv, colours, first, width, height, halves):
    """Per cell (its first point ``first``) and window half-side in ``halves``: the sums over the window's
    cells (clipped to the grid) of r, g, b, the point count, s = r + g + b and s², (M, windows, 6) int64, from
    one summed-area table of the cells."""
    table = np.zeros((height + 1, width + 1, 6), np.int64)
    for i in range(cu.shape[0]):
        r, g, b = np.int64(colours[i, 0]), np.int64(colours[i, 1]), np.int64(colours[i, 2])
        s = r + g + b
        cell = table[cv[i] + 1, cu[i] + 1]
        cell[0] += r
        cell[1] += g
        cell[2] += b
        cell[3] += 1
        cell[4] += s
        cell[5] += s * s
    for y in range(1, height + 1):
        for x in range(1, width + 1):
            for j in range(6):
                table[y, x, j] += table[y - 1, x, j] + table[y, x - 1, j] - table[y - 1, x - 1, j]
    out = np.empty((first.shape[0], halves.shape[0], 6), np.int64)
    for m in range(first.shape[0]):
        x, y = cu[first[m]], cv[first[m]]
        for w in range(halves.shape[0]):
            h = halves[w]
            x0, y0 = max(x - h, 0), max(y - h, 0)
            x1, y1 = min(x + h + 1, width), min(y + h + 1, height)
            for j in range(6):
                out[m, w, j] = table[y1, x1, j] - table[y0, x1, j] - table[y1, x0, j] + table[y0, x0, j]
    return out
