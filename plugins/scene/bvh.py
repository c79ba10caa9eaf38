"""A bounding-volume hierarchy over the placed SDFs' boxes, built per scene
on the host and walked inside the dispatch loop of :mod:`.queries`.

The tree is binary (median split of the box centres along their widest
axis, one placement per leaf) and *threaded*: its nodes are stored in
depth-first order, so that entering a node's box means going on to the next
entry and missing it means jumping to the entry after its subtree (its
``skip``). No stack is needed inside the kernel. The tree is stored eight
times, once per octant of ray directions, each with the children of every
node in the order a ray of that octant meets them (the child nearer along
the split axis first): leaves come out about front to back, so the nearest
hit is found early and every box behind it is skipped (``t_best``).

Each entry (box, skip, placement) is one packet of NODE_WORDS words, so
that a step of the walk reads it with one packet load rather than a gather
per word: on the CPU the gathers, not the arithmetic, bound the walk.

``benchmarks/many_sdfs.py`` times it against the linear scan and against
Embree finding the boxes (a prototype there); docs/performance.md has the
numbers.
"""

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_sdf.core.raybox import ray_box

#: ``leaf`` of an inner node.
INNER = 0xFFFFFFFF
#: 32-bit words per entry of the walked arrays (a power of two: one packet load).
NODE_WORDS = 8
#: Inner boxes are widened by this fraction of their size (plus a float32
#: ulp of their coordinates), so that rounding in the slab test can never
#: miss a parent whose child the same ray hits.
PAD = 1e-6


class _Tree:
    """The binary tree on the host: per node its box, children (-1 for
    a leaf), split axis and placement (-1 for an inner node); node 0 is
    the root and every parent precedes its children."""

    def __init__(self, lo, hi):
        self.lo, self.hi, self.left, self.right, self.axis, self.leaf = [], [], [], [], [], []
        centres = 0.5 * (lo + hi)
        todo = [(np.arange(len(lo)), -1, None)]  # (placements, parent, which child)
        while todo:
            members, parent, side = todo.pop()
            node = self._add(lo[members].min(axis=0), hi[members].max(axis=0))
            if parent >= 0:
                (self.left if side == 0 else self.right)[parent] = node
            if len(members) == 1:
                self.leaf[node] = int(members[0])
                continue
            c = centres[members]
            axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
            members = members[np.argsort(c[:, axis], kind="stable")]
            half = len(members) // 2
            self.axis[node] = axis
            self._widen(node)
            todo.append((members[half:], node, 1))
            todo.append((members[:half], node, 0))

    def _add(self, lo, hi):
        for field, value in ((self.lo, lo), (self.hi, hi), (self.left, -1), (self.right, -1),
                             (self.axis, 0), (self.leaf, -1)):
            field.append(value)
        return len(self.lo) - 1

    def _widen(self, node):
        lo, hi = self.lo[node], self.hi[node]
        pad = PAD * (hi - lo) + np.spacing(np.maximum(np.abs(lo), np.abs(hi)).astype(np.float32))
        self.lo[node], self.hi[node] = lo - pad, hi + pad

    def threaded(self, octant):
        """Node ids in depth-first order for rays of ``octant`` (bit a set:
        the direction's component a is negative), and each one's skip (the
        position after its subtree)."""
        order, skip = [], {}
        todo = [0]
        size = self._sizes()
        while todo:
            node = todo.pop()
            skip[node] = len(order) + size[node]
            order.append(node)
            if self.leaf[node] < 0:
                near, far = self.left[node], self.right[node]
                if (octant >> self.axis[node]) & 1:
                    near, far = far, near
                todo += [far, near]
        return order, [skip[n] for n in order]

    def _sizes(self):
        size = [1] * len(self.lo)
        for node in reversed(range(len(self.lo))):  # children after parents
            if self.leaf[node] < 0:
                size[node] = 1 + size[self.left[node]] + size[self.right[node]]
        return size


class PlacementBVH:
    """The threaded trees of all eight octants as kernel arrays, built from
    the placements' world boxes (``lo``, ``hi``: numpy arrays N x 3)."""

    def __init__(self, lo, hi):
        tree = _Tree(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        #: Entries per octant (nodes of one tree).
        self.size = len(tree.lo)
        order, skip = [], []
        for octant in range(8):
            o, s = tree.threaded(octant)
            order += o
            skip += [octant * self.size + k for k in s]
        lo_all, hi_all = np.array(tree.lo)[order], np.array(tree.hi)[order]
        leaf = [INNER if tree.leaf[n] < 0 else tree.leaf[n] for n in order]
        # One entry is NODE_WORDS 32-bit words, read by one packet gather:
        # its box (min, max), its skip and its placement (the bits of UInt32s).
        words = np.concatenate([lo_all.astype(np.float32).view(np.uint32),
                                hi_all.astype(np.float32).view(np.uint32),
                                np.array(skip, dtype=np.uint32)[:, None],
                                np.array(leaf, dtype=np.uint32)[:, None]], axis=1)
        # (From lists, not numpy memory: see placements.PlacementTable.)
        self._nodes = dr.reinterpret_array(mi.Float, mi.UInt32(words.ravel().tolist()))
        dr.eval(self._nodes)

    def start(self, ray):
        """The first entry for ``ray`` (that of the tree of its octant) and
        the end of that tree: the walk goes from the one to the other."""
        one = mi.UInt32(1)
        octant = (dr.select(ray.d.x < 0, one, 0) | dr.select(ray.d.y < 0, one << 1, 0)
                  | dr.select(ray.d.z < 0, one << 2, 0))
        first = octant * self.size
        return first, first + self.size

    def next_leaf(self, ray, cursor, end, t_best, active):
        """From entry ``cursor`` on, the next placement whose box ``ray``
        enters before ``t_best``: (the entry after it, the placement, its
        box entry); the entry is inf when none is left before ``end``."""
        def cond(cursor, k, t_k, found):
            return active & ~found & (cursor < end)

        def body(cursor, k, t_k, found):
            live = active & ~found & (cursor < end)
            node = dr.gather(mi.ArrayXf, self._nodes, cursor, live,
                             shape=(NODE_WORDS, dr.width(cursor)))
            box = mi.BoundingBox3f(mi.Point3f(node[0], node[1], node[2]),
                                   mi.Point3f(node[3], node[4], node[5]))
            hit, t0, t1 = ray_box(box, ray.o, ray.d)
            t0 = dr.maximum(t0, 0.0)
            enter = live & hit & (t1 >= 0) & (t0 < t_best)
            leaf = dr.reinterpret_array(mi.UInt32, node[7])
            take = enter & (leaf != INNER)
            skip = dr.reinterpret_array(mi.UInt32, node[6])
            return (dr.select(enter, cursor + 1, skip), dr.select(take, leaf, k),
                    dr.select(take, t0, t_k), found | take)

        state = (mi.UInt32(cursor), mi.UInt32(0), mi.Float(dr.inf), mi.Bool(False))
        cursor, k, t_k, _ = dr.while_loop(state, cond, body, label="sdf_bvh")
        return cursor, k, t_k
